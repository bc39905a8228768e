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
per chunk, and returns all four as one record
(`critic_statistics.CriticStatistics`); it evaluates Q(s', pi_e(s')) and
Q(s0, pi_e(s0)) only where they are not already among the Q(s, pi_e(s)) of
the dataset's states (episode ends), so a critic sees about 2N rows, not 4N.

Observations may be nests (a pixel task's dict of uint8 images and the
float32 'state', `offline.observations.network_observation`) whose image leaves are
`offline.frames.IndexedFrames`: every pass goes in chunks of rows
(`take`), so at most a chunk's frames are ever gathered, and images stay
uint8 (the networks scale them). q_fn and policy_fn then take such nests of
numpy arrays.
"""

from typing import Any, Callable, Dict, Sequence

import numpy as np
import tree

from agents import critic_statistics

QFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
PolicyFn = Callable[[np.ndarray], np.ndarray]

SOFT_OPC_PERCENTILES = (50, 75, 90)
# Transitions per chunk: a critic call sees up to 2 * CHUNK_SIZE rows. Larger
# chunks leave the cache, smaller ones pay call overhead (on one CPU thread;
# benchmarks/statistics_speed.py, BENCHMARKS.md).
CHUNK_SIZE = 1024
# Statistics for which lower is better; all others rank descending.
LOWER_IS_BETTER = frozenset({'td_err'})


# --- Observations as nests of rows. -------------------------------------------


def _leaf_array(x):
  """A leaf as numpy: float leaves float32, uint8 images unchanged."""
  x = np.asarray(x)
  return x if x.dtype == np.uint8 else x.astype(np.float32, copy=False)


def num_rows(observations) -> int:
  """N of a batch of observations (an array or a nest of [N, ...])."""
  return int(len(tree.flatten(observations)[0]))


def take(observations, index) -> Any:
  """Rows `index` (a slice, indices or a mask) of every leaf, as numpy.

  `IndexedFrames` leaves gather only those rows' frames; float leaves come
  back float32, uint8 images uint8.
  """
  if isinstance(observations, _Rows):
    return observations[index]
  return tree.map_structure(lambda x: _leaf_array(x[index]), observations)


def concatenate(first, second) -> Any:
  """Two batches of observations one after the other (leaf by leaf)."""
  return tree.map_structure(lambda a, b: np.concatenate([a, b], 0), first,
                            second)


def _shared_frames(a, b) -> bool:
  return (hasattr(a, 'frames') and hasattr(b, 'frames') and
          a.frames is b.frames)


def rows_equal(first, second, first_rows: np.ndarray, second_rows: np.ndarray,
               chunk_size: int = CHUNK_SIZE) -> np.ndarray:
  """[M] bool: row first_rows[i] of `first` equals row second_rows[i] of
  `second` in every leaf (exact equality, the frames compared in chunks).

  `IndexedFrames` leaves on the same frames compare their indices first:
  the same frame row is equal without looking at it.
  """
  first_rows = np.asarray(first_rows, np.int64)
  second_rows = np.asarray(second_rows, np.int64)
  out = np.ones(first_rows.shape[0], bool)
  for a, b in zip(tree.flatten(first), tree.flatten(second)):
    if _shared_frames(a, b):
      same = a.index[first_rows] == b.index[second_rows]
      todo = np.flatnonzero(out & ~same)  # Other frame rows: equal values?
      out &= same
    else:
      todo = np.flatnonzero(out)
      out[todo] = False
    for start in range(0, todo.shape[0], chunk_size):
      rows = todo[start:start + chunk_size]
      x = _leaf_array(a[first_rows[rows]])
      y = _leaf_array(b[second_rows[rows]])
      out[rows] = np.all((x == y).reshape(rows.shape[0], -1), axis=1)
  return out


def _evaluate_q(q_fn: QFn, observations, actions) -> np.ndarray:
  """Calls the critic and checks that it returns one value per row."""
  values = np.asarray(q_fn(observations, actions), dtype=np.float64)
  batch_size = num_rows(observations)
  if values.size != batch_size:
    raise ValueError(
        f'The critic returned shape {values.shape} for a batch of '
        f'{batch_size}; q_fn must return one mean Q value per row, [B].')
  return values.reshape(batch_size)


def _evaluate_policy(policy_fn: PolicyFn, observations) -> np.ndarray:
  actions = np.asarray(policy_fn(observations), dtype=np.float32)
  batch_size = num_rows(observations)
  if actions.ndim != 2 or actions.shape[0] != batch_size:
    raise ValueError(
        f'The policy returned shape {actions.shape} for a batch of '
        f'{batch_size}; policy_fn must return actions [B, A].')
  return actions


def policy_values(q_fn: QFn, policy_fn: PolicyFn, observations,
                  chunk_size: int = CHUNK_SIZE) -> np.ndarray:
  """Q(s, pi_e(s)) for every row of `observations`, evaluated in chunks."""
  out = []
  for start in range(0, num_rows(observations), chunk_size):
    obs = take(observations, slice(start, start + chunk_size))
    out.append(_evaluate_q(q_fn, obs, _evaluate_policy(policy_fn, obs)))
  return np.concatenate(out) if out else np.zeros([0])


def v_s0(q_fn: QFn, policy_fn: PolicyFn, initial_observations,
         chunk_size: int = CHUNK_SIZE) -> float:
  """Mean over initial states of Q(s0, pi_e(s0)): the estimated V(s0)."""
  return float(np.mean(policy_values(q_fn, policy_fn, initial_observations,
                                     chunk_size)))


def avg_q(q_fn: QFn, policy_fn: PolicyFn, observations,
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
    `soft_opc_from_sums` of these values: NaN when no episode is successful.
  """
  q_sa = np.asarray(q_sa, dtype=np.float64)
  success = np.asarray(episode_returns)[np.asarray(transition_episode)]
  success = success > threshold
  return soft_opc_from_sums(q_sa[success].sum(), int(success.sum()),
                            float(q_sa.mean()))


