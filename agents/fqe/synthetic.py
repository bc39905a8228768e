"""Small in-memory datasets whose true values are known, for checking FQE.

`from_episodes` turns per-episode arrays into an `OfflineDataset` (time-limit
ends keep discount 1, true terminals get 0), and
`constant_reward_dataset` builds the closed-form cases: constant reward r has
value r / (1 - gamma) when episodes end by time limit and r (1 - gamma^k) /
(1 - gamma) with k steps to go when they end in a terminal.
"""

import numpy as np

from acme import types
from offline import dataset as dataset_lib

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
  episodes = dataset_lib.EpisodeView(
      initial_observations=observations[:, 0].copy(),
      returns=rewards.sum(1).astype(np.float32),
      lengths=np.full([num_episodes], length, np.int64),
      transition_episode=np.repeat(np.arange(num_episodes), length))
  return dataset_lib.OfflineDataset(task=task, path='<memory>',
                                    transitions=transitions,
                                    episodes=episodes)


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
