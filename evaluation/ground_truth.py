"""Ground truth: a policy's discounted return in its task's real environment.

The actual value of a policy (paper section 2.2) is its expected discounted
return from the environment's initial-state distribution, estimated here from
N episodes (the paper uses 100). Episode i runs in the environment of
`offline.specs.make_environment(task, seed + i, time_limit)`, so results are
reproducible, seeds are recorded, and ground-truth seeds (from `GT_SEED_BASE`
up) never meet the dataset's (below 1_000_000).

Episodes run batched: M environments step in lockstep with one batched policy
call per step, and an environment that finishes an episode starts the next
one. For the task's own environment the loop steps the bare dm_control
environment and applies the dataset's wrapping (single precision, actions
clipped and rescaled from [-1, 1]) to the whole batch at once, which gives
bit-for-bit the returns of the wrapped environment without its per-step
Python cost. The M environments are copies of one built environment, reseeded
per episode, which is also bit-for-bit a freshly built one (tested for every
task) and about 20x cheaper to make.

Depends on `offline.specs` (and, lazily, on `agents.snapshots`, acme and
dm_control); the actor node in `launch` calls `ground_truth_of_snapshot`.
"""

from collections import abc as collections_abc
import copy
import dataclasses
import math
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

import numpy as np

from offline import specs

GT_SEED_BASE = specs.GROUND_TRUTH_SEED_BASE
DATASET_SEED_LIMIT = specs.DATASET_SEED_LIMIT
DEFAULT_NUM_ENVS = 20  # Each holds 12 to 14 MiB of MuJoCo data (its arena).
DEFAULT_DISCOUNT = 0.99
_MAX_SEED = 2**32 - 1  # numpy.random.RandomState accepts seeds below 2**32.

PolicyFn = Callable[[np.ndarray], np.ndarray]
EnvironmentFactory = Callable[[int], Any]  # seed -> dm_env.Environment


class GroundTruthError(ValueError):
  """Bad arguments to a ground-truth run."""


class PolicySpecError(GroundTruthError):
  """A policy whose observation or action size does not fit the task."""


class NonFiniteActionError(GroundTruthError):
  """A policy returned NaN or infinite actions."""


@dataclasses.dataclass(frozen=True)
class GroundTruth:
  """Returns of one policy over N episodes, and their summary.

  Attributes:
    task: the task name.
    discount: gamma of the discounted returns.
    discounted_returns: [N] float64, sum_t gamma^t r_t of each episode.
    undiscounted_returns: [N] float64, sum_t r_t of each episode.
    episode_lengths: [N] int64, steps (rewards) per episode.
    seeds: [N] int64, the environment seed of each episode.
    num_envs: how many environments stepped in lockstep.
    wall_time_s: seconds for the whole run, environment construction included.
    policy_time_s: seconds of that spent inside policy_fn.
  """
  task: str
  discount: float
  discounted_returns: np.ndarray
  undiscounted_returns: np.ndarray
  episode_lengths: np.ndarray
  seeds: np.ndarray
  num_envs: int = 1
  wall_time_s: float = 0.0
  policy_time_s: float = 0.0

  @property
  def num_episodes(self) -> int:
    return int(len(self.discounted_returns))

  @property
  def mean(self) -> float:
    """The actual value: mean discounted return."""
    return float(np.mean(self.discounted_returns))

  @property
  def stderr(self) -> float:
    """Standard error of `mean` (NaN for a single episode)."""
    return _stderr(self.discounted_returns)

  @property
  def undiscounted_mean(self) -> float:
    return float(np.mean(self.undiscounted_returns))

  @property
  def undiscounted_stderr(self) -> float:
    return _stderr(self.undiscounted_returns)

  @property
  def env_steps(self) -> int:
    return int(np.sum(self.episode_lengths))

  def to_dict(self) -> Dict[str, Any]:
    """Plain Python values (JSON and Courier safe); NaN becomes None."""
    return {
        'task': self.task,
        'discount': float(self.discount),
        'num_episodes': self.num_episodes,
        'mean': _finite_or_none(self.mean),
        'stderr': _finite_or_none(self.stderr),
        'undiscounted_mean': _finite_or_none(self.undiscounted_mean),
        'undiscounted_stderr': _finite_or_none(self.undiscounted_stderr),
        'discounted_returns': [float(x) for x in self.discounted_returns],
        'undiscounted_returns': [float(x) for x in self.undiscounted_returns],
        'episode_lengths': [int(x) for x in self.episode_lengths],
        'seeds': [int(x) for x in self.seeds],
        'env_steps': self.env_steps,
        'num_envs': int(self.num_envs),
        'wall_time_s': float(self.wall_time_s),
        'policy_time_s': float(self.policy_time_s),
    }

  @classmethod
  def from_dict(cls, d: Mapping[str, Any]) -> 'GroundTruth':
    """Inverse of `to_dict` (the summary keys are recomputed, not read)."""
    return cls(
        task=d['task'], discount=float(d['discount']),
        discounted_returns=np.asarray(d['discounted_returns'], np.float64),
        undiscounted_returns=np.asarray(d['undiscounted_returns'], np.float64),
        episode_lengths=np.asarray(d['episode_lengths'], np.int64),
        seeds=np.asarray(d['seeds'], np.int64),
        num_envs=int(d.get('num_envs', 1)),
        wall_time_s=float(d.get('wall_time_s', 0.0)),
        policy_time_s=float(d.get('policy_time_s', 0.0)))


