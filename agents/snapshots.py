"""Policy snapshots on disk: pi_e and critic SavedModels plus snapshot.json.

Layout of a snapshot directory (docs/contracts.md), `WORKDIR/policies/<id>/`:

  policy/         SavedModel of pi_e: observation -> [B, A] float32, where
                  the observation is [B, obs] float32 (a state task) or a
                  pixel task's dict {image key: uint8 [B, H, W, C],
                  'state': float32 [B, O_s]} (`observation_spec`)
  critic/         SavedModel: (observation, action) -> mean Q [B] float32;
                  `logits(observation, action)` -> [B, atoms] if distributional
                  (absent for a policy trained elsewhere, `agents.external`)
  snapshot.json   task, algorithm, hparams, learner_steps, observation_spec
                  (`spec_to_json`: {'shape', 'dtype'} per leaf),
                  observation_size (state tasks only), action_size,
                  discount, cell_id (+ critic_distributional,
                  critic_support); snapshots older than pixel tasks have
                  observation_size only (`observation_spec_from_meta`)

`save_snapshot` writes everything into a temporary sibling directory and
renames it into place, so a directory that exists is complete.
"""

import dataclasses
import json
import os
import shutil
import uuid
from typing import Any, Callable, Dict, Optional

import numpy as np
import sonnet as snt
import tensorflow as tf

from agents import networks
from offline import observations

SNAPSHOT_JSON = 'snapshot.json'
POLICY_DIR = 'policy'
CRITIC_DIR = 'critic'
FQE_CRITIC_DIR = 'fqe_critic'


class SnapshotError(ValueError):
  """A snapshot directory that is missing or incomplete."""


def spec_to_json(observation_spec) -> Any:
  """An observation spec nest as JSON: {'shape': [...], 'dtype': name} per
  leaf (per-step shapes), a dict of them for a pixel task's dict.

  Accepts dm_env Arrays (`TaskSpec.observation_spec()`), tf.TensorSpecs with
  a leading None batch axis, or an int O (a flat float32 [O] observation).
  """
  observation_spec = observations.flat_observation_spec(observation_spec)

  def leaf(spec):
    if isinstance(spec, tf.TensorSpec):  # [None, ...]: drop the batch axis.
      return {'shape': [int(d) for d in spec.shape.as_list()[1:]],
              'dtype': spec.dtype.name}
    return observations.spec_json(spec)
  return observations.spec_json(observation_spec, leaf)


def _is_leaf_json(value) -> bool:
  return isinstance(value, dict) and set(value) == {'shape', 'dtype'}


def spec_from_json(value) -> Any:
  """tf.TensorSpec [None, ...] nest of `spec_to_json`'s output."""
  def leaf(v, name):
    return tf.TensorSpec([None] + list(v['shape']), tf.as_dtype(v['dtype']),
                         name=name)
  if _is_leaf_json(value):
    return leaf(value, 'observation')
  return {k: leaf(v, k.replace('/', '_')) for k, v in sorted(value.items())}


def observation_spec_from_meta(meta: Dict[str, Any]) -> Any:
  """The policy's input spec from snapshot.json: `observation_spec` (every
  snapshot since pixel tasks), else the flat [None, observation_size] float32 of older snapshots
  (state tasks)."""
  if 'observation_spec' in meta:
    return spec_from_json(meta['observation_spec'])
  if 'observation_size' in meta:
    return tf.TensorSpec([None, int(meta['observation_size'])], tf.float32,
                         name='observation')
  raise SnapshotError('Snapshot meta has neither observation_spec nor '
                      'observation_size; pass one of them in meta.')


def _input_spec(observation_spec) -> Any:
  """[None, ...] TensorSpecs from an int O, a JSON spec or a spec nest."""
  if isinstance(observation_spec, (int, np.integer)):
    return tf.TensorSpec([None, int(observation_spec)], tf.float32,
                         name='observation')
  if isinstance(observation_spec, dict) and all(
      _is_leaf_json(v) for v in observation_spec.values()) or _is_leaf_json(
          observation_spec):
    return spec_from_json(observation_spec)
  from agents import encoders  # pylint: disable=g-import-not-at-top
  return encoders.observation_tensor_spec(observation_spec)


class _PolicyExport(tf.Module):
  """pi_e with a fixed signature, for tf.saved_model.save."""

  def __init__(self, policy: snt.Module, observation_spec):
    super().__init__(name='policy_export')
    self._policy = policy
    self.__call__ = tf.function(
        lambda observation: self._policy.pi_e(observation),
        input_signature=[_input_spec(observation_spec)])


