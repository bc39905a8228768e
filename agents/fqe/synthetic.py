"""Small in-memory datasets whose true values are known, for checking FQE.

`from_episodes` turns per-episode arrays into an `OfflineDataset` (time-limit
ends keep discount 1, true terminals get 0), and
`constant_reward_dataset` builds the closed-form cases: constant reward r has
value r / (1 - gamma) when episodes end by time limit and r (1 - gamma^k) /
(1 - gamma) with k steps to go when they end in a terminal.

`pixel_from_episodes` and `pixel_constant_reward_dataset` are the same for
pixel observations: a dict {'pixels': uint8 [H, W, C]} (optionally with a
'state' vector) whose frames are `offline.frames.IndexedFrames`, each step's
frame stored once and shared by observation and next observation, as a
loaded pixel dataset holds them. `random_pixel_dataset` is one of uniformly
random frames, for timing.
"""

from typing import Optional

from acme import types
import numpy as np
import tree

from offline import dataset as dataset_lib
from offline import frames as frames_lib
from offline import observations

PIXEL_KEY = 'pixels'


# A real task name, so the critic's support is the task's reward range [0, 1].
DEFAULT_TASK = 'cartpole_swingup'


def from_episodes(observations: np.ndarray, actions: np.ndarray,
                  rewards: np.ndarray, terminal: bool,
                  task: str = DEFAULT_TASK) -> dataset_lib.OfflineDataset:
  """An OfflineDataset from E episodes of L steps.

  Args:
    observations: [E, L + 1, O] states s_0 .. s_L of each episode.
    actions: [E, L, A] actions in [-1, 1].
    rewards: [E, L].
    terminal: whether s_L is a true terminal (discount 0 on the last step)
      rather than a time-limit end (discount 1).
    task: the task name recorded in the dataset.

  Returns:
    The dataset, transitions in episode order.
  """
  observations = np.asarray(observations, np.float32)
  num_episodes, length = rewards.shape
  discount = np.ones([num_episodes, length], np.float32)
  if terminal:
    discount[:, -1] = 0.0

  def flat(x):
    return np.ascontiguousarray(
        np.asarray(x, np.float32).reshape((num_episodes * length,) +
                                          x.shape[2:]))

  transitions = types.Transition(
      observation=flat(observations[:, :-1]),
      action=flat(actions),
      reward=flat(rewards),
      discount=flat(discount),
      next_observation=flat(observations[:, 1:]),
      extras=())
  return _in_memory(task, transitions, observations[:, 0].copy(), rewards)


def constant_reward_dataset(reward: float, num_episodes: int, length: int,
                            terminal: bool, observation_size: int = 5,
                            action_size: int = 1, seed: int = 0,
                            task: str = DEFAULT_TASK
                            ) -> dataset_lib.OfflineDataset:
  """Constant reward on every step, random states and actions.

  The first observation feature is the fraction of the episode elapsed, t / L,
  so with true terminals the value (which depends on the steps to go) is a
  function of the state; the other features are noise.
  """
  rng = np.random.default_rng(seed)
  observations = rng.normal(
      size=[num_episodes, length + 1, observation_size]).astype(np.float32)
  observations[..., 0] = np.arange(length + 1) / length
  actions = rng.uniform(-1, 1, size=[num_episodes, length, action_size])
  rewards = np.full([num_episodes, length], reward, np.float32)
  return from_episodes(observations, actions, rewards, terminal, task)


def discounted_value(reward: float, discount: float, steps: float) -> float:
  """r (1 - gamma^steps) / (1 - gamma): the value of `steps` rewards r."""
  return reward * (1.0 - discount ** steps) / (1.0 - discount)


def pixel_from_episodes(frames: np.ndarray, actions: np.ndarray,
                        rewards: np.ndarray, terminal: bool,
                        states: Optional[np.ndarray] = None,
                        task: str = DEFAULT_TASK
                        ) -> dataset_lib.OfflineDataset:
  """A pixel OfflineDataset from E episodes of L steps.

  Args:
    frames: uint8 [E, L + 1, H, W, C] the frames of s_0 .. s_L.
    actions: [E, L, A].
    rewards: [E, L].
    terminal: whether s_L is a true terminal (discount 0 on the last step).
    states: optional float32 [E, L + 1, O_s], the 'state' leaf.
    task: the task name recorded in the dataset.

  Returns:
    The dataset: observations {'pixels': IndexedFrames[, 'state': array]},
    every frame stored once (row e * (L + 1) + t).
  """
  frames = np.asarray(frames, np.uint8)
  num_episodes, length = rewards.shape
  stored = frames.reshape((num_episodes * (length + 1),) + frames.shape[2:])
  steps = (np.arange(num_episodes)[:, None] * (length + 1) +
           np.arange(length)[None]).reshape(-1)
  observation = {PIXEL_KEY: frames_lib.IndexedFrames(stored, steps)}
  next_observation = {PIXEL_KEY: frames_lib.IndexedFrames(stored, steps + 1)}
  initial = {PIXEL_KEY: frames_lib.IndexedFrames(
      stored, np.arange(num_episodes) * (length + 1))}
  if states is not None:
    states = np.asarray(states, np.float32)
    observation[observations.STATE_KEY] = np.ascontiguousarray(
        states[:, :-1].reshape(num_episodes * length, -1))
    next_observation[observations.STATE_KEY] = np.ascontiguousarray(
        states[:, 1:].reshape(num_episodes * length, -1))
    initial[observations.STATE_KEY] = states[:, 0].copy()
  discount = np.ones([num_episodes, length], np.float32)
  if terminal:
    discount[:, -1] = 0.0
  flat = lambda x: np.ascontiguousarray(
      np.asarray(x, np.float32).reshape((num_episodes * length,) +
                                        x.shape[2:]))
  transitions = types.Transition(
      observation=observation, action=flat(actions), reward=flat(rewards),
      discount=flat(discount), next_observation=next_observation, extras=())
  return _in_memory(task, transitions, initial, rewards)


