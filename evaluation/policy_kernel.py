"""How alike two policies act: action distances on shared states, and their kernel.

Active selection (evaluation/active_selection.py) shares what one policy's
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

The states are drawn once per sweep with a fixed seed (`DEFAULT_NUM_STATES`
of them, the same for every policy), every snapshot's pi_e runs on them in one
batched call, and the [S, P, A] actions are cached in
WORKDIR/selection/actions.npz, so they are computed once per sweep.

Depends on numpy; `policy_actions` lazily loads snapshots (agents) and the
dataset (offline).
"""

import os
from typing import Optional, Sequence

import numpy as np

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


def sample_states(observations, num_states: int = DEFAULT_NUM_STATES,
                  seed: int = DEFAULT_STATE_SEED):
  """A fixed sample of dataset states, [min(S, N), ...], without replacement.

  `observations` is a batch of network observations: a flat [N, obs] array,
  or a nest whose leaves (`offline.frames.IndexedFrames` among them) index
  by rows; the sample has the same structure with numpy leaves.
  """
  import tree  # pylint: disable=g-import-not-at-top
  if isinstance(observations, (list, tuple)):
    observations = np.asarray(observations)
  size = len(tree.flatten(observations)[0])
  rng = np.random.default_rng(seed)
  count = min(int(num_states), size)
  index = np.sort(rng.choice(size, count, replace=False))
  return tree.map_structure(lambda x: np.asarray(x[index]), observations)


def policy_actions(paths: Sequence[str], states) -> np.ndarray:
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


def workdir_actions(workdir: str, policy_ids: Sequence[str],
                    paths: Sequence[str], dataset_path: str, task: str,
                    num_states: int = DEFAULT_NUM_STATES,
                    seed: int = DEFAULT_STATE_SEED) -> np.ndarray:
  """The [S, P, A] actions of a sweep's policies, cached in the workdir.

  The cache (WORKDIR/selection/actions.npz) holds `actions`, `policy_ids`
  and `states`; it is reused when it covers every policy asked for (columns
  are picked by id), and recomputed for all asked policies otherwise.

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
  if os.path.exists(cache):
    with np.load(cache) as data:
      cached_ids = [str(p) for p in data['policy_ids']]
      if set(policy_ids) <= set(cached_ids):
        columns = [cached_ids.index(p) for p in policy_ids]
        return data['actions'][:, columns]
  from offline import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  dataset = dataset_lib.load_dataset(dataset_path, task)
  states = sample_states(dataset.transitions.observation, num_states, seed)
  actions = policy_actions(paths, states)
  os.makedirs(os.path.dirname(cache), exist_ok=True)
  tmp = cache + '.tmp.npz'
  extra = {'states': states} if isinstance(states, np.ndarray) else {}
  np.savez(tmp, actions=actions, policy_ids=np.asarray(policy_ids), **extra)
  os.replace(tmp, cache)  # A reader never sees half a file.
  return actions
