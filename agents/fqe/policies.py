"""The evaluated policy pi_e in the forms FQE needs, checked against the data.

`as_evaluated_policy` accepts a snapshot (`agents.snapshots.Snapshot`), a
live policy module with `pi_e`, or a TF callable, and returns an
`EvaluatedPolicy`: pi_e as a TF callable compiled once (usable inside other
graphs) and as a numpy callable memoised per array (the statistics evaluate
the same dataset chunks at every curve point). `check_policy_fits` refuses a
policy of another task in one sentence; `policy_actions` evaluates pi_e(s)
for a whole dataset in chunks.

Observations are a state task's flat [B, O] float32 or a pixel task's nest
(uint8 images, float32 'state'), whose `IndexedFrames` leaves are walked in
chunks (`agents.statistics.take`).
"""

import dataclasses
import hashlib
from typing import Any, Callable, Dict

import numpy as np
import tensorflow as tf
import tree

from agents import encoders
from agents import snapshots
from agents import statistics
from agents.fqe import errors

# Rows per policy call when precomputing pi_e(s') (frames per call for
# nested, pixel, observations: 1024 64x64 frames are 0.5 GB of first-layer
# activations).
_POLICY_CHUNK = 4096
_PIXEL_POLICY_CHUNK = 1024


@dataclasses.dataclass
class EvaluatedPolicy:
  """A policy in the forms FQE needs.

  Attributes:
    tf_fn: pi_e as a TF callable on [B, O] float32 tensors, compiled once per
      policy (a snapshot's restored function, or a live policy's pi_e in one
      `tf.function`); usable inside other graphs.
    numpy_fn: pi_e on numpy arrays, memoised per array (statistics evaluate
      the same dataset chunks at every curve point).
    name: for messages (the snapshot path when there is one).
    meta: the snapshot's snapshot.json ({} for a live policy).
  """
  tf_fn: Callable[[tf.Tensor], tf.Tensor]
  numpy_fn: Callable[[np.ndarray], np.ndarray]
  name: str
  meta: Dict[str, Any]


class _MemoisedPolicy:
  """pi_e on numpy arrays, remembering the answer for each distinct array."""

  def __init__(self, tf_fn):
    self._tf_fn = tf_fn
    self._cache = {}

  def __call__(self, observation) -> np.ndarray:
    if isinstance(observation, np.ndarray) or not tree.is_nested(observation):
      observation = np.ascontiguousarray(observation, np.float32)
      key = (observation.shape, hashlib.sha1(observation.data).digest())
      inputs = tf.constant(observation)
    else:  # A pixel task's nest: uint8 images stay uint8.
      leaves = [np.ascontiguousarray(statistics.take(x, slice(None)))
                for x in tree.flatten(observation)]
      digest = hashlib.sha1()
      for leaf in leaves:
        digest.update(leaf.data)
      key = (tuple((l.shape, l.dtype.str) for l in leaves), digest.digest())
      inputs = tree.unflatten_as(observation,
                                 [tf.constant(l) for l in leaves])
    if key not in self._cache:
      self._cache[key] = np.asarray(self._tf_fn(inputs), np.float32)
    return self._cache[key]


def as_evaluated_policy(policy, index: int = 0) -> EvaluatedPolicy:
  """A Snapshot, a policy module with `pi_e`, or a TF callable, for FQE.

  Args:
    policy: the policy in any of the three forms.
    index: its position in the caller's list (for messages).

  Returns:
    The EvaluatedPolicy.

  Raises:
    errors.PolicySpecError: `policy` is none of the three forms.
  """
  meta = dict(getattr(policy, 'meta', None) or {})
  if hasattr(policy, 'policy_tf'):  # agents.snapshots.Snapshot
    tf_fn = policy.policy_tf
  elif hasattr(policy, 'pi_e'):  # a live networks policy
    tf_fn = tf.function(policy.pi_e)
  elif callable(policy):
    tf_fn = policy
  else:
    raise errors.PolicySpecError(
        f'Policy {index} is a {type(policy).__name__}; give a snapshot from '
        'agents.snapshots.load_snapshot, a policy module with pi_e or a TF '
        'callable from observations to actions.')
  name = meta.get('path') or getattr(policy, 'path', None) or f'policy {index}'
  return EvaluatedPolicy(tf_fn=tf_fn, numpy_fn=_MemoisedPolicy(tf_fn),
                         name=str(name), meta=meta)


