"""FQE reaches the closed-form values with the defaults a user gets."""

import numpy as np
import pytest
import tensorflow as tf

from agents import fqe
from agents.fqe import synthetic

pytestmark = pytest.mark.heavy  # every test fits FQE to convergence

GAMMA = fqe.FQEConfig().discount


def zero_policy(observation):
  return tf.zeros([tf.shape(observation)[0], 1])


def sine_policy(observation):
  """A policy unrelated to the data's actions (closed forms hold for any)."""
  return tf.sin(3.0 * observation[:, 2:3])


@pytest.fixture(scope='module')
def time_limit_results():
  """Constant reward 1, episodes cut by a time limit (discount stays 1)."""
  dataset = synthetic.constant_reward_dataset(
      reward=1.0, num_episodes=20, length=100, terminal=False)
  return fqe.vectorized_fitted_q_evaluation([zero_policy, sine_policy],
                                            dataset)


def test_time_limit_value_is_r_over_one_minus_gamma(time_limit_results):
  want = 1.0 / (1.0 - GAMMA)  # 100: far from the critic's initial ~50.
  for result in time_limit_results:
    assert result.statistics.v_s0 == pytest.approx(want, rel=0.05)
    assert result.statistics.avg_q == pytest.approx(want, rel=0.05)


def test_time_limit_values_rise_along_the_curve(time_limit_results):
  curve = [p.statistics.v_s0 for p in time_limit_results[0].curve]
  assert [p.fqe_steps for p in time_limit_results[0].curve] == list(
      fqe.FQEConfig().eval_steps)
  assert curve == sorted(curve)
  assert abs(curve[-1] - 100.0) < abs(curve[0] - 100.0)


def test_terminal_value_is_the_finite_horizon_sum():
  length = 50
  dataset = synthetic.constant_reward_dataset(
      reward=1.0, num_episodes=40, length=length, terminal=True)
  result = fqe.fitted_q_evaluation(zero_policy, dataset)
  want = synthetic.discounted_value(1.0, GAMMA, length)  # 39.5
  assert result.statistics.v_s0 == pytest.approx(want, rel=0.05)
  # Halfway through an episode 25 steps remain.
  halfway = dataset.transitions.observation[length // 2:length // 2 + 1]
  q_half = result.q_fn(halfway, np.zeros([1, 1], np.float32))[0]
  assert q_half == pytest.approx(
      synthetic.discounted_value(1.0, GAMMA, length // 2), rel=0.1)


def _behaviour_rollouts(num_episodes=40, length=50, seed=0):
  """x' = x + 0.2 a under a = -tanh(x), reward 1 - x^2, true terminal."""
  rng = np.random.default_rng(seed)
  x = rng.uniform(-1, 1, size=num_episodes)
  obs = np.zeros([num_episodes, length + 1, 5], np.float32)
  actions = np.zeros([num_episodes, length, 1], np.float32)
  rewards = np.zeros([num_episodes, length], np.float32)
  for t in range(length + 1):
    obs[:, t, 0] = x
    obs[:, t, 1] = t / length
    if t == length:
      break
    a = -np.tanh(x)
    actions[:, t, 0] = a
    rewards[:, t] = 1.0 - x ** 2
    x = x + 0.2 * a
  returns = (rewards * GAMMA ** np.arange(length)).sum(1)
  return synthetic.from_episodes(obs, actions, rewards, terminal=True), returns


def behaviour_policy(observation):
  return -tf.tanh(observation[:, :1])


def test_fqe_of_the_behaviour_policy_matches_monte_carlo():
  dataset, returns = _behaviour_rollouts()
  result = fqe.fitted_q_evaluation(behaviour_policy, dataset)
  assert result.statistics.v_s0 == pytest.approx(returns.mean(), rel=0.05)
  # And per initial state, not only on average.
  q0 = result.q_fn(dataset.episodes.initial_observations,
                   behaviour_policy(dataset.episodes.initial_observations
                                    ).numpy())
  assert np.corrcoef(q0, returns)[0, 1] > 0.9


def test_mse_critic_reaches_the_same_fixed_point():
  dataset = synthetic.constant_reward_dataset(
      reward=1.0, num_episodes=20, length=100, terminal=False)
  config = fqe.FQEConfig(distributional=False)
  result = fqe.fitted_q_evaluation(zero_policy, dataset, config)
  assert result.statistics.v_s0 == pytest.approx(100.0, rel=0.05)
