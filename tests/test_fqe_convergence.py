"""The stopping rule: hand-computed checks, and closed-form tasks."""

import numpy as np
import pytest
import tensorflow as tf

from agents import fqe
from agents.fqe import convergence
from agents.fqe import learning
from agents.fqe import policies as policies_lib
from agents.fqe import synthetic

GAMMA = fqe.FQEConfig().discount


def _rule(**overrides):
  settings = dict(num_policies=1, tolerance=0.01, residual_tolerance=0.05,
                  window=2, min_steps=0, value_floor=1.0, discount=0.99)
  settings.update(overrides)
  return convergence.ConvergenceRule(**settings)


def _run(rule, values, residuals=None):
  residuals = residuals or [1.0] * len(values)
  return [bool(rule.check(i, [v], [r])[0])
          for i, (v, r) in enumerate(zip(values, residuals))]


def test_a_climb_is_not_converged_until_the_windows_agree():
  # W = 2. At check 4, windows [80, 95] and [99, 99.5]: drift 11.75; the
  # last four checks' steps 15, 4, 0.5 give sigma^2 = var / 2 = 28.6, se =
  # sqrt(2 * 28.6 / 2) = 5.35: 11.75 > 0.99 + 2 * 5.35. At check 5, windows
  # [95, 99] and [99.5, 99.6]: drift 2.55, steps 4, 0.5, 0.1, sigma^2 = 2.30,
  # se 1.52: 2.55 <= 0.996 + 3.03.
  assert _run(_rule(), [50.0, 80.0, 95.0, 99.0, 99.5, 99.6]) == [
      False] * 5 + [True]


def test_noise_around_a_level_converges_a_trend_does_not():
  rng = np.random.default_rng(0)
  noisy = list(12.0 + rng.normal(0, 1.5, 12))  # about 12% noise a check
  assert any(_run(_rule(window=4), noisy))
  climbing = [10.0 + 0.5 * i for i in range(12)]  # 0.5 a check, no noise
  assert not any(_run(_rule(window=4), climbing))


def test_window_mean_is_the_estimate():
  history = np.array([[1.0, 10.0], [2.0, 20.0], [4.0, 40.0]])
  np.testing.assert_allclose(convergence.window_mean(history, 2), [3.0, 30.0])
  np.testing.assert_allclose(convergence.window_mean(history, 5),
                             [7 / 3, 70 / 3])


def test_a_moving_residual_keeps_the_fit_running():
  rule = _rule()
  falling = [1.0, 0.8, 0.6, 0.45, 0.34, 0.26]  # steady 25% drops
  assert not any(_run(rule, [10.0] * 6, falling))


def test_a_residual_at_numerical_noise_is_stable():
  # F = (0.01 * 0.01 * 100)^2 = 1e-4: residuals far below it halve freely.
  assert _run(_rule(), [100.0] * 4, [8e-6, 4e-6, 2e-6, 1e-6])[-1]
  assert not _run(_rule(), [100.0] * 4, [8e-2, 4e-2, 2e-2, 1e-2])[-1]


def test_a_slow_steady_climb_is_not_converged():
  # W = 1: the error shrinks by c = 0.6 a check, so a change of 0.5 leaves
  # 0.5 / 0.4 = 1.25 to go; with W = 1 there is no noise estimate.
  rule = _rule(window=1, contraction=0.6)
  assert _run(rule, [98.0, 98.6, 99.1, 99.5, 99.7]) == [False] * 4 + [True]
  assert rule.converged_at[0] == 4  # 0.2 / 0.4 = 0.5 to go


def test_min_steps_and_policies_are_separate():
  # W = 2: the first window test is at the fourth check (400).
  rule = _rule(num_policies=2, min_steps=450)
  for step in (100, 200, 300, 400, 500):
    rule.check(step, [5.0, 5.0 + step], [1.0, 1.0])
  np.testing.assert_array_equal(rule.converged, [True, False])
  assert rule.converged_at[0] == 500


def zero_policy(observation):
  return tf.zeros([tf.shape(observation)[0], 1])


@pytest.mark.heavy
@pytest.mark.parametrize('terminal', [False, True])
def test_stops_on_a_closed_form_task_at_the_closed_form_value(terminal):
  length, episodes = (100, 20) if not terminal else (50, 40)
  dataset = synthetic.constant_reward_dataset(
      reward=1.0, num_episodes=episodes, length=length, terminal=terminal)
  want = (1.0 / (1.0 - GAMMA) if not terminal else
          synthetic.discounted_value(1.0, GAMMA, length))
  cap = 30_000
  # With true terminals SGD keeps V(s0) moving by about +-1%.
  tolerance = 0.02 if terminal else 0.01
  config = fqe.FQEConfig(num_steps=cap, convergence_tolerance=tolerance,
                         eval_every=500)
  (result,) = fqe.vectorized_fitted_q_evaluation([zero_policy], dataset,
                                                 config)
  assert result.converged and result.statistics.converged
  assert result.fqe_steps < cap
  assert result.statistics.fqe_steps == result.fqe_steps
  assert result.curve[-1].fqe_steps == result.fqe_steps
  assert result.statistics.v_s0 == pytest.approx(want, rel=0.02)
  # The curve's last points are within the tolerance of each other.
  last, previous = [p.statistics.v_s0 for p in result.curve[-2:]][::-1]
  assert abs(last - previous) <= tolerance * abs(last) + 1e-6


@pytest.mark.heavy
def test_frozen_policies_keep_their_weights_while_others_train():
  dataset = synthetic.constant_reward_dataset(
      reward=1.0, num_episodes=10, length=50, terminal=False)
  config = fqe.FQEConfig(num_steps=1000, convergence_tolerance=0.01,
                         num_replicates=2, steps_per_call=100)
  evaluated = [policies_lib.as_evaluated_policy(zero_policy, i)
               for i in range(2)]
  learner = learning.FQELearner(evaluated, dataset, config)
  learner.step(100)
  learner.freeze([0])
  before = [v.numpy() for v in learner.critic.trainable_variables]
  learner.step(100)
  after = [v.numpy() for v in learner.critic.trainable_variables]
  for old, new in zip(before, after):
    np.testing.assert_array_equal(old[:2], new[:2])  # policy 0's replicates
  assert any(not np.allclose(old[2:], new[2:])
             for old, new in zip(before, after))


@pytest.mark.heavy
def test_each_policy_records_its_own_steps():
  dataset = synthetic.constant_reward_dataset(
      reward=1.0, num_episodes=20, length=100, terminal=False)
  config = fqe.FQEConfig(num_steps=3000, convergence_tolerance=0.01,
                         eval_every=500)
  # The cap comes before convergence on this short run.
  (result,) = fqe.vectorized_fitted_q_evaluation([zero_policy], dataset,
                                                 config)
  assert not result.converged and result.fqe_steps == 3000
  assert [p.fqe_steps for p in result.curve] == list(range(500, 3001, 500))
  assert result.curve[-1].statistics.soft_opc  # the full final point
  assert result.curve[0].statistics.soft_opc is None
