"""Train one grid cell: build its learner, resume, snapshot at each step count.

The sweep's learner nodes call `train_cell` for each `train(cell)` task; a
test calls the same function. Layout inside the cell's own directory:

  cell_dir/checkpoints/<algorithm>_learner/   acme Checkpointer (resume)
  cell_dir/logs/learner/logs.csv              acme CSVLogger, learner losses
"""

import logging
import os
from typing import Any, Callable, Iterator, List, Mapping, Optional, Sequence
from typing import Tuple

from agents import registry
from agents import snapshots

# (policy_id, path, learner_steps)
SnapshotRecord = Tuple[str, str, int]


def policy_id_for(cell_id: str, steps: int) -> str:
  """The policy id of a cell's snapshot at `steps` learner steps."""
  return f'{cell_id}-{steps}'


def learner_log_path(cell_dir: str) -> str:
  """Where train_cell's CSV of learner losses is."""
  return os.path.join(cell_dir, 'logs', 'learner', 'logs.csv')


def make_learner_logger(cell_dir: str, terminal: bool = False):
  """Acme CSV logger in cell_dir/logs/learner (plus a terminal one)."""
  from acme.utils import loggers  # pylint: disable=g-import-not-at-top
  csv_logger = loggers.CSVLogger(cell_dir, label='learner', add_uid=False)
  if not terminal:
    return csv_logger
  return loggers.Dispatcher([
      csv_logger,
      loggers.TimeFilter(loggers.TerminalLogger('learner'), time_delta=10.0),
  ])


def _check_steps(snapshot_steps: Sequence[int]) -> List[int]:
  steps = sorted({int(s) for s in snapshot_steps})
  if not steps or steps[0] <= 0:
    raise ValueError(f'snapshot_steps must be positive learner-step counts, '
                     f'got {list(snapshot_steps)!r}.')
  return steps


def train_cell(task: str,
               algorithm: str,
               hparams: Mapping[str, Any],
               snapshot_steps: Sequence[int],
               iterator: Iterator[Any],
               cell_id: str,
               cell_dir: str,
               policies_dir: str,
               discount: float = 0.99,
               seed: int = 0,
               on_snapshot: Optional[Callable[[str, str, int], None]] = None,
               terminal_log: bool = False) -> List[SnapshotRecord]:
  """Trains one cell to max(snapshot_steps), snapshotting on the way.

  The learner is built from the registry and restores its checkpoint from
  `cell_dir` when one exists, so an interrupted cell continues its step
  count. At each step count s in `snapshot_steps` it saves
  policies_dir/<cell_id>-<s> (skipped when already complete), checkpoints,
  and calls `on_snapshot(policy_id, path, s)`. `on_snapshot` is called for
  every snapshot of the cell, also ones that existed before a resume, so the
  caller must treat repeats as no-ops.

  Args:
    task: RL Unplugged task name (`offline.specs`).
    algorithm: registered algorithm name (`agents.registry.names()`).
    hparams: the cell's hyperparameters (missing ones take defaults).
    snapshot_steps: learner-step counts to snapshot at.
    iterator: yields Transition batches of hparams['batch_size'], or a
      function of a learner step that returns such an iterator starting at
      that step's batch: it is called once the checkpoint is restored, so
      a resumed cell draws the batches an uninterrupted one would have.
    cell_id: the cell's id; policy ids are f'{cell_id}-{steps}'.
    cell_dir: the cell's own directory (checkpoints, logs).
    policies_dir: WORKDIR/policies.
    discount: gamma of the critic target (and of the snapshots' meta).
    seed: TF and numpy seed for network initialisation and sampling.
    on_snapshot: called as on_snapshot(policy_id, path, learner_steps).
    terminal_log: also log to the terminal (every 10 s).

  Returns:
    (policy_id, path, learner_steps) of every snapshot of the cell, in step
    order.
  """
  # Heavy imports stay here so that `--help` of CLIs stays fast.
  # pylint: disable=g-import-not-at-top
  import numpy as np
  import tensorflow as tf
  from acme.utils import counting
  from offline import specs
  # pylint: enable=g-import-not-at-top

  spec = specs.task_spec(task)
  algorithm_spec = registry.get(algorithm)
  resolved = algorithm_spec.resolve(hparams)
  steps = _check_steps(snapshot_steps)
  resolved['jit_compile'] = registry.resolve_jit(resolved['jit_compile'],
                                                 steps[-1], spec.has_images)

  os.makedirs(cell_dir, exist_ok=True)
  tf.random.set_seed(seed)
  np.random.seed(seed)
  logger = make_learner_logger(cell_dir, terminal=terminal_log)
  from_step = callable(iterator) and not hasattr(iterator, '__next__')
  learner = algorithm_spec.builder(spec, resolved,
                                   None if from_step else iterator, discount,
                                   counting.Counter(), logger, cell_dir)
  steps_per_call = int(resolved['steps_per_call'])
  if learner.num_steps:
    logging.info('Cell %s resumed at learner step %d.', cell_id,
                 learner.num_steps)
  if from_step:
    learner.set_iterator(iterator(learner.num_steps))

  records = []
  try:
    for target in steps:
      policy_id = policy_id_for(cell_id, target)
      path = os.path.join(policies_dir, policy_id)
      if snapshots.is_complete(path):
        records.append((policy_id, path, target))
        if on_snapshot is not None:
          on_snapshot(policy_id, path, target)
        continue
      if learner.num_steps > target:
        logging.warning(
            'Cell %s resumed at step %d, past snapshot %d that is missing; '
            'it cannot be made again without retraining the cell.', cell_id,
            learner.num_steps, target)
        continue
      while learner.num_steps < target:
        learner.step(min(steps_per_call, target - learner.num_steps))
      meta = {
          'task': task,
          'algorithm': algorithm,
          'hparams': dict(resolved),
          'learner_steps': target,
          'observation_spec': snapshots.spec_to_json(
              spec.observation_spec()),
          'action_size': spec.action_size,
          'discount': float(discount),
          'cell_id': cell_id,
          'seed': int(seed),
      }
      if not spec.has_images:  # The flat size, as older snapshots had.
        meta['observation_size'] = spec.observation_size
      snapshots.save_snapshot(path, learner.policy_network,
                              learner.critic_network, meta)
      learner.save_checkpoint()
      records.append((policy_id, path, target))
      if on_snapshot is not None:
        on_snapshot(policy_id, path, target)
  finally:
    if hasattr(logger, 'close'):
      logger.close()
  return records
