"""Policies trained elsewhere, brought into a sweep as snapshots without a critic.

`ohs-sweep --policies=DIR` evaluates the policies in DIR's subdirectories
instead of training a grid. Each subdirectory is a TensorFlow SavedModel of a
policy network, as Acme writes one:

  tf.saved_model.save(acme.tf.savers.make_snapshot(policy_network), path)

Its `__call__` takes a batch of observations in the task's observation spec
(dm_control's dict of arrays, as an Acme network built on the environment
spec takes it, or the flat float32 [B, O] vector ohs's own networks take) and
returns a [B, A] batch of actions in the action spec's [-1, 1] box.

`import_policy` checks one such model against the task and the data, then
writes a snapshot directory (agents/snapshots.py's layout) whose policy/
SavedModel wraps it with the one signature every consumer calls, flat
[B, O] float32 -> [B, A] float32: a dict-input network gets the flat vector
split back into the task's keys (sorted, the order `offline.observations.
flatten_observation` and Acme's `batch_concat` both use). Its snapshot.json
names the algorithm `common.critics.EXTERNAL` and the source. FQE, ground truth, the
distance from the data and selection then treat it as any snapshot; it has
no critic of its own, so no ORL statistics. State tasks only: a pixel
task's policy is refused.
"""

import os
import re
from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import tensorflow as tf

from agents import snapshots
from common import critics
from common import errors
from offline import specs

# A policy's id is its directory's name: it names files and report rows.
_ID = re.compile(r'^[A-Za-z0-9][A-Za-z0-9._-]*$')
# How far outside [-1, 1] an action may lie (float rounding of a tanh).
_ACTION_SLACK = 1e-4


class ExternalPolicyError(errors.PolicySpecError):
  """A policy directory that does not fit the task or the data."""


def policy_dirs(policies_dir: str) -> List[str]:
  """The policy subdirectories of `policies_dir`, sorted by name.

  Raises:
    ExternalPolicyError: the directory is missing or holds no SavedModel.
  """
  if not os.path.isdir(policies_dir):
    raise ExternalPolicyError(
        f'--policies={policies_dir} is not a directory; give one with a '
        'subdirectory per policy, each a TensorFlow SavedModel.')
  found = sorted(
      os.path.join(policies_dir, name) for name in os.listdir(policies_dir)
      if os.path.isfile(os.path.join(policies_dir, name, 'saved_model.pb')))
  if not found:
    raise ExternalPolicyError(
        f'--policies={policies_dir} holds no SavedModel directory (none has '
        'a saved_model.pb); save each policy with tf.saved_model.save(acme.'
        'tf.savers.make_snapshot(network), DIR/<name>).')
  for path in found:
    if not _ID.match(os.path.basename(path)):
      raise ExternalPolicyError(
          f'Policy directory {path} has a name that cannot be a policy id; '
          'rename it to letters, digits, ".", "_" or "-".')
  return found


def _describe(spec) -> str:
  if isinstance(spec, tf.TensorSpec):
    return f'{spec.dtype.name} {spec.shape.as_list()}'
  if isinstance(spec, dict):
    return '{' + ', '.join(f'{k!r}: {_describe(v)}'
                          for k, v in sorted(spec.items())) + '}'
  return type(spec).__name__


def _restored_call(path: str):
  """(loaded module, its __call__'s one concrete function, input spec)."""
  try:
    module = tf.saved_model.load(path)
  except Exception as e:  # pylint: disable=broad-except
    raise ExternalPolicyError(
        f'{path} cannot be loaded as a TensorFlow SavedModel '
        f'({type(e).__name__}); save it with tf.saved_model.save.') from e
  function = getattr(module, '__call__', None)
  concrete = list(getattr(function, 'concrete_functions', ()) or ())
  if len(concrete) != 1:
    raise ExternalPolicyError(
        f'{path} has {len(concrete)} traced __call__ functions instead of one; '
        'save acme.tf.savers.make_snapshot(network) after '
        'acme.tf.utils.create_variables(network, [observation_spec]).')
  args, kwargs = concrete[0].structured_input_signature
  if len(args) != 1 or kwargs:
    raise ExternalPolicyError(
        f'{path} takes {len(args)} positional and {len(kwargs)} keyword '
        'inputs; a policy takes one, the batch of observations.')
  return module, concrete[0], args[0]


def _input_adapter(path: str, input_spec, spec: specs.TaskSpec):
  """A TF function from flat [B, O] float32 to the policy's own input."""
  size = spec.observation_size
  if isinstance(input_spec, tf.TensorSpec):
    shape = input_spec.shape.as_list()
    if len(shape) == 2 and shape[1] == size:
      return lambda flat: tf.cast(flat, input_spec.dtype), 'flat'
  elif isinstance(input_spec, dict) and set(input_spec) == set(
      spec.observation_shapes) and all(
          isinstance(s, tf.TensorSpec) and s.shape.as_list()[1:] ==
          list(spec.observation_shapes[k]) for k, s in input_spec.items()):
    keys = spec.observation_keys  # sorted, as flatten_observation
    sizes = [int(np.prod(spec.observation_shapes[k])) for k in keys]

    def split(flat):
      parts = tf.split(flat, sizes, axis=-1)
      return {k: tf.cast(tf.reshape(p, [-1] + list(spec.observation_shapes[k])),
                         input_spec[k].dtype) for k, p in zip(keys, parts)}
    return split, 'dict'
  want = {k: list(v) for k, v in sorted(spec.observation_shapes.items())}
  raise ExternalPolicyError(
      f'{path} takes observations {_describe(input_spec)} but task '
      f'{spec.name} has a flat float32 [None, {size}] or the dict {want} '
      '(per-step shapes); export a policy of this task.')


