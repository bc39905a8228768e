"""The autoregressive dynamics ensemble against closed forms."""

import numpy as np
import pytest
import tensorflow as tf

from agents import dynamics
from agents.dynamics import saving
from agents.dynamics import synthetic
from agents.dynamics import training
from agents.fqe import synthetic as fqe_synthetic

GAMMA = 0.95
SMALL = dict(trunk_sizes=(32, 32), head_size=16, num_members=3, seed=1)


def linear_policy(gain):
  weights = tf.constant(np.asarray(gain, np.float32).T)
  return lambda observation: tf.matmul(observation, weights)


class _Policy:  # what evaluate_snapshots reads of a snapshot
  def __init__(self, fn):
    self.policy_tf = fn


def test_constant_reward_value_is_the_geometric_sum():
  dataset = fqe_synthetic.constant_reward_dataset(
      reward=0.5, num_episodes=6, length=30, terminal=False)
  config = dynamics.DynamicsConfig(max_steps=100, eval_every=50, **SMALL)
  model = dynamics.train_ensemble(dataset, config)
  starts = dynamics.start_states(dataset.episodes.initial_observations, None)
  (value,) = dynamics.model_values(
      model.ensemble, [lambda s: tf.zeros([tf.shape(s)[0], 1])], starts,
      horizon=40, discount=GAMMA)
  want = 0.5 * (1 - GAMMA ** 40) / (1 - GAMMA)
  assert value.v_s0 == pytest.approx(want, rel=1e-4)
  assert value.member_v_s0 == pytest.approx([want] * 3, rel=1e-4)
  assert value.v_s0_std == pytest.approx(0.0, abs=1e-3)
  assert value.num_starts == 6 and value.horizon == 40


def test_start_states_are_evenly_spaced_episodes():
  initial = np.arange(10, dtype=np.float32)[:, None]
  assert dynamics.start_states(initial, 4)[:, 0].tolist() == [0, 3, 6, 9]
  assert len(dynamics.start_states(initial, 50)) == 10


def test_held_out_episodes_are_at_least_one_never_all():
  assert training.split_episodes(2, 0.1, 0).sum() == 1
  assert training.split_episodes(100, 0.1, 0).sum() == 10
  with pytest.raises(training.DynamicsDataError, match='at least 2'):
    training.split_episodes(1, 0.1, 0)


def test_pixel_datasets_are_refused_in_one_sentence():
  dataset = fqe_synthetic.pixel_constant_reward_dataset(
      1.0, num_episodes=2, length=3, terminal=False)
  with pytest.raises(training.DynamicsDataError, match='state tasks only'):
    dynamics.train_ensemble(dataset, dynamics.DynamicsConfig(**SMALL))


def test_bad_settings_are_refused():
  with pytest.raises(dynamics.DynamicsConfigError, match='num_members'):
    dynamics.DynamicsConfig(num_members=0)


@pytest.fixture(scope='module')
def linear_fit():
  system = synthetic.LinearSystem()
  dataset = system.dataset(num_episodes=150, length=40)
  config = dynamics.DynamicsConfig(trunk_sizes=(64, 64), max_steps=3000,
                                   discount=GAMMA, num_starts=50)
  return system, dataset, config, dynamics.train_ensemble(dataset, config)


GAINS = [np.array([[0.2, -0.3, 0.1]]),   # the behaviour policy's mean
         np.array([[0.5, 0.0, -0.2]]),
         np.array([[-0.3, 0.2, 0.0]])]


@pytest.mark.heavy
def test_linear_system_values_match_the_closed_form(linear_fit):
  system, dataset, config, model = linear_fit
  starts = dynamics.start_states(dataset.episodes.initial_observations, 50)
  values = dynamics.model_values(model.ensemble,
                                 [linear_policy(g) for g in GAINS], starts,
                                 horizon=40, discount=GAMMA)
  want = [system.value(g, starts, 40, GAMMA) for g in GAINS]
  got = [v.v_s0 for v in values]
  # Near the data within 3%; the farthest policy within 20%, and the order.
  assert got[0] == pytest.approx(want[0], rel=0.03)
  assert got[1] == pytest.approx(want[1], rel=0.03)
  assert got[2] == pytest.approx(want[2], rel=0.2)
  assert np.argsort(got).tolist() == np.argsort(want).tolist()


@pytest.mark.heavy
def test_mean_rollouts_do_not_depend_on_the_seed_sampled_ones_do(linear_fit):
  _, dataset, _, model = linear_fit
  starts = dynamics.start_states(dataset.episodes.initial_observations, 20)
  policies = [linear_policy(g) for g in GAINS[:2]]

  def members(seed, noise):
    values = dynamics.model_values(model.ensemble, policies, starts, 40, GAMMA,
                                   seed=seed, noise_scale=noise)
    assert all(v.rollout_noise == noise for v in values)
    return np.array([v.member_v_s0 for v in values])

  np.testing.assert_array_equal(members(0, 0.0), members(7, 0.0))
  sampled = np.abs(members(0, 1.0) - members(7, 1.0))
  assert sampled.max() > 1e-4  # each draw its own noise
  assert dynamics.model_values(model.ensemble, policies, starts, 40,
                               GAMMA)[0].rollout_noise == 0.0  # the default