def ground_truth_return(
    policy_fn: PolicyFn,
    task: str,
    num_episodes: int = 100,
    discount: float = DEFAULT_DISCOUNT,
    seed: int = GT_SEED_BASE,
    num_envs: Optional[int] = None,
    time_limit: Optional[float] = None,
    environment_factory: Optional[EnvironmentFactory] = None,
    progress: Optional[Callable[[int, int], None]] = None,
) -> GroundTruth:
  """Runs a policy for `num_episodes` episodes and returns their returns.

  Episode i uses environment seed `seed + i`, and the same arguments give the
  same returns. The policy is always called on all `num_envs` rows; with a
  policy whose output row depends only on its input row (numpy elementwise
  code, say; a TF matmul may differ in the last bit between batch sizes),
  any `num_envs` gives the same returns bit for bit.

  Args:
    policy_fn: numpy callable, flat observations [B, obs] float32 -> actions
      [B, A] in [-1, 1] (clipped to it, as the dataset's environment does).
    task: an `offline.specs.TASKS` name (a label only if
      `environment_factory` is given).
    num_episodes: N, how many episodes (paper: 100).
    discount: gamma, the same one the critics use.
    seed: environment seed of the first episode; at least 1_000_000 so it
      never meets the dataset's seeds (default `GT_SEED_BASE`).
    num_envs: environments stepped in lockstep; default
      min(num_episodes, DEFAULT_NUM_ENVS).
    time_limit: episode length in seconds; None for the task's own.
    environment_factory: seed -> dm_env.Environment to use instead of the
      task's environment (a fresh one per episode; for tests and other
      environments). Its observations are flattened the same way.
    progress: called as progress(episodes_done, num_episodes) after each
      finished episode (for a node's heartbeat or log).

  Returns:
    A `GroundTruth`.

  Raises:
    GroundTruthError: bad num_episodes, num_envs, discount or seed.
    PolicySpecError: the policy fails on, or returns the wrong shape for, the
      task's observations.
    NonFiniteActionError: the policy returned NaN or infinite actions.
  """
  start_time = time.perf_counter()
  seeds = _check_arguments(num_episodes, discount, seed, num_envs)
  num_envs = min(num_episodes, num_envs or DEFAULT_NUM_ENVS)
  if environment_factory is None:
    slots, to_env_actions = _task_slots(task, seeds[0], time_limit, num_envs)
  else:
    first = (seeds[0], environment_factory(seeds[0]))
    slots, to_env_actions = _factory_slots(
        environment_factory, num_envs, first)
  returns = _run_episodes(
      slots, seeds, policy_fn, to_env_actions, discount, task, progress)
  disc, undisc, lengths, policy_time = returns
  return GroundTruth(
      task=task, discount=float(discount), discounted_returns=disc,
      undiscounted_returns=undisc, episode_lengths=lengths,
      seeds=np.asarray(seeds, np.int64), num_envs=num_envs,
      wall_time_s=time.perf_counter() - start_time,
      policy_time_s=policy_time)


