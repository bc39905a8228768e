"""M environments of one task, stepped in lockstep for batched rollouts.

A slot is one environment behind a small interface: `action_size`,
`observation_example` (one step's network observation, to size the batch
buffers), `reset(seed) -> observation` and `step(action) -> (observation,
reward, last)`, each observation the task's network observation
(`offline.observations.network_observation`: a flat float32 vector for a state task,
a dict with uint8 images for a pixel task). The caller writes slot j's
observation into row j of its [M, ...] buffers and makes one batched policy
call per step for all M slots.

For a state task's own environment (`task_slots`) each slot steps the bare
dm_control environment, and the dataset's wrapping (single precision, actions
clipped and rescaled from [-1, 1]) is applied by hand: to the whole batch of
actions at once (`CanonicalActions`) and to each observation and reward in
the slot. That is bit-for-bit the wrapped environment without its per-step
Python cost. The M environments are deep copies of one built environment,
reseeded per episode, which is also bit-for-bit a freshly built one (tested
for every state task) and cheaper to make. Pixel tasks, whose cost is the
rendering, and any other dm_env environment (`factory_slots`) are made afresh
per episode by a factory; a pixel task's observations become its network
observation and any other environment's are flattened as
`offline.observations.flatten_observation` does.
"""

from collections import abc as collections_abc
import copy

import numpy as np
import tree

from offline import environments
from offline import observations
from offline import specs


class ControlSlot:
  """A bare dm_control environment, wrapped as the dataset's is, by hand.

  The acme wrappers' work is done on the whole batch (`CanonicalActions`) and
  in `reset`/`step` here (float32 observations and rewards), which is
  bit-for-bit what SinglePrecisionWrapper and CanonicalSpecWrapper(clip=True)
  compute, minus their per-step `tree.map_structure` calls.
  """

  def __init__(self, environment, keys, observation_size, action_size):
    self._environment = environment
    self._keys = keys
    self.observation_example = np.zeros((observation_size,), np.float32)
    self.action_size = action_size

  def reset(self, seed):
    # In place, so every reference to the task's RandomState sees it; the
    # same as the RandomState(seed) a freshly built environment starts with.
    self._environment.task.random.seed(seed)
    return self._flat(self._environment.reset().observation)

  def step(self, action):
    timestep = self._environment.step(action)
    return (self._flat(timestep.observation),
            float(np.float32(timestep.reward)), timestep.last())

  def _flat(self, observation):
    # Sorted keys, each raveled, cast to float32: flatten_observation's order.
    return np.concatenate([np.ravel(observation[k]) for k in self._keys]
                          ).astype(np.float32, copy=False)


class CanonicalActions:
  """CanonicalSpecWrapper(clip=True)'s action mapping, for a whole batch."""

  def __init__(self, action_spec):
    # The wrapper's own arithmetic, on the float32 spec it sees.
    self._scale = action_spec.maximum - action_spec.minimum
    self._offset = action_spec.minimum

  def __call__(self, actions):
    actions = np.clip(actions, -1.0, 1.0)
    actions = 0.5 * (actions + 1.0)
    actions *= self._scale
    actions += self._offset
    return actions


class EnvironmentSlot:
  """Any dm_env environment, made afresh for every episode by a factory."""

  def __init__(self, factory, first, to_network=None):
    """Args.

    Args:
      factory: seed -> environment.
      first: (seed, its environment), used by the slot that resets with it.
      to_network: environment observation -> network observation; default
        flattened as `offline.observations.flatten_observation` does.
    """
    self._factory = factory
    self._environment = None
    self._pending = first  # Used by whichever slot resets with that seed.
    self._to_network = to_network or _flatten
    self.observation_example = _zeros_like_spec(
        first[1].observation_spec(), self._to_network)
    self.action_size = int(np.prod(first[1].action_spec().shape))

  def reset(self, seed):
    self.close()
    if self._pending is not None and self._pending[0] == seed:
      self._environment = self._pending[1]
    else:
      self._environment = self._factory(seed)
    self._pending = None
    return self._to_network(self._environment.reset().observation)

  def close(self):
    """Frees the current environment (and its rendering contexts)."""
    if self._environment is not None:
      free_environment(self._environment)
      self._environment = None

  def step(self, action):
    timestep = self._environment.step(action)
    return (self._to_network(timestep.observation), float(timestep.reward),
            timestep.last())


