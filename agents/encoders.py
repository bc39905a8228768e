"""How an observation becomes a network input: the one place that decides.

Every policy and critic of `agents.networks` applies its
`ObservationEncoder` to the observation before anything else, and code that
must handle a batch of observations without looking inside (repeating it for
N sampled actions) uses `repeat` here. The encoder is chosen from the task's
spec by `make_encoder`.

A state task (no image keys) is encoded by `FlatEncoder`: each part cast to
float32, flattened to [B, -1] and the parts concatenated in sorted key
order, the order of `offline.observations.flatten_observation` (and of
`tree.flatten`). The data path carries observations already flattened,
[B, O] float32, on which `FlatEncoder` adds no op at all.

A pixel task (`TaskSpec.image_keys`) is encoded by `ImageEncoder`:
each uint8 image [B, H, W, C] goes through its own `ConvTorso` (scaled to
[0, 1] inside the graph; float images are refused) and the features are
concatenated with the flat float32 'state' vector when the task has one.

The torso (`ConvTorso`): three 3x3 convolutions of 32 channels, each with
stride 2 and a ReLU (64x64 -> 32x32 -> 16x16 -> 8x8), then a linear layer to
`FEATURE_SIZE` (64) features, layer-normalised and squashed by tanh (the
DrQ/RL Unplugged way to keep pixel features on the scale of proprioceptive
inputs). Why this one: about 4M multiply-adds per 64x64 frame, so a forward
and backward pass of a batch of 256 takes about 0.25 s on one core of this
machine (benchmarks/pixel_learner_throughput.py, `conv_torso_fwd_bwd_seconds`);
Acme's `ResNetTorso` (IMPALA, stride-1 convolutions and residual blocks at
full resolution) costs about 30M per frame, 7x more. Acme's `AtariTorso`
(8x8/4, 4x4/2, 3x3/1, VALID) costs about the same (3.2M) but is made for
float 84x84 frames: on 64x64 its first layer keeps only 15x15 cells; the
3x3/2 stack keeps 32x32 after its first layer. Plain strided convolutions
(no pooling) keep every op one that `agents.fqe.stacked` can stack per
member. Its weights are plain variables in a
fixed order (`ConvTorso.weights_list`) applied by the pure function
`conv_torso`, so FQE's stacked critics apply K members' torsos with the same
function and the same numbers.

Networks build their variables from a nested example observation
(`example_observation`: zeros of `TaskSpec.observation_spec()`), not zeros
[1, O]; `make_encoder` accepts a `TaskSpec` or such a spec nest (dm_env
Arrays or tf.TensorSpecs), so data whose task is outside the table (FQE's
synthetic pixel datasets) still gets the right encoder: its uint8 leaves of
rank 3 (per step) are images.
"""

from typing import Any, List, Optional, Sequence, Tuple

import numpy as np
import sonnet as snt
import tensorflow as tf

from offline import observations

# The key of the flat proprioceptive vector, the contract's own.
# ConvTorso defaults: channels per strided 3x3 convolution, features out.
CONV_CHANNELS = (32, 32, 32)
FEATURE_SIZE = 64
_LAYER_NORM_EPS = 1e-5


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


def conv_torso(weights: Sequence[tf.Tensor], images: tf.Tensor,
               num_convs: int) -> tf.Tensor:
  """The `ConvTorso` function: uint8 images [B, H, W, C] -> features [B, D].

  Args:
    weights: `ConvTorso.weights_list()` order: (w, b) per convolution, then
      the linear layer's (w, b) and the layer norm's (scale, offset).
    images: uint8 [B, H, W, C]; scaled to [0, 1] here, in the graph.
    num_convs: how many (w, b) convolution pairs lead `weights`.

  Returns:
    float32 [B, D] in (-1, 1).
  """
  h = tf.cast(images, tf.float32) * (1.0 / 255.0)
  for i in range(num_convs):
    w, b = weights[2 * i], weights[2 * i + 1]
    # bias_add (not +): TF fuses conv, bias and ReLU into one CPU kernel
    # (same numbers; the forward pass is about 15% faster here).
    h = tf.nn.relu(tf.nn.bias_add(tf.nn.conv2d(h, w, 2, 'SAME'), b))
  h = tf.reshape(h, [tf.shape(h)[0], int(np.prod(h.shape[1:]))])
  w, b, scale, offset = weights[2 * num_convs:]
  y = tf.matmul(h, w) + b
  mean, variance = tf.nn.moments(y, [-1], keepdims=True)
  return tf.tanh(tf.nn.batch_normalization(y, mean, variance, offset, scale,
                                           _LAYER_NORM_EPS))


