"""The four statistics of all K critics of a vectorised FQE run at once.

`agents.statistics.compute_statistics` evaluates one critic and pi_e in
chunks through numpy callables: for K critics that is K passes over the
dataset, each paying its own calls (most of a short vectorised run; see
benchmarks/fqe_vectorized.py). Here the K members' values come from the
stacked critic in one XLA-compiled call per chunk, with every pi_k(s) taken
from the pi_k(s') the in-graph sampler already holds (within an episode
s_{t+1} is s'_t), and the statistics follow from those values with
`statistics.statistics_from_values`, the same formulas. Results equal
`compute_statistics` on each member to float precision
(tests/test_fqe_vectorized.py).

Members are P policies times R bootstrap replicates (member p * R + r); the
actions are held once per policy and repeated for its replicates per chunk.

Pixel observations (nests with `IndexedFrames` leaves) are walked in chunks
(`statistics.take`): only a chunk's frames are gathered at a time.
"""

from typing import List, Sequence, Tuple

import numpy as np
import tensorflow as tf

from agents import critic_statistics
from agents import encoders
from agents import statistics as statistics_lib
from agents.fqe import policies as policies_lib
from agents.fqe import stacked

# Half the rows per member of one call on pixel data: K members' first
# convolutions on 2 * 256 frames are K * 67 MB of activations (64x64 frames).
PIXEL_CHUNK_SIZE = 256


def _columns(next_actions, rows: np.ndarray) -> np.ndarray:
  """next_actions[:, rows] of a numpy array or a TF variable, as numpy."""
  if isinstance(next_actions, np.ndarray):
    return next_actions[:, rows]
  return tf.gather(next_actions, rows, axis=1).numpy()


