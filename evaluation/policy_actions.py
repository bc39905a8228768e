"""Every policy's pi_e actions on the sweep's fixed states, cached in the workdir.

The states are `policy_kernel.data_sample`'s (the same for every policy), each
snapshot's pi_e runs on them in one batched call, and the [S, P, A] actions
are cached in WORKDIR/selection/actions.npz with the logged actions [S, A],
so each policy's are computed once per sweep (a new policy adds its column).
`policy_kernel` turns them into distances (between policies, and from the
data). Loads snapshots (agents) and the dataset (offline) lazily: the
coordinator's process imports this module without TensorFlow.
"""

import os
from typing import Sequence

import numpy as np

from evaluation import policy_kernel

ACTIONS_FILE = os.path.join('selection', 'actions.npz')


def snapshot_actions(paths: Sequence[str], states) -> np.ndarray:
  """[S, P, A] pi_e actions of the snapshots at `paths` on `states`.

  One batched call per policy on all S states (snapshots load one at a time,
  so memory holds a single policy's graph).
  """
  from agents import snapshots  # pylint: disable=g-import-not-at-top
  columns = []
  for path in paths:
    policy = snapshots.load_snapshot(path).policy_fn
    columns.append(np.asarray(policy(states), np.float32))
  return np.stack(columns, axis=1)


def _read_cache(path: str):
  """(policy ids, actions [S, P, A], logged actions [S, A] or None) or None."""
  if not os.path.exists(path):
    return None
  with np.load(path) as data:
    return ([str(p) for p in data['policy_ids']], data['actions'],
            data['data_actions'] if 'data_actions' in data.files else None)


def workdir_actions(workdir: str, policy_ids: Sequence[str],
                    paths: Sequence[str], dataset_path: str, task: str,
                    num_states: int = policy_kernel.DEFAULT_NUM_STATES,
                    seed: int = policy_kernel.DEFAULT_STATE_SEED
                    ) -> np.ndarray:
  """The [S, P, A] actions of a sweep's policies, cached in the workdir.

  The cache (WORKDIR/selection/actions.npz) holds `actions`, `policy_ids`,
  the logged actions `data_actions` and, on state tasks, `states`. Columns
  are picked by id; a policy the cache lacks is computed and added (the
  others are kept), so a growing sweep loads each snapshot once.

  Args:
    workdir: the sweep's directory.
    policy_ids: the policies, in the order of the result's P axis.
    paths: their snapshot directories.
    dataset_path: the run's dataset (its transitions' observations are the
      states sampled from).
    task: the dataset's task.
    num_states: S.
    seed: seed of the state sample.

  Returns:
    [S, P, A] float32.
  """
  cache = os.path.join(workdir, ACTIONS_FILE)
  policy_ids = [str(p) for p in policy_ids]
  cached = _read_cache(cache)
  if cached is not None and cached[2] is not None:
    cached_ids, cached_actions, data_actions = cached
  else:  # No cache, or one written before the logged actions were kept.
    cached_ids, cached_actions, data_actions = [], None, None
  missing = [i for i, p in enumerate(policy_ids) if p not in cached_ids]
  if missing:
    from offline import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
    dataset = dataset_lib.load_dataset(dataset_path, task)
    states, data_actions = policy_kernel.data_sample(dataset.transitions,
                                                     num_states, seed)
    new = snapshot_actions([paths[i] for i in missing], states)
    new_ids = [policy_ids[i] for i in missing]
    if cached_actions is None:
      cached_ids, cached_actions = new_ids, new
    else:
      cached_ids = cached_ids + new_ids
      cached_actions = np.concatenate([cached_actions, new], axis=1)
    os.makedirs(os.path.dirname(cache), exist_ok=True)
    tmp = cache + '.tmp.npz'
    extra = {'states': states} if isinstance(states, np.ndarray) else {}
    np.savez(tmp, actions=cached_actions, policy_ids=np.asarray(cached_ids),
             data_actions=data_actions, **extra)
    os.replace(tmp, cache)  # A reader never sees half a file.
  return cached_actions[:, [cached_ids.index(p) for p in policy_ids]]


def cached_data_distances(workdir: str) -> dict:
  """{policy_id: distance from the data} of the policies the cache holds."""
  cached = _read_cache(os.path.join(workdir, ACTIONS_FILE))
  if cached is None or cached[2] is None:
    return {}
  ids, actions, data_actions = cached
  distances = policy_kernel.data_distances(actions, data_actions)
  return dict(zip(ids, distances.tolist()))
