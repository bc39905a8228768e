"""How alike two policies act: action distances on shared states, and their kernel.

Active selection (evaluation/active/aops.py) shares what one policy's
online episodes say with the policies that act like it. Following A-OPS
(Konyushkova et al., 2021), the distance between policies i and j is the mean,
over S fixed dataset states, of the Euclidean distance between their pi_e
actions:

  d(i, j) = (1 / S) sum_s || pi_i(s) - pi_j(s) ||_2,

with actions in the canonical [-1, 1]^A box, so d lies in [0, 2 sqrt(A)] and
means the same for every task of one action size. The kernel on it is
Matern-1/2, k(d) = exp(-d / lengthscale), and the lengthscale defaults to the
median distance between distinct policies (A-OPS's initial value), so the
kernel is invariant to the distance's units and a typical pair of policies is
correlated by exp(-1).

The same states also say how far each policy acts from the data: its
*distance from the data* is the same mean distance between its pi_e action
and the action logged at each state,

  d_data(i) = (1 / S) sum_s || pi_i(s) - a_s ||_2,

as if the data were one more policy (`data_distances`). FQE's target queries
Q(s', pi(s')); the farther pi_e acts from the logged actions, the more that
query extrapolates beyond what the data fits, and the more FQE can
over-estimate unseen (evaluation/selection.py uses it).

The states are drawn once per sweep with a fixed seed (`DEFAULT_NUM_STATES`
of them, the same for every policy), every snapshot's pi_e runs on them in one
batched call, and the [S, P, A] actions are cached in
WORKDIR/selection/actions.npz with the logged actions [S, A], so each policy's
are computed once per sweep (a new policy adds its column).

Depends on numpy; `snapshot_actions` lazily loads snapshots (agents) and the
dataset (offline).
"""

import os
from typing import Optional, Sequence

import numpy as np
import tree

DEFAULT_NUM_STATES = 1000
DEFAULT_STATE_SEED = 0
ACTIONS_FILE = os.path.join('selection', 'actions.npz')


class PolicyKernelError(ValueError):
  """Actions of the wrong shape, or a cache that belongs to other policies."""


def action_distances(actions: np.ndarray) -> np.ndarray:
  """[P, P] mean Euclidean distance between the policies' actions.

  Args:
    actions: [S, P, A], policy p's action on state s.

  Returns:
    Symmetric [P, P] float64 with a zero diagonal.

  Raises:
    PolicyKernelError: `actions` is not [S, P, A] with S, P >= 1 or is not
      finite.
  """
  actions = np.asarray(actions, np.float64)
  if actions.ndim != 3 or actions.shape[0] < 1 or actions.shape[1] < 1:
    raise PolicyKernelError(
        f'actions has shape {actions.shape}, not [S, P, A] with at least one '
        'state and one policy; give each policy\'s action on the same states.')
  if not np.isfinite(actions).all():
    raise PolicyKernelError('actions holds NaN or infinite values; every '
                            'policy must give finite actions on every state.')
  num_policies = actions.shape[1]
  out = np.zeros((num_policies, num_policies))
  for i in range(num_policies):  # [S, P, A] at a time, never [S, P, P, A].
    diff = actions - actions[:, i:i + 1]
    out[i] = np.sqrt((diff ** 2).sum(axis=-1)).mean(axis=0)
  return 0.5 * (out + out.T)  # Exactly symmetric despite rounding.


def median_distance(distances: np.ndarray) -> float:
  """The median distance between distinct policies (1.0 if none differ)."""
  distances = np.asarray(distances, np.float64)
  upper = distances[np.triu_indices(distances.shape[0], k=1)]
  positive = upper[upper > 0]
  return float(np.median(positive)) if positive.size else 1.0


