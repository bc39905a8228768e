"""M environments of one task, stepped in lockstep for batched rollouts.

A slot is one environment behind a small interface: `observation_size`,
`action_size`, `reset(seed, observation_row)` and `step(action,
observation_row) -> (reward, last)`, both writing the flat float32
observation into a row of the caller's [M, obs] buffer, so the caller makes
one batched policy call per step for all M slots.

For the task's own environment (`task_slots`) each slot steps the bare
dm_control environment, and the dataset's wrapping (single precision, actions
clipped and rescaled from [-1, 1]) is applied by hand: to the whole batch of
actions at once (`CanonicalActions`) and to each observation and reward in
the slot. That is bit-for-bit the wrapped environment without its per-step
Python cost. The M environments are deep copies of one built environment,
reseeded per episode, which is also bit-for-bit a freshly built one (tested
for every task) and cheaper to make. Any other dm_env environment
(`factory_slots`) is made afresh per episode by a factory and flattened as
`offline.specs.flatten_observation` does.
"""

from collections import abc as collections_abc
import copy

import numpy as np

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
    self.observation_size = observation_size
    self.action_size = action_size

  def reset(self, seed, observation_row):
    # In place, so every reference to the task's RandomState sees it; the
    # same as the RandomState(seed) a freshly built environment starts with.
    self._environment.task.random.seed(seed)
    self._write(self._environment.reset().observation, observation_row)

  def step(self, action, observation_row):
    timestep = self._environment.step(action)
    self._write(timestep.observation, observation_row)
    return float(np.float32(timestep.reward)), timestep.last()

  def _write(self, observation, row):
    # Sorted keys, each raveled, cast to float32: flatten_observation's order.
    row[:] = np.concatenate([np.ravel(observation[k]) for k in self._keys])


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

  def __init__(self, factory, first):
    """Args: factory: seed -> environment; first: (seed, its environment)."""
    self._factory = factory
    self._environment = None
    self._pending = first  # Used by whichever slot resets with that seed.
    self.observation_size = _observation_size(first[1].observation_spec())
    self.action_size = int(np.prod(first[1].action_spec().shape))

  def reset(self, seed, observation_row):
    if self._pending is not None and self._pending[0] == seed:
      self._environment = self._pending[1]
    else:
      self._environment = self._factory(seed)
    self._pending = None
    observation_row[:] = _flatten(self._environment.reset().observation)

  def step(self, action, observation_row):
    timestep = self._environment.step(action)
    observation_row[:] = _flatten(timestep.observation)
    return float(timestep.reward), timestep.last()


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
  specs.task_spec(task)  # Raises UnknownTaskError with the known tasks.
  factory = lambda s: specs.make_environment(task, s, time_limit)
  environment = factory(first_seed)
  bare = unwrap_dm_control(environment)
  if bare is None:  # make_environment changed: take the general path.
    return factory_slots(factory, num_slots, (first_seed, environment))
  control_env, action_spec = bare
  observation_spec = control_env.observation_spec()
  keys = sorted(observation_spec)
  observation_size = _observation_size(observation_spec)
  action_size = int(np.prod(action_spec.shape))
  # Copies are made before any reset, so each starts as a built one does.
  environments = [control_env] + [
      copy.deepcopy(control_env) for _ in range(num_slots - 1)]
  slots = [ControlSlot(e, keys, observation_size, action_size)
           for e in environments]
  return slots, CanonicalActions(action_spec)


def factory_slots(factory, num_slots, first):
  """Slots making a fresh environment per episode; `first` is already made.

  Args:
    factory: seed -> dm_env.Environment.
    num_slots: M, how many slots.
    first: `(seed, environment)` already made by `factory`; the slot that
      resets with that seed uses it.

  Returns:
    `(slots, to_env_actions)`, the actions passed through unchanged.
  """
  slots = [EnvironmentSlot(factory, first) for _ in range(num_slots)]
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


def _observation_size(observation_spec) -> int:
  if isinstance(observation_spec, collections_abc.Mapping):
    return int(sum(np.prod(s.shape) for s in observation_spec.values()))
  return int(np.prod(observation_spec.shape))


def _flatten(observation) -> np.ndarray:
  if isinstance(observation, collections_abc.Mapping):
    return specs.flatten_observation(observation)
  return np.asarray(observation, np.float32).reshape(-1)