def soft_opc_from_sums(success_q_sa_sum: float, success_rows: int,
                       mean_q_sa: float) -> float:
  """Soft OPC (Irpan et al., 2019), the one formula every caller uses.

  Args:
    success_q_sa_sum: the sum of Q(s, a) over the transitions of successful
      episodes (return strictly above the threshold).
    success_rows: how many transitions those are.
    mean_q_sa: mean Q(s, a) over all transitions.

  Returns:
    mean Q(s, a) over successful episodes' transitions minus mean Q(s, a) over
    all transitions, weighting every transition equally; NaN when no episode
    is successful (for example when all returns are equal).
  """
  if not success_rows:
    return float('nan')
  return float(success_q_sa_sum / success_rows - mean_q_sa)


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
  target = td_target(reward, gamma * np.asarray(discount, np.float64), q_next)
  return float(np.mean(np.square(target - np.asarray(q_sa))))


def td_target(reward: np.ndarray, gamma_discount: np.ndarray,
              q_next: np.ndarray) -> np.ndarray:
  """r + gamma d Q(s', pi_e(s')), in float64; gamma_discount is gamma * d."""
  return (np.asarray(reward, np.float64) +
          np.asarray(gamma_discount, np.float64) *
          np.asarray(q_next, np.float64))


def continuing(transitions) -> np.ndarray:
  """[N] bool: row t's next state is row t + 1's state (exact equality)."""
  observation, next_observation = (transitions.observation,
                                   transitions.next_observation)
  size = num_rows(observation)
  out = np.zeros(size, dtype=bool)
  if isinstance(observation, np.ndarray) and isinstance(next_observation,
                                                        np.ndarray):
    observation = np.asarray(observation, np.float32)
    next_observation = np.asarray(next_observation, np.float32)
    out[:-1] = np.all(next_observation[:-1] == observation[1:], axis=1)
    return out
  if size > 1:
    rows = np.arange(size - 1)
    out[:-1] = rows_equal(next_observation, observation, rows, rows + 1)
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


def initial_rows(episodes, observation) -> np.ndarray:
  """[E] per episode the row holding its initial state, -1 where none does."""
  initial = episodes.initial_observations
  num_episodes = num_rows(initial)
  ids, first_rows = np.unique(np.asarray(episodes.transition_episode),
                              return_index=True)
  keep = (ids >= 0) & (ids < num_episodes)
  row = np.full(num_episodes, -1)
  row[ids[keep]] = first_rows[keep]
  if isinstance(initial, np.ndarray) and isinstance(observation, np.ndarray):
    initial = np.asarray(initial, np.float32)
    observation = np.asarray(observation, np.float32)
    same = (row >= 0) & np.all(initial == observation[np.maximum(row, 0)],
                               axis=1)
  else:
    same = (row >= 0) & rows_equal(initial, observation,
                                   np.arange(num_episodes), np.maximum(row, 0))
  return np.where(same, row, -1)