def check_image(image, key: str) -> tf.Tensor:
  """The image as a uint8 tensor; float images are refused (TypeError)."""
  image = tf.convert_to_tensor(image)
  if image.dtype != tf.uint8:
    raise TypeError(
        f'Image observation {key!r} must be uint8 [B, H, W, C] (it is scaled '
        f'to [0, 1] inside the network), got {image.dtype.name}; pass the '
        'frames as the dataset stores them.')
  if image.shape.rank != 4:
    raise ValueError(f'Image observation {key!r} must be [B, H, W, C], got '
                     f'shape {image.shape}.')
  return image


class ConvTorso(snt.Module):
  """uint8 [B, H, W, C] -> [B, FEATURE_SIZE]: strided 3x3 convs, linear, LN.

  Variables are created on construction from the image shape, so the torso
  never builds lazily inside a graph.
  """

  def __init__(self, image_shape: Tuple[int, int, int],
               channels: Sequence[int] = CONV_CHANNELS,
               feature_size: int = FEATURE_SIZE, name: str = 'conv_torso'):
    super().__init__(name=name)
    height, width, depth = (int(d) for d in image_shape)
    self.image_shape = (height, width, depth)
    self.num_convs = len(channels)
    self.feature_size = int(feature_size)
    self._weights = []
    with self.name_scope:
      inputs = depth
      for i, out in enumerate(channels):
        # He-normal (truncated), as snt.Conv2D's default with fan_in scaling.
        w_init = snt.initializers.VarianceScaling(2.0, 'fan_in',
                                                  'truncated_normal')
        self._weights.append(tf.Variable(w_init([3, 3, inputs, out],
                                                tf.float32), name=f'conv{i}_w'))
        self._weights.append(tf.Variable(tf.zeros([out]), name=f'conv{i}_b'))
        inputs = out
        height, width = -(-height // 2), -(-width // 2)
      flat = height * width * inputs
      w_init = snt.initializers.TruncatedNormal(stddev=1.0 / np.sqrt(flat))
      self._weights.append(tf.Variable(w_init([flat, feature_size],
                                              tf.float32), name='linear_w'))
      self._weights.append(tf.Variable(tf.zeros([feature_size]),
                                       name='linear_b'))
      self._weights.append(tf.Variable(tf.ones([feature_size]),
                                       name='norm_scale'))
      self._weights.append(tf.Variable(tf.zeros([feature_size]),
                                       name='norm_offset'))

  def weights_list(self) -> List[tf.Variable]:
    """The variables in `conv_torso`'s order."""
    return list(self._weights)

  def __call__(self, images: tf.Tensor) -> tf.Tensor:
    return conv_torso(self._weights, images, self.num_convs)


def _leaf_shape_dtype(leaf) -> Tuple[Tuple[int, ...], np.dtype]:
  """Per-step shape and dtype of a dm_env Array or a tf.TensorSpec."""
  if isinstance(leaf, tf.TensorSpec):  # [None, ...] batch specs as well.
    shape = tuple(leaf.shape.as_list())
    if len(shape) and shape[0] is None:
      shape = shape[1:]
    return shape, np.dtype(leaf.dtype.as_numpy_dtype)
  return tuple(leaf.shape), np.dtype(leaf.dtype)


def image_shapes(observation_spec) -> dict:
  """{key: (H, W, C)} of the uint8 rank-3 leaves of a dict observation spec."""
  if not isinstance(observation_spec, dict):
    return {}
  out = {}
  for key, leaf in observation_spec.items():
    shape, dtype = _leaf_shape_dtype(leaf)
    if dtype == np.uint8 and len(shape) == 3:
      out[key] = shape
  return out


class ImageEncoder(ObservationEncoder):
  """A pixel task's observation dict -> [B, D]: one `ConvTorso` per image.

  Output: the image features in sorted key order, then the 'state' vector
  (float32, as it comes) when the task has one.
  """

  def __init__(self, image_shapes_by_key: dict, has_state: bool,
               channels: Sequence[int] = CONV_CHANNELS,
               feature_size: int = FEATURE_SIZE,
               name: str = 'image_encoder'):
    super().__init__(name=name)
    if not image_shapes_by_key:
      raise ValueError('ImageEncoder needs at least one image key.')
    self.image_keys = tuple(sorted(image_shapes_by_key))
    self.has_state = bool(has_state)
    with self.name_scope:
      self.torsos = [ConvTorso(image_shapes_by_key[k], channels, feature_size,
                               name='torso_' + k.replace('/', '_'))
                     for k in self.image_keys]

  def __call__(self, observation) -> tf.Tensor:
    if not isinstance(observation, dict):
      raise TypeError(
          'ImageEncoder takes the observation dict of a pixel task '
          f'({", ".join(self.image_keys)}), got {type(observation).__name__}.')
    parts = [torso(check_image(observation[k], k))
             for k, torso in zip(self.image_keys, self.torsos)]
    if self.has_state:
      state = tf.cast(observation[observations.STATE_KEY], tf.float32)
      parts.append(tf.reshape(state, [tf.shape(state)[0], -1]))
    return parts[0] if len(parts) == 1 else tf.concat(parts, -1)


def observation_spec_of(task_spec_or_observation_spec):
  """The observation spec nest: `TaskSpec.observation_spec()` or itself."""
  if hasattr(task_spec_or_observation_spec, 'observation_spec'):
    return task_spec_or_observation_spec.observation_spec()
  return task_spec_or_observation_spec


def make_encoder(task_spec: Optional[Any] = None) -> ObservationEncoder:
  """The encoder for a task's observations.

  Args:
    task_spec: an `offline.specs.TaskSpec`, or an observation spec nest
      (dm_env Arrays or tf.TensorSpecs, e.g. `TaskSpec.observation_spec()`
      or `observation_tensor_spec` of a dataset's observations); None for
      flat observations of any task.

  Returns:
    A new encoder (each network gets its own): `FlatEncoder` unless the
    observation has uint8 images, then `ImageEncoder`.
  """
  if task_spec is None:
    return FlatEncoder()
  if getattr(task_spec, 'has_images', None) is False:
    return FlatEncoder()  # A state task: a flat vector.
  spec = observation_spec_of(task_spec)
  images = image_shapes(spec)
  if not images:
    return FlatEncoder()
  return ImageEncoder(images, has_state=observations.STATE_KEY in spec)


def example_observation(task_spec_or_observation_spec, batch: int = 1):
  """Zeros of the observation spec with a leading batch axis (a nest).

  Accepts what `make_encoder` accepts, or an int O (zeros [batch, O]
  float32, the flat observations of a state task).
  """
  spec = observation_spec_of(
      observations.flat_observation_spec(task_spec_or_observation_spec))

  def zeros(leaf):
    shape, dtype = _leaf_shape_dtype(leaf)
    return tf.zeros((batch,) + shape, tf.as_dtype(dtype))
  return tf.nest.map_structure(zeros, spec)


def observation_tensor_spec(observation) -> Any:
  """tf.TensorSpec [None, ...] of every leaf of a batch of observations.

  Works on numpy arrays, tensors, `offline.frames.IndexedFrames`, dm_env
  Arrays (per-step shapes) and TensorSpecs.
  """
  def spec(leaf):
    if isinstance(leaf, tf.TensorSpec):
      return tf.TensorSpec([None] + leaf.shape.as_list()[1:], leaf.dtype)
    if hasattr(leaf, 'generate_value'):  # dm_env Array: per-step shape.
      return tf.TensorSpec((None,) + tuple(leaf.shape), leaf.dtype)
    dtype = leaf.dtype if isinstance(leaf.dtype, tf.DType) else tf.as_dtype(
        np.dtype(leaf.dtype))
    return tf.TensorSpec((None,) + tuple(leaf.shape[1:]), dtype)
  return tf.nest.map_structure(spec, observation)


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
