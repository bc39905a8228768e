"""The coordinator's task flow, driven directly (no Launchpad): pipelining, batching,
failures, resume and the end-of-sweep report."""


import json
import threading
import time

import pytest

from agents import critic_statistics
from evaluation.report import records
from launch import coordinator as coordinator_lib
from launch import report_policies
from launch import task_kinds
from launch import workdir_report
from launch import grids
from launch import nodes
from launch import sweep


def _config(gt_episodes=2):
  grid = grids.grid_from_json({
      'name': 'two', 'algorithms': {'bc': {}, 'crr': {'beta': [1.0]}},
      'shared': {'hidden_size': [8]}, 'snapshot_steps': [10, 20]}, 'two')
  return {'task': 'cartpole_swingup', 'grid': grid.to_json(),
          'discount': 0.99, 'gt_episodes': gt_episodes,
          'dataset': {'path': '/nowhere'}}


def _coordinator(tmp_path, **kwargs):
  reports = []

  def writer(out_dir, run, policies, **extra):
    reports.append((run, policies, extra))
    return {'html': str(out_dir) + '/index.html'}

  kwargs.setdefault('config', _config())
  kwargs.setdefault('write_report', False)
  c = coordinator_lib.Coordinator(str(tmp_path), stop_program=False,
                                  report_writer=writer, **kwargs)
  return c, reports, writer


def _train_all(c, worker='learner'):
  while True:
    reply = c.request(worker, ['train'])
    if not reply['tasks']:
      return
    (task,) = reply['tasks']
    cell = task['payload']
    for steps in cell['snapshot_steps']:
      pid = f"{cell['cell_id']}-{steps}"
      c.report_snapshot(worker, task['task_id'], pid, f'/p/{pid}', steps)
    c.complete(worker, task['task_id'])


def _v_s0(value):
  """Statistics of V(s0) alone, as an FQE check point has."""
  return critic_statistics.CriticStatistics(v_s0=value)


def _model_values(v_s0, std, members):
  return critic_statistics.CriticStatistics(
      v_s0=v_s0, model=critic_statistics.ModelMembers(
          v_s0_std=std, member_v_s0=members, horizon=5, num_starts=2))


def test_snapshots_queue_fqe_and_ground_truth_at_once(tmp_path):
  c, _, _ = _coordinator(tmp_path, fqe_batch_size=2)
  (task,) = c.request('l', ['train'])['tasks']
  c.report_snapshot('l', task['task_id'], 'p1', '/p/p1', 10)
  # Ground truth of the first snapshot starts while the cell still trains.
  (gt,) = c.request('a', ['gt'])['tasks']
  assert gt['payload'] == {'policy_id': 'p1', 'path': '/p/p1'}
  # FQE waits for a full batch while training goes on...
  assert c.request('f', ['fqe'], limit=2)['tasks'] == []
  c.report_snapshot('l', task['task_id'], 'p2', '/p/p2', 20)
  batch = c.request('f', ['fqe'], limit=2)['tasks']
  assert [t['payload']['policy_id'] for t in batch] == ['p1', 'p2']


def test_sweep_finishes_with_every_result_and_writes_report(tmp_path):
  c, reports, _ = _coordinator(tmp_path, fqe_batch_size=3, write_report=True)
  _train_all(c)
  # Training is over: a partial FQE batch is handed out rather than waited for.
  seen = []
  while True:
    tasks = c.request('f', ['fqe'], limit=3)['tasks']
    if not tasks:
      break
    assert len(tasks) in (1, 3)
    for t in tasks:
      pid = t['payload']['policy_id']
      seen.append(pid)
      c.report_statistics('f', t['task_id'], pid, _v_s0(1.0),
                          [critic_statistics.CurvePoint(5, _v_s0(0.5)),
                           critic_statistics.CurvePoint(10, _v_s0(0.7))])
  assert len(seen) == 4
  assert not c.is_finished()  # ground truth still missing
  assert not reports  # and no report yet
  for t in c.request('a', ['gt'], limit=10)['tasks']:
    c.report_ground_truth('a', t['task_id'], t['payload']['policy_id'],
                          {'mean': 2.0, 'stderr': 0.1,
                           'discounted_returns': [1.9, 2.1]})
  assert c.is_finished()
  assert c.request('x', ['train', 'fqe', 'gt'])['done']
  # The coordinator itself wrote the report, once, when the last task ended.
  assert len(reports) == 1
  assert c.report_paths()['html'] == f'{tmp_path}/report/index.html'
  run, policies, extra = reports[-1]
  assert run['task'] == 'cartpole_swingup' and run['grid'] == 'two'
  assert len(policies) == 4
  assert all(p.statistics['ope'] == {'v_s0': 0.7} for p in policies)
  assert all(p.actual_value == 2.0 for p in policies)
  assert len(extra['fqe_curves']) == 8


def _fqe_batches(c, after_each_request=None):
  """Every FQE batch a worker asking for 16 gets now, as policy id lists."""
  out = []
  while True:
    tasks = c.request(f'f{len(out)}', ['fqe'], limit=16)['tasks']
    if not tasks:
      return out
    out.append([t['payload']['policy_id'] for t in tasks])


