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


def test_converges_after_window_stable_checks():
  rule = _rule()
  values = [50.0, 80.0, 95.0, 99.0, 99.5, 99.6, 99.6]
  # Changes: 30, 15, 4, 0.5 (<= 0.995), 0.1 (<= 0.996): stable twice at
  # the sixth check.
  converged = [bool(rule.check(100 * (i + 1), [v], [1.0])[0])
               for i, v in enumerate(values)]
  assert converged == [False] * 5 + [True, False]
  assert rule.converged_at[0] == 600 and rule.all_converged


def test_a_moving_residual_keeps_the_fit_running():
  rule = _rule()
  for i, residual in enumerate([1.0, 0.8, 0.6, 0.45]):
    assert not rule.check(i, [10.0], [residual])[0]
  rule.check(4, [10.0], [0.44])
  assert rule.check(5, [10.0], [0.435])[0]  # 2.2% then 1.1%: stable twice


def test_a_residual_at_numerical_noise_is_stable():
  rule = _rule()
  # F = (0.01 * 0.01 * 100)^2 = 1e-4: residuals far below it halve freely.
  for i, residual in enumerate([4e-6, 2e-6, 1e-6]):
    out = rule.check(i, [100.0], [residual])
  assert out[0]
  rule = _rule()
  for i, residual in enumerate([4e-2, 2e-2, 1e-2]):  # above F: moving
    out = rule.check(i, [100.0], [residual])
  assert not out[0]


def test_a_slow_steady_climb_is_not_converged():
  # The error shrinks by c = 0.6 a check: a change of 0.5 leaves 0.75 to go.
  rule = _rule(contraction=0.6)
  for i, v in enumerate([98.0, 98.6, 99.1, 99.5]):
    out = rule.check(i, [v], [1.0])
  assert not out[0]  # changes 0.6, 0.5, 0.4: 1.5, 1.25, 1.0 to go > 0.995
  assert not rule.check(4, [99.7], [1.0])[0]  # 0.5 to go: stable once
  assert rule.check(5, [99.8], [1.0])[0]  # 0.25 to go: stable twice
  assert rule.converged_at[0] == 5


def test_small_values_count_against_the_floor():
  rule = _rule(value_floor=1.0)
  for i, v in enumerate([0.0, 0.005, 0.0]):  # 0.5% of the floor of 1
    out = rule.check(i, [v], [1.0])
  assert out[0]


def test_min_steps_and_policies_are_separate():
  rule = _rule(num_policies=2, min_steps=300)
  for step in (100, 200, 300):
    out = rule.check(step, [5.0, 5.0 + step], [1.0, 1.0])
  np.testing.assert_array_equal(out, [True, False])
  assert rule.converged_at[0] == 300


def zero_policy(observation):
  return tf.zeros([tf.shape(observation)[0], 1])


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
  assert result.converged and result.statistics['converged']
  assert result.fqe_steps < cap
  assert result.statistics['fqe_steps'] == result.fqe_steps
  assert result.curve[-1]['fqe_steps'] == result.fqe_steps
  assert result.statistics['v_s0'] == pytest.approx(want, rel=0.02)
  # The curve's last points are within the tolerance of each other.
  last, previous = [p['statistics']['v_s0'] for p in result.curve[-2:]][::-1]
  assert abs(last - previous) <= tolerance * abs(last) + 1e-6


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


def test_each_policy_records_its_own_steps():
  dataset = synthetic.constant_reward_dataset(
      reward=1.0, num_episodes=20, length=100, terminal=False)
  config = fqe.FQEConfig(num_steps=3000, convergence_tolerance=0.01,
                         eval_every=500)
  # The cap comes before convergence on this short run.
  (result,) = fqe.vectorized_fitted_q_evaluation([zero_policy], dataset,
                                                 config)
  assert not result.converged and result.fqe_steps == 3000
  assert [p['fqe_steps'] for p in result.curve] == list(range(500, 3001, 500))
  assert 'soft_opc' in result.curve[-1]['statistics']  # the full final point
  assert 'soft_opc' not in result.curve[0]['statistics']
