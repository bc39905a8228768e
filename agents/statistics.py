"""Offline statistics of a critic and pi_e on a dataset (paper 2.1, Appendix B).

Each statistic is a pure function of a critic `q_fn(obs [B, O], act [B, A]) ->
[B]`, an evaluation policy `policy_fn(obs [B, O]) -> [B, A]` (numpy callables)
and the dataset's transition and episode views:

- `v_s0`: mean over the dataset's initial states of Q(s0, pi_e(s0));
- `soft_opc`: mean Q(s, a) over the transitions of successful episodes minus
  mean Q(s, a) over all transitions (Irpan et al., 2019); an episode is
  successful when its return is strictly above the threshold;
- `avg_q`: mean over the dataset's states of Q(s, pi_e(s));
- `td_err`: mean over (s, a, r, s') of (r + gamma d Q(s', pi_e(s')) -
  Q(s, a))^2, lower is better.

Higher means predicted better for all but `td_err`. `compute_statistics` makes
one pass over the dataset in chunks, with one policy call and one critic call
per chunk, and returns all four; it evaluates Q(s', pi_e(s')) and Q(s0,
pi_e(s0)) only where they are not already among the Q(s, pi_e(s)) of the
dataset's states (episode ends), so a critic sees about 2N rows, not 4N.
"""

from typing import Callable, Dict, Sequence

import numpy as np

QFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
PolicyFn = Callable[[np.ndarray], np.ndarray]

SOFT_OPC_PERCENTILES = (50, 75, 90)
# Transitions per chunk: a critic call sees up to 2 * CHUNK_SIZE rows. Larger
# chunks leave the cache, smaller ones pay call overhead (on one CPU thread;
# benchmarks/statistics_speed.py, BENCHMARKS.md).
CHUNK_SIZE = 1024
# Statistics for which lower is better; all others rank descending.
LOWER_IS_BETTER = frozenset({'td_err'})


def _evaluate_q(q_fn: QFn, observations, actions) -> np.ndarray:
  """Calls the critic and checks that it returns one value per row."""
  values = np.asarray(q_fn(observations, actions), dtype=np.float64)
  batch_size = observations.shape[0]
  if values.size != batch_size:
    raise ValueError(
        f'The critic returned shape {values.shape} for a batch of '
        f'{batch_size}; q_fn must return one mean Q value per row, [B].')
  return values.reshape(batch_size)


def _evaluate_policy(policy_fn: PolicyFn, observations) -> np.ndarray:
  actions = np.asarray(policy_fn(observations), dtype=np.float32)
  if actions.ndim != 2 or actions.shape[0] != observations.shape[0]:
    raise ValueError(
        f'The policy returned shape {actions.shape} for a batch of '
        f'{observations.shape[0]}; policy_fn must return actions [B, A].')
  return actions


def policy_values(q_fn: QFn, policy_fn: PolicyFn, observations: np.ndarray,
                  chunk_size: int = CHUNK_SIZE) -> np.ndarray:
  """Q(s, pi_e(s)) for every row of `observations`, evaluated in chunks."""
  out = []
  for start in range(0, observations.shape[0], chunk_size):
    obs = observations[start:start + chunk_size]
    out.append(_evaluate_q(q_fn, obs, _evaluate_policy(policy_fn, obs)))
  return np.concatenate(out) if out else np.zeros([0])


def v_s0(q_fn: QFn, policy_fn: PolicyFn, initial_observations: np.ndarray,
         chunk_size: int = CHUNK_SIZE) -> float:
  """Mean over initial states of Q(s0, pi_e(s0)): the estimated V(s0)."""
  return float(np.mean(policy_values(q_fn, policy_fn, initial_observations,
                                     chunk_size)))


def avg_q(q_fn: QFn, policy_fn: PolicyFn, observations: np.ndarray,
          chunk_size: int = CHUNK_SIZE) -> float:
  """Mean over dataset states of Q(s, pi_e(s))."""
  return float(np.mean(policy_values(q_fn, policy_fn, observations,
                                     chunk_size)))