def test_fqe_batches_are_cut_from_the_grid_whatever_the_snapshot_order(
    tmp_path):
  # A stacked fit equals single fits only to float precision, so each
  # policy must be fitted beside the same policies in every run. The grid's
  # 4 policies in batches of 3: [bc-10, bc-20, crr-10] and [crr-20], whether
  # one learner saves them in grid order or two learners in another order,
  # and whether FQE asks after every snapshot or once training is over.
  expected = None
  for name, order in (('one', None), ('two', [(1, 10), (0, 10), (1, 20),
                                              (0, 20)])):
    for ask_often in (True, False):
      c, _, _ = _coordinator(tmp_path / f'{name}{ask_often}', fqe_batch_size=3,
                             config=_config(gt_episodes=0))
      seen = []
      if order is None:
        def on_snapshot():
          if ask_often:
            seen.extend(_fqe_batches(c))
        cells = []
        while True:
          reply = c.request('l', ['train'])
          if not reply['tasks']:
            break
          (task,) = reply['tasks']
          cells.append(task['payload']['cell_id'])
          for steps in task['payload']['snapshot_steps']:
            pid = f"{task['payload']['cell_id']}-{steps}"
            c.report_snapshot('l', task['task_id'], pid, f'/p/{pid}', steps)
            on_snapshot()
          c.complete('l', task['task_id'])
      else:
        tasks = [c.request(f'l{i}', ['train'])['tasks'][0] for i in range(2)]
        for index, steps in order:
          task = tasks[index]
          pid = f"{task['payload']['cell_id']}-{steps}"
          c.report_snapshot(f'l{index}', task['task_id'], pid, f'/p/{pid}',
                            steps)
          if ask_often:
            seen.extend(_fqe_batches(c))
        for index, task in enumerate(tasks):
          c.complete(f'l{index}', task['task_id'])
      seen.extend(_fqe_batches(c))
      grid_cells = [g.cell_id for g in grids.grid_from_json(
          _config()['grid'], 'two').cells]
      if expected is None:
        expected = [[f'{grid_cells[0]}-10', f'{grid_cells[0]}-20',
                     f'{grid_cells[1]}-10'], [f'{grid_cells[1]}-20']]
      assert sorted(seen) == sorted(expected), (name, ask_often)


def test_a_dead_workers_batch_comes_back_whole_and_in_order(tmp_path):
  clock = [1000.0]
  c, _, _ = _coordinator(tmp_path, fqe_batch_size=3, clock=lambda: clock[0],
                         lease_seconds=10.0, config=_config(gt_episodes=0))
  _train_all(c)
  first = _fqe_batches(c)
  assert [len(b) for b in first] == [3, 1]
  # The first batch's worker dies; the other finishes its policy.
  (last,) = c.request('g', ['fqe'], limit=16)['tasks'] or [None]
  assert last is None  # everything is leased
  clock[0] += 11.0
  again = c.request('h', ['fqe'], limit=16)['tasks']
  assert [t['payload']['policy_id'] for t in again] == first[0]


def test_failure_is_recorded_and_does_not_block_the_end(tmp_path):
  c, _, _ = _coordinator(tmp_path, config=_config(gt_episodes=0))
  (task,) = c.request('l', ['train'])['tasks']
  c.fail('l', task['task_id'], 'ValueError: NaN critic loss at step 7')
  _train_all(c)
  for t in c.request('f', ['fqe'], limit=10)['tasks']:
    c.report_statistics('f', t['task_id'], t['payload']['policy_id'], None,
                        [])
  assert c.is_finished()
  store = c._store  # pylint: disable=protected-access
  failed = [t for t in store.tasks() if t['status'] == 'failed']
  assert [t['error'] for t in failed] == ['ValueError: NaN critic loss at step 7']
  assert store.counts().get('gt') is None  # no ground truth asked for


def test_restart_redoes_nothing_finished(tmp_path):
  c, _, _ = _coordinator(tmp_path, config=_config(gt_episodes=0))
  (first,) = c.request('l', ['train'])['tasks']
  cell = first['payload']
  c.report_snapshot('l', first['task_id'], 'p', '/p', 10)
  c.complete('l', first['task_id'])
  c.request('l', ['train'])  # leased, then the whole program dies
  del c

  c, _, _ = _coordinator(tmp_path, config=_config(gt_episodes=0))
  leased = c.request('l2', ['train'], limit=10)['tasks']
  assert [t['payload']['cell_id'] for t in leased] != [cell['cell_id']]
  assert len(leased) == 1
  store = c._store  # pylint: disable=protected-access
  assert store.task(first['task_id'])['runs'] == 1
  with pytest.raises(ValueError, match='different run'):
    coordinator_lib.Coordinator(str(tmp_path), config=_config(gt_episodes=5),
                                stop_program=False, write_report=False)


def test_stage_times_span_first_start_to_last_finish():
  tasks = [
      {'kind': 'train', 'started': 100.0, 'finished': 160.0},
      {'kind': 'train', 'started': 150.0, 'finished': 400.0},
      {'kind': 'gt', 'started': 170.0, 'finished': 180.0},
      {'kind': 'gt', 'started': 181.0, 'finished': None},  # still running
      {'kind': 'fqe', 'started': None, 'finished': None},  # pending
  ]
  stages = workdir_report.stage_times(tasks)
  assert [s['kind'] for s in stages] == ['train', 'gt']
  train, gt = stages
  assert train['span_minutes'] == 5.0  # 100 s .. 400 s
  assert train['mean_task_seconds'] == 155.0  # (60 + 250) / 2
  assert (gt['tasks'], gt['span_minutes'], gt['stage']) == (
      1, round(10 / 60, 2), 'ground truth')


class _Clock:
  """A clock the test moves by hand (leases expire by it, never by sleeping)."""

  def __init__(self):
    self.now = 1000.0

  def __call__(self):
    return self.now


