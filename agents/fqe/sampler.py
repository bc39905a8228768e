"""Uniform batches of an in-memory dataset, sampled inside the compiled graph.

pi_e is frozen and deterministic, so FQE computes pi_k(s') once for every
transition and member; `InGraphSampler` keeps the transitions and those
actions in variables and draws the batch of update t from (seed, t) alone,
so `steps_per_call` updates are one XLA call with no Python in between and
every policy sees the same batches, vectorised or not.

Members are P policies times R bootstrap replicates (member p * R + r); the
sampler holds pi_p(s') once per policy and each replicate's episode counts
(`bootstrap.episode_counts`), and gives every member its rows' weights.
With `own_batches` each replicate also draws its own batches (replicate 0
the seed's stream, replicate r > 0 its own: `FQEConfig.diverse_replicates`),
shared by every policy's replicate r.

Observations may be nests (pixel tasks); an `offline.frames.IndexedFrames`
leaf is held as its frames (one variable per frames array, so observation
and next observation share it) and its row index, and a batch gathers the
index, then the frames: the dataset's frames are in memory once, as uint8.
"""

from acme import types
import numpy as np
import tensorflow as tf
import tree

from agents import compiled_learner
from agents.fqe import initial_critic
from offline import frames as frames_lib
from offline import specs


def tile_members(batch: types.Transition,
                 num_members: int) -> types.Transition:
  """The same batch for each of K members, as K * B rows."""
  def tile(x):
    x = compiled_learner.as_float32(x)  # uint8 images stay uint8.
    return tf.tile(x, [num_members] + [1] * (x.shape.rank - 1))
  return types.Transition(*[tree.map_structure(tile, getattr(batch, f))
                            for f in specs.TRANSITION_FIELDS],
                          extras=())


class _StoredFrames:
  """An IndexedFrames leaf in variables: frames [S, ...] and index [N]."""

  def __init__(self, frames: tf.Variable, index: tf.Variable):
    self.frames = frames
    self.index = index


class InGraphSampler:
  """Uniform batches of an in-memory dataset, sampled inside the graph."""

  def __init__(self, transitions: types.Transition, next_actions: np.ndarray,
               batch_size: int, seed: int, counts: np.ndarray,
               transition_episode: np.ndarray, own_batches: bool = False):
    """Holds the data in variables.

    Args:
      transitions: the dataset's transitions (numpy, [N, ...]).
      next_actions: pi_p(s') of each policy, [P, N, A].
      batch_size: transitions per batch (shared by the members).
      seed: sampling seed; the batch of update t depends on (seed, t) only.
      counts: [R, E] episode counts of the R replicates.
      transition_episode: [N] the episode of every transition.
      own_batches: each of the R replicates draws its own batches.
    """
    def variable(x, dtype=np.float32):
      return tf.Variable(np.asarray(x, dtype), trainable=False)
    frames = {}  # id(frames array) -> its variable, shared between fields.

    def store(x):
      if frames_lib.is_indexed(x):
        if id(x.frames) not in frames:
          frames[id(x.frames)] = tf.Variable(x.frames, trainable=False)
        return _StoredFrames(frames[id(x.frames)], variable(x.index, np.int64))
      x = np.asarray(x)
      return variable(x, np.uint8 if x.dtype == np.uint8 else np.float32)
    self._fields = [tree.map_structure(store, getattr(transitions, f))
                    for f in specs.TRANSITION_FIELDS]
    self._next_actions = variable(next_actions)
    self._num_replicates = int(counts.shape[0])
    # Each transition's weight in each replicate, [R, N].
    self._weights = variable(counts[:, np.asarray(transition_episode)])
    self._size = int(np.asarray(transitions.reward).shape[0])
    self._batch_size = batch_size
    self._seed = seed
    self._seeds = [initial_critic.replicate_seed(seed, r) for r in range(
        self._num_replicates if own_batches else 1)]

  @property
  def batch_groups(self) -> int:
    """Batches per update: R with `own_batches` (R > 1), else 1."""
    return len(self._seeds)

  @property
  def next_actions(self) -> tf.Variable:
    """pi_p(s') of every transition, [P, N, A] (read by the statistics)."""
    return self._next_actions

  def sample(self, step: tf.Tensor):
    """(transitions, next_actions, weights) for update `step`.

    The batch is [G * B, ...], G = `batch_groups`: the members' common one
    (G = 1), or each replicate's own, replicate r's in rows r*B .. r*B+B-1
    (`tile_members` gives every member its rows); next_actions [K * B, A]
    are every member's pi(s') and weights [K * B] its rows' bootstrap
    weights, member k's in rows k*B .. k*B+B-1.
    """
    step = tf.cast(step, tf.int64)
    # [G, B]: group g's rows, drawn from (its seed, step) alone.
    index = tf.stack([
        tf.random.stateless_uniform(
            [self._batch_size], tf.stack([tf.constant(seed, tf.int64), step]),
            0, self._size, dtype=tf.int64) for seed in self._seeds])
    flat_index = tf.reshape(index, [-1])
    def gather(stored):
      if isinstance(stored, _StoredFrames):  # IndexedFrames: index, frames.
        return tf.gather(stored.frames, tf.gather(stored.index, flat_index))
      return tf.gather(stored, flat_index)
    obs, act, rew, disc, next_obs = [tree.map_structure(gather, f)
                                     for f in self._fields]
    batch = types.Transition(obs, act, rew, disc, next_obs, ())
    # [R, B]: each replicate's rows (the one batch's, when G = 1).
    rows = tf.broadcast_to(index, [self._num_replicates, self._batch_size])
    next_actions = tf.gather(self._next_actions, rows, axis=1)  # [P, R, B, A]
    weights = tf.gather(self._weights, rows, axis=1, batch_dims=1)  # [R, B]
    weights = tf.tile(weights, [self._next_actions.shape[0], 1])
    return (batch, tf.reshape(next_actions, [-1, next_actions.shape[-1]]),
            tf.reshape(weights, [-1]))
