"""The tasks: their specs, their network observations and their environments.

One table holds what the dataset format and the environment must agree on: the
observation keys and shapes, which of them are uint8 camera images, and the
action size. The nine DM Control Suite state tasks of RL Unplugged come first;
the pixel tasks follow.

What networks see, the *network observation*, is decided here and only here:

- a state task (no image keys): one flat float32 vector per step, the keys
  flattened in sorted order (the order of `tree.flatten` and
  `acme.tf.utils.batch_concat`), so a flattened dataset observation and a
  flattened environment observation line up;
- a pixel task: a dict with `STATE_KEY` -> the flat float32 vector of its
  non-image keys (absent when it has none) and, for each image key, its uint8
  [H, W, C] frames unchanged (scaled to float inside the networks' graph,
  `agents.encoders`).

`TaskSpec.observation_spec()` describes that nest and `network_observation`
builds it from an environment's or a dataset's observation dict.
"""

# Imported before any exit hook of ours: its own hook then runs after ours
# (threading runs them last-in first-out; `free_rendering_at_exit`).
import concurrent.futures.thread  # pylint: disable=unused-import
import dataclasses
import functools
import threading
from typing import Any, Dict, Mapping, Optional, Tuple
import weakref

import numpy as np

# The key of the flat proprioceptive vector in a pixel task's network
# observation.
STATE_KEY = 'state'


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
    state = dm_specs.Array((self.state_size,), np.float32, STATE_KEY)
    if not self.has_images:
      return dm_specs.Array((self.state_size,), np.float32, 'observation')
    spec = {k: dm_specs.Array(tuple(self.observation_shapes[k]), np.uint8, k)
            for k in self.image_keys}
    if self.state_keys:
      spec[STATE_KEY] = state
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
                        spec: TaskSpec,
                        batch_dims: int = 0) -> Any:
  """An environment's or a dataset's observation dict as networks see it.

  Args:
    observation: key (without the 'observation/' prefix) to array of shape
      batch_shape + step_shape; keys outside the spec are ignored.
    spec: the task's spec.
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


def make_environment(task: str,
                     seed: Optional[int] = None,
                     time_limit: Optional[float] = None):
  """The task's environment, wrapped exactly as RL Unplugged's data was made.

  suite.load, then single precision, then every action dimension rescaled to
  [-1, 1] (acme's CanonicalSpecWrapper with clipping). The DM Locomotion
  humanoid tasks are built as RL Unplugged built them
  (`_locomotion_environment`), the Jaco task from dm_control.manipulation
  (`_manipulation_environment`); both keep only the spec's observation keys
  (uint8 camera frames, float32 the rest). Pixel tasks render with OpenGL
  (MUJOCO_GL=egl or osmesa).

  Args:
    task: RL Unplugged task name.
    seed: the environment's random seed (initial states); None for random.
    time_limit: episode length in seconds; None for the task's own (1000 steps
      for the suite tasks, 30 s = 1000 steps for the humanoid, 10 s = 250
      steps for Jaco).

  Returns:
    A dm_env.Environment.
  """
  # Imported here: dm_control and acme are heavy and the table above is not.
  from acme import wrappers  # pylint: disable=g-import-not-at-top
  from dm_control import suite  # pylint: disable=g-import-not-at-top

  spec = task_spec(task)
  if spec.family in ('locomotion', 'manipulation'):
    env = (_locomotion_environment if spec.family == 'locomotion' else
           _manipulation_environment)(spec, seed, time_limit)
    # RL Unplugged's order: actions to [-1, 1] (clipped), single precision,
    # then only the spec's keys.
    free_rendering_at_exit(env)
    env = wrappers.CanonicalSpecWrapper(env, clip=True)
    env = wrappers.SinglePrecisionWrapper(env)
    return _KeepKeys(env, spec.observation_shapes)
  if spec.family not in ('suite', 'suite_pixels'):
    raise NotImplementedError(
        f'Task {task!r} ({spec.family}) has no environment builder.')
  task_kwargs = {'random': seed}
  if time_limit is not None:
    task_kwargs['time_limit'] = time_limit
  env = suite.load(spec.domain, spec.task, task_kwargs=task_kwargs)
  if spec.family == 'suite_pixels':
    free_rendering_at_exit(env)
    env = _render_suite(env, spec)
  env = wrappers.SinglePrecisionWrapper(env)
  env = wrappers.CanonicalSpecWrapper(env, clip=True)
  return env


def _render_suite(env, spec: TaskSpec):
  """A suite environment seen only through its camera: {'pixels': uint8}.

  dm_control's pixels wrapper renders camera 0 (cartpole's fixed camera)
  after every reset and step; needs an OpenGL backend (MUJOCO_GL=egl or
  osmesa).
  """
  from dm_control.suite.wrappers import pixels  # pylint: disable=g-import-not-at-top
  (key,) = spec.image_keys
  height, width, _ = spec.observation_shapes[key]
  return pixels.Wrapper(env, pixels_only=True, observation_key=key,
                        render_kwargs=dict(height=height, width=width,
                                           camera_id=0))


_RENDERING = {'owners': None, 'hooked': False}


def free_rendering_at_exit(owner) -> None:
  """Frees the rendering contexts of `owner`'s physics before exit, not after.

  dm_control frees a live OpenGL context in an `atexit` handler, which runs
  after `threading` has shut its thread-pool executors down: with an
  offloading render executor (OSMesa, GLFW) that printed `RuntimeError:
  cannot schedule new futures after shutdown` into users' terminals at every
  exit. A hook registered with `threading._register_atexit` runs before that
  shutdown and frees them first. (EGL, the default here, renders on the
  calling thread and never hit it.)

  Args:
    owner: a dm_control environment (its physics at exit is freed; composer
      recompiles its physics on reset, so the environment is tracked, not
      one physics) or a `Physics`.
  """
  if _RENDERING['owners'] is None:
    _RENDERING['owners'] = weakref.WeakSet()
  _RENDERING['owners'].add(owner)
  if _RENDERING['hooked']:
    return
  register = getattr(threading, '_register_atexit', None)
  if register is None:  # Python < 3.9: nothing to do before shutdown.
    return
  register(_free_rendering)  # after concurrent.futures' hook (top of file)
  _RENDERING['hooked'] = True


def _free_rendering() -> None:
  for owner in list(_RENDERING['owners'] or ()):
    physics = getattr(owner, '_physics', owner)
    try:
      physics.free()
    except Exception:  # pylint: disable=broad-except
      pass  # Exiting (or freed already): nothing more to do about it.


def _locomotion_environment(spec: TaskSpec, seed: Optional[int],
                            time_limit: Optional[float]):
  """DM Locomotion's humanoid corridor or gaps, as RL Unplugged made them.

  CMUHumanoidPositionControlled with its egocentric camera enabled (64x64),
  RunThroughCorridor (spawn rotation 1.57, physics 5 ms, control 30 ms) on an
  EmptyCorridor (width 10, length 100) or a GapsCorridor (platforms
  U(0.3, 2.5), gaps U(0.75, 1.25), spawn at (2, 0, 0)); composer.Environment
  with time limit 30 s and singleton buffer dims stripped.
  """
  # pylint: disable=g-import-not-at-top
  from dm_control import composer
  from dm_control.composer.variation import distributions
  from dm_control.locomotion.arenas import corridors as corridor_arenas
  from dm_control.locomotion.tasks import corridors as corridor_tasks
  from dm_control.locomotion.walkers import cmu_humanoid
  # pylint: enable=g-import-not-at-top
  walker = cmu_humanoid.CMUHumanoidPositionControlled(
      name='walker',
      observable_options={'egocentric_camera': dict(enabled=True)})
  if spec.task == 'corridor':
    arena = corridor_arenas.EmptyCorridor(corridor_width=10,
                                          corridor_length=100)
    spawn = (0, 0, 0)
  elif spec.task == 'gaps':
    arena = corridor_arenas.GapsCorridor(
        platform_length=distributions.Uniform(0.3, 2.5),
        gap_length=distributions.Uniform(0.75, 1.25),
        corridor_width=10, corridor_length=100)
    spawn = (2, 0, 0)
  else:
    raise NotImplementedError(f'No DM Locomotion builder for {spec.name!r}.')
  task = corridor_tasks.RunThroughCorridor(
      walker=walker, arena=arena, walker_spawn_position=spawn,
      walker_spawn_rotation=1.57, physics_timestep=0.005,
      control_timestep=0.03)
  return composer.Environment(
      task=task, time_limit=30. if time_limit is None else time_limit,
      random_state=seed, strip_singleton_obs_buffer_dim=True)


def _manipulation_environment(spec: TaskSpec, seed: Optional[int],
                              time_limit: Optional[float]):
  """dm_control.manipulation's lift_brick_vision with 64x64 cameras.

  The task's own front camera ('front_close') at 64x64 instead of 84x84,
  plus an 'in_hand' camera fixed to the Jaco hand 10 cm from its base along
  the fingers, looking along them (fovy 90); time limit 10 s as
  `manipulation.load`.
  """
  # pylint: disable=g-import-not-at-top
  from dm_control import composer
  from dm_control.composer.observation import observable
  from dm_control.manipulation import lift
  from dm_control.manipulation.shared import observations
  # pylint: enable=g-import-not-at-top
  if spec.task != 'lift_brick_vision':
    raise NotImplementedError(f'No manipulation builder for {spec.name!r}.')
  height, width, _ = spec.observation_shapes['in_hand']
  settings = observations.VISION._replace(
      camera=observations.VISION.camera._replace(height=height, width=width))
  task = lift._lift(settings, 'duplo')  # pylint: disable=protected-access
  hand = task.hand.mjcf_model.find('body', 'hand')
  camera = hand.add('camera', name='in_hand', pos=(0, 0, -0.1),
                    xyaxes=(1, 0, 0, 0, 1, 0), fovy=90)
  in_hand = observable.MJCFCamera(camera, height=height, width=width)
  in_hand.enabled = True
  task.task_observables['in_hand'] = in_hand
  return composer.Environment(
      task, time_limit=10. if time_limit is None else time_limit,
      random_state=seed, strip_singleton_obs_buffer_dim=True)


def _keep_keys_wrapper():
  """The class of `_KeepKeys` (dm_env imported only when needed)."""
  import dm_env  # pylint: disable=g-import-not-at-top
  from acme.wrappers import base  # pylint: disable=g-import-not-at-top

  class KeepKeys(base.EnvironmentWrapper):
    """Keeps only the spec's observation keys (sorted), in the spec's shapes.

    A scalar such as the humanoid's body height becomes shape (1,), as RL
    Unplugged stores it; sizes must agree.
    """

    def __init__(self, environment, shapes):
      super().__init__(environment)
      self._shapes = {k: tuple(shapes[k]) for k in sorted(shapes)}
      full = environment.observation_spec()
      missing = [k for k in self._shapes if k not in full]
      if missing:
        raise ValueError(f'The environment has no observations {missing}; '
                         f'it has {sorted(full)}.')
      self._spec = {}
      for k, shape in self._shapes.items():
        if int(np.prod(full[k].shape)) != int(np.prod(shape)):
          raise ValueError(f'Observation {k!r} has shape {full[k].shape}, '
                           f'the task spec {shape}.')
        self._spec[k] = full[k].replace(shape=shape)

    def _filter(self, timestep: dm_env.TimeStep) -> dm_env.TimeStep:
      return timestep._replace(observation={
          k: np.reshape(timestep.observation[k], shape)
          for k, shape in self._shapes.items()})

    def reset(self):
      return self._filter(self._environment.reset())

    def step(self, action):
      return self._filter(self._environment.step(action))

    def observation_spec(self):
      return self._spec

  return KeepKeys


def _KeepKeys(environment, keys):  # pylint: disable=invalid-name
  return _keep_keys_wrapper()(environment, keys)
