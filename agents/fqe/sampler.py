"""Uniform batches of an in-memory dataset, sampled inside the compiled graph.

pi_e is frozen and deterministic, so FQE computes pi_k(s') once for every
transition and member; `InGraphSampler` keeps the transitions and those
actions in variables and draws the batch of update t from (seed, t) alone,
so `steps_per_call` updates are one XLA call with no Python in between and
every member sees the same batches, vectorised or not.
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
               batch_size: int, seed: int):
    """Holds the data in variables.

    Args:
      transitions: the dataset's transitions (numpy, [N, ...]).
      next_actions: pi_e(s') of each member, [K, N, A].
      batch_size: transitions per batch (shared by the members).
      seed: sampling seed; the batch of update t depends on (seed, t) only.
    """
    def variable(x):
      return tf.Variable(np.asarray(x, np.float32), trainable=False)
    self._fields = [variable(getattr(transitions, f))
                    for f in specs.TRANSITION_FIELDS]
    self._next_actions = variable(next_actions)
    self._size = int(self._fields[2].shape[0])
    self._batch_size = batch_size
    self._seed = seed

  def sample(self, step: tf.Tensor):
    """(transitions [B, ...], next_actions [K * B, A]) for update `step`.

    The batch is the members' common one (`tile_members` gives each its
    rows); next_actions are every member's pi_k(s'), member k's in rows
    k*B .. k*B+B-1.
    """
    seed = tf.stack([tf.constant(self._seed, tf.int64),
                     tf.cast(step, tf.int64)])
    index = tf.random.stateless_uniform([self._batch_size], seed, 0,
                                        self._size, dtype=tf.int64)
    obs, act, rew, disc, next_obs = [tf.gather(f, index) for f in self._fields]
    batch = types.Transition(obs, act, rew, disc, next_obs, ())
    next_actions = tf.gather(self._next_actions, index, axis=1)
    return batch, tf.reshape(next_actions, [-1, next_actions.shape[-1]])