def task_slots(task, first_seed, time_limit, num_slots):
  """Slots running the task's environment; the fast path when it is known.

  Args:
    task: an `offline.specs.TASKS` name.
    first_seed: seed of the environment built first (the first episode's).
    time_limit: episode length in seconds; None for the task's own.
    num_slots: M, how many environments.

  Returns:
    `(slots, to_env_actions)`: M slots and the callable mapping a batch of
    policy actions [M, A] in [-1, 1] to the environments' actions.

  Raises:
    offline.specs.UnknownTaskError: `task` is not a known task.
  """
  spec = specs.task_spec(task)  # Raises UnknownTaskError with the tasks.
  factory = lambda s: environments.make_environment(task, s, time_limit)
  environment = factory(first_seed)
  bare = None if spec.has_images else unwrap_dm_control(environment)
  if bare is None:  # Pixels, or make_environment changed: the general path.
    return factory_slots(
        factory, num_slots, (first_seed, environment),
        to_network=lambda o: observations.network_observation(o, spec))
  control_env, action_spec = bare
  observation_spec = control_env.observation_spec()
  keys = sorted(observation_spec)
  observation_size = _observation_size(observation_spec)
  action_size = int(np.prod(action_spec.shape))
  # Copies are made before any reset, so each starts as a built one does.
  copies = [control_env] + [
      copy.deepcopy(control_env) for _ in range(num_slots - 1)]
  slots = [ControlSlot(e, keys, observation_size, action_size)
           for e in copies]
  return slots, CanonicalActions(action_spec)


def factory_slots(factory, num_slots, first, to_network=None):
  """Slots making a fresh environment per episode; `first` is already made.

  Args:
    factory: seed -> dm_env.Environment.
    num_slots: M, how many slots.
    first: `(seed, environment)` already made by `factory`; the slot that
      resets with that seed uses it.
    to_network: environment observation -> network observation; default
      flat float32 (`offline.observations.flatten_observation`).

  Returns:
    `(slots, to_env_actions)`, the actions passed through unchanged.
  """
  slots = [EnvironmentSlot(factory, first, to_network)
           for _ in range(num_slots)]
  return slots, lambda actions: actions


def unwrap_dm_control(environment):
  """(bare control.Environment, float32 action spec) or None if not ours.

  Only the exact chain `make_environment` builds qualifies:
  CanonicalSpecWrapper(clip=True) around SinglePrecisionWrapper around a
  dm_control suite environment whose task draws from `task.random`.
  """
  # pylint: disable=g-import-not-at-top
  from acme import wrappers
  from dm_control.rl import control
  # pylint: enable=g-import-not-at-top
  if type(environment) is not wrappers.CanonicalSpecWrapper:
    return None
  if getattr(environment, '_clip', None) is not True:
    return None
  single = environment.environment
  if type(single) is not wrappers.SinglePrecisionWrapper:
    return None
  bare = single.environment
  if type(bare) is not control.Environment:
    return None
  if not isinstance(getattr(bare.task, 'random', None),
                    np.random.RandomState):
    return None
  if not isinstance(bare.observation_spec(), collections_abc.Mapping):
    return None
  return bare, single.action_spec()


def free_environment(environment) -> None:
  """Closes a dm_env environment and frees its MuJoCo rendering contexts.

  A context left to the interpreter's exit is freed by dm_control's atexit
  hook after EGL has gone, which prints an EGL_BAD_ACCESS traceback into the
  user's terminal; freeing it here, while everything is alive, does not.
  """
  physics = getattr(environment, 'physics', None)
  environment.close()
  if physics is not None and getattr(physics, '_contexts', None):
    with physics._contexts_lock:  # pylint: disable=protected-access
      physics._free_rendering_contexts()  # pylint: disable=protected-access


def close_slots(slots) -> None:
  """Frees every slot's environment (slots without `close` keep theirs)."""
  for slot in slots:
    close = getattr(slot, 'close', None)
    if close is not None:
      close()


def new_buffers(example, num_slots):
  """Zeros [M, ...] for each leaf of one step's network observation."""
  return tree.map_structure(
      lambda x: np.zeros((num_slots,) + np.shape(x), np.asarray(x).dtype),
      example)


def write_row(buffers, row, observation):
  """Writes one step's network observation into row `row` of the buffers."""
  def write(buffer, value):
    buffer[row] = value
  tree.map_structure(write, buffers, observation)


def _zeros_like_spec(observation_spec, to_network):
  """One step's network observation of zeros, from an environment's spec."""
  zeros = tree.map_structure(lambda s: np.zeros(s.shape, s.dtype),
                             observation_spec)
  return to_network(zeros)


def _observation_size(observation_spec) -> int:
  if isinstance(observation_spec, collections_abc.Mapping):
    return int(sum(np.prod(s.shape) for s in observation_spec.values()))
  return int(np.prod(observation_spec.shape))


def _flatten(observation) -> np.ndarray:
  if isinstance(observation, collections_abc.Mapping):
    return observations.flatten_observation(observation)
  return np.asarray(observation, np.float32).reshape(-1)