def test_a_replaced_worker_takes_back_its_dead_predecessors_task(tmp_path):
  clock = _Clock()
  c, _, _ = _coordinator(tmp_path, lease_seconds=3600, clock=clock)
  c.join('learner-0@host:1')
  (task,) = c.request('learner-0@host:1', ['train'])['tasks']
  # The process dies; nobody else may take the task while its lease runs...
  assert c.request('learner-1@host:3', ['train'], limit=10)['tasks'][0][
      'task_id'] != task['task_id']
  # ...but a new process for the same node hands it back at once.
  assert c.join('learner-0@host:2') == 1
  (again,) = c.request('learner-0@host:2', ['train'])['tasks']
  assert again['task_id'] == task['task_id']
  store = c._store  # pylint: disable=protected-access
  assert store.task(task['task_id'])['runs'] == 2
  assert store.task(task['task_id'])['worker'] == 'learner-0@host:2'


def test_a_task_that_kills_every_worker_fails_for_good(tmp_path):
  clock = _Clock()
  c, _, _ = _coordinator(tmp_path, lease_seconds=10, clock=clock,
                         config=_config(gt_episodes=0))
  for run in range(coordinator_lib.MAX_TASK_RUNS):
    (task,) = c.request(f'learner-0@host:{run}', ['train'])['tasks']
    assert task['task_id'] == 'train/' + task['payload']['cell_id']
    clock.now += 11  # its worker died: the lease runs out
  store = c._store  # pylint: disable=protected-access
  doomed = task['task_id']
  next_task = c.request('learner-0@host:9', ['train'])['tasks']
  assert [t['task_id'] for t in next_task] != [doomed]
  row = store.task(doomed)
  assert row['status'] == 'failed' and row['runs'] == coordinator_lib.MAX_TASK_RUNS
  assert row['error'] == (
      f'its worker died each of the {coordinator_lib.MAX_TASK_RUNS} times it '
      f'ran the task (killed, out of memory or crashed); see '
      f'{tmp_path}/logs/learner/0')


def _statistics(v):
  return critic_statistics.CriticStatistics(
      v_s0=v, avg_q=v + 1.0, td_err=0.1,
      soft_opc={'p50': critic_statistics.SoftOPC(threshold=1.0,
                                                 value=v / 2)})


@pytest.mark.heavy
def test_the_live_report_renders_at_every_stage_of_a_sweep(tmp_path):
  # The real writer, from the first finished task to the last: a partial
  # report never fails on results that are still missing.
  c, _, _ = _coordinator(tmp_path, fqe_batch_size=1)
  finished = []

  def render():
    workdir_report.write_workdir_report(str(tmp_path), partial=True)
    with open(tmp_path / 'report' / 'report.json') as f:
      run = json.load(f)['run']
    with open(tmp_path / 'report' / 'index.html') as f:
      assert 'Partial report: the sweep is still running' in f.read()
    finished.append(run['partial']['finished'])

  (task,) = c.request('l', ['train'])['tasks']
  cell = task['payload']
  c.report_snapshot('l', task['task_id'], 'p1', '/p/p1', 10)
  render()  # a policy with no statistics yet
  (fqe,) = c.request('f', ['fqe'])['tasks']
  c.report_statistics('f', fqe['task_id'], 'p1', _statistics(1.0),
                      [critic_statistics.CurvePoint(5, _statistics(0.5))])
  render()  # ORL and OPE, no ground truth
  (gt,) = c.request('a', ['gt'])['tasks']
  c.report_ground_truth('a', gt['task_id'], 'p1',
                        {'mean': 2.0, 'stderr': 0.1,
                         'discounted_returns': [1.9, 2.1]})
  render()  # one policy complete
  c.report_snapshot('l', task['task_id'], 'p2', '/p/p2', 20)
  render()  # one complete, one bare
  assert finished == [0, 1, 2, 2]
  assert cell['cell_id'] in task['task_id']


def test_reports_name_the_dataset_without_this_machines_paths(tmp_path,
                                                              monkeypatch):
  cache = tmp_path / 'cache'
  monkeypatch.setenv('OHS_CACHE', str(cache))
  workdir = tmp_path / 'runs' / 'w'
  assert workdir_report.dataset_display_path(
      str(cache / 'datasets' / 'cartpole_swingup'), str(workdir)) == (
          '$OHS_CACHE/datasets/cartpole_swingup')
  assert workdir_report.dataset_display_path(
      str(tmp_path / 'runs' / 'data'), str(workdir)) == '../data'


def test_a_rendered_datasets_metadata_reaches_the_report_without_paths(
    tmp_path, monkeypatch):
  # A pixel dataset rendered from the cached state dataset keeps that
  # dataset's path in its metadata; the report names it as $OHS_CACHE/...
  cache = tmp_path / 'cache'
  monkeypatch.setenv('OHS_CACHE', str(cache))
  state = str(cache / 'datasets' / 'cartpole_swingup')
  pixels = str(tmp_path / 'data')
  config = _config(gt_episodes=0)
  config['dataset'] = {'path': pixels, 'summary': {
      'path': pixels, 'episodes': 3, 'metadata': {
          'config': {'from_state_dataset': state, 'num_shards': 2},
          'rendered_from': {'path': state, 'task': 'cartpole_swingup'},
          'runs': [{'log': str(tmp_path / 'data' / 'run0.log')}]}}}
  workdir = tmp_path / 'work'
  c, reports, writer = _coordinator(workdir, config=config)
  del c
  workdir_report.write_workdir_report(str(workdir), writer=writer)
  (run, _, _), = reports
  dataset = run['dataset']
  assert dataset['path'] == dataset['summary']['path'] == '../data'
  metadata = dataset['summary']['metadata']
  assert metadata['config'] == {
      'from_state_dataset': '$OHS_CACHE/datasets/cartpole_swingup',
      'num_shards': 2}
  assert metadata['rendered_from']['path'] == (
      '$OHS_CACHE/datasets/cartpole_swingup')
  assert metadata['runs'] == [{'log': '../data/run0.log'}]
  assert str(tmp_path) not in json.dumps(run)


