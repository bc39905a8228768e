"""Which evaluation tasks one vectorised node runs together: fixed by the grid.

A stacked FQE fit (or model rollout) equals the single fits only to float
precision: the stacked graph reduces in another order, and a member's result
moves in its last bits with its place in the stack. So a policy's numbers
depend on the batch it is fitted in, and the batches must not depend on which
snapshots happened to be saved when a node asked, nor on how many nodes ask.

They are cut from the grid's policy order (each cell's snapshots by step, in
grid order, then the policies trained elsewhere), `batch_size` at a time. A
batch is handed out whole, its members in that order, once none of its
members can still arrive (each has its task, or its cell's training is over);
members already done or failed are left out. The same sweep then fits the
same stacks whatever its node counts, its timing, or an interruption.
"""

from typing import (Any, Callable, Dict, Iterable, List, Mapping, Optional,
                    Sequence, Tuple)

from launch import results_store

# (cell_id, learner_steps): a policy's place in the grid. A policy trained
# elsewhere is (its policy id, 0).
PolicyKey = Tuple[str, int]


def grid_order(cells, external_ids: Iterable[str] = ()) -> List[PolicyKey]:
  """Every policy the sweep will evaluate, as keys in the batches' order."""
  keys = [(cell.cell_id, int(step)) for cell in cells
          for step in cell.snapshot_steps]
  return keys + [(policy_id, 0) for policy_id in external_ids]


def next_batch(tasks: Sequence[Mapping[str, Any]],
               order: Sequence[PolicyKey],
               batch_size: int,
               can_still_arrive: Optional[Callable[[PolicyKey], bool]] = None
               ) -> List[str]:
  """The task ids of the first batch that is ready, in order; [] if none.

  Args:
    tasks: the kind's task rows, each with 'task_id', 'status', 'runnable'
      and the policy's 'cell_id' and 'learner_steps'
      (`ResultsStore.evaluation_tasks`).
    order: `grid_order`; a task whose policy is not in it (an older
      workdir's) comes after it, by task id.
    batch_size: policies per batch.
    can_still_arrive: called with a key that has no task yet: True while
      its snapshot may still be saved (its cell still trains). None: every
      member has its task already (the bootstrap's candidates).
  """
  position = {key: i for i, key in enumerate(order)}
  placed: Dict[PolicyKey, Mapping[str, Any]] = {}
  strays = []
  for task in tasks:
    key = (task['cell_id'], int(task['learner_steps']))
    if key in position:
      placed[key] = task
    else:
      strays.append(task)
  # Without arrivals to wait for, the batches are cut from the keys that
  # have tasks (the candidates), else from the whole grid.
  keys = [k for k in order if can_still_arrive is not None or k in placed]
  batches = [[(k, placed.get(k)) for k in keys[i:i + batch_size]]
             for i in range(0, len(keys), batch_size)]
  batches += [[(None, t)] for t in sorted(strays, key=lambda t: t['task_id'])]
  for batch in batches:
    ready = _ready(batch, can_still_arrive)
    if ready:
      return ready
  return []


def _ready(batch: Sequence[Tuple[Optional[PolicyKey], Optional[Mapping]]],
           can_still_arrive) -> Optional[List[str]]:
  """The batch's runnable task ids if it can be handed out now, else None."""
  runnable = []
  for key, task in batch:
    if task is None:
      if can_still_arrive is not None and can_still_arrive(key):
        return None  # wait: the stack must be the same in every run
      continue
    if task['runnable']:
      runnable.append(task['task_id'])
    elif task['status'] == results_store.LEASED:
      return None  # part of it is running elsewhere
  return runnable or None