def ground_truth_of_snapshot(
    path: str,
    task: Optional[str] = None,
    num_episodes: int = 100,
    discount: Optional[float] = None,
    seed: int = GT_SEED_BASE,
    num_envs: Optional[int] = None,
    time_limit: Optional[float] = None,
    progress: Optional[Callable[[int, int], None]] = None,
) -> GroundTruth:
  """Ground truth of the pi_e in a policy snapshot directory.

  Args:
    path: a snapshot directory (`WORKDIR/policies/<policy_id>/`).
    task: task to run in; default the snapshot's own.
    num_episodes: N, how many episodes.
    discount: gamma; default the snapshot's (the run's critic discount).
    seed: environment seed of the first episode.
    num_envs: environments stepped in lockstep.
    time_limit: episode length in seconds; None for the task's own.
    progress: as in `ground_truth_return`.

  Returns:
    A `GroundTruth`.

  Raises:
    PolicySpecError: the snapshot's observation or action size differs from
      the task's.
  """
  # Imported here: agents pulls in TensorFlow, which a CLI's --help avoids.
  from agents import snapshots  # pylint: disable=g-import-not-at-top
  snapshot = snapshots.load_snapshot(path)
  meta = snapshot.meta
  task = task or meta['task']
  check_policy_spec(task, meta.get('observation_size'),
                    meta.get('action_size'), what=f'Snapshot {path}')
  if discount is None:
    discount = float(meta.get('discount', DEFAULT_DISCOUNT))
  return ground_truth_return(
      snapshot.policy_fn, task, num_episodes=num_episodes, discount=discount,
      seed=seed, num_envs=num_envs, time_limit=time_limit, progress=progress)


def check_policy_spec(task: str, observation_size: Optional[int],
                      action_size: Optional[int],
                      what: str = 'The policy') -> None:
  """Raises PolicySpecError unless the sizes are the task's (None: unknown)."""
  spec = specs.task_spec(task)
  want = (spec.observation_size, spec.action_size)
  got = (observation_size, action_size)
  if any(g is not None and int(g) != w for g, w in zip(got, want)):
    raise PolicySpecError(
        f'{what} takes observations of size {observation_size} and returns '
        f'actions of size {action_size}, but task {task} has observations of '
        f'size {want[0]} and actions of size {want[1]}; evaluate it on the '
        f'task it was trained on.')


def _check_arguments(num_episodes, discount, seed, num_envs) -> List[int]:
  """Validates the run's arguments and returns the episodes' seeds."""
  if int(num_episodes) != num_episodes or num_episodes < 1:
    raise GroundTruthError(
        f'num_episodes={num_episodes!r} is not a positive integer; pass '
        f'the number of episodes to run (the paper uses 100).')
  if num_envs is not None and (int(num_envs) != num_envs or num_envs < 1):
    raise GroundTruthError(
        f'num_envs={num_envs!r} is not a positive integer; pass how many '
        f'environments to step together, or None for the default.')
  if not 0.0 <= discount <= 1.0:
    raise GroundTruthError(
        f'discount={discount!r} is outside [0, 1]; pass the gamma the '
        f'critics use (for example 0.99).')
  if int(seed) != seed or seed < DATASET_SEED_LIMIT:
    raise GroundTruthError(
        f'seed={seed!r} is not an integer of at least {DATASET_SEED_LIMIT:,} '
        f'and could repeat the dataset\'s episodes; use seeds from '
        f'GT_SEED_BASE = {GT_SEED_BASE:,} upward.')
  if seed + num_episodes - 1 > _MAX_SEED:
    raise GroundTruthError(
        f'seed={seed!r} plus {num_episodes} episodes passes the largest '
        f'environment seed {_MAX_SEED}; use a smaller seed.')
  return [int(seed) + i for i in range(int(num_episodes))]