def _bootstrap_config(candidates=2):
  config = _config(gt_episodes=0)
  config['grid'] = dict(config['grid'], bootstrap_candidates=candidates,
                        bootstrap_replicates=3)
  return config


def _screen(c, values, distances=None):
  """Runs every FQE task, policy i's OPE V(s0) being values[i] (and its
  distance from the data distances[i], if given)."""
  done = 0
  while True:
    tasks = c.request('f', ['fqe', 'fqe_bootstrap'], limit=16)['tasks']
    if not tasks or tasks[0]['kind'] != 'fqe':
      return tasks
    for t in tasks:
      pid = t['payload']['policy_id']
      c.report_statistics(
          'f', t['task_id'], pid, _v_s0(1.0),
          [critic_statistics.CurvePoint(10, _v_s0(values[pid]))],
          data_distance=(distances or {}).get(pid))
      done += 1


# What a candidate's bootstrap FQE reports in these tests.
_BOOTSTRAP_STATS = critic_statistics.CriticStatistics(
    v_s0=8.5, replicates=critic_statistics.Replicates(
        v_s0_std=0.5, v_s0_ci=[7.7, 9.3], confidence=0.9,
        v_s0_replicates=[8.0, 8.5, 9.0], num_replicates=3),
    fit=critic_statistics.FitLength(fqe_steps=40, converged=True))


def _bootstrap_all(c, tasks):
  for t in tasks:
    c.report_bootstrap('f', t['task_id'], t['payload']['policy_id'],
                       _BOOTSTRAP_STATS)


def test_the_screens_best_policies_get_bootstrap_fqe(tmp_path):
  c, _, _ = _coordinator(tmp_path, config=_bootstrap_config(candidates=2))
  _train_all(c)
  ids = sorted(p.policy_id for p in report_policies.from_store(c._store))
  values = dict(zip(ids, [3.0, 9.0, 1.0, 7.0]))
  tasks = _screen(c, values)
  # The two highest V(s0), best first, with the grid's replicates.
  assert [t['payload']['policy_id'] for t in tasks] == [ids[1], ids[3]]
  assert {t['kind'] for t in tasks} == {'fqe_bootstrap'}
  assert tasks[0]['payload']['num_replicates'] == 3
  assert not c.is_finished()
  _bootstrap_all(c, tasks)
  assert c.is_finished()
  by_id = {p.policy_id: p.statistics['ope']
           for p in report_policies.from_store(c._store)}
  best = by_id[ids[1]]
  # V(s0) stays the screen's; the interval is v_s0 +- 1.645 * std around it.
  assert best['v_s0'] == 9.0 and best['v_s0_bootstrap_mean'] == 8.5
  assert best['v_s0_ci'] == pytest.approx([9.0 - 0.8224, 9.0 + 0.8224],
                                          abs=1e-3)
  assert 'v_s0_std' not in by_id[ids[0]]  # screened out


def test_bootstrap_batches_are_one_graph_of_replicates_each(tmp_path):
  # 4 candidates of 8 replicates: FQE fits 16 critics per graph, so 2
  # candidates per batch, in the grid's order, for 2 FQE nodes to share
  # (not one node fitting both graphs in turn).
  config = _bootstrap_config(candidates=4)
  config['grid']['bootstrap_replicates'] = 8
  c, _, _ = _coordinator(tmp_path, config=config)
  _train_all(c)
  ids = sorted(p.policy_id for p in report_policies.from_store(c._store))
  first = _screen(c, dict(zip(ids, [3.0, 9.0, 1.0, 7.0])))
  second = c.request('g', ['fqe', 'fqe_bootstrap'], limit=16)['tasks']
  assert [[t['payload']['policy_id'] for t in b] for b in (first, second)] == [
      ids[:2], ids[2:]]
  assert {t['payload']['num_replicates'] for t in first + second} == {8}


def test_bootstrap_candidates_are_chosen_once(tmp_path):
  c, _, _ = _coordinator(tmp_path, config=_bootstrap_config(candidates=1))
  _train_all(c)
  ids = sorted(p.policy_id for p in report_policies.from_store(c._store))
  tasks = _screen(c, dict(zip(ids, [1.0, 2.0, 3.0, 4.0])))
  assert [t['payload']['policy_id'] for t in tasks] == [ids[3]]
  # A resumed sweep does not choose again (nor add tasks).
  c2, _, _ = _coordinator(tmp_path, config=_bootstrap_config(candidates=1))
  assert c2._store.run_value('bootstrap_candidates') == [ids[3]]
  assert len(c2._store.tasks('fqe_bootstrap')) == 1


def test_bootstrap_candidates_skip_policies_without_an_estimate():
  def policy(pid, v_s0):
    return records.ReportPolicy(pid, 'bc', statistics={'ope': {'v_s0': v_s0}})
  policies = [policy('b', 5.0), policy('a', 5.0), policy('c', float('nan')),
              policy('d', None), policy('e', 7.0)]
  got = coordinator_lib.bootstrap_candidates(policies, 3)
  assert [p.policy_id for p in got] == ['e', 'a', 'b']  # ties: lower id