def check_policy_fits(policy: EvaluatedPolicy, observation_spec,
                      action_size: int) -> None:
  """Raises PolicySpecError unless pi_e maps this data's observations to
  [B, A].

  Args:
    policy: the evaluated policy.
    observation_spec: the data's observations: an int O (flat float32), or
      the tf.TensorSpec nest of a pixel task's (`encoders.
      observation_tensor_spec`).
    action_size: A.
  """
  meta = policy.meta
  flat = isinstance(observation_spec, (int, np.integer))
  if not flat and isinstance(observation_spec, tf.TensorSpec):
    flat, observation_spec = True, int(observation_spec.shape[-1])
  if flat:
    checks = [('observation_size', int(observation_spec))]
  else:
    checks = []
    if 'observation_spec' in meta:
      want = snapshots.spec_to_json(observation_spec)
      if meta['observation_spec'] != want:
        raise errors.PolicySpecError(
            f'{policy.name} takes observations {meta["observation_spec"]} '
            f'but the dataset has {want}; evaluate it on a dataset of its '
            'own task.')
    elif 'observation_size' in meta:
      raise errors.PolicySpecError(
          f'{policy.name} takes flat observations of size '
          f'{meta["observation_size"]} but the dataset has image '
          'observations; evaluate it on a dataset of its own task.')
  for key, want in checks + [('action_size', action_size)]:
    if key in meta and int(meta[key]) != want:
      raise errors.PolicySpecError(
          f'{policy.name} has {key.replace("_", " ")} {meta[key]} but the '
          f'dataset has {want}; evaluate it on a dataset of its own task.')
  if flat:
    probe = tf.constant(np.zeros([1, int(observation_spec)], np.float32))
  else:
    probe = encoders.example_observation(observation_spec)
  try:
    action = np.asarray(policy.tf_fn(probe))
  except (tf.errors.InvalidArgumentError, ValueError, TypeError) as e:
    what = (f'of size {int(observation_spec)}' if flat else
            str(snapshots.spec_to_json(observation_spec)))
    raise errors.PolicySpecError(
        f'{policy.name} cannot take the dataset\'s observations {what} '
        f'({type(e).__name__}); evaluate it on a dataset of its own task.'
    ) from e
  if action.shape != (1, action_size):
    raise errors.PolicySpecError(
        f'{policy.name} returns actions of shape {list(action.shape[1:])} but '
        f'the dataset has actions of size {action_size}; evaluate it on a '
        'dataset of its own task.')


def policy_actions(policy: EvaluatedPolicy, observations,
                   chunk_size: int = _POLICY_CHUNK) -> np.ndarray:
  """pi_e(s) [N, A] for every row, computed in chunks.

  `observations` is a flat [N, O] array or a nest (IndexedFrames leaves
  gathered one chunk at a time, images kept uint8).
  """
  if isinstance(observations, np.ndarray):
    chunks = [np.asarray(policy.tf_fn(tf.constant(
        observations[i:i + chunk_size])), np.float32)
              for i in range(0, observations.shape[0], chunk_size)]
    return np.concatenate(chunks)
  chunks = []
  chunk_size = min(chunk_size, _PIXEL_POLICY_CHUNK)
  for i in range(0, statistics.num_rows(observations), chunk_size):
    chunk = statistics.take(observations, slice(i, i + chunk_size))
    chunks.append(np.asarray(policy.tf_fn(tree.map_structure(tf.constant,
                                                             chunk)),
                             np.float32))
  return np.concatenate(chunks)
