"""The tasks' environments, built as RL Unplugged built its data's.

`make_environment(task, seed, time_limit)` is the one constructor every
environment of the system goes through (dataset generation, ground truth,
active selection, the model's checks): DM Control Suite tasks from
`suite.load`, the DM Locomotion humanoid and the Jaco task from their
composer builders, each wrapped to single precision with actions in [-1, 1],
and only the task spec's observation keys kept (`offline.specs`). Pixel tasks
render with OpenGL; `free_rendering_at_exit` frees their contexts before the
interpreter's own shutdown.
"""

# Imported before any exit hook of ours: its own hook then runs after ours
# (threading runs them last-in first-out; `free_rendering_at_exit`).
import concurrent.futures.thread  # pylint: disable=unused-import
import threading
from typing import Optional
import weakref

import numpy as np

from offline import specs
from offline.specs import TaskSpec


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

  spec = specs.task_spec(task)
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
