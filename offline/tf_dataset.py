"""In-process batches: uniform samples of transitions from memory via tf.data.

The same sample structure as the Reverb path (`offline.reverb_dataset`): an
`acme.types.Transition` of tf.Tensors with a leading batch axis, sampled
uniformly with replacement, reproducible from a seed.

Observations may be any nest (a pixel task's network observation: a dict of
'state' and uint8 images). An `offline.frames.IndexedFrames` leaf becomes one
frames tensor (shared by every leaf that shares the numpy frames, so a next
observation costs no second copy) plus its index, and a batch gathers its
rows in the graph: images come out uint8 [B, H, W, C].

`stream_shards` is the path for datasets larger than memory: it reads the
shards themselves (never the whole dataset) and yields the same batches,
shuffled through a bounded buffer instead of sampled uniformly.
"""

from typing import Any, Iterator, Union

from acme import types
import numpy as np
import tensorflow as tf
import tree

from offline import dataset as dataset_lib
from offline import frames as frames_lib
from offline import rlu_format
from offline import observations
from offline import specs


class _Gathered:
  """A frames tensor and the rows of it that stand for an [N, ...] array."""

  __slots__ = ('frames', 'index')

  def __init__(self, frames: tf.Tensor, index: tf.Tensor):
    self.frames = frames
    self.index = index


def _frames_tensor(frames: np.ndarray) -> tf.Tensor:
  """The frames as a tensor: shared, not copied, when they are 64-byte
  aligned (as `load_dataset` allocates them); else one copy."""
  return tf.convert_to_tensor(frames)


def as_tensors(transitions: types.Transition) -> dict:
  """Transition fields as tensors; IndexedFrames as `_Gathered` (shared)."""
  shared = {}

  def convert(x):
    if frames_lib.is_indexed(x):
      key = id(x.frames)
      if key not in shared:
        shared[key] = _frames_tensor(x.frames)
      return _Gathered(shared[key], tf.convert_to_tensor(x.index))
    return tf.convert_to_tensor(x)

  return {name: tree.map_structure(convert, getattr(transitions, name))
          for name in specs.TRANSITION_FIELDS}


def gather(fields: dict, indices: tf.Tensor) -> types.Transition:
  """Rows `indices` of every field (frames gathered through their index)."""

  def take(x):
    if isinstance(x, _Gathered):
      return tf.gather(x.frames, tf.gather(x.index, indices))
    return tf.gather(x, indices)

  return types.Transition(
      **{k: tree.map_structure(take, v) for k, v in fields.items()},
      extras=())


def transitions_dataset(transitions: types.Transition,
                        batch_size: int,
                        seed: int = 0,
                        start_step: int = 0) -> tf.data.Dataset:
  """An endless tf.data.Dataset of uniformly sampled Transition batches.

  Args:
    transitions: a Transition of arrays with a common leading axis [N, ...]
      (numpy or tf; observations may be nests with IndexedFrames leaves);
      `extras` is ignored and comes back as ().
    batch_size: transitions per batch.
    seed: seed of the sampling.
    start_step: the index of the first batch: a learner resumed at step s
      passes s and draws the batches s, s + 1, ... an uninterrupted run
      would have drawn.

  Returns:
    A dataset whose elements are Transitions of [batch_size, ...] tensors.
  """
  fields = as_tensors(transitions)
  size = tf.shape(fields['reward'], out_type=tf.int64)[0]
  seed = tf.constant(seed, tf.int64)

  def batch_indices(step):
    # Batch `step` depends on (seed, step) only: not on TensorFlow's global
    # seed or on what ran before in the process, so a grid cell sees the same
    # batches whichever worker trains it and whatever it trained before.
    return tf.random.stateless_uniform([batch_size], tf.stack([seed, step]),
                                       minval=0, maxval=size, dtype=tf.int64)

  return (tf.data.experimental.Counter(start=int(start_step), dtype=tf.int64)
          .map(batch_indices)
          .map(lambda indices: gather(fields, indices),
               num_parallel_calls=tf.data.AUTOTUNE, deterministic=True)
          .prefetch(tf.data.AUTOTUNE))


def make_iterator(dataset: Union[dataset_lib.OfflineDataset, types.Transition],
                  batch_size: int,
                  seed: int = 0,
                  start_step: int = 0) -> Iterator[types.Transition]:
  """Iterator of Transition batches from an OfflineDataset (or Transition),
  from batch `start_step` on (`transitions_dataset`)."""
  transitions = getattr(dataset, 'transitions', dataset)
  return iter(transitions_dataset(transitions, batch_size, seed, start_step))