def soft_opc(q_sa: np.ndarray, transition_episode: np.ndarray,
             episode_returns: np.ndarray, threshold: float) -> float:
  """Soft OPC from the dataset's Q(s, a) values.

  Args:
    q_sa: [N] Q(s, a) of every transition, with the dataset's actions.
    transition_episode: [N] the episode index of each transition.
    episode_returns: [E] undiscounted return of each episode.
    threshold: an episode is successful when its return is strictly above it.

  Returns:
    mean Q(s, a) over successful episodes' transitions minus mean Q(s, a) over
    all transitions, weighting every transition equally; NaN when no episode
    is successful (for example when all returns are equal).
  """
  q_sa = np.asarray(q_sa, dtype=np.float64)
  success = np.asarray(episode_returns)[np.asarray(transition_episode)]
  success = success > threshold
  if not success.any():
    return float('nan')
  return float(q_sa[success].mean() - q_sa.mean())


def soft_opc_thresholds(episode_returns: np.ndarray,
                        percentiles: Sequence[float] = SOFT_OPC_PERCENTILES
                        ) -> Dict[str, float]:
  """Return percentiles of the episodes, keyed 'p50', 'p75', ... (numpy's)."""
  returns = np.asarray(episode_returns, dtype=np.float64)
  return {_percentile_key(p): float(np.percentile(returns, p))
          for p in percentiles}


def _percentile_key(p: float) -> str:
  return f'p{p:g}'


def td_err(q_sa: np.ndarray, q_next: np.ndarray, reward: np.ndarray,
           discount: np.ndarray, gamma: float) -> float:
  """Mean squared TD error of (r + gamma d Q(s', pi_e(s')) - Q(s, a))."""
  target = (np.asarray(reward, np.float64) +
            gamma * np.asarray(discount, np.float64) * np.asarray(q_next))
  return float(np.mean(np.square(target - np.asarray(q_sa))))


def continuing(transitions) -> np.ndarray:
  """[N] bool: row t's next state is row t + 1's state (exact equality)."""
  observation = np.asarray(transitions.observation, np.float32)
  next_observation = np.asarray(transitions.next_observation, np.float32)
  out = np.zeros(observation.shape[0], dtype=bool)
  out[:-1] = np.all(next_observation[:-1] == observation[1:], axis=1)
  return out


def next_values(q_s_pi: np.ndarray, continues: np.ndarray,
                end_values: np.ndarray) -> np.ndarray:
  """Q(s', pi_e(s')) of every row from Q(s, pi_e(s)) of the following row.

  Args:
    q_s_pi: [N] Q(s, pi_e(s)) of each row's state.
    continues: [N] `continuing(transitions)`.
    end_values: Q(s', pi_e(s')) of the rows that do not continue, in order.
  """
  q_next = np.empty_like(q_s_pi)
  q_next[continues] = q_s_pi[1:][continues[:-1]]
  q_next[~continues] = end_values
  return q_next


def initial_rows(episodes, observation: np.ndarray) -> np.ndarray:
  """[E] per episode the row holding its initial state, -1 where none does."""
  initial = np.asarray(episodes.initial_observations, np.float32)
  num_episodes = initial.shape[0]
  ids, first_rows = np.unique(np.asarray(episodes.transition_episode),
                              return_index=True)
  keep = (ids >= 0) & (ids < num_episodes)
  row = np.full(num_episodes, -1)
  row[ids[keep]] = first_rows[keep]
  same = (row >= 0) & np.all(initial == observation[np.maximum(row, 0)],
                             axis=1)
  return np.where(same, row, -1)


def _transition_values(q_fn, policy_fn, transitions, chunk_size):
  """Q(s,a), Q(s,pi(s)) and Q(s',pi(s')) of every transition.

  Within an episode s'_t is s_{t+1}, so Q(s'_t, pi_e(s'_t)) is the
  Q(s_{t+1}, pi_e(s_{t+1})) already computed for avg_q: only the next states
  that are not the following row's state (episode ends) are evaluated again.
  Rows are matched by exact equality, never assumed, and pi_e is
  deterministic, so the numbers are those of a direct evaluation.
  """
  observation = np.asarray(transitions.observation, np.float32)
  next_observation = np.asarray(transitions.next_observation, np.float32)
  action = np.asarray(transitions.action, np.float32)
  q_sa, q_s_pi = [], []
  for start in range(0, observation.shape[0], chunk_size):
    obs = observation[start:start + chunk_size]
    n = obs.shape[0]
    pi = _evaluate_policy(policy_fn, obs)
    values = _evaluate_q(
        q_fn, np.concatenate([obs, obs], axis=0),
        np.concatenate([action[start:start + n].astype(pi.dtype), pi], axis=0))
    q_sa.append(values[:n])
    q_s_pi.append(values[n:])
  q_sa, q_s_pi = np.concatenate(q_sa), np.concatenate(q_s_pi)
  continues = continuing(transitions)
  q_next = next_values(q_s_pi, continues, policy_values(
      q_fn, policy_fn, next_observation[~continues], chunk_size))
  return q_sa, q_s_pi, q_next