class _CriticExport(tf.Module):
  """Mean Q (and logits, when distributional) with fixed signatures."""

  def __init__(self, critic_network: snt.Module, observation_spec,
               action_size: int):
    super().__init__(name='critic_export')
    self._critic = critic_network
    signature = [_input_spec(observation_spec),
                 tf.TensorSpec([None, action_size], tf.float32, name='action')]
    self.__call__ = tf.function(
        lambda o, a: networks.output_mean(self._critic(o, a)),
        input_signature=signature)
    if getattr(critic_network, 'distributional', True):
      self.logits = tf.function(lambda o, a: self._critic(o, a).logits,
                                input_signature=signature)


def is_complete(path: str) -> bool:
  """Whether `path` holds a complete snapshot (its json is written last)."""
  return os.path.isfile(os.path.join(path, SNAPSHOT_JSON))


def save_critic(path: str, critic_network: snt.Module, observation_spec,
                action_size: int) -> None:
  """Writes a critic SavedModel with the snapshot's critic signature.

  Args:
    path: the SavedModel directory.
    critic_network: the critic.
    observation_spec: an int O (flat float32 observations), the JSON of
      `spec_to_json`, or a spec nest (dm_env Arrays, tf.TensorSpecs).
    action_size: A.
  """
  tf.saved_model.save(
      _CriticExport(critic_network, observation_spec, action_size), path)


def save_snapshot(path: str, policy_network: snt.Module,
                  critic_network: snt.Module, meta: Dict[str, Any]) -> str:
  """Writes a snapshot atomically (temp directory, then rename).

  Args:
    path: the snapshot directory, e.g. WORKDIR/policies/<policy_id>.
    policy_network: a policy with `pi_e` (see agents.networks).
    critic_network: a critic (see agents.networks.Critic).
    meta: the snapshot.json fields; must hold action_size and
      observation_spec (`spec_to_json`) or, for flat observations,
      observation_size (then observation_spec is added).

  Returns:
    `path`.
  """
  if 'action_size' not in meta:
    raise ValueError("Snapshot meta lacks 'action_size'; pass it in meta.")
  if 'observation_spec' not in meta and 'observation_size' not in meta:
    raise ValueError("Snapshot meta lacks 'observation_spec' (or, for flat "
                     "observations, 'observation_size'); pass it in meta.")
  action_size = int(meta['action_size'])
  meta = dict(meta)
  if 'observation_spec' not in meta:
    meta['observation_spec'] = spec_to_json(int(meta['observation_size']))
  observation_spec = meta['observation_spec']
  if isinstance(critic_network, networks.Critic):
    meta.setdefault('critic_distributional', critic_network.distributional)
    meta.setdefault('critic_support',
                    dataclasses.asdict(critic_network.support))

  def write(tmp):
    tf.saved_model.save(_PolicyExport(policy_network, observation_spec),
                        os.path.join(tmp, POLICY_DIR))
    save_critic(os.path.join(tmp, CRITIC_DIR), critic_network,
                observation_spec, action_size)
  return write_atomically(path, write, meta)


def write_atomically(path: str, write: Callable[[str], None],
                     meta: Dict[str, Any]) -> str:
  """Makes snapshot directory `path` whole or not at all.

  `write(tmp)` fills a temporary sibling directory with the SavedModels,
  snapshot.json (`meta`) goes in last, and the directory is renamed into
  place, replacing an older or incomplete one.
  """
  parent = os.path.dirname(os.path.abspath(path))
  os.makedirs(parent, exist_ok=True)
  tmp = os.path.join(parent,
                     f'.tmp-{os.path.basename(path)}-{uuid.uuid4().hex[:8]}')
  try:
    write(tmp)
    with open(os.path.join(tmp, SNAPSHOT_JSON), 'w') as f:
      json.dump(meta, f, indent=2, sort_keys=True)
    if os.path.exists(path):  # An older, incomplete or replaced snapshot.
      shutil.rmtree(path)
    os.rename(tmp, path)
  finally:
    if os.path.exists(tmp):
      shutil.rmtree(tmp, ignore_errors=True)
  return path


