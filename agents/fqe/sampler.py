"""Uniform batches of an in-memory dataset, sampled inside the compiled graph.

pi_e is frozen and deterministic, so FQE computes pi_k(s') once for every
transition and member; `InGraphSampler` keeps the transitions and those
actions in variables and draws the batch of update t from (seed, t) alone,
so `steps_per_call` updates are one XLA call with no Python in between and
every member sees the same batches, vectorised or not.

Members are P policies times R bootstrap replicates (member p * R + r); the
sampler holds pi_p(s') once per policy and each replicate's episode counts
(`bootstrap.episode_counts`), and gives every member its rows' weights.
"""

from acme import types
import numpy as np
import tensorflow as tf

from offline import specs


def tile_members(batch: types.Transition,
                 num_members: int) -> types.Transition:
  """The same batch for each of K members, as K * B rows."""
  def tile(x):
    return tf.tile(x, [num_members] + [1] * (x.shape.rank - 1))
  return types.Transition(*[tile(tf.cast(getattr(batch, f), tf.float32))
                            for f in specs.TRANSITION_FIELDS],
                          extras=())


class InGraphSampler:
  """Uniform batches of an in-memory dataset, sampled inside the graph."""

  def __init__(self, transitions: types.Transition, next_actions: np.ndarray,
               batch_size: int, seed: int, counts: np.ndarray,
               transition_episode: np.ndarray):
    """Holds the data in variables.

    Args:
      transitions: the dataset's transitions (numpy, [N, ...]).
      next_actions: pi_p(s') of each policy, [P, N, A].
      batch_size: transitions per batch (shared by the members).
      seed: sampling seed; the batch of update t depends on (seed, t) only.
      counts: [R, E] episode counts of the R replicates.
      transition_episode: [N] the episode of every transition.
    """
    def variable(x, dtype=np.float32):
      return tf.Variable(np.asarray(x, dtype), trainable=False)
    self._fields = [variable(getattr(transitions, f))
                    for f in specs.TRANSITION_FIELDS]
    self._next_actions = variable(next_actions)
    self._num_replicates = int(counts.shape[0])
    # Each transition's weight in each replicate, [R, N].
    self._weights = variable(counts[:, np.asarray(transition_episode)])
    self._size = int(self._fields[2].shape[0])
    self._batch_size = batch_size
    self._seed = seed

  def sample(self, step: tf.Tensor):
    """(transitions, next_actions, weights) for update `step`.

    The batch [B, ...] is the members' common one (`tile_members` gives each
    its rows); next_actions [K * B, A] are every member's pi(s') and weights
    [K * B] its rows' bootstrap weights, member k's in rows k*B .. k*B+B-1.
    """
    seed = tf.stack([tf.constant(self._seed, tf.int64),
                     tf.cast(step, tf.int64)])
    index = tf.random.stateless_uniform([self._batch_size], seed, 0,
                                        self._size, dtype=tf.int64)
    obs, act, rew, disc, next_obs = [tf.gather(f, index) for f in self._fields]
    batch = types.Transition(obs, act, rew, disc, next_obs, ())
    replicates = self._num_replicates
    next_actions = tf.repeat(tf.gather(self._next_actions, index, axis=1),
                             replicates, axis=0)
    num_policies = self._next_actions.shape[0]
    weights = tf.tile(tf.gather(self._weights, index, axis=1),
                      [num_policies, 1])
    return (batch, tf.reshape(next_actions, [-1, next_actions.shape[-1]]),
            tf.reshape(weights, [-1]))
