"""Ground truth on every task: the fast path equals fresh wrapped envs."""

import numpy as np
import pytest

from evaluation import ground_truth
from offline import specs


@pytest.mark.parametrize('task', sorted(specs.STATE_TASKS))
def test_fast_path_equals_fresh_wrapped_environments(task):
  spec = specs.task_spec(task)
  batches = []

  def policy(observations):
    batches.append(observations.copy())
    return np.sin(3.0 * observations[:, :spec.action_size] + 0.3)

  time_limit = 0.2  # 5 to 20 steps, depending on the task's control step.
  kwargs = dict(num_episodes=3, num_envs=2, discount=0.9,
                time_limit=time_limit)
  fast = ground_truth.ground_truth_return(policy, task, **kwargs)
  # One freshly built, acme-wrapped environment per episode (seed + i).
  fresh = ground_truth.ground_truth_return(
      policy, task, environment_factory=lambda s: specs.make_environment(
          task, s, time_limit), **kwargs)
  np.testing.assert_array_equal(fast.discounted_returns,
                                fresh.discounted_returns)
  np.testing.assert_array_equal(fast.undiscounted_returns,
                                fresh.undiscounted_returns)
  np.testing.assert_array_equal(fast.episode_lengths, fresh.episode_lengths)
  assert fast.episode_lengths[0] >= 5
  # Seeds matter: episodes 0 and 1 start from different states.
  assert batches[0].shape == (2, spec.observation_size)
  assert not np.array_equal(batches[0][0], batches[0][1])