def test_bootstrap_candidates_are_half_near_the_data_half_overall():
  def policy(pid, v_s0, distance):
    return records.ReportPolicy(pid, 'bc', statistics={'ope': {'v_s0': v_s0}},
                                data_distance=distance)
  # OPE order: f e d c b a; the median distance of the six is 0.35, so the
  # near half is a, b, c (0.1-0.3).
  policies = [policy('a', 1.0, 0.1), policy('b', 2.0, 0.2),
              policy('c', 3.0, 0.3), policy('d', 4.0, 0.4),
              policy('e', 5.0, 0.5), policy('f', 6.0, 0.6)]
  got = coordinator_lib.bootstrap_candidates(policies, 4)
  # The two best near (c, b), then the two best of the others (f, e).
  assert [p.policy_id for p in got] == ['c', 'b', 'f', 'e']
  # Odd: the near half gets the extra one (c, b, a), then f.
  got = coordinator_lib.bootstrap_candidates(policies, 5)
  assert [p.policy_id for p in got] == ['c', 'b', 'a', 'f', 'e']
  # A near policy that is also the best overall is counted once.
  policies[0] = policy('a', 9.0, 0.1)
  got = coordinator_lib.bootstrap_candidates(policies, 2)
  assert [p.policy_id for p in got] == ['a', 'f']


def test_the_screen_s_distances_choose_near_candidates(tmp_path):
  c, _, _ = _coordinator(tmp_path, config=_bootstrap_config(candidates=2))
  _train_all(c)
  ids = sorted(p.policy_id for p in report_policies.from_store(c._store))
  values = dict(zip(ids, [3.0, 9.0, 1.0, 7.0]))
  distances = dict(zip(ids, [0.2, 0.9, 0.1, 0.8]))
  tasks = _screen(c, values, distances)
  # Near half: ids[0], ids[2]; its best is ids[0] (3.0); then the best
  # overall, ids[1] (9.0), where the old rule took ids[1] and ids[3].
  assert [t['payload']['policy_id'] for t in tasks] == [ids[0], ids[1]]
  assert c._store.run_value('bootstrap_rule') == coordinator_lib.BOOTSTRAP_RULE
  by_id = {p.policy_id: p for p in report_policies.from_store(c._store)}
  assert [by_id[i].data_distance for i in ids] == [0.2, 0.9, 0.1, 0.8]
  assert 'data' not in by_id[ids[0]].statistics


def test_a_sweep_does_not_finish_while_its_bootstrap_is_being_queued(
    tmp_path, monkeypatch):
  """A worker that finds nothing to do while the screen's last result is
  queueing the bootstrap must not end the sweep before the bootstrap."""
  c, _, _ = _coordinator(tmp_path, config=_bootstrap_config(candidates=1))
  _train_all(c)
  choose = coordinator_lib.bootstrap_candidates
  idle = []

  def slow_choice(policies, wanted):
    # Another worker asks for work now: every screen task is done and the
    # bootstrap is not queued yet, so it sees no task pending or leased.
    idle.append(threading.Thread(target=c.request, args=('actor', ['gt'])))
    idle[0].start()
    time.sleep(0.5)  # it is waiting for the lock this call holds
    return choose(policies, wanted)

  monkeypatch.setattr(coordinator_lib, 'bootstrap_candidates', slow_choice)
  ids = sorted(p.policy_id for p in report_policies.from_store(c._store))
  tasks = _screen(c, dict(zip(ids, [1.0, 2.0, 3.0, 4.0])))
  idle[0].join()
  assert [t['payload']['policy_id'] for t in tasks] == [ids[3]]
  assert not c.is_finished()
  _bootstrap_all(c, tasks)
  assert c.is_finished()


def test_a_sweep_an_older_rule_bootstrapped_adds_the_near_candidates(
    tmp_path):
  c, _, _ = _coordinator(tmp_path, config=_bootstrap_config(candidates=2))
  _train_all(c)
  ids = sorted(p.policy_id for p in report_policies.from_store(c._store))
  tasks = _screen(c, dict(zip(ids, [3.0, 9.0, 1.0, 7.0])),
                  dict(zip(ids, [0.2, 0.9, 0.1, 0.8])))
  _bootstrap_all(c, tasks)
  assert c.is_finished()
  # As an older sweep left it: the two best overall, no rule recorded.
  store = c._store
  store.set_run_value('bootstrap_candidates', [ids[1], ids[3]])
  with store._transaction() as db:
    db.execute("DELETE FROM run WHERE key='bootstrap_rule'")
    db.execute('DELETE FROM tasks WHERE task_id=?',
               (f'fqe_bootstrap/{ids[0]}',))
  assert coordinator_lib.queue_bootstrap(store, str(tmp_path),
                                         c._config) == 1
  assert store.run_value('bootstrap_candidates') == [ids[1], ids[3], ids[0]]
  assert store.run_value('finished') is None  # work again
  counts = store.counts()['fqe_bootstrap']
  assert counts == {'done': 1, 'pending': 2}  # ids[1] done, ids[3], ids[0]
  # Once recorded, the rule is not applied again.
  assert coordinator_lib.queue_bootstrap(store, str(tmp_path),
                                         c._config) == 0