@dataclasses.dataclass
class Snapshot:
  """A loaded snapshot.

  Attributes:
    policy_fn: numpy pi_e, observation [B, obs] -> action [B, A].
    critic_fn: numpy mean Q, (observation [B, obs], action [B, A]) -> [B];
      None for a policy trained elsewhere (`agents.external`), which brings
      no critic, so it has no ORL statistics.
    meta: the snapshot.json contents.
    policy_tf: the TF pi_e (callable inside tf.function graphs).
    critic_tf: the TF mean-Q callable.
    critic_logits_tf: the TF logits callable, None for a scalar critic.
    path: the snapshot directory.
  """
  policy_fn: Callable[[np.ndarray], np.ndarray]
  critic_fn: Optional[Callable[[np.ndarray, np.ndarray], np.ndarray]]
  meta: Dict[str, Any]
  policy_tf: Callable[[tf.Tensor], tf.Tensor]
  critic_tf: Optional[Callable[[tf.Tensor, tf.Tensor], tf.Tensor]]
  critic_logits_tf: Optional[Callable[[tf.Tensor, tf.Tensor], tf.Tensor]]
  path: str


class RestoredFunction:
  """One function of a loaded SavedModel, callable eagerly and inside graphs.

  The exported functions have one fixed input signature, so this calls their
  one concrete function: a new graph embeds it as it is, without re-tracing
  the restored polymorphic function. It keeps the loaded module, and with it
  the variables, alive.
  """

  def __init__(self, module, function, path: str):
    concrete = list(getattr(function, 'concrete_functions', ()))
    if len(concrete) != 1:
      raise SnapshotError(
          f'{path} holds {len(concrete)} traces of its function instead of '
          'one; save it with agents.snapshots.save_snapshot.')
    self._module = module
    self._function = concrete[0]
    self._signature = self._function.structured_input_signature[0]

  @property
  def input_signature(self):
    """The positional arguments' TensorSpecs (nests for a pixel task)."""
    return self._signature

  def __call__(self, *args) -> tf.Tensor:
    # Each argument may be a nest (a pixel task's observation dict); every
    # leaf becomes a tensor of its spec's dtype (uint8 images stay uint8).
    converted = [
        tf.nest.map_structure(
            lambda x, spec: tf.convert_to_tensor(np.asarray(x) if not
                                                 tf.is_tensor(x) else x,
                                                 spec.dtype), arg, spec_nest)
        for arg, spec_nest in zip(args, self._signature)]
    return self._function(*converted)


def load_critic(path: str):
  """(critic_tf, critic_logits_tf or None) of a critic SavedModel."""
  module = tf.saved_model.load(path)
  logits = getattr(module, 'logits', None)
  return (RestoredFunction(module, module.__call__, path),
          None if logits is None else RestoredFunction(module, logits, path))


def load_snapshot_meta(path: str) -> Dict[str, Any]:
  """A complete snapshot's snapshot.json, without loading its models."""
  with open(os.path.join(path, SNAPSHOT_JSON)) as f:
    return json.load(f)


def load_snapshot(path: str) -> Snapshot:
  """Loads a snapshot written by `save_snapshot`.

  Every consumer of a snapshot (FQE, the statistics, ground truth, ohs-fqe)
  calls pi_e and the critic through the `RestoredFunction`s returned here.

  Raises:
    SnapshotError: if `path` is not a complete snapshot directory.
  """
  if not is_complete(path):
    raise SnapshotError(
        f'{path} is not a complete policy snapshot (no {SNAPSHOT_JSON}); '
        'train its cell again or point to a directory under WORKDIR/policies.')
  meta = load_snapshot_meta(path)
  policy_dir = os.path.join(path, POLICY_DIR)
  policy_module = tf.saved_model.load(policy_dir)
  policy_tf = RestoredFunction(policy_module, policy_module.__call__,
                               policy_dir)

  def policy_fn(observation: np.ndarray) -> np.ndarray:
    return policy_tf(observation).numpy()

  critic_dir = os.path.join(path, CRITIC_DIR)
  if not os.path.isdir(critic_dir):  # a policy trained elsewhere
    return Snapshot(policy_fn=policy_fn, critic_fn=None, meta=meta,
                    policy_tf=policy_tf, critic_tf=None,
                    critic_logits_tf=None, path=path)
  critic_tf, critic_logits = load_critic(critic_dir)

  def critic_fn(observation: np.ndarray, action: np.ndarray) -> np.ndarray:
    return critic_tf(observation, action).numpy()

  return Snapshot(policy_fn=policy_fn, critic_fn=critic_fn, meta=meta,
                  policy_tf=policy_tf, critic_tf=critic_tf,
                  critic_logits_tf=critic_logits, path=path)