class MemberStatistics:
  """Statistics of every member of a `StackedCritic` on one dataset."""

  def __init__(self, critic: stacked.StackedCritic, policies: Sequence[object],
               dataset, next_actions, discount: float,
               num_replicates: int = 1,
               chunk_size: int = statistics_lib.CHUNK_SIZE,
               jit_compile: bool = True):
    """Prepares every policy's pi_p at the states the statistics need.

    Args:
      critic: the P * R critics (read at each call, so it sees their
        training).
      policies: P `policies.EvaluatedPolicy`s (only `tf_fn` is used here).
      dataset: the `OfflineDataset`.
      next_actions: pi_p(s') of every transition, [P, N, A]: a numpy array
        or the in-graph sampler's variable (`InGraphSampler.next_actions`),
        read a chunk's columns at a time, so the node holds them once.
      discount: gamma.
      num_replicates: R, critics per policy.
      chunk_size: half the rows per member of one graph call.
      jit_compile: compile the members' values with XLA (state data).
    """
    self._num_replicates = num_replicates
    self._critic = critic
    self._dataset = dataset
    self._discount = discount
    transitions = dataset.transitions
    flat = isinstance(transitions.observation, np.ndarray)
    self._chunk = chunk_size if flat else min(chunk_size, PIXEL_CHUNK_SIZE)
    as_rows = ((lambda x: np.asarray(x, np.float32)) if flat else
               (lambda x: x))
    self._observation = as_rows(transitions.observation)
    self._action = np.asarray(transitions.action, np.float32)
    next_observation = as_rows(transitions.next_observation)
    self._continues = statistics_lib.continuing(transitions)
    # pi_k(s_t) is pi_k(s'_{t-1}) where row t-1 continues into row t; only the
    # other rows (episode starts) need pi_k evaluated. Those are read from
    # next_actions chunk by chunk (`_policy_actions`), not copied into a
    # second [P, N, A] array (768 MB for 16 policies of a 2M-transition
    # dataset; benchmarks/dataset_scale.py).
    reached = np.zeros_like(self._continues)
    reached[1:] = self._continues[:-1]
    self._reached = reached
    self._next_actions = next_actions
    self._start_rows = np.flatnonzero(~reached)
    starts = statistics_lib.take(self._observation, ~reached)
    self._start_actions = np.stack(
        [policies_lib.policy_actions(policy, starts) for policy in policies])
    # Next states that are not the following row's state: evaluated apart.
    self._end_observation = statistics_lib.take(next_observation,
                                                ~self._continues)
    self._end_actions = _columns(next_actions, np.flatnonzero(
        ~self._continues))
    # Initial states that are not a row's state: evaluated apart too.
    initial = as_rows(dataset.episodes.initial_observations)
    self._initial_rows = statistics_lib.initial_rows(dataset.episodes,
                                                     self._observation)
    missing = statistics_lib.take(initial, self._initial_rows < 0)
    self._missing_initial = missing
    self._missing_initial_actions = np.stack(
        [policies_lib.policy_actions(p, missing)
         if statistics_lib.num_rows(missing) else
         np.zeros([0, next_actions.shape[-1]], np.float32) for p in policies])
    num_members = critic.num_members
    action_size = next_actions.shape[-1]
    if flat:
      observation_spec = tf.TensorSpec(
          [None, self._observation.shape[1]], tf.float32)
    else:
      observation_spec = tf.nest.map_structure(
          lambda x: x if x.dtype == tf.uint8 else tf.TensorSpec(
              x.shape, tf.float32),
          encoders.observation_tensor_spec(self._observation))
    self._observation_spec = observation_spec
    self._values = tf.function(
        self._member_values, jit_compile=jit_compile, input_signature=[
            observation_spec,
            tf.TensorSpec([num_members, None, action_size], tf.float32)])

  def _member_values(self, observation: tf.Tensor,
                     actions: tf.Tensor) -> tf.Tensor:
    """Mean Q_k(s, a_k) [K, B] for states [B, O] and actions [K, B, A]."""
    return self._critic.members_mean(observation, actions)

  def _policy_actions(self, start: int, end: int) -> np.ndarray:
    """pi_p(s_t) [P, T, A] for rows start..end-1 of the dataset."""
    end = min(end, self._reached.shape[0])
    rows = np.arange(start, end)
    reached = self._reached[start:end]
    out = np.empty((self._next_actions.shape[0], end - start,
                    self._next_actions.shape[-1]), np.float32)
    out[:, reached] = _columns(self._next_actions, rows[reached] - 1)
    out[:, ~reached] = self._start_actions[
        :, np.searchsorted(self._start_rows, rows[~reached])]
    return out

  def _chunk_values(self, observation, actions: np.ndarray) -> np.ndarray:
    """[K, T] values of every member on T rows, in one graph call.

    Args:
      observation: [T, O] states (or a nest of [T, ...]).
      actions: [P, T, A] one action per policy and state.
    """
    rows = tf.nest.map_structure(lambda x, spec: tf.constant(x, spec.dtype),
                                 observation, self._observation_spec)
    chunk = np.repeat(actions, self._num_replicates, axis=0)
    return self._values(rows, tf.constant(chunk)).numpy().astype(np.float64)

  def _evaluate(self, observation, actions: np.ndarray) -> np.ndarray:
    """[K, B] values of every member on a few rows (episode ends, starts)."""
    out = [np.zeros([self._critic.num_members, 0])]
    for start in range(0, statistics_lib.num_rows(observation),
                       2 * self._chunk):
      rows = slice(start, start + 2 * self._chunk)
      out.append(self._chunk_values(statistics_lib.take(observation, rows),
                                    actions[:, rows]))
    return np.concatenate(out, axis=1)

  def sums(self) -> Tuple[statistics_lib.ValueSums, np.ndarray]:
    """Every member's `ValueSums` over the dataset, and q_s0 [K, E], now.

    One pass over the dataset in chunks of 2 * chunk_size rows: a chunk's
    Q(s, a) and Q(s, pi(s)) (on one row more, the next chunk's first, whose
    Q(s, pi(s)) is the chunk's last Q(s', pi(s'))) are added to the sums and
    dropped, so memory does not grow with K * N.
    """
    num_members = self._critic.num_members
    size = statistics_lib.num_rows(self._observation)
    ends = self._evaluate(self._end_observation, self._end_actions)
    # Per row that does not continue, its column in `ends`.
    end_column = np.cumsum(~self._continues) - 1
    q_s0 = np.empty([num_members, self._initial_rows.shape[0]])
    found = np.flatnonzero(self._initial_rows >= 0)
    found_rows = self._initial_rows[found]
    if found.size < self._initial_rows.shape[0]:
      q_s0[:, self._initial_rows < 0] = self._evaluate(
          self._missing_initial, self._missing_initial_actions)
    sums = statistics_lib.ValueSums(num_members, self._dataset,
                                    self._discount)
    num_policies = self._start_actions.shape[0]
    for start in range(0, size, 2 * self._chunk):
      end = min(start + 2 * self._chunk, size)
      extended = min(end + 1, size)
      # One gather of the chunk's rows serves both calls (a pixel chunk's
      # frames are gathered once); Q(s, a) of the extra row is dropped.
      observation = statistics_lib.take(self._observation,
                                        slice(start, extended))
      dataset_actions = np.broadcast_to(
          self._action[start:extended],
          (num_policies, extended - start, self._action.shape[-1]))
      q_sa = self._chunk_values(observation, dataset_actions)[:, :end - start]
      q_s_pi = self._chunk_values(observation,
                                  self._policy_actions(start, extended))
      continues = self._continues[start:end]
      q_next = np.empty_like(q_sa)
      # A row that continues is never the dataset's last: row + 1 is here.
      q_next[:, continues] = q_s_pi[:, np.flatnonzero(continues) + 1]
      q_next[:, ~continues] = ends[:, end_column[start:end][~continues]]
      sums.add(start, q_sa, q_s_pi[:, :end - start], q_next)
      here = (found_rows >= start) & (found_rows < end)
      q_s0[:, found[here]] = q_s_pi[:, found_rows[here] - start]
    return sums, q_s0

  def __call__(self, members: Sequence[int]
               ) -> List[critic_statistics.CriticStatistics]:
    """compute_statistics' record for each of `members`, in order."""
    return self.statistics_and_initial_values(members)[0]

  def statistics_and_initial_values(self, members: Sequence[int]):
    """(compute_statistics' records, q_s0 [len(members), E]) of `members`."""
    sums, q_s0 = self.sums()
    stats = [sums.statistics(k, q_s0[k]) for k in members]
    return stats, q_s0[list(members)]