def test_heartbeat_progress_reaches_the_sweep_s_bar(tmp_path):
  """A worker's heartbeat (done, total) is what `ohs-sweep`'s FQE bar shows
  beside its count, one entry per worker."""
  c = coordinator_lib.Coordinator(str(tmp_path), config=_config(),
                                  stop_program=False, write_report=False)
  store = c._store  # pylint: disable=protected-access
  for policy in ('p1', 'p2', 'p3'):
    store.add_task(f'fqe/{policy}', 'fqe', {'policy_id': policy})
  a = [t['task_id'] for t in store.lease(['fqe'], 'fqe-0@h:1', 60, limit=2)]
  b = [t['task_id'] for t in store.lease(['fqe'], 'fqe-1@h:2', 60, limit=1)]
  assert sweep.running_postfix(store.running('fqe')) == '3 running'
  c.heartbeat('fqe-0@h:1', a, peak_rss_mib=100.0, progress=[4000, 16000])
  c.heartbeat('fqe-1@h:2', b, progress=(500, 16000))
  assert sweep.running_postfix(store.running('fqe')) == (
      '3 running: 4000/16000, 500/16000 updates')
  c.heartbeat('fqe-1@h:2', b)  # no progress: the last report stays
  assert sweep.running_postfix(store.running('fqe')).endswith(
      '500/16000 updates')
  assert sweep.running_postfix([]) == ''


def test_worker_heartbeats_carry_its_progress(tmp_path):
  """launch.nodes.heartbeats sends what the worker's progress callback
  returns, and nothing before the first report."""
  c = coordinator_lib.Coordinator(str(tmp_path), config=_config(),
                                  stop_program=False, write_report=False)
  store = c._store  # pylint: disable=protected-access
  store.add_task('fqe/p1', 'fqe', {'policy_id': 'p1'})
  (task,) = store.lease(['fqe'], 'fqe-0@h:1', 60)
  progress = [None]
  with nodes.heartbeats(c, 'fqe-0@h:1', [task['task_id']], period=0.02,
                        progress=lambda: progress[0]):
    time.sleep(0.2)
    assert store.running('fqe')[0]['done'] is None
    progress[0] = (2000, 16000)
    deadline = time.time() + 10
    while store.running('fqe')[0]['done'] is None:
      assert time.time() < deadline
      time.sleep(0.02)
  assert (store.running('fqe')[0]['done'],
          store.running('fqe')[0]['total']) == (2000, 16000)


def test_stage_memory_is_the_largest_peak_of_the_stage_s_workers(tmp_path):
  """Workers report their peak memory with each request and heartbeat; the
  store keeps each worker's largest; a stage shows its role's largest."""
  c = coordinator_lib.Coordinator(str(tmp_path), config=_config(),
                                  stop_program=False, write_report=False)
  c.request('learner-0@h:1', ['train'], peak_rss_mib=900.0)
  c.request('learner-0@h:1', ['train'], peak_rss_mib=700.0)  # no lower
  c.request('learner-1@h:2', ['train'], peak_rss_mib=1200.5)
  c.heartbeat('fqe-0@h:3', [], peak_rss_mib=2500.0)
  c.request('actor-0@h:4', ['gt'])  # reported nothing
  memory = {n['worker']: n['peak_rss_mib']
            for n in c._store.node_memory()}  # pylint: disable=protected-access
  assert memory == {'learner-0@h:1': 900.0, 'learner-1@h:2': 1200.5,
                    'fqe-0@h:3': 2500.0}
  tasks = [{'kind': k, 'started': 0.0, 'finished': 60.0}
           for k in ('train', 'fqe', 'gt', 'fqe_bootstrap')]
  stages = workdir_report.stage_times(tasks, list(
      c._store.node_memory()))  # pylint: disable=protected-access
  peaks = {s['kind']: s['peak_rss_mib'] for s in stages}
  assert peaks == {'train': 1200.5, 'fqe': 2500.0, 'gt': None,
                   'fqe_bootstrap': 2500.0}


def test_stage_cpu_time_sums_each_kind_over_workers_and_runs(tmp_path):
  """Workers send their CPU seconds so far per kind with each request; the
  store keeps each worker's latest total, a stage sums its kind's over
  workers (a resumed run's new processes add theirs); workers that share a
  process (test_mt's threads) give no CPU time at all."""
  c = coordinator_lib.Coordinator(str(tmp_path), config=_config(),
                                  stop_program=False, write_report=False)
  c.request('learner-0@h:1', ['train'], cpu_seconds={'train': 30.0})
  c.request('learner-0@h:1', ['train'], cpu_seconds={'train': 90.0})
  c.request('learner-1@h:2', ['train'], cpu_seconds={'train': 60.0})
  c.request('fqe-0@h:3', ['fqe', 'fqe_bootstrap'],
            cpu_seconds={'fqe': 120.0, 'fqe_bootstrap': 6.0})
  c.request('fqe-0@h:7', ['fqe'], cpu_seconds={'fqe': 60.0})  # resumed run
  c.request('actor-0@h:4', ['gt'])  # reported nothing
  tasks = [{'kind': k, 'started': 0.0, 'finished': 60.0}
           for k in ('train', 'fqe', 'gt', 'fqe_bootstrap')]
  cpu = c._store.node_cpu()  # pylint: disable=protected-access
  stages = workdir_report.stage_times(tasks, (), cpu)
  assert {s['kind']: s['cpu_minutes'] for s in stages} == {
      'train': 2.5, 'fqe': 3.0, 'gt': None, 'fqe_bootstrap': 0.1}
  shared = cpu + [{'worker': 'actor-0@h:1', 'kind': 'gt', 'seconds': 5.0}]
  assert {s['cpu_minutes'] for s in workdir_report.stage_times(
      tasks, (), shared)} == {None}


