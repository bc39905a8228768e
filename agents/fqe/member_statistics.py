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

from typing import Dict, List, Sequence

import numpy as np
import tensorflow as tf

from agents import encoders
from agents import statistics as statistics_lib
from agents.fqe import policies as policies_lib
from agents.fqe import stacked

CHUNK_SIZE = statistics_lib.CHUNK_SIZE
# Half the rows per member of one call on pixel data: K members' first
# convolutions on 2 * 256 frames are K * 67 MB of activations (64x64 frames).
PIXEL_CHUNK_SIZE = 256


class MemberStatistics:
  """Statistics of every member of a `StackedCritic` on one dataset."""

  def __init__(self, critic: stacked.StackedCritic, policies: Sequence[object],
               dataset, next_actions: np.ndarray, discount: float,
               num_replicates: int = 1, chunk_size: int = CHUNK_SIZE,
               jit_compile: bool = True):
    """Prepares every policy's pi_p at the states the statistics need.

    Args:
      critic: the P * R critics (read at each call, so it sees their
        training).
      policies: P `policies.EvaluatedPolicy`s (only `tf_fn` is used here).
      dataset: the `OfflineDataset`.
      next_actions: pi_p(s') of every transition, [P, N, A].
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
    self._end_actions = next_actions[:, ~self._continues]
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
                    self._next_actions.shape[-1]), self._next_actions.dtype)
    out[:, reached] = self._next_actions[:, rows[reached] - 1]
    out[:, ~reached] = self._start_actions[
        :, np.searchsorted(self._start_rows, rows[~reached])]
    return out

  def _evaluate(self, observation, actions) -> np.ndarray:
    """[K, B] values of every member, in chunks of rows.

    Args:
      observation: [B, O] states (or a nest of [B, ...]).
      actions: [P, B, A] one action per policy and state, or a callable
        (start, end) -> [P, end - start, A] giving them chunk by chunk.
    """
    out = [np.zeros([self._critic.num_members, 0])]
    for start in range(0, statistics_lib.num_rows(observation),
                       2 * self._chunk):
      end = start + 2 * self._chunk
      part = (actions(start, end) if callable(actions) else
              actions[:, start:end])
      chunk = np.repeat(part, self._num_replicates, axis=0)
      rows = tf.nest.map_structure(
          lambda x, spec: tf.constant(x, spec.dtype),
          statistics_lib.take(observation, slice(start, end)),
          self._observation_spec)
      out.append(self._values(rows, tf.constant(chunk)).numpy())
    return np.concatenate(out, axis=1).astype(np.float64)

  def values(self) -> Dict[str, np.ndarray]:
    """q_sa, q_s_pi, q_next [K, N] and q_s0 [K, E] of every member now."""
    num_members = self._critic.num_members
    dataset_actions = np.broadcast_to(self._action,
                                      (self._next_actions.shape[0],) +
                                      self._action.shape)
    q_sa = self._evaluate(self._observation, dataset_actions)
    q_s_pi = self._evaluate(self._observation, self._policy_actions)
    ends = self._evaluate(self._end_observation, self._end_actions)
    q_next = np.stack([statistics_lib.next_values(q_s_pi[k], self._continues,
                                                  ends[k])
                       for k in range(num_members)])
    rows = self._initial_rows
    q_s0 = np.empty([num_members, rows.shape[0]])
    q_s0[:, rows >= 0] = q_s_pi[:, rows[rows >= 0]]
    q_s0[:, rows < 0] = self._evaluate(self._missing_initial,
                                       self._missing_initial_actions)
    return {'q_sa': q_sa, 'q_s_pi': q_s_pi, 'q_next': q_next, 'q_s0': q_s0}

  def __call__(self, members: Sequence[int]) -> List[dict]:
    """compute_statistics' dict for each of `members`, in order."""
    return self.statistics_and_initial_values(members)[0]

  def statistics_and_initial_values(self, members: Sequence[int]):
    """(compute_statistics' dicts, q_s0 [len(members), E]) of `members`."""
    v = self.values()
    stats = [statistics_lib.statistics_from_values(
        v['q_sa'][k], v['q_s_pi'][k], v['q_next'][k], v['q_s0'][k],
        self._dataset, self._discount) for k in members]
    return stats, v['q_s0'][list(members)]
