"""launch.batches: the fixed vectorised batches, by hand."""

from launch import batches


class _Cell:

  def __init__(self, cell_id, steps):
    self.cell_id, self.snapshot_steps = cell_id, steps


def _task(cell, steps, status='pending', task_id=None):
  # 'runnable' as ResultsStore.evaluation_tasks computes it; a leased task
  # is taken as live (its lease not expired) until a test says otherwise.
  return {'task_id': task_id or f'fqe/{cell}-{steps}', 'status': status,
          'runnable': status == 'pending', 'cell_id': cell,
          'learner_steps': steps}


ORDER = batches.grid_order([_Cell('a', [1, 2]), _Cell('b', [1, 2])], ['x'])


def test_grid_order_is_each_cells_snapshots_then_the_outside_policies():
  assert ORDER == [('a', 1), ('a', 2), ('b', 1), ('b', 2), ('x', 0)]


def test_a_batch_waits_for_a_member_that_can_still_arrive():
  tasks = [_task('a', 1), _task('b', 1)]
  # Batches of 2: [a1, a2] lacks a2 while cell a trains; [b1, b2] lacks b2.
  assert batches.next_batch(tasks, ORDER, 2, lambda key: True) == []
  # Once cell a is over, its batch goes out without the snapshot it never saved.
  assert batches.next_batch(tasks, ORDER, 2,
                            lambda key: key[0] != 'a') == ['fqe/a-1']


def test_done_members_are_left_out_and_a_running_batch_is_skipped():
  tasks = [_task('a', 1, 'done'), _task('a', 2), _task('b', 1, 'leased'),
           _task('b', 2), _task('x', 0, task_id='fqe/x')]
  never = lambda key: False
  assert batches.next_batch(tasks, ORDER, 2, never) == ['fqe/a-2']
  tasks[1].update(status='leased', runnable=False)
  # [b1, b2]: b1 is running elsewhere, so the batch waits; then [x].
  assert batches.next_batch(tasks, ORDER, 2, never) == ['fqe/x']
  # Both leases expired (their workers died): [a1, a2] comes back first
  # without the done a1, then [b1, b2] whole, in order.
  tasks[1]['runnable'] = tasks[2]['runnable'] = True
  assert batches.next_batch(tasks, ORDER, 2, never) == ['fqe/a-2']
  tasks[1].update(status='done', runnable=False)
  assert batches.next_batch(tasks, ORDER, 2, never) == [
      'fqe/b-1', 'fqe/b-2']


def test_candidates_are_cut_from_the_tasks_there_are_and_strays_come_last():
  # Without arrivals (the bootstrap), batches are cut from the tasks present,
  # in grid order; a task whose policy is not in the grid comes after.
  tasks = [_task('b', 2), _task('old', 7, task_id='fqe/old'), _task('a', 1)]
  assert batches.next_batch(tasks, ORDER, 2) == ['fqe/a-1', 'fqe/b-2']
  for done in (tasks[0], tasks[2]):
    done.update(status='done', runnable=False)
  assert batches.next_batch(tasks, ORDER, 2) == ['fqe/old']
