"""Ground truth: a policy's discounted return in its task's real environment.

The actual value of a policy (paper section 2.2) is its expected discounted
return from the environment's initial-state distribution, estimated here from
N episodes (the paper uses 100). Episode i runs in the environment of
`offline.environments.make_environment(task, seed + i, time_limit)`, so
results are reproducible, seeds are recorded, and ground-truth seeds (from
`offline.specs.GROUND_TRUTH_SEED_BASE` up) never meet the dataset's (below
1_000_000).

Episodes run batched: M environments (`evaluation.batched_env`) step in
lockstep with one batched policy call per step, and an environment that
finishes an episode starts the next one. For the task's own environment this
gives bit-for-bit the returns of the wrapped environment, episode by episode.

Depends on `offline.specs` (and, lazily, on `agents.snapshots`, acme and
dm_control); the actor node in `launch` calls `ground_truth_of_snapshot`.
"""

import dataclasses
import math
import time
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

import numpy as np
import tree

from common import errors
from common import numbers
from evaluation import batched_env
from offline import observations
from offline import specs

DEFAULT_NUM_ENVS = 20  # Each holds 12 to 14 MiB of MuJoCo data (its arena).
DEFAULT_DISCOUNT = 0.99
_MAX_SEED = 2**32 - 1  # numpy.random.RandomState accepts seeds below 2**32.

PolicyFn = Callable[[np.ndarray], np.ndarray]
EnvironmentFactory = Callable[[int], Any]  # seed -> dm_env.Environment


class GroundTruthError(ValueError):
  """Bad arguments to a ground-truth run."""


# The policy fails on, or returns the wrong shape for, the task (one class
# for every package that evaluates policies).
PolicySpecError = errors.PolicySpecError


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
        'mean': numbers.finite_or_none(self.mean),
        'stderr': numbers.finite_or_none(self.stderr),
        'undiscounted_mean': numbers.finite_or_none(self.undiscounted_mean),
        'undiscounted_stderr': numbers.finite_or_none(self.undiscounted_stderr),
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
    seed: int = specs.GROUND_TRUTH_SEED_BASE,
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
    policy_fn: numpy callable, a batch of network observations (flat
      [B, obs] float32 for a state task, a dict with uint8 images for a
      pixel task; `offline.observations.network_observation`) -> actions
      [B, A] in [-1, 1] (clipped to it, as the dataset's environment does).
    task: an `offline.specs.TASKS` name (a label only if
      `environment_factory` is given).
    num_episodes: N, how many episodes (paper: 100).
    discount: gamma, the same one the critics use.
    seed: environment seed of the first episode; at least 1_000_000 so it
      never meets the dataset's seeds (default `offline.specs.GROUND_TRUTH_SEED_BASE`).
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
    slots, to_env_actions = batched_env.task_slots(
        task, seeds[0], time_limit, num_envs)
  else:
    first = (seeds[0], environment_factory(seeds[0]))
    slots, to_env_actions = batched_env.factory_slots(
        environment_factory, num_envs, first)
  try:
    returns = _run_episodes(
        slots, seeds, policy_fn, to_env_actions, discount, task, progress)
  finally:
    batched_env.close_slots(slots)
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
    seed: int = specs.GROUND_TRUTH_SEED_BASE,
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
  check_snapshot_spec(task, meta, what=f'Snapshot {path}')
  if discount is None:
    discount = float(meta.get('discount', DEFAULT_DISCOUNT))
  return ground_truth_return(
      snapshot.policy_fn, task, num_episodes=num_episodes, discount=discount,
      seed=seed, num_envs=num_envs, time_limit=time_limit, progress=progress)


def check_snapshot_spec(task: str, meta: Mapping[str, Any],
                        what: str = 'The policy') -> None:
  """Raises PolicySpecError unless a snapshot's inputs and outputs fit `task`.

  Compares the snapshot's observation spec (snapshot.json's
  `observation_spec`, `agents.snapshots.spec_to_json`'s {'shape', 'dtype'}
  per leaf, or the flat `observation_size` of snapshots from before pixel
  tasks) and its action size with the task's.
  """
  spec = specs.task_spec(task)
  want = observations.spec_json(spec.observation_spec())
  if 'observation_spec' in meta:
    got = meta['observation_spec']
  elif meta.get('observation_size') is not None:
    got = {'shape': [int(meta['observation_size'])], 'dtype': 'float32'}
  else:
    got = want  # Unknown: the first policy call will tell.
  action_size = meta.get('action_size')
  if got != want or (action_size is not None and
                     int(action_size) != spec.action_size):
    raise PolicySpecError(
        f'{what} takes observations {_describe(got)} and returns actions of '
        f'size {action_size}, but task {task} has observations '
        f'{_describe(want)} and actions of size {spec.action_size}; evaluate '
        f'it on the task it was trained on.')


def _describe(spec) -> str:
  """'of size 17' (flat float32) or '{pixels: uint8 [64, 64, 3]}'."""
  def leaf(v):
    return f"{v['dtype']} {v['shape']}"
  if isinstance(spec, Mapping) and set(spec) == {'shape', 'dtype'}:
    if spec['dtype'] == 'float32' and len(spec['shape']) == 1:
      return f"of size {spec['shape'][0]}"
    return leaf(spec)
  return '{' + ', '.join(f'{k}: {leaf(v)}'
                         for k, v in sorted(spec.items())) + '}'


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
  if int(seed) != seed or seed < specs.DATASET_SEED_LIMIT:
    raise GroundTruthError(
        f'seed={seed!r} is not an integer of at least '
        f'{specs.DATASET_SEED_LIMIT:,} and could repeat the dataset\'s '
        f'episodes; use seeds from {specs.GROUND_TRUTH_SEED_BASE:,} upward.')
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
  observations = batched_env.new_buffers(slots[0].observation_example,
                                         num_slots)
  discounted = np.zeros(num_episodes, np.float64)
  undiscounted = np.zeros(num_episodes, np.float64)
  lengths = np.zeros(num_episodes, np.int64)
  running: List[Optional[_Episode]] = [None] * num_slots
  next_episode = 0
  done = 0

  def start(j):
    nonlocal next_episode
    if next_episode < num_episodes:
      batched_env.write_row(observations, j, slots[j].reset(seeds[next_episode]))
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
      observation, reward, last = slots[j].step(env_actions[j])
      batched_env.write_row(observations, j, observation)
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
  size = _shapes(batch)
  rows = len(tree.flatten(batch)[0])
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
  if actions.shape != (rows, action_size):
    raise PolicySpecError(
        f'The policy returned actions of shape {actions.shape} for '
        f'observations of shape {size}, but task {task} takes actions of '
        f'shape ({rows}, {action_size}); evaluate it on the task it was '
        f'trained on.')
  if not np.isfinite(actions).all():
    raise NonFiniteActionError(
        f'The policy returned non-finite actions on task {task}; its '
        f'parameters have probably diverged, so it has no ground truth.')
  return actions


def _shapes(batch):
  """A batch's shape, or the shapes of a nest's leaves, for messages."""
  if isinstance(batch, np.ndarray):
    return batch.shape
  return tree.map_structure(lambda x: tuple(np.shape(x)), batch)


def _stderr(x: np.ndarray) -> float:
  if len(x) < 2:
    return float('nan')
  return float(np.std(x, ddof=1) / math.sqrt(len(x)))


