"""FQE on pixel observations: closed forms, stacked members.

Datasets are `synthetic.pixel_constant_reward_dataset`s (16x16 frames held
once as IndexedFrames); the critics are the pixel tasks' (`ImageEncoder`),
one image encoder per stacked member.
"""

import numpy as np
import pytest
import tensorflow as tf

from agents import encoders
from agents import fqe
from agents import networks
from agents import snapshots
from agents import statistics
from agents.fqe import saving
from agents.fqe import stacked
from agents.fqe import synthetic

pytestmark = pytest.mark.heavy  # its fixtures train and compile pixel critics

GAMMA = 0.9
CONFIG = fqe.FQEConfig(hidden_size=32, num_steps=600, batch_size=64,
                       target_update_period=5, discount=GAMMA,
                       learning_rate=1e-3, steps_per_call=100,
                       eval_every=300)


def zero_policy(observation):
  return tf.zeros([tf.shape(observation['pixels'])[0], 1])


def bright_policy(observation):
  """An action that depends on the frame (closed forms hold for any)."""
  brightness = tf.reduce_mean(tf.cast(observation['pixels'], tf.float32),
                              [1, 2, 3]) / 255.0
  return 2.0 * brightness[:, None] - 1.0


@pytest.fixture(scope='module')
def time_limit():
  dataset = synthetic.pixel_constant_reward_dataset(
      reward=1.0, num_episodes=10, length=30, terminal=False)
  together = fqe.vectorized_fitted_q_evaluation([zero_policy, bright_policy],
                                                dataset, CONFIG)
  return dataset, together


def test_pixel_time_limit_value_is_r_over_one_minus_gamma(time_limit):
  _, results = time_limit
  for result in results:
    assert result.error is None
    assert result.statistics.v_s0 == pytest.approx(1 / (1 - GAMMA),
                                                      rel=0.05)
    assert result.statistics.avg_q == pytest.approx(1 / (1 - GAMMA),
                                                       rel=0.05)


def test_stacked_pixel_members_equal_single_runs(time_limit):
  dataset, together = time_limit
  alone = fqe.fitted_q_evaluation(bright_policy, dataset, CONFIG)
  for key in ('v_s0', 'avg_q', 'td_err'):
    assert getattr(together[1].statistics, key) == pytest.approx(
        getattr(alone.statistics, key), rel=1e-4, abs=1e-5)