def _as_rows(observations):
  """A state task's flat observations as float32 (once); nests unchanged."""
  if isinstance(observations, np.ndarray):
    return np.asarray(observations, np.float32)
  return observations


def _transition_values(q_fn, policy_fn, transitions, chunk_size):
  """Q(s,a), Q(s,pi(s)) and Q(s',pi(s')) of every transition.

  Within an episode s'_t is s_{t+1}, so Q(s'_t, pi_e(s'_t)) is the
  Q(s_{t+1}, pi_e(s_{t+1})) already computed for avg_q: only the next states
  that are not the following row's state (episode ends) are evaluated again.
  Rows are matched by exact equality, never assumed, and pi_e is
  deterministic, so the numbers are those of a direct evaluation.
  """
  observation = _as_rows(transitions.observation)
  next_observation = _as_rows(transitions.next_observation)
  action = np.asarray(transitions.action, np.float32)
  q_sa, q_s_pi = [], []
  for start in range(0, num_rows(observation), chunk_size):
    obs = take(observation, slice(start, start + chunk_size))
    n = num_rows(obs)
    pi = _evaluate_policy(policy_fn, obs)
    values = _evaluate_q(
        q_fn, concatenate(obs, obs),
        np.concatenate([action[start:start + n].astype(pi.dtype), pi], axis=0))
    q_sa.append(values[:n])
    q_s_pi.append(values[n:])
  q_sa, q_s_pi = np.concatenate(q_sa), np.concatenate(q_s_pi)
  continues = continuing(transitions)
  ends = np.flatnonzero(~continues)
  q_next = next_values(q_s_pi, continues, policy_values(
      q_fn, policy_fn, _Rows(next_observation, ends), chunk_size))
  return q_sa, q_s_pi, q_next


class _Rows:
  """Some rows of a batch of observations, taken lazily chunk by chunk (a
  leaf for `tree`, sliced by `take` through `__getitem__`)."""

  def __init__(self, observations, rows: np.ndarray):
    self._observations = observations
    self._rows = rows

  def __len__(self):
    return int(self._rows.shape[0])

  def __getitem__(self, index):
    return take(self._observations, self._rows[index])


def _initial_values(q_fn, policy_fn, episodes, observation, q_s_pi,
                    chunk_size):
  """Q(s0, pi_e(s0)), reusing the rows where s0 is an episode's first state."""
  initial = _as_rows(episodes.initial_observations)
  row = initial_rows(episodes, observation)
  same = row >= 0
  values = np.empty(num_rows(initial))
  values[same] = q_s_pi[row[same]]
  values[~same] = policy_values(q_fn, policy_fn,
                                _Rows(initial, np.flatnonzero(~same)),
                                chunk_size)
  return values


