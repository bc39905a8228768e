"""The tasks: their specs and their network observations.

One table holds what the dataset format and the environment must agree on: the
observation keys and shapes, which of them are uint8 camera images, and the
action size. The nine DM Control Suite state tasks of RL Unplugged come first;
the pixel tasks follow.

What networks see, the *network observation*, is decided by this table:

- a state task (no image keys): one flat float32 vector per step, the keys
  flattened in sorted order (the order of `tree.flatten` and
  `acme.tf.utils.batch_concat`), so a flattened dataset observation and a
  flattened environment observation line up;
- a pixel task: a dict with `observations.STATE_KEY` -> the flat float32 vector of its
  non-image keys (absent when it has none) and, for each image key, its uint8
  [H, W, C] frames unchanged (scaled to float inside the networks' graph,
  `agents.encoders`).

`TaskSpec.observation_spec()` describes that nest;
`offline.observations.network_observation` builds it from an environment's
or a dataset's observation dict. The environments themselves are built by
`offline.environments`.
"""

import dataclasses
import functools
from typing import Any, Dict, Mapping, Optional, Tuple

import numpy as np

from offline import observations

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
    image_keys: the keys of `observation_shapes` that hold uint8 [H, W, C]
      camera images (stored as bytes in RL Unplugged shards); () for a state
      task.
    family: which environment builder `make_environment` uses: 'suite'
      (dm_control.suite state), 'suite_pixels' (a suite task rendered),
      'locomotion' (dm_control.locomotion) or 'manipulation'
      (dm_control.manipulation).
    rlu_path: the shard directory under an RL Unplugged root
      (`dm_control_suite/<name>` for the suite).
  """
  name: str
  domain: str
  task: str
  observation_shapes: Mapping[str, Tuple[int, ...]]
  action_size: int
  reward_range: Tuple[float, float] = (0.0, 1.0)
  image_keys: Tuple[str, ...] = ()
  family: str = 'suite'
  rlu_path: Optional[str] = None

  @property
  def observation_keys(self) -> Tuple[str, ...]:
    """Keys in flattening order (sorted, as `tree.flatten` orders dicts)."""
    return tuple(sorted(self.observation_shapes))

  @property
  def has_images(self) -> bool:
    return bool(self.image_keys)

  @property
  def state_keys(self) -> Tuple[str, ...]:
    """The non-image keys, sorted: the parts of the flat state vector."""
    return tuple(k for k in self.observation_keys if k not in self.image_keys)

  @property
  def state_size(self) -> int:
    """Size of the flat float32 vector of the non-image keys."""
    return int(sum(np.prod(self.observation_shapes[k])
                   for k in self.state_keys))

  @property
  def observation_size(self) -> int:
    """Size of a state task's flat observation; pixel tasks have none."""
    if self.has_images:
      raise ValueError(
          f'Task {self.name!r} has image observations {list(self.image_keys)}, '
          'so it has no flat observation size; use observation_spec().')
    return self.state_size

  @property
  def shard_directory(self) -> str:
    """Where the task's shards sit under an RL Unplugged root."""
    return self.rlu_path or f'dm_control_suite/{self.name}'

  def observation_spec(self) -> Any:
    """The network observation's spec: a dm_env Array or a dict of them."""
    from dm_env import specs as dm_specs  # pylint: disable=g-import-not-at-top
    state = dm_specs.Array((self.state_size,), np.float32,
                           observations.STATE_KEY)
    if not self.has_images:
      return observations.flat_observation_spec(self.state_size)
    spec = {k: dm_specs.Array(tuple(self.observation_shapes[k]), np.uint8, k)
            for k in self.image_keys}
    if self.state_keys:
      spec[observations.STATE_KEY] = state
    return spec


def _spec(name, domain, task, obs, action_size) -> TaskSpec:
  return TaskSpec(name=name, domain=domain, task=task,
                  observation_shapes=dict(obs), action_size=action_size)


_MANIPULATOR_OBS = dict(arm_pos=(16,), arm_vel=(8,), touch=(5,), hand_pos=(4,),
                        object_pos=(4,), object_vel=(3,), target_pos=(4,))
_WALKER_OBS = dict(orientations=(14,), velocity=(9,), height=(1,))