def matern12(distances: np.ndarray,
             lengthscale: Optional[float] = None) -> np.ndarray:
  """The Matern-1/2 kernel exp(-d / lengthscale) of a distance matrix.

  Args:
    distances: [P, P] distances (`action_distances`).
    lengthscale: > 0; default `median_distance(distances)`.

  Returns:
    [P, P] correlations in (0, 1], ones on the diagonal.
  """
  if lengthscale is None:
    lengthscale = median_distance(distances)
  if not lengthscale > 0:
    raise PolicyKernelError(f'lengthscale={lengthscale!r} must be positive.')
  return np.exp(-np.asarray(distances, np.float64) / lengthscale)


def sample_index(size: int, num_states: int = DEFAULT_NUM_STATES,
                 seed: int = DEFAULT_STATE_SEED) -> np.ndarray:
  """Sorted rows of a fixed sample of min(S, N) of N transitions."""
  rng = np.random.default_rng(seed)
  return np.sort(rng.choice(size, min(int(num_states), size), replace=False))


def sample_states(observations, num_states: int = DEFAULT_NUM_STATES,
                  seed: int = DEFAULT_STATE_SEED):
  """A fixed sample of dataset states, [min(S, N), ...], without replacement.

  `observations` is a batch of network observations: a flat [N, obs] array,
  or a nest whose leaves (`offline.frames.IndexedFrames` among them) index
  by rows; the sample has the same structure with numpy leaves (the rows of
  `sample_index`).
  """
  if isinstance(observations, (list, tuple)):
    observations = np.asarray(observations)
  index = sample_index(len(tree.flatten(observations)[0]), num_states, seed)
  return tree.map_structure(lambda x: np.asarray(x[index]), observations)


def data_sample(transitions, num_states: int = DEFAULT_NUM_STATES,
                seed: int = DEFAULT_STATE_SEED):
  """(states, logged actions [S, A]) of the fixed sample of `transitions`.

  The states are `sample_states` of the transitions' observations and the
  actions those logged at the same rows: what every distance from the data
  is measured on, in the sweep's FQE nodes and in the workdir cache alike.
  """
  index = sample_index(len(transitions.action), num_states, seed)
  states = sample_states(transitions.observation, num_states, seed)
  return states, np.asarray(transitions.action, np.float32)[index]


def distance_from_data(policy_fn, sample) -> float:
  """One policy's distance from the data on a `data_sample` (states, actions).

  The FQE node computes it for every snapshot it screens, so the coordinator
  knows each policy's distance before it picks the bootstrap candidates.
  """
  states, data_actions = sample
  actions = np.asarray(policy_fn(states), np.float32)[:, None]
  return float(data_distances(actions, data_actions)[0])


def data_distances(actions: np.ndarray, data_actions: np.ndarray
                   ) -> np.ndarray:
  """[P] mean Euclidean distance of each policy's actions from the data's.

  Args:
    actions: [S, P, A], policy p's action on state s.
    data_actions: [S, A], the action logged at state s.

  Returns:
    [P] float64, in the units of `action_distances`.

  Raises:
    PolicyKernelError: the shapes do not match or a value is not finite.
  """
  actions = np.asarray(actions, np.float64)
  data_actions = np.asarray(data_actions, np.float64)
  if (actions.ndim != 3 or data_actions.shape !=
      (actions.shape[0], actions.shape[2])):
    raise PolicyKernelError(
        f'actions {actions.shape} and logged actions {data_actions.shape} '
        'must be [S, P, A] and [S, A] on the same S states.')
  if not (np.isfinite(actions).all() and np.isfinite(data_actions).all()):
    raise PolicyKernelError('actions hold NaN or infinite values; every '
                            'policy must give finite actions on every state.')
  diff = actions - data_actions[:, None]
  return np.sqrt((diff ** 2).sum(axis=-1)).mean(axis=0)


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
                    num_states: int = DEFAULT_NUM_STATES,
                    seed: int = DEFAULT_STATE_SEED) -> np.ndarray:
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
    states, data_actions = data_sample(dataset.transitions, num_states, seed)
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
  return dict(zip(ids, data_distances(actions, data_actions).tolist()))
