"""How an observation becomes a network input: the one place that decides.

Every policy and critic of `agents.networks` applies its
`ObservationEncoder` to the observation before anything else, and code that
must handle a batch of observations without looking inside (repeating it for
N sampled actions) uses `repeat` here. The encoder is chosen from the task's
spec by `make_encoder`.

All tasks here are state tasks, encoded by `FlatEncoder`: each part cast to
float32, flattened to [B, -1] and the parts concatenated in sorted key
order, the order of `offline.specs.flatten_observation` (and of
`tree.flatten`). The data path carries observations already flattened,
[B, O] float32, on which `FlatEncoder` adds no op at all.

A task with camera images would get an image encoder here (a convolutional
torso on its uint8 keys, scaled to [0, 1], beside `FlatEncoder` on the
proprioceptive ones), picked by `make_encoder`; networks would then build
their variables from a nested example observation rather than zeros [1, O].
"""

from typing import Optional

import sonnet as snt
import tensorflow as tf


@snt.allow_empty_variables
class ObservationEncoder(snt.Module):
  """Maps a batch of observations (a tensor or a nest) to [B, D] float32."""

  def __call__(self, observation) -> tf.Tensor:
    raise NotImplementedError


class FlatEncoder(ObservationEncoder):
  """State observations: float32 parts flattened and concatenated, [B, D].

  No variables. On a flat [B, O] float32 observation it returns its input
  unchanged.
  """

  def __init__(self, name: str = 'flat_encoder'):
    super().__init__(name=name)

  def __call__(self, observation) -> tf.Tensor:
    parts = []
    for part in tf.nest.flatten(observation):
      part = tf.cast(part, tf.float32)  # The input itself when float32.
      if part.shape.rank != 2:
        part = tf.reshape(part, [tf.shape(part)[0], -1])
      parts.append(part)
    return parts[0] if len(parts) == 1 else tf.concat(parts, -1)


def make_encoder(task_spec: Optional[object] = None) -> ObservationEncoder:
  """The encoder for a task's observations (`offline.specs.TaskSpec`).

  Args:
    task_spec: the task's spec; None for flat observations of any task.

  Returns:
    A new encoder (each network gets its own).
  """
  del task_spec  # Every task in offline.specs.TASKS is a state task.
  return FlatEncoder()


def batch_size(observation) -> tf.Tensor:
  """B of a batch of observations (a tensor or a nest), a scalar tensor."""
  return tf.shape(tf.nest.flatten(observation)[0])[0]


def repeat(observation, num_samples):
  """Each observation of a batch N times, as N * B rows (sample-major).

  Row n * B + b is observation b, matching actions [N, B, A] reshaped to
  [N * B, A].

  Args:
    observation: a batch [B, ...] (a tensor or a nest of them).
    num_samples: N.

  Returns:
    The observations [N * B, ...], in the structure of `observation`.
  """
  def tile(x):
    x = tf.convert_to_tensor(x)
    tiled = tf.tile(x[None], [num_samples] + [1] * x.shape.rank)
    return tf.reshape(tiled, tf.concat([[-1], tf.shape(x)[1:]], 0))
  return tf.nest.map_structure(tile, observation)
