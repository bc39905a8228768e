"""Network observations: an observation dict as networks see it, and its spec.

A task's spec (`offline.specs.TaskSpec`) says which keys are images; this
module turns an environment's or a dataset's observation dict into the network
observation that table decides (`network_observation`): for a state task one
flat float32 vector per step (keys in sorted order, the order of
`tree.flatten` and `acme.tf.utils.batch_concat`), for a pixel task a dict of
`STATE_KEY` -> that vector of its non-image keys and each image key -> its
uint8 frames. Also here: the "int O or a spec" convention of observation
sizes (`flat_observation_spec`) and the JSON form of a spec (`spec_json`).
"""

from typing import Any, Mapping

import numpy as np

# The key of the flat proprioceptive vector in a pixel task's network
# observation.
STATE_KEY = 'state'


def flat_observation_spec(observation_spec) -> Any:
  """The spec of flat observations of size O, for an int O; else itself.

  Where an API takes "an int O or a spec", the int means a state task's
  observations: one float32 [O] vector per step, the dm_env Array that
  `TaskSpec.observation_spec()` gives every state task. Converting it here
  lets the rest of such a function handle specs only.
  """
  if isinstance(observation_spec, (int, np.integer)):
    from dm_env import specs as dm_specs  # pylint: disable=g-import-not-at-top
    return dm_specs.Array((int(observation_spec),), np.float32, 'observation')
  return observation_spec


def spec_json(observation_spec, leaf=None) -> Any:
  """An observation spec as snapshot.json stores it: {'shape': [...],
  'dtype': name} per leaf (per-step shape), a dict of them for a pixel task.

  Args:
    observation_spec: `TaskSpec.observation_spec()` (dm_env Arrays) or a dict
      of leaves.
    leaf: leaf -> its JSON dict; default reads `.shape` and `.dtype`.
  """
  if leaf is None:
    def leaf(s):
      return {'shape': [int(d) for d in s.shape],
              'dtype': np.dtype(s.dtype).name}
  if isinstance(observation_spec, Mapping):
    return {k: leaf(v) for k, v in sorted(observation_spec.items())}
  return leaf(observation_spec)


def network_observation(observation: Mapping[str, np.ndarray],
                        spec: Any,
                        batch_dims: int = 0) -> Any:
  """An environment's or a dataset's observation dict as networks see it.

  Args:
    observation: key (without the 'observation/' prefix) to array of shape
      batch_shape + step_shape; keys outside the spec are ignored.
    spec: the task's `offline.specs.TaskSpec`.
    batch_dims: how many leading axes are batch axes (0 for a single step).

  Returns:
    For a state task the flat float32 vector(s) (`flatten_observation`); for
    a pixel task a dict of `STATE_KEY` -> flat float32 state (when the task
    has non-image keys) and each image key -> its uint8 frames.
  """
  if not spec.has_images:
    return flatten_observation(
        {k: observation[k] for k in spec.observation_keys}, batch_dims)
  out = {k: np.asarray(observation[k], np.uint8) for k in spec.image_keys}
  if spec.state_keys:
    out[STATE_KEY] = flatten_observation(
        {k: observation[k] for k in spec.state_keys}, batch_dims)
  return out


def flatten_observation(observation: Mapping[str, np.ndarray],
                        batch_dims: int = 0) -> np.ndarray:
  """Concatenates an observation dict into one float32 vector per step.

  Keys go in sorted order; each value is reshaped to its leading `batch_dims`
  axes plus one (so scalars and the manipulator's (8, 2) arm_pos both fit).

  Args:
    observation: key to array of shape batch_shape + step_shape.
    batch_dims: how many leading axes are batch axes (0 for a single step).

  Returns:
    float32 array of shape batch_shape + (observation_size,).
  """
  parts = []
  for key in sorted(observation):
    value = np.asarray(observation[key], dtype=np.float32)
    parts.append(value.reshape(value.shape[:batch_dims] + (-1,)))
  return np.concatenate(parts, axis=-1)