def test_a_worker_sends_the_cpu_seconds_its_batches_took_per_kind():
  """The worker loop times each batch's CPU (process time, every thread) and
  sends the running totals per kind with its next request."""
  import time  # pylint: disable=g-import-not-at-top
  from launch import nodes  # pylint: disable=g-import-not-at-top

  class Coordinator:

    def __init__(self):
      self.sent, self._replies = [], [
          [{'task_id': 'gt/a', 'kind': 'gt',
            'payload': {'policy_id': 'a', 'path': 'p'}},
           {'task_id': 'gt/b', 'kind': 'gt',
            'payload': {'policy_id': 'b', 'path': 'p'}}]]

    def join(self, worker):
      del worker

    def request(self, worker, kinds, limit, peak_rss_mib, cpu_seconds):
      del worker, kinds, limit, peak_rss_mib
      self.sent.append(cpu_seconds)
      tasks = self._replies.pop() if self._replies else []
      return {'tasks': tasks, 'done': not tasks}

    def heartbeat(self, *args, **kwargs):
      del args, kwargs

  class Burner(nodes._Worker):  # pylint: disable=protected-access
    KINDS = ('gt',)

    def work(self, tasks):
      start = time.process_time()
      while time.process_time() - start < 0.3:
        pass

  coordinator = Coordinator()
  Burner(coordinator, settings=None, batch_size=2).run()
  assert coordinator.sent[0] == {}
  assert set(coordinator.sent[1]) == {'gt'}
  assert 0.3 <= coordinator.sent[1]['gt'] < 1.0


def test_a_pixel_sweep_of_hours_says_so_before_it_starts():
  from launch import grids  # pylint: disable=g-import-not-at-top
  from launch import sweep  # pylint: disable=g-import-not-at-top
  cpu = grids.cpu_grid()
  # 32 cells of 3,000 updates at batch 256, 1.8 updates per second per core.
  hours = sum(max(c.snapshot_steps) for c in cpu.cells) / 1.8 / 3600
  assert round(hours) == 15
  warning = sweep.pixel_cost_warning('cartpole_swingup_pixels', cpu)
  assert f'about {round(hours)} CPU hours' in warning
  assert warning.endswith('--grid=tiny checks the pipeline in minutes.')
  assert 'about 1.8 learner updates per second' in warning
  # The `pixels` grid (8 cells of 3,000 updates at batch 64): 0.9 CPU hours,
  # under the 1-hour threshold.
  assert sweep.pixel_cost_warning('cartpole_swingup_pixels',
                                  grids.pixels_grid()) is None
  # State tasks and the tiny grid (8 policies of 40 updates at batch 32) run
  # without it.
  assert sweep.pixel_cost_warning('cartpole_swingup', cpu) is None
  assert sweep.pixel_cost_warning('cartpole_swingup_pixels',
                                  grids.tiny_grid()) is None


def test_pixel_tasks_hand_out_fqe_in_small_batches():
  # Stacked pixel critics cost P times one, so a pixel sweep's FQE starts
  # after 4 snapshots instead of waiting for 16 (often the whole grid).
  from launch import coordinator  # pylint: disable=g-import-not-at-top
  assert coordinator.default_fqe_batch_size('cartpole_swingup_pixels') == 4
  assert coordinator.default_fqe_batch_size('humanoid_corridor') == 4
  assert coordinator.default_fqe_batch_size('cartpole_swingup') == 16
  # A SweepConfig built in Python gets the same default as ohs-sweep's flag.
  from launch import grids  # pylint: disable=g-import-not-at-top
  from launch import program  # pylint: disable=g-import-not-at-top
  config = program.SweepConfig(task='cartpole_swingup_pixels',
                               dataset_path='d', grid=grids.tiny_grid(),
                               workdir='w')
  assert config.fqe_batch_size == 4
  assert program.SweepConfig(task='cartpole_swingup_pixels', dataset_path='d',
                             grid=grids.tiny_grid(), workdir='w',
                             fqe_batch_size=16).fqe_batch_size == 16


MODEL_CONFIG = {'num_members': 2, 'discount': 0.99}


def _finish_non_model_work(c):
  """Every train, FQE and ground-truth task done."""
  _train_all(c)
  for kinds in (['fqe'], ['gt']):
    while True:
      tasks = c.request('w', kinds, limit=8)['tasks']
      if not tasks:
        break
      for t in tasks:
        c.complete('w', t['task_id'])


def test_rollouts_wait_for_the_model_fit(tmp_path):
  c, _, _ = _coordinator(tmp_path, model_config=MODEL_CONFIG,
                         model_batch_size=2)
  _finish_non_model_work(c)
  assert not c.is_finished()
  kinds = ['model', 'model_ope']
  (fit,) = c.request('m', kinds, limit=8)['tasks']
  assert fit['task_id'] == 'model/fit'
  assert fit['payload']['config'] == MODEL_CONFIG
  # While the fit runs, no rollout is handed out.
  assert c.request('m2', kinds, limit=8)['tasks'] == []
  c.report_model_fit('m', fit['task_id'], {'steps': 10})
  # Then in the grid's batches of 2: 2 cells x 2 snapshots.
  batches = [c.request('m', kinds, limit=8)['tasks'] for _ in range(3)]
  assert [len(b) for b in batches] == [2, 2, 0]
  for t in batches[0] + batches[1]:
    c.report_model_values('m', t['task_id'], t['payload']['policy_id'],
                          _model_values(2.0, 0.5, [1.5, 2.5]))
  assert c.is_finished()
  from launch import results_store  # pylint: disable=g-import-not-at-top
  store = results_store.ResultsStore(results_store.results_path(
      str(tmp_path)), readonly=True)
  policies = report_policies.from_store(store)
  assert [p.statistics['model']['v_s0'] for p in policies] == [2.0] * 4
  assert store.run_value('model_fit') == {'steps': 10}