def _in_memory(task, transitions, initial, rewards):
  """An OfflineDataset of equal-length episodes: rewards [E, T]."""
  num_episodes, length = rewards.shape
  episodes = dataset_lib.EpisodeView(
      initial_observations=initial,
      returns=rewards.sum(1).astype(np.float32),
      lengths=np.full([num_episodes], length, np.int64),
      transition_episode=np.repeat(np.arange(num_episodes), length))
  return dataset_lib.OfflineDataset(task=task, path='<memory>',
                                    transitions=transitions,
                                    episodes=episodes)


def brightness_frames(brightness: np.ndarray, size: int) -> np.ndarray:
  """uint8 frames [..., size, size, 3] of uniform brightness in [0, 1]."""
  values = np.round(np.clip(brightness, 0, 1) * 255).astype(np.uint8)
  return np.broadcast_to(values[..., None, None, None],
                         values.shape + (size, size, 3)).copy()


def pixel_constant_reward_dataset(reward: float, num_episodes: int,
                                  length: int, terminal: bool,
                                  size: int = 16, action_size: int = 1,
                                  seed: int = 0, task: str = DEFAULT_TASK
                                  ) -> dataset_lib.OfflineDataset:
  """Constant reward; each frame's brightness is the episode's elapsed
  fraction t / L (so with true terminals the value, which depends on the
  steps to go, is a function of the frame), plus a little noise per pixel."""
  rng = np.random.default_rng(seed)
  elapsed = np.broadcast_to(np.arange(length + 1) / length,
                            (num_episodes, length + 1))
  frames = brightness_frames(elapsed, size).astype(np.int16)
  frames += rng.integers(-8, 9, frames.shape, dtype=np.int16)
  frames = np.clip(frames, 0, 255).astype(np.uint8)
  actions = rng.uniform(-1, 1, size=[num_episodes, length, action_size])
  rewards = np.full([num_episodes, length], reward, np.float32)
  return pixel_from_episodes(frames, actions, rewards, terminal, task=task)


def random_pixel_dataset(num_episodes: int, length: int, size: int = 64,
                         action_size: int = 1, seed: int = 0,
                         task: str = DEFAULT_TASK
                         ) -> dataset_lib.OfflineDataset:
  """Uniformly random uint8 frames, actions and rewards in [0, 1], episodes
  ending by time limit: data of a pixel dataset's size and layout, for
  timing (its values mean nothing)."""
  rng = np.random.default_rng(seed)
  frames = rng.integers(0, 256, [num_episodes, length + 1, size, size, 3],
                        dtype=np.uint8)
  return pixel_from_episodes(
      frames, rng.uniform(-1, 1, [num_episodes, length, action_size]),
      rng.uniform(0, 1, [num_episodes, length]), terminal=False, task=task)


def materialised(dataset: dataset_lib.OfflineDataset
                 ) -> dataset_lib.OfflineDataset:
  """The same dataset with every IndexedFrames leaf turned into its full
  array (tests compare the two; real datasets should stay indexed)."""
  full = lambda x: np.asarray(x) if frames_lib.is_indexed(x) else x
  transitions = dataset.transitions._replace(
      observation=tree.map_structure(full, dataset.transitions.observation),
      next_observation=tree.map_structure(
          full, dataset.transitions.next_observation))
  episodes = dataset_lib.EpisodeView(
      initial_observations=tree.map_structure(
          full, dataset.episodes.initial_observations),
      returns=dataset.episodes.returns, lengths=dataset.episodes.lengths,
      transition_episode=dataset.episodes.transition_episode)
  return dataset_lib.OfflineDataset(task=dataset.task, path=dataset.path,
                                    transitions=transitions,
                                    episodes=episodes)
