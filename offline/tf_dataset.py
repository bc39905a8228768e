"""In-process batches: uniform samples of transitions from memory via tf.data.

The same sample structure as the Reverb path (`offline.reverb_dataset`): an
`acme.types.Transition` of tf.Tensors with a leading batch axis, sampled
uniformly with replacement, reproducible from a seed.
"""

from typing import Iterator, Union

from acme import types
import tensorflow as tf

from offline import dataset as dataset_lib
from offline import specs


def transitions_dataset(transitions: types.Transition,
                        batch_size: int,
                        seed: int = 0) -> tf.data.Dataset:
  """An endless tf.data.Dataset of uniformly sampled Transition batches.

  Args:
    transitions: a Transition of arrays with a common leading axis [N, ...]
      (numpy or tf); `extras` is ignored and comes back as ().
    batch_size: transitions per batch.
    seed: seed of the sampling.

  Returns:
    A dataset whose elements are Transitions of [batch_size, ...] tensors.
  """
  fields = {name: tf.convert_to_tensor(getattr(transitions, name))
            for name in specs.TRANSITION_FIELDS}
  size = tf.shape(fields['reward'], out_type=tf.int64)[0]
  seed = tf.constant(seed, tf.int64)

  def batch_indices(step):
    # Batch `step` depends on (seed, step) only: not on TensorFlow's global
    # seed or on what ran before in the process, so a grid cell sees the same
    # batches whichever worker trains it and whatever it trained before.
    return tf.random.stateless_uniform([batch_size], tf.stack([seed, step]),
                                       minval=0, maxval=size, dtype=tf.int64)

  def gather(indices):
    return types.Transition(
        **{k: tf.gather(v, indices) for k, v in fields.items()}, extras=())

  return (tf.data.experimental.Counter(dtype=tf.int64)
          .map(batch_indices)
          .map(gather, num_parallel_calls=tf.data.AUTOTUNE,
               deterministic=True)
          .prefetch(tf.data.AUTOTUNE))


def make_iterator(dataset: Union[dataset_lib.OfflineDataset, types.Transition],
                  batch_size: int,
                  seed: int = 0) -> Iterator[types.Transition]:
  """Iterator of Transition batches from an OfflineDataset (or Transition)."""
  transitions = getattr(dataset, 'transitions', dataset)
  return iter(transitions_dataset(transitions, batch_size, seed))
