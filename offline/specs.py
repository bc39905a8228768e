"""The nine DM Control Suite tasks of RL Unplugged: specs and their environments.

One table holds what the dataset format and the environment must agree on: the
observation keys and shapes, and the action size. Observations are flattened in
sorted key order (the order of `tree.flatten` and `acme.tf.utils.batch_concat`), so a
flattened dataset observation and a flattened environment observation line up.
"""

import dataclasses
from typing import Dict, Mapping, Optional, Tuple

import numpy as np


# The fields of a transition, in the order of acme.types.Transition (extras
# aside): what the dataset, the Reverb tables, the learners and FQE exchange.
TRANSITION_FIELDS = ('observation', 'action', 'reward', 'discount',
                     'next_observation')

# Environment seeds: dataset generation uses seeds below DATASET_SEED_LIMIT and
# ground truth seeds from GROUND_TRUTH_SEED_BASE up, so they never meet.
DATASET_SEED_LIMIT = 1_000_000
GROUND_TRUTH_SEED_BASE = 1_000_000_000
# Online episodes of active selection (`ohs-select`): step i uses
# ONLINE_SEED_BASE + i, apart from the ground truth's first billion seeds.
ONLINE_SEED_BASE = 2_000_000_000


class UnknownTaskError(ValueError):
  """A task name outside the table."""


@dataclasses.dataclass(frozen=True)
class TaskSpec:
  """What a task's data and environment look like.

  Attributes:
    name: the RL Unplugged task name, for example 'cartpole_swingup'.
    domain: dm_control suite domain.
    task: dm_control suite task.
    observation_shapes: observation key (without the 'observation/' prefix) to
      per-step shape.
    action_size: number of action dimensions, each in [-1, 1].
    reward_range: (min, max) reward per step (dm_control rewards lie in [0, 1]).
  """
  name: str
  domain: str
  task: str
  observation_shapes: Mapping[str, Tuple[int, ...]]
  action_size: int
  reward_range: Tuple[float, float] = (0.0, 1.0)

  @property
  def observation_keys(self) -> Tuple[str, ...]:
    """Keys in flattening order (sorted, as `tree.flatten` orders dicts)."""
    return tuple(sorted(self.observation_shapes))

  @property
  def observation_size(self) -> int:
    return int(sum(np.prod(s) for s in self.observation_shapes.values()))


def _spec(name, domain, task, obs, action_size) -> TaskSpec:
  return TaskSpec(name=name, domain=domain, task=task,
                  observation_shapes=dict(obs), action_size=action_size)


_MANIPULATOR_OBS = dict(arm_pos=(16,), arm_vel=(8,), touch=(5,), hand_pos=(4,),
                        object_pos=(4,), object_vel=(3,), target_pos=(4,))
_WALKER_OBS = dict(orientations=(14,), velocity=(9,), height=(1,))

TASKS: Dict[str, TaskSpec] = {
    s.name: s for s in [
        _spec('cartpole_swingup', 'cartpole', 'swingup',
              dict(position=(3,), velocity=(2,)), 1),
        _spec('cheetah_run', 'cheetah', 'run',
              dict(position=(8,), velocity=(9,)), 6),
        _spec('finger_turn_hard', 'finger', 'turn_hard',
              dict(position=(4,), velocity=(3,), touch=(2,),
                   target_position=(2,), dist_to_target=(1,)), 2),
        _spec('walker_walk', 'walker', 'walk', _WALKER_OBS, 6),
        _spec('walker_stand', 'walker', 'stand', _WALKER_OBS, 6),
        _spec('fish_swim', 'fish', 'swim',
              dict(target=(3,), velocity=(13,), upright=(1,),
                   joint_angles=(7,)), 5),
        _spec('humanoid_run', 'humanoid', 'run',
              dict(velocity=(27,), com_velocity=(3,), torso_vertical=(3,),
                   extremities=(12,), head_height=(1,), joint_angles=(21,)),
              21),
        _spec('manipulator_insert_ball', 'manipulator', 'insert_ball',
              _MANIPULATOR_OBS, 5),
        _spec('manipulator_insert_peg', 'manipulator', 'insert_peg',
              _MANIPULATOR_OBS, 5),
    ]
}


def task_spec(name: str) -> TaskSpec:
  """Returns the spec of a task, or raises with the list of known tasks."""
  try:
    return TASKS[name]
  except KeyError:
    raise UnknownTaskError(
        f'Unknown task {name!r}; known tasks are: {", ".join(sorted(TASKS))}.'
    ) from None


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


def make_environment(task: str,
                     seed: Optional[int] = None,
                     time_limit: Optional[float] = None):
  """The task's environment, wrapped exactly as RL Unplugged's data was made.

  suite.load, then single precision, then every action dimension rescaled to
  [-1, 1] (acme's CanonicalSpecWrapper with clipping).

  Args:
    task: RL Unplugged task name.
    seed: the environment's random seed (initial states); None for random.
    time_limit: episode length in seconds; None for the task's own (1000 steps
      for every task in the table).

  Returns:
    A dm_env.Environment.
  """
  # Imported here: dm_control and acme are heavy and the table above is not.
  from acme import wrappers  # pylint: disable=g-import-not-at-top
  from dm_control import suite  # pylint: disable=g-import-not-at-top

  spec = task_spec(task)
  task_kwargs = {'random': seed}
  if time_limit is not None:
    task_kwargs['time_limit'] = time_limit
  env = suite.load(spec.domain, spec.task, task_kwargs=task_kwargs)
  env = wrappers.SinglePrecisionWrapper(env)
  env = wrappers.CanonicalSpecWrapper(env, clip=True)
  return env