class ValueSums:
  """The four statistics of K critics, accumulated over chunks of rows.

  The statistics are means over the dataset's rows (and over its initial
  states for V(s0)), so K critics' values never need to be held for all N
  rows at once: `add` takes one chunk's [K, T] values and keeps per-critic
  sums; `statistics` divides them. Memory is O(K) plus the per-row masks,
  not O(K * N) (at 2M transitions, 16 critics' three [K, N] float64 value
  arrays were 768 MB; BENCHMARKS.md, dataset scale). With one chunk of every
  row it is `statistics_from_values`.
  """

  def __init__(self, num_critics: int, dataset, discount: float,
               soft_opc_percentiles: Sequence[float] = SOFT_OPC_PERCENTILES):
    transitions, episodes = dataset.transitions, dataset.episodes
    self._reward = np.asarray(transitions.reward, np.float64)
    self._discount = discount * np.asarray(transitions.discount, np.float64)
    self._size = self._reward.shape[0]
    self._thresholds = soft_opc_thresholds(episodes.returns,
                                           soft_opc_percentiles)
    returns = np.asarray(episodes.returns)[np.asarray(
        episodes.transition_episode)]
    # An episode is successful when its return is strictly above the
    # threshold; [thresholds, N] row masks.
    self._success = np.stack([returns > t for t in self._thresholds.values()])
    self._success_rows = self._success.sum(1)
    shape = [num_critics]
    self._sum_q_sa = np.zeros(shape)
    self._sum_q_s_pi = np.zeros(shape)
    self._sum_td = np.zeros(shape)
    self._sum_success = np.zeros([len(self._thresholds), num_critics])
    self._rows = 0

  def add(self, start: int, q_sa: np.ndarray, q_s_pi: np.ndarray,
          q_next: np.ndarray) -> None:
    """Adds rows start .. start + T - 1: [K, T] values of each critic.

    Args:
      start: the chunk's first row.
      q_sa: Q(s, a) with the dataset's actions.
      q_s_pi: Q(s, pi_e(s)).
      q_next: Q(s', pi_e(s')).
    """
    q_sa = np.asarray(q_sa, np.float64)
    rows = slice(start, start + q_sa.shape[1])
    target = td_target(self._reward[rows], self._discount[rows], q_next)
    self._sum_q_sa += q_sa.sum(1)
    self._sum_q_s_pi += np.asarray(q_s_pi, np.float64).sum(1)
    self._sum_td += np.square(target - q_sa).sum(1)
    self._sum_success += np.einsum('jt,kt->jk', self._success[:, rows], q_sa)
    self._rows += q_sa.shape[1]

  def statistics(self, critic: int, q_s0: np.ndarray
                 ) -> critic_statistics.CriticStatistics:
    """`compute_statistics`' record of one critic; q_s0 [E] its initial
    values.

    Soft OPC is NaN when no episode is successful (for example when all
    returns are equal).
    """
    if self._rows != self._size:
      raise ValueError(f'Values of {self._rows} rows were added; the dataset '
                       f'has {self._size}.')
    mean_q_sa = self._sum_q_sa[critic] / self._size
    soft = {}
    for j, (key, threshold) in enumerate(self._thresholds.items()):
      value = soft_opc_from_sums(self._sum_success[j, critic],
                                 int(self._success_rows[j]), mean_q_sa)
      soft[key] = critic_statistics.SoftOPC(threshold=threshold, value=value)
    return critic_statistics.CriticStatistics(
        v_s0=float(np.mean(np.asarray(q_s0, np.float64))),
        avg_q=float(self._sum_q_s_pi[critic] / self._size),
        td_err=float(self._sum_td[critic] / self._size),
        soft_opc=soft)


def statistics_from_values(q_sa: np.ndarray, q_s_pi: np.ndarray,
                           q_next: np.ndarray, q_s0: np.ndarray, dataset,
                           discount: float,
                           soft_opc_percentiles: Sequence[float] = (
                               SOFT_OPC_PERCENTILES)
                           ) -> critic_statistics.CriticStatistics:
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
    The record of `compute_statistics`.
  """
  sums = ValueSums(1, dataset, discount, soft_opc_percentiles)
  sums.add(0, np.asarray(q_sa)[None], np.asarray(q_s_pi)[None],
           np.asarray(q_next)[None])
  return sums.statistics(0, q_s0)


def compute_statistics(q_fn: QFn, policy_fn: PolicyFn, dataset,
                       discount: float,
                       soft_opc_percentiles: Sequence[float] = (
                           SOFT_OPC_PERCENTILES),
                       chunk_size: int = CHUNK_SIZE
                       ) -> critic_statistics.CriticStatistics:
  """All four statistics of one critic and pi_e on an `OfflineDataset`.

  Args:
    q_fn: critic, (observation [B, O], action [B, A]) -> mean Q [B]; for a
      pixel task the observation is the nest of numpy arrays (uint8 images).
    policy_fn: evaluation policy pi_e, observation [B, O] (or the nest) ->
      action [B, A].
    dataset: an `offline.dataset.OfflineDataset` (or anything with its
      `transitions` and `episodes` attributes).
    discount: gamma, the same the critic was trained with.
    soft_opc_percentiles: episode-return percentiles used as Soft OPC
      success thresholds; all are kept.
    chunk_size: transitions per policy and critic call.

  Returns:
    A `critic_statistics.CriticStatistics` with `v_s0`, `avg_q`, `td_err`
    and `soft_opc` {'p50': SoftOPC(threshold, value), ...}; its `to_json()`
    is `{"v_s0", "avg_q", "td_err": float, "soft_opc": {"p50": {"threshold",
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
      q_fn, policy_fn, episodes, _as_rows(transitions.observation), q_s_pi,
      chunk_size)
  return statistics_from_values(q_sa, q_s_pi, q_next, initial_values, dataset,
                                discount, soft_opc_percentiles)