def stream_shards(path: str,
                  task: str,
                  batch_size: int,
                  seed: int = 0,
                  shuffle_buffer: int = 10_000,
                  cycle_length: int = 4,
                  repeat: bool = True) -> tf.data.Dataset:
  """Transition batches read from the shards, for data larger than memory.

  Shards are visited in an order shuffled by `seed` (a new order every
  pass), `cycle_length` of them interleaved; every 2-step window is a
  transition, decoded in the pipeline (images `decode_raw` to uint8
  [H, W, C]) and shuffled through a buffer of `shuffle_buffer` transitions
  (each holds its two frames: 64x64x3 frames cost 24.6 kB a transition, so
  10_000 cost about 250 MB). Deterministic for a seed (a fixed interleave
  and seeded shuffles), but not uniform sampling with replacement and not
  the same batches as `transitions_dataset`. Frames of the wrong size fail
  the pipeline with an InvalidArgumentError naming the key; run
  `load_dataset` or `ohs-dataset-info` for the full validation.

  Args:
    path: the dataset directory (or an RL Unplugged root).
    task: the task name (its spec fixes the keys and shapes).
    batch_size: transitions per batch.
    seed: seed of the shard order and the shuffle.
    shuffle_buffer: transitions held for shuffling.
    cycle_length: shards read side by side.
    repeat: loop over the data forever (False: one pass).

  Returns:
    A dataset of Transitions like `transitions_dataset`'s.
  """
  spec = specs.task_spec(task)
  shards = rlu_format.find_shards(path, task)
  prefix = rlu_format.OBSERVATION_PREFIX
  features = {prefix + k: tf.io.RaggedFeature(
      tf.string if k in spec.image_keys else tf.float32)
              for k in spec.observation_shapes}
  features.update({k: tf.io.RaggedFeature(tf.float32)
                   for k in ('action', 'reward', 'discount')})

  def decode(serialized):
    # A batch of windows parsed at once; its 2-step windows are transitions.
    x = tf.io.parse_example(serialized, features)
    length = x['reward'].row_lengths()
    first = tf.gather(x['reward'].row_starts(), tf.where(length == 2)[:, 0])
    second = first + 1

    def steps(key, size):
      """Every step's values of a float key, [steps, size]."""
      return tf.reshape(x[key].flat_values, [-1, size])

    obs, next_obs = {}, {}
    for key in spec.image_keys:
      shape = tuple(spec.observation_shapes[key])
      size = int(np.prod(shape))
      strings = x[prefix + key].flat_values
      check = tf.debugging.assert_equal(
          tf.strings.length(strings), size,
          message=f'a frame of {key!r} is not {"x".join(map(str, shape))} '
          f'uint8 ({size} bytes); check --task or the data')
      with tf.control_dependencies([check]):
        strings = tf.identity(strings)
      for out, rows in ((obs, first), (next_obs, second)):
        out[key] = tf.reshape(
            tf.io.decode_raw(tf.gather(strings, rows), tf.uint8),
            (-1,) + shape)
    if spec.state_keys:
      state = tf.concat([steps(prefix + k, int(np.prod(
          spec.observation_shapes[k]))) for k in spec.state_keys], axis=1)
      if spec.has_images:
        obs[observations.STATE_KEY] = tf.gather(state, first)
        next_obs[observations.STATE_KEY] = tf.gather(state, second)
      else:
        obs, next_obs = tf.gather(state, first), tf.gather(state, second)
    return types.Transition(
        observation=obs,
        action=tf.gather(steps('action', spec.action_size), first),
        reward=tf.gather(x['reward'].flat_values, first),
        discount=tf.gather(x['discount'].flat_values, first),
        next_observation=next_obs, extras=())

  files = tf.data.Dataset.from_tensor_slices(shards)
  files = files.shuffle(len(shards), seed=seed, reshuffle_each_iteration=True)
  if repeat:
    files = files.repeat()
  ds = files.interleave(
      lambda f: tf.data.TFRecordDataset(f, 'GZIP', buffer_size=1 << 20),
      cycle_length=min(cycle_length, len(shards)), block_length=16,
      num_parallel_calls=tf.data.AUTOTUNE, deterministic=True)
  ds = ds.batch(256).map(decode, num_parallel_calls=tf.data.AUTOTUNE,
                         deterministic=True).unbatch()
  if shuffle_buffer > 1:
    ds = ds.shuffle(shuffle_buffer, seed=seed,
                    reshuffle_each_iteration=True)
  return ds.batch(batch_size, drop_remainder=True).prefetch(tf.data.AUTOTUNE)


def make_stream_iterator(path: str, task: str, batch_size: int,
                         seed: int = 0, **kwargs: Any
                        ) -> Iterator[types.Transition]:
  """Iterator of `stream_shards` batches (kwargs: its options)."""
  return iter(stream_shards(path, task, batch_size, seed, **kwargs))