@pytest.mark.heavy
def test_the_reward_curve_sums_to_the_members_values(linear_fit):
  system, dataset, _, model = linear_fit
  starts = dynamics.start_states(dataset.episodes.initial_observations, 20)
  gain = GAINS[1]
  curve = dynamics.reward_curve(model.ensemble, linear_policy(gain), starts,
                                40)
  assert curve.shape == (40, model.ensemble.num_members)
  (value,) = dynamics.model_values(model.ensemble, [linear_policy(gain)],
                                   starts, 40, GAMMA)
  np.testing.assert_allclose(GAMMA ** np.arange(40) @ curve,
                             value.member_v_s0, rtol=1e-4)
  # Sampled, the curve draws what model_values draws for the same seed.
  sampled = dynamics.reward_curve(model.ensemble, linear_policy(gain), starts,
                                  40, seed=3, noise_scale=1.0)
  (value,) = dynamics.model_values(model.ensemble, [linear_policy(gain)],
                                   starts, 40, GAMMA, seed=3, noise_scale=1.0)
  np.testing.assert_allclose(GAMMA ** np.arange(40) @ sampled,
                             value.member_v_s0, rtol=1e-4)
  # Step by step, the real system's mean reward: (c + K^T d) . E[s_t].
  m, w = system.a + system.b @ gain, system.c + gain.T @ system.d
  s, real = np.asarray(starts, np.float64).T, []
  for _ in range(40):
    real.append(float((w @ s).mean()))
    s = m @ s
  np.testing.assert_allclose(curve.mean(1), real, atol=0.02)


def test_rollout_noise_defaults_to_mean_rollouts_and_older_configs_sampled():
  config = dynamics.DynamicsConfig(num_members=3)
  assert config.rollout_noise == 0.0
  assert dynamics.DynamicsConfig.from_json(config.to_json()) == config
  older = {k: v for k, v in config.to_json().items() if k != 'rollout_noise'}
  assert dynamics.DynamicsConfig.from_json(older).rollout_noise == 1.0
  assert 'rollout_noise' in config.rollout_json()
  assert 'rollout_noise' not in config.training_json()
  with pytest.raises(dynamics.DynamicsConfigError, match='rollout_noise'):
    dynamics.DynamicsConfig(rollout_noise=-1)


@pytest.mark.heavy
def test_a_kept_model_takes_new_rollout_settings_not_new_training_ones(
    linear_fit, tmp_path):
  _, dataset, config, model = linear_fit
  path = str(tmp_path / 'model')
  saving.save_model(path, model, dataset)
  assert not saving.record_rollout_settings(path, config)  # nothing new
  wider = dynamics.DynamicsConfig(**dict(config.to_json(), num_starts=7,
                                         rollout_noise=0.5))
  assert saving.record_rollout_settings(path, wider)
  saved = dynamics.DynamicsConfig.from_json(saving.load_meta(path)['config'])
  assert saved == wider
  assert saving.load_model_if_matches(path, wider, dataset) is not None
  with pytest.raises(ValueError, match='fit it again'):
    saving.record_rollout_settings(path, dynamics.DynamicsConfig(
        **dict(config.to_json(), seed=5)))


@pytest.mark.heavy
def test_validation_likelihood_rises_and_the_best_weights_are_kept(linear_fit):
  _, _, config, model = linear_fit
  curve = np.array([c['validation_log_likelihood'] for c in model.curve])
  assert (curve[-1] > curve[0] + 10).all()
  assert model.validation_log_likelihood == pytest.approx(
      curve.max(0).tolist(), abs=1e-3)
  assert model.steps <= config.max_steps


@pytest.mark.heavy
def test_saved_model_gives_the_same_values_and_is_reused(linear_fit, tmp_path):
  _, dataset, config, model = linear_fit
  path = str(tmp_path / 'model')
  saving.save_model(path, model, dataset)
  loaded = saving.load_model_if_matches(path, config, dataset)
  assert loaded is not None
  starts = dynamics.start_states(dataset.episodes.initial_observations, 20)
  policies = [linear_policy(g) for g in GAINS[:2]]
  before = dynamics.model_values(model.ensemble, policies, starts, 40, GAMMA)
  after = dynamics.model_values(loaded, policies, starts, 40, GAMMA)
  assert [v.member_v_s0 for v in after] == [v.member_v_s0 for v in before]
  other = dynamics.DynamicsConfig(**dict(config.to_json(), seed=5))
  assert saving.load_model_if_matches(path, other, dataset) is None
  assert saving.load_meta(path)['fit']['steps'] == model.steps


@pytest.mark.heavy
def test_terminals_end_the_rollout():
  # Constant reward 1, a true terminal after 20 steps; the first feature is
  # the elapsed fraction t / 20, from which the model learns when it ends.
  dataset = fqe_synthetic.constant_reward_dataset(
      reward=1.0, num_episodes=60, length=20, terminal=True,
      observation_size=2)
  config = dynamics.DynamicsConfig(max_steps=2000, **SMALL)
  model = dynamics.train_ensemble(dataset, config)
  assert model.ensemble.has_terminals
  starts = dynamics.start_states(dataset.episodes.initial_observations, None)
  (value,) = dynamics.model_values(
      model.ensemble, [lambda s: tf.zeros([tf.shape(s)[0], 1])], starts,
      horizon=60, discount=GAMMA)
  want = (1 - GAMMA ** 20) / (1 - GAMMA)  # 12.8; without the end: 19.1
  # The learned end is soft (a small chance on every step), so the value
  # falls a little short; a model blind to terminals would give 19.1.
  assert value.v_s0 == pytest.approx(want, rel=0.15)
