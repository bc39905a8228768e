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
of them, the same for every policy); `evaluation.policy_actions` runs every
snapshot's pi_e on them and caches the actions in the workdir.

Depends on numpy only.
"""

from typing import Optional

import numpy as np
import tree

DEFAULT_NUM_STATES = 1000
DEFAULT_STATE_SEED = 0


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