def _initial_values(q_fn, policy_fn, episodes, observation, q_s_pi,
                    chunk_size):
  """Q(s0, pi_e(s0)), reusing the rows where s0 is an episode's first state."""
  initial = np.asarray(episodes.initial_observations, np.float32)
  row = initial_rows(episodes, observation)
  same = row >= 0
  values = np.empty(initial.shape[0])
  values[same] = q_s_pi[row[same]]
  values[~same] = policy_values(q_fn, policy_fn, initial[~same], chunk_size)
  return values


def statistics_from_values(q_sa: np.ndarray, q_s_pi: np.ndarray,
                           q_next: np.ndarray, q_s0: np.ndarray, dataset,
                           discount: float,
                           soft_opc_percentiles: Sequence[float] = (
                               SOFT_OPC_PERCENTILES)) -> dict:
  """The four statistics from a critic's values on the dataset.

  Args:
    q_sa: [N] Q(s, a) of every transition (the dataset's actions).
    q_s_pi: [N] Q(s, pi_e(s)) of every transition's state.
    q_next: [N] Q(s', pi_e(s')) of every transition's next state.
    q_s0: [E] Q(s0, pi_e(s0)) of every episode's initial state.
    dataset: the `OfflineDataset` the values are of.
    discount: gamma.
    soft_opc_percentiles: Soft OPC success thresholds (return percentiles).

  Returns:
    The dict of `compute_statistics`.
  """
  transitions, episodes = dataset.transitions, dataset.episodes
  thresholds = soft_opc_thresholds(episodes.returns, soft_opc_percentiles)
  return {
      'v_s0': float(np.mean(q_s0)),
      'avg_q': float(np.mean(q_s_pi)),
      'td_err': td_err(q_sa, q_next, transitions.reward, transitions.discount,
                       discount),
      'soft_opc': {
          key: {'threshold': threshold,
                'value': soft_opc(q_sa, episodes.transition_episode,
                                  episodes.returns, threshold)}
          for key, threshold in thresholds.items()},
  }


def compute_statistics(q_fn: QFn, policy_fn: PolicyFn, dataset,
                       discount: float,
                       soft_opc_percentiles: Sequence[float] = (
                           SOFT_OPC_PERCENTILES),
                       chunk_size: int = CHUNK_SIZE) -> dict:
  """All four statistics of one critic and pi_e on an `OfflineDataset`.

  Args:
    q_fn: critic, (observation [B, O], action [B, A]) -> mean Q [B].
    policy_fn: evaluation policy pi_e, observation [B, O] -> action [B, A].
    dataset: an `offline.dataset.OfflineDataset` (or anything with its
      `transitions` and `episodes` attributes).
    discount: gamma, the same the critic was trained with.
    soft_opc_percentiles: episode-return percentiles used as Soft OPC
      success thresholds; all are kept.
    chunk_size: transitions per policy and critic call.

  Returns:
    `{"v_s0", "avg_q", "td_err": float, "soft_opc": {"p50": {"threshold",
    "value"}, ...}}`.
  """
  if chunk_size < 1:
    raise ValueError(f'chunk_size must be positive, got {chunk_size}.')
  transitions, episodes = dataset.transitions, dataset.episodes
  if np.asarray(transitions.reward).shape[0] == 0:
    raise ValueError('The dataset has no transitions; statistics need at '
                     'least one episode.')
  q_sa, q_s_pi, q_next = _transition_values(q_fn, policy_fn, transitions,
                                            chunk_size)
  initial_values = _initial_values(
      q_fn, policy_fn, episodes, np.asarray(transitions.observation,
                                            np.float32), q_s_pi, chunk_size)
  return statistics_from_values(q_sa, q_s_pi, q_next, initial_values, dataset,
                                discount, soft_opc_percentiles)
