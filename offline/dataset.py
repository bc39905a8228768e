"""The in-memory dataset: validated transitions and their episodes.

`load_dataset(path, task)` reads RL Unplugged shards in file order (never
shuffled, so episodes stay together), checks everything a learner or a
statistic relies on, and returns an `OfflineDataset` of numpy arrays.
"""

import dataclasses
import os
from typing import Any, Dict, List

from acme import types
import numpy as np

from offline import dataset_metadata
from offline import errors
from offline import rlu_format
from offline import specs


@dataclasses.dataclass(frozen=True)
class EpisodeView:
  """Which transitions form which episode, and what V(s0) and Soft OPC need.

  Attributes:
    initial_observations: [E, obs] the flat first observation of each episode.
    returns: [E] undiscounted sum of each episode's rewards.
    lengths: [E] number of transitions in each episode.
    transition_episode: [N] index of the episode of each transition.
  """
  initial_observations: np.ndarray
  returns: np.ndarray
  lengths: np.ndarray
  transition_episode: np.ndarray

  @property
  def num_episodes(self) -> int:
    return int(self.returns.shape[0])


@dataclasses.dataclass(frozen=True)
class OfflineDataset:
  """A whole dataset in memory: flat float32 transitions and their episodes."""
  task: str
  path: str
  transitions: types.Transition
  episodes: EpisodeView

  @property
  def num_transitions(self) -> int:
    return int(self.transitions.reward.shape[0])

  def metadata(self) -> Dict[str, Any]:
    """The metadata file beside the shards ({} when there is none)."""
    return dataset_metadata.read(self.path)

  def summary(self) -> Dict[str, Any]:
    """The `ohs-dataset-info` JSON object."""
    spec = specs.task_spec(self.task)
    returns = self.episodes.returns.astype(np.float64)
    reward = self.transitions.reward
    return {
        'task': self.task,
        'path': self.path,
        'episodes': self.episodes.num_episodes,
        'transitions': self.num_transitions,
        'initial_states': int(self.episodes.initial_observations.shape[0]),
        'mean_episode_return': float(returns.mean()),
        'median_episode_return': float(np.median(returns)),
        'min_episode_return': float(returns.min()),
        'max_episode_return': float(returns.max()),
        'mean_episode_length': float(self.episodes.lengths.mean()),
        'observation_keys': {k: list(v) for k, v in
                             sorted(spec.observation_shapes.items())},
        'observation_size': int(self.transitions.observation.shape[1]),
        'action_shape': list(self.transitions.action.shape[1:]),
        'reward_min': float(reward.min()),
        'reward_max': float(reward.max()),
        'terminal_transitions': int(np.sum(self.transitions.discount == 0.)),
        'metadata': self.metadata(),
    }


def load_dataset(path: str, task: str) -> OfflineDataset:
  """Reads and validates a dataset directory of RL Unplugged shards.

  Args:
    path: the directory of `train-XXXXX-of-YYYYY` shards (or an RL Unplugged
      root holding `dm_control_suite/<task>/`).
    task: RL Unplugged task name; its spec fixes the keys and shapes.

  Returns:
    The dataset, with every transition in file order.

  Raises:
    offline.errors.DatasetError: missing directory or shards, a corrupt
      shard, keys or shapes unlike the task's, NaN or inf, actions outside
      [-1, 1], no transitions, or episodes that are not contiguous.
    offline.specs.UnknownTaskError: an unknown task name.
  """
  spec = specs.task_spec(task)
  shards = rlu_format.find_shards(path, task)
  windows = [_read_windows(shard, spec) for shard in shards]
  windows = [w for w in windows if w['length'].size]
  if not windows:
    raise errors.DatasetError(
        f'Dataset {path!r} has no transitions; its shards are empty.')
  merged = {k: np.concatenate([w[k] for w in windows]) for k in windows[0]
            if k not in ('observation', 'next_observation')}
  merged['observation'] = {
      k: np.concatenate([w['observation'][k] for w in windows])
      for k in spec.observation_shapes}
  merged['next_observation'] = {
      k: np.concatenate([w['next_observation'][k] for w in windows])
      for k in spec.observation_shapes}
  return _build(path, task, merged)