class _ImportedPolicy(tf.Module):
  """The user's policy behind the snapshot's flat signature."""

  def __init__(self, restored, function, adapter, size: int):
    super().__init__(name='imported_policy')
    self._restored = restored  # keeps its variables tracked for saving
    self.__call__ = tf.function(
        lambda observation: tf.cast(function(adapter(observation)),
                                    tf.float32),
        input_signature=[tf.TensorSpec([None, size], tf.float32,
                                       name='observation')])


def _check_actions(path: str, actions, rows: int, action_size: int,
                   task: str) -> None:
  if not isinstance(actions, (tf.Tensor, np.ndarray)):
    raise ExternalPolicyError(
        f'{path} returns a {type(actions).__name__}, not a tensor of actions; '
        'export the deterministic policy network (a stochastic one\'s mode).')
  actions = np.asarray(actions)
  if actions.shape != (rows, action_size):
    raise ExternalPolicyError(
        f'{path} returns actions of shape {list(actions.shape)} for {rows} '
        f'observations but task {task} has actions of size {action_size}; '
        'export a policy of this task.')
  if not np.isfinite(actions).all():
    raise ExternalPolicyError(
        f'{path} returns NaN or infinite actions on the dataset\'s states; '
        'fix the policy before evaluating it.')
  if np.abs(actions).max() > 1.0 + _ACTION_SLACK:
    raise ExternalPolicyError(
        f'{path} returns actions up to {np.abs(actions).max():.3g} in '
        f'magnitude but task {task}\'s actions lie in [-1, 1]; clip them in '
        'the network (or end it with tanh).')


def import_policy(source: str, task: str, destination: str,
                  observations: np.ndarray) -> Dict[str, Any]:
  """Checks one SavedModel policy and writes it as a snapshot without a critic.

  A complete snapshot already at `destination` from the same source is kept
  (a resumed sweep imports nothing again).

  Args:
    source: the SavedModel directory.
    task: the sweep's task (a state task).
    destination: the snapshot directory, WORKDIR/policies/<name>.
    observations: [N, O] float32 dataset observations the policy is tried on.

  Returns:
    The snapshot's meta (snapshot.json).

  Raises:
    ExternalPolicyError: it does not fit the task or gives unusable actions.
  """
  source = os.path.abspath(source)
  if snapshots.is_complete(destination):
    meta = snapshots.load_snapshot_meta(destination)
    if meta.get('source') == source:
      return meta
  spec = specs.task_spec(task)
  if spec.has_images:
    raise ExternalPolicyError(
        f'--policies: task {task} has camera observations; policies trained '
        'elsewhere are evaluated on state tasks only.')
  restored, function, input_spec = _restored_call(source)
  adapter, kind = _input_adapter(source, input_spec, spec)
  module = _ImportedPolicy(restored, function, adapter, spec.observation_size)
  try:
    actions = module.__call__(tf.constant(np.asarray(observations, np.float32)))
  except (tf.errors.InvalidArgumentError, ValueError, TypeError) as e:
    raise ExternalPolicyError(
        f'{source} fails on the dataset\'s observations ({type(e).__name__}: '
        f'{str(e).splitlines()[0][:200]}); export a policy of task '
        f'{task}.') from e
  _check_actions(source, actions, len(observations), spec.action_size, task)
  name = os.path.basename(os.path.normpath(destination))
  meta = {'task': task, 'algorithm': critics.EXTERNAL, 'hparams': {},
          'learner_steps': 0, 'cell_id': name, 'source': source,
          'source_input': kind,
          'observation_size': spec.observation_size,
          'observation_spec': snapshots.spec_to_json(spec.observation_size),
          'action_size': spec.action_size}
  snapshots.write_atomically(
      destination,
      lambda tmp: tf.saved_model.save(
          module, os.path.join(tmp, snapshots.POLICY_DIR)), meta)
  return meta


def import_policies(policies_dir: str, task: str, workdir_policies: str,
                    observations: np.ndarray) -> List[Dict[str, Any]]:
  """`import_policy` for every policy of `policies_dir`, by name.

  Returns:
    [{'policy_id', 'path', 'source'}] in name order.
  """
  out = []
  for source in policy_dirs(policies_dir):
    name = os.path.basename(source)
    path = os.path.join(workdir_policies, name)
    import_policy(source, task, path, observations)
    out.append({'policy_id': name, 'path': os.path.abspath(path),
                'source': os.path.abspath(source)})
  return out


def policy_names(policies_dir: Optional[str]) -> Sequence[str]:
  """The policy ids --policies=DIR brings (() without it)."""
  if not policies_dir:
    return ()
  return tuple(os.path.basename(p) for p in policy_dirs(policies_dir))