def test_pixel_terminal_value_is_the_finite_horizon_sum():
  length = 12
  dataset = synthetic.pixel_constant_reward_dataset(
      reward=1.0, num_episodes=30, length=length, terminal=True)
  # A value that varies with the frame needs a gentler rate and more steps:
  # at 1200 steps the fit is still rising (V(s0) 6.79, 5.4% short; 7.15 at
  # 2400), and whether it passed depended on what ran before it.
  config = CONFIG.replace(learning_rate=3e-4, num_steps=2400)
  result = fqe.fitted_q_evaluation(zero_policy, dataset, config)
  want = synthetic.discounted_value(1.0, GAMMA, length)  # 7.18
  assert result.statistics.v_s0 == pytest.approx(want, rel=0.05)
  # The critic reads the steps to go from the frame: half way, 6 remain.
  rows = np.arange(length // 2, 30 * length, length)
  obs = statistics.take(dataset.transitions.observation, rows)
  q_half = result.q_fn(obs, np.zeros([len(rows), 1], np.float32)).mean()
  assert q_half == pytest.approx(
      synthetic.discounted_value(1.0, GAMMA, length // 2), rel=0.1)


def test_stacked_image_critics_compute_what_their_critics_compute():
  spec = {'pixels': tf.TensorSpec([None, 16, 16, 3], tf.uint8),
          'state': tf.TensorSpec([None, 2], tf.float32)}
  support = networks.value_support((0.0, 1.0), GAMMA)
  critics = []
  for seed in range(3):
    tf.random.set_seed(seed)
    critic = networks.Critic(16, 1, support,
                             encoder=encoders.make_encoder(spec))
    networks.create_variables(None, critic, spec, 1)
    critics.append(critic)
  stack = stacked.StackedCritic.from_critics(critics, 16, 1)
  rng = np.random.default_rng(0)
  obs = {'pixels': rng.integers(0, 256, [4, 16, 16, 3]).astype(np.uint8),
         'state': rng.normal(size=[4, 2]).astype(np.float32)}
  act = rng.uniform(-1, 1, [4, 1]).astype(np.float32)
  want = np.stack([c.mean(obs, act).numpy() for c in critics])
  tiled = tf.nest.map_structure(lambda x: tf.tile(x, [3] + [1] * (
      x.ndim - 1)), obs)
  rows = networks.output_mean(stack(tiled, np.tile(act, [3, 1]))).numpy()
  np.testing.assert_allclose(rows.reshape(3, 4), want, rtol=1e-5, atol=1e-5)
  shared = stack.members_mean(obs, np.stack([act] * 3)).numpy()
  np.testing.assert_allclose(shared, want, rtol=1e-5, atol=1e-5)
  for k in range(3):
    np.testing.assert_allclose(
        stack.member_mean(tf.constant(k), obs, act).numpy(), want[k],
        rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(stack.member(k).mean(obs, act).numpy(),
                               want[k], rtol=1e-5, atol=1e-5)
  # Every member has its own torso weights, stacked: [K, 3, 3, 3, 32].
  conv = stack.image_encoder.member_weights(0)[0][0]
  assert conv.shape == (3, 3, 3, encoders.CONV_CHANNELS[0])


def test_pixel_fqe_critic_saves_with_the_nested_signature(time_limit,
                                                          tmp_path):
  dataset, results = time_limit
  path = saving.save_fqe_critic(results[0], str(tmp_path))
  critic_tf, _ = snapshots.load_critic(path)
  obs = statistics.take(dataset.transitions.observation, np.arange(5))
  act = np.zeros([5, 1], np.float32)
  np.testing.assert_allclose(critic_tf(obs, act).numpy(),
                             results[0].q_fn(obs, act), rtol=1e-5)


def test_pixel_snapshots_fit_with_replicates_convergence_and_an_iterator(
    tmp_path):
  """The sweep's paths on pixels: restored snapshots as policies, bootstrap
  replicates with the convergence rule, and batches from an iterator."""
  dataset = synthetic.pixel_constant_reward_dataset(
      reward=1.0, num_episodes=6, length=20, terminal=False)
  spec = {'pixels': tf.TensorSpec([None, 16, 16, 3], tf.uint8)}
  support = networks.value_support((0.0, 1.0), GAMMA)
  tf.random.set_seed(0)
  policy, critic = networks.make_networks('deterministic', spec, 1, 16, 1,
                                          support)
  meta = {'task': 'tiny', 'action_size': 1,
          'observation_spec': snapshots.spec_to_json(spec)}
  path = snapshots.save_snapshot(str(tmp_path / 'p'), policy, critic, meta)
  snapshot = snapshots.load_snapshot(path)
  config = CONFIG.replace(num_steps=200, eval_every=50, num_replicates=2,
                          convergence_tolerance=0.5, min_steps=100,
                          steps_per_call=50)
  (result,) = fqe.vectorized_fitted_q_evaluation([snapshot], dataset, config)
  assert result.error is None
  assert len(result.statistics.replicates.v_s0_replicates) == 2
  assert result.curve[0].statistics.bellman_residual is not None

  rng = np.random.default_rng(0)
  transitions = dataset.transitions

  def batches():
    while True:
      rows = rng.integers(0, 120, 32)
      yield transitions._replace(
          observation=statistics.take(transitions.observation, rows),
          next_observation=statistics.take(transitions.next_observation,
                                           rows),
          action=transitions.action[rows], reward=transitions.reward[rows],
          discount=transitions.discount[rows])
  result = fqe.fitted_q_evaluation(snapshot, dataset,
                                   CONFIG.replace(num_steps=100,
                                                  eval_every=100,
                                                  steps_per_call=50),
                                   iterator=batches())
  assert np.isfinite(result.statistics.v_s0)
  # A state-task snapshot is refused on pixel data, in one sentence.
  flat = snapshots.load_snapshot(snapshots.save_snapshot(
      str(tmp_path / 'flat'), *networks.make_networks(
          'deterministic', 3, 1, 8, 1, support),
      {'action_size': 1, 'observation_size': 3}))
  with pytest.raises(fqe.PolicySpecError, match='takes observations'):
    fqe.fitted_q_evaluation(flat, dataset, CONFIG)