def _read_windows(shard: str, spec: specs.TaskSpec) -> Dict[str, Any]:
  """Decodes one shard into per-window arrays; raises naming the shard."""
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  try:
    keys = rlu_format.first_example_keys(shard)
    if not keys:
      return {'length': np.zeros((0,))}
    _check_keys(keys, spec, shard)
    obs_keys = [rlu_format.OBSERVATION_PREFIX + k
                for k in spec.observation_shapes]
    step_keys = [k for k in rlu_format.STEP_KEYS if k in keys]
    raw = rlu_format.read_shard(shard, obs_keys + step_keys)
  except (tf.errors.OpError, ValueError) as e:
    if isinstance(e, errors.DatasetError):
      raise
    raise errors.DatasetError(
        f'Shard {shard!r} is truncated or corrupt ({type(e).__name__}); '
        'replace or regenerate that file.') from e

  length = raw['step_type'][1]
  if np.any((length < 1) | (length > 2)):
    raise errors.DatasetError(
        f'Shard {shard!r} holds windows of {sorted(set(length.tolist()))} '
        'steps; RL Unplugged windows hold 1 or 2 steps.')
  shapes = {rlu_format.OBSERVATION_PREFIX + k: v
            for k, v in spec.observation_shapes.items()}
  shapes.update(action=(spec.action_size,), reward=(), discount=(),
                episodic_reward=(), step_type=())
  out = {'length': length, 'observation': {}, 'next_observation': {}}
  for key, (values, sizes) in raw.items():
    size = int(np.prod(shapes[key]))
    bad = np.flatnonzero(sizes != length * size)
    if bad.size:
      got = sizes[bad[0]] // max(length[bad[0]], 1)
      raise errors.DatasetError(
          f'Shard {shard!r} has {key!r} of {got} values per step where task '
          f'{spec.name!r} has shape {shapes[key]}; check --task or the data.')
    if not np.all(np.isfinite(values)):
      raise errors.DatasetError(
          f'Shard {shard!r} has NaN or inf in {key!r}; clean or regenerate '
          'that shard.')
    starts = np.cumsum(sizes) - sizes
    first = values[starts[:, None] + np.arange(size)]
    pairs = length == 2
    second = np.zeros_like(first)
    second[pairs] = values[starts[pairs, None] + size + np.arange(size)]
    if key.startswith(rlu_format.OBSERVATION_PREFIX):
      obs_key = key[len(rlu_format.OBSERVATION_PREFIX):]
      out['observation'][obs_key] = first
      out['next_observation'][obs_key] = second
    elif key == 'step_type':
      out['step_type'] = first[:, 0]
      out['next_step_type'] = np.where(pairs, second[:, 0], -1.)
    else:
      out[key] = first if key == 'action' else first[:, 0]
  actions = out['action'][length == 2]
  if actions.size and (actions.min() < -1. or actions.max() > 1.):
    raise errors.DatasetError(
        f'Shard {shard!r} has actions in [{actions.min():.3g}, '
        f'{actions.max():.3g}] outside [-1, 1]; rescale them to the '
        'canonical action range.')
  return out


def _check_keys(keys: List[str], spec: specs.TaskSpec, shard: str) -> None:
  prefix = rlu_format.OBSERVATION_PREFIX
  got = {k[len(prefix):] for k in keys if k.startswith(prefix)}
  want = set(spec.observation_shapes)
  if got != want:
    missing, extra = sorted(want - got), sorted(got - want)
    raise errors.DatasetError(
        f'Shard {shard!r} has observation keys {sorted(got)} but task '
        f'{spec.name!r} has {sorted(want)} (missing {missing}, unexpected '
        f'{extra}); check --task.')
  for key in ('action', 'reward', 'discount', 'step_type'):
    if key not in keys:
      raise errors.DatasetError(
          f'Shard {shard!r} has no {key!r} feature; it is not an RL '
          'Unplugged DM Control shard.')


def _build(path: str, task: str, w: Dict[str, Any]) -> OfflineDataset:
  """Turns merged windows (file order) into transitions and episodes."""
  pairs = w['length'] == 2
  step_type = w['step_type'][pairs]
  if step_type[0] != rlu_format.FIRST:
    raise errors.DatasetError(
        f'Dataset {path!r} starts in the middle of an episode; its first '
        'shard must begin with an episode\'s first step.')

  def flat(obs):
    return specs.flatten_observation(
        {k: v[pairs] for k, v in obs.items()}, batch_dims=1)

  observation = flat(w['observation'])
  next_observation = flat(w['next_observation'])
  starts = step_type == rlu_format.FIRST
  transition_episode = np.cumsum(starts) - 1
  # Within an episode each transition must continue the one before it.
  same_episode = ~starts[1:]
  broken = same_episode & np.any(
      observation[1:] != next_observation[:-1], axis=1)
  if np.any(broken):
    raise errors.DatasetError(
        f'Dataset {path!r}: transition {int(np.flatnonzero(broken)[0]) + 1} '
        'does not continue the one before it; keep each episode\'s windows '
        'in order in the shards (as RL Unplugged writes them).')
  reward = w['reward'][pairs].astype(np.float32)
  num_episodes = int(transition_episode[-1]) + 1
  returns = np.bincount(transition_episode, weights=reward,
                        minlength=num_episodes).astype(np.float32)
  lengths = np.bincount(transition_episode, minlength=num_episodes)
  transitions = types.Transition(
      observation=observation,
      action=w['action'][pairs].astype(np.float32),
      reward=reward,
      discount=w['discount'][pairs].astype(np.float32),
      next_observation=next_observation,
      extras=())
  episodes = EpisodeView(
      initial_observations=observation[starts],
      returns=returns,
      lengths=lengths.astype(np.int64),
      transition_episode=transition_episode.astype(np.int64))
  return OfflineDataset(task=task, path=os.path.abspath(path),
                        transitions=transitions, episodes=episodes)