def _run_episodes(slots, seeds, policy_fn, to_env_actions, discount, task,
                  progress) -> Tuple[np.ndarray, np.ndarray, np.ndarray, float]:
  """Steps the slots in lockstep until every episode in `seeds` is done."""
  num_slots = len(slots)
  num_episodes = len(seeds)
  action_size = slots[0].action_size
  observations = np.zeros((num_slots, slots[0].observation_size), np.float32)
  discounted = np.zeros(num_episodes, np.float64)
  undiscounted = np.zeros(num_episodes, np.float64)
  lengths = np.zeros(num_episodes, np.int64)
  running: List[Optional[_Episode]] = [None] * num_slots
  next_episode = 0
  done = 0

  def start(j):
    nonlocal next_episode
    if next_episode < num_episodes:
      slots[j].reset(seeds[next_episode], observations[j])
      running[j] = _Episode(next_episode)
      next_episode += 1
    else:
      running[j] = None

  for j in range(num_slots):
    start(j)
  policy_time = 0.0
  first_call = True
  while True:
    active = [j for j in range(num_slots) if running[j] is not None]
    if not active:
      break
    # Always all M rows (finished slots keep their last observation): a
    # fixed batch shape keeps a TF policy's per-row arithmetic, and so the
    # returns, independent of which episodes happen to share a batch.
    tic = time.perf_counter()
    actions = _call_policy(policy_fn, observations, action_size, task,
                           first_call)
    policy_time += time.perf_counter() - tic
    first_call = False
    env_actions = to_env_actions(actions)
    for j in active:
      reward, last = slots[j].step(env_actions[j], observations[j])
      episode = running[j]
      episode.discounted += episode.weight * reward
      episode.undiscounted += reward
      episode.weight *= discount
      episode.length += 1
      if last:
        i = episode.index
        discounted[i] = episode.discounted
        undiscounted[i] = episode.undiscounted
        lengths[i] = episode.length
        done += 1
        if progress is not None:
          progress(done, num_episodes)
        start(j)
  return discounted, undiscounted, lengths, policy_time


@dataclasses.dataclass
class _Episode:
  """Running sums of one episode."""
  index: int
  discounted: float = 0.0
  undiscounted: float = 0.0
  weight: float = 1.0  # gamma^t
  length: int = 0


def _call_policy(policy_fn, batch, action_size, task, first_call):
  """Calls the policy and checks its output; explains a spec mismatch."""
  size = batch.shape
  try:
    actions = policy_fn(batch)
  except Exception as e:  # pylint: disable=broad-except
    if not first_call:
      raise
    raise PolicySpecError(
        f'The policy failed on a batch of observations of shape {size} from '
        f'task {task} ({type(e).__name__}); evaluate it on the task it was '
        f'trained on.') from e
  # A copy: the observation buffer is rewritten while the actions are used.
  actions = np.array(actions, dtype=np.float32)
  if actions.shape != (size[0], action_size):
    raise PolicySpecError(
        f'The policy returned actions of shape {actions.shape} for '
        f'observations of shape {size}, but task {task} takes actions of '
        f'shape ({size[0]}, {action_size}); evaluate it on the task it was '
        f'trained on.')
  if not np.isfinite(actions).all():
    raise NonFiniteActionError(
        f'The policy returned non-finite actions on task {task}; its '
        f'parameters have probably diverged, so it has no ground truth.')
  return actions


class _ControlSlot:
  """A bare dm_control environment, wrapped as the dataset's is, by hand.

  The acme wrappers' work is done on the whole batch (`_CanonicalActions`) and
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


class _CanonicalActions:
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


class _EnvironmentSlot:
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


def _task_slots(task, first_seed, time_limit, num_slots):
  """Slots running the task's environment; the fast path when it is known."""
  specs.task_spec(task)  # Raises UnknownTaskError with the known tasks.
  factory = lambda s: specs.make_environment(task, s, time_limit)
  environment = factory(first_seed)
  bare = _unwrap_dm_control(environment)
  if bare is None:  # make_environment changed: take the general path.
    return _factory_slots(factory, num_slots, (first_seed, environment))
  control_env, action_spec = bare
  observation_spec = control_env.observation_spec()
  keys = sorted(observation_spec)
  observation_size = _observation_size(observation_spec)
  action_size = int(np.prod(action_spec.shape))
  # Copies are made before any reset, so each starts as a built one does.
  environments = [control_env] + [
      copy.deepcopy(control_env) for _ in range(num_slots - 1)]
  slots = [_ControlSlot(e, keys, observation_size, action_size)
           for e in environments]
  return slots, _CanonicalActions(action_spec)


def _factory_slots(factory, num_slots, first):
  """Slots making a fresh environment per episode; `first` is already made."""
  slots = [_EnvironmentSlot(factory, first) for _ in range(num_slots)]
  return slots, lambda actions: actions


def _unwrap_dm_control(environment):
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


def _stderr(x: np.ndarray) -> float:
  if len(x) < 2:
    return float('nan')
  return float(np.std(x, ddof=1) / math.sqrt(len(x)))


def _finite_or_none(x: float) -> Optional[float]:
  return float(x) if math.isfinite(x) else None