def test_a_failed_fit_fails_every_rollout_so_the_sweep_ends(tmp_path):
  c, _, _ = _coordinator(tmp_path, model_config=MODEL_CONFIG)
  _finish_non_model_work(c)
  (fit,) = c.request('m', ['model', 'model_ope'], limit=8)['tasks']
  c.fail('m', fit['task_id'], 'DynamicsDataError: too few episodes')
  assert c.request('m', ['model', 'model_ope'], limit=8)['tasks'] == []
  assert c.is_finished()
  errors = {t['task_id']: t['error'] for t in c._store.tasks('model_ope')}
  assert len(errors) == 4
  assert all('not fitted: DynamicsDataError' in e for e in errors.values())


def test_a_finished_sweep_from_before_the_model_gets_its_model_tasks(tmp_path):
  c, _, _ = _coordinator(tmp_path)
  _finish_non_model_work(c)
  assert c.is_finished()
  c._store.set_run_value('finished', time.time())
  # The same workdir resumed with the estimator on: a fit and 4 rollouts.
  c2, _, _ = _coordinator(tmp_path, model_config=MODEL_CONFIG)
  assert not c2.is_finished()
  counts = c2.counts()
  assert counts['model'] == {'pending': 1}
  assert counts['model_ope'] == {'pending': 4}
  assert c2._store.run_value('finished') is None
  # Once everything is done, a third start adds nothing.
  (fit,) = c2.request('m', ['model', 'model_ope'], limit=8)['tasks']
  c2.report_model_fit('m', fit['task_id'], {})
  for t in c2.request('m', ['model', 'model_ope'], limit=8)['tasks']:
    c2.report_model_values('m', t['task_id'], t['payload']['policy_id'],
                           _model_values(1.0, 0.0, [1.0]))
  assert c2.is_finished()
  assert coordinator_lib.queue_model(c2._store, str(tmp_path),
                                     MODEL_CONFIG) == 0


def test_rollouts_of_older_rollout_settings_are_redone_from_the_kept_model(
    tmp_path):
  # A finished sweep whose model task predates rollout_noise (it sampled).
  c, _, _ = _coordinator(tmp_path, model_config=MODEL_CONFIG)
  _finish_non_model_work(c)
  (fit,) = c.request('m', ['model', 'model_ope'], limit=8)['tasks']
  c.report_model_fit('m', fit['task_id'], {'steps': 10})
  for t in c.request('m', ['model', 'model_ope'], limit=8)['tasks']:
    c.report_model_values('m', t['task_id'], t['payload']['policy_id'],
                          _model_values(1.0, 0.0, [1.0]))
  assert c.is_finished()
  # Today's settings: mean rollouts. The fit is queued again (to load the
  # kept model and take the new settings), then every rollout.
  today = dict(MODEL_CONFIG, rollout_noise=0.0)
  c2, _, _ = _coordinator(tmp_path, model_config=today)
  assert c2.counts()['model'] == {'pending': 1}
  assert c2.counts()['model_ope'] == {'pending': 4}
  (fit,) = c2._store.tasks('model')
  config = json.loads(fit['payload'])['config']
  assert config['rollout_noise'] == 0.0 and config['num_members'] == 2
  assert all(t['runs'] == 0 for t in c2._store.tasks('model_ope'))
  (fit,) = c2.request('m', ['model', 'model_ope'], limit=8)['tasks']
  c2.report_model_fit('m', fit['task_id'], {'steps': 10})
  rollouts = c2.request('m', ['model', 'model_ope'], limit=8)['tasks']
  assert len(rollouts) == 4
  for t in rollouts:
    c2.report_model_values('m', t['task_id'], t['payload']['policy_id'],
                           _model_values(3.0, 0.5, [2.5, 3.5]))
  assert c2.is_finished()
  policies = report_policies.from_store(c2._store)
  assert [p.statistics['model']['v_s0'] for p in policies] == [3.0] * 4
  # The same settings again redo nothing.
  assert coordinator_lib.queue_model(c2._store, str(tmp_path), today) == 0


def test_a_leased_task_becomes_its_record_and_back():
  """Task.from_lease reads each kind's payload as the coordinator stored it;
  a key an earlier version stored and this one no longer knows is left out,
  so an old workdir's tasks still load."""
  bootstrap = task_kinds.PolicyPayload('p1', '/p/p1', 8)
  task = task_kinds.Task.from_lease({
      'task_id': 'fqe_bootstrap/p1', 'kind': task_kinds.BOOTSTRAP,
      'payload': dict(bootstrap.to_json(), retired_key='x')})
  assert task.payload == bootstrap and task.payload.num_replicates == 8
  assert task_kinds.PolicyPayload('p1', '/p/p1').to_json() == {
      'policy_id': 'p1', 'path': '/p/p1'}
  cell = task_kinds.CellPayload('bc-a', 'bc', {'learning_rate': 1e-3},
                                [1000, 3000])
  assert task_kinds.Task.from_lease({
      'task_id': 'train/bc-a', 'kind': task_kinds.TRAIN,
      'payload': cell.to_json()}).payload == cell
  with pytest.raises(TypeError):  # a payload missing a field is refused
    task_kinds.Task.from_lease({'task_id': 'gt/p', 'kind': task_kinds.GT,
                                'payload': {'policy_id': 'p'}})