STATE_TASKS: Dict[str, TaskSpec] = {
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


def _pixel_spec(name, domain, task, family, obs, image_keys, action_size,
                rlu_path=None) -> TaskSpec:
  return TaskSpec(name=name, domain=domain, task=task,
                  observation_shapes=dict(obs), action_size=action_size,
                  image_keys=tuple(sorted(image_keys)), family=family,
                  rlu_path=rlu_path)


# The DM Locomotion CMU humanoid's observations as RL Unplugged stores them
# (../shared/reference/rl_unplugged_format.md): eight proprioceptive keys and
# the 64x64 egocentric camera.
_HUMANOID_OBS = {
    'walker/joints_vel': (56,), 'walker/sensors_velocimeter': (3,),
    'walker/sensors_gyro': (3,), 'walker/joints_pos': (56,),
    'walker/world_zaxis': (3,), 'walker/body_height': (1,),
    'walker/sensors_accelerometer': (3,), 'walker/end_effectors_pos': (12,),
    'walker/egocentric_camera': (64, 64, 3),
}

# The Jaco arm's observations in a dm_control.manipulation vision task (the
# paper's Jaco data is not public): the arm's and hand's proprioception, the
# task's 64x64 front camera ('front_close') and a 64x64 camera inside the hand
# ('in_hand', added here, looking from between the fingers along them).
_JACO_OBS = {
    'jaco_arm/joints_pos': (6, 2), 'jaco_arm/joints_torque': (6,),
    'jaco_arm/joints_vel': (6,), 'jaco_arm/jaco_hand/joints_pos': (3,),
    'jaco_arm/jaco_hand/joints_vel': (3,),
    'jaco_arm/jaco_hand/pinch_site_pos': (3,),
    'jaco_arm/jaco_hand/pinch_site_rmat': (9,),
    'front_close': (64, 64, 3), 'in_hand': (64, 64, 3),
}

PIXEL_TASKS: Dict[str, TaskSpec] = {
    s.name: s for s in [
        # The CPU-sized pixel task: cartpole swing-up seen only through one
        # 64x64 frame of its fixed camera per step.
        _pixel_spec('cartpole_swingup_pixels', 'cartpole', 'swingup',
                    'suite_pixels', {'pixels': (64, 64, 3)}, ['pixels'], 1),
        _pixel_spec('humanoid_corridor', 'cmu_humanoid', 'corridor',
                    'locomotion', _HUMANOID_OBS,
                    ['walker/egocentric_camera'], 56,
                    'dm_locomotion/humanoid_corridor/seq2'),
        _pixel_spec('humanoid_gaps', 'cmu_humanoid', 'gaps',
                    'locomotion', _HUMANOID_OBS,
                    ['walker/egocentric_camera'], 56,
                    'dm_locomotion/humanoid_gaps/seq2'),
        # Stands in for the paper's Jaco manipulation data (not public):
        # dm_control.manipulation's lift_brick_vision (lift a duplo brick
        # with the Jaco arm and three-finger hand), cameras at 64x64 and an
        # in-hand camera added; 9 actions (6 arm joints, 3 fingers).
        _pixel_spec('jaco_lift_brick', 'jaco', 'lift_brick_vision',
                    'manipulation', _JACO_OBS, ['front_close', 'in_hand'], 9,
                    'dm_manipulation/jaco_lift_brick'),
    ]
}
# Every task: the state tasks, then the pixel tasks.
TASKS: Dict[str, TaskSpec] = {**STATE_TASKS, **PIXEL_TASKS}


def suite_task_names() -> Tuple[str, ...]:
  """Every dm_control suite task as a name, `domain_task`, sorted."""
  from dm_control import suite  # pylint: disable=g-import-not-at-top
  return tuple(sorted(f'{d}_{t}' for d, t in suite.ALL_TASKS))


@functools.lru_cache(maxsize=None)
def suite_task_spec(name: str) -> Optional[TaskSpec]:
  """The spec of suite task `domain_task`, read off its environment.

  What the catalogue writes by hand for its tasks (observation keys and
  per-step shapes, action size) comes from the environment itself; scalar
  observations are stored as one value per step, shape (1,), as RL
  Unplugged stores them. Suite rewards lie in [0, 1]. None when `name` is
  no suite task.
  """
  from dm_control import suite  # pylint: disable=g-import-not-at-top
  for domain, task in suite.ALL_TASKS:
    if f'{domain}_{task}' == name:
      env = suite.load(domain, task)
      shapes = {k: tuple(int(n) for n in v.shape) or (1,)
                for k, v in env.observation_spec().items()}
      action_size = int(np.prod(env.action_spec().shape))
      env.close()
      return TaskSpec(name=name, domain=domain, task=task,
                      observation_shapes=shapes, action_size=action_size)
  return None


def task_spec(name: str) -> TaskSpec:
  """The spec of a task of the catalogue or of any dm_control suite task.

  The catalogue (`TASKS`) holds the RL Unplugged tasks and the pixel tasks;
  any other `domain_task` of `dm_control.suite.ALL_TASKS` is read off its
  environment (`suite_task_spec`).

  Raises:
    UnknownTaskError: neither; the sentence says how to list the names.
  """
  if name in TASKS:
    return TASKS[name]
  spec = suite_task_spec(name) if isinstance(name, str) else None
  if spec is None:
    raise UnknownTaskError(
        f'Unknown task {name!r}; give a task of the catalogue ('
        f'{", ".join(sorted(TASKS))}) or any dm_control suite task as '
        'domain_task; ohs-dataset-info --list_tasks lists them all.')
  return spec


def all_task_names() -> Tuple[str, ...]:
  """The catalogue's tasks and every suite task, sorted, without repeats."""
  return tuple(sorted(set(TASKS) | set(suite_task_names())))
