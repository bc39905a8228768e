"""The bootstrap over episodes: resamples, their weights, the intervals."""

import numpy as np
import pytest
import tensorflow as tf

from agents import fqe
from agents.fqe import bootstrap
from agents.fqe import sampler as sampler_lib
from agents.fqe import synthetic

GAMMA = fqe.FQEConfig().discount


def test_counts_are_resamples_of_all_episodes():
  counts = bootstrap.episode_counts(50, 4, seed=3)
  assert counts.shape == (4, 50)
  np.testing.assert_array_equal(counts.sum(1), [50] * 4)
  assert np.all(counts >= 0) and np.all(counts == np.round(counts))
  # With replacement: some episodes are drawn twice or more, some never.
  assert (counts == 0).any(1).all() and (counts >= 2).any(1).all()
  np.testing.assert_array_equal(counts,
                                bootstrap.episode_counts(50, 4, seed=3))


def test_one_replicate_is_the_dataset_itself():
  np.testing.assert_array_equal(bootstrap.episode_counts(7, 1, seed=0),
                                np.ones([1, 7]))


def test_replicates_are_independent():
  counts = bootstrap.episode_counts(2000, 12, seed=0)
  correlation = np.corrcoef(counts)[np.triu_indices(12, 1)]
  # Independent multinomial draws: correlation about -1/E, noise ~1/sqrt(E).
  assert np.max(np.abs(correlation)) < 0.1
  assert not np.array_equal(counts, bootstrap.episode_counts(2000, 12, 1))


def test_replicate_v_s0_is_the_mean_over_the_resampled_episodes():
  q_s0 = np.array([[1.0, 2.0, 3.0, 10.0]])
  counts = np.array([[2.0, 0.0, 1.0, 1.0]])  # episodes 0, 0, 2, 3
  assert bootstrap.replicate_v_s0(q_s0, counts) == pytest.approx(
      [(1 + 1 + 3 + 10) / 4])


def test_interval_is_mean_plus_minus_z_std():
  spread = bootstrap.interval([1.0, 2.0, 3.0], confidence=0.9)
  assert spread['mean'] == pytest.approx(2.0)
  assert spread['std'] == pytest.approx(1.0)  # ddof 1
  assert spread['low'] == pytest.approx(2.0 - 1.644854, abs=1e-5)
  assert spread['high'] == pytest.approx(2.0 + 1.644854, abs=1e-5)
  assert bootstrap.interval([5.0], 0.9)['std'] is None


def test_sampler_weights_rows_by_their_episodes_counts():
  dataset = synthetic.constant_reward_dataset(1.0, num_episodes=6, length=5,
                                              terminal=False)
  counts = bootstrap.episode_counts(6, 3, seed=0)
  num_policies = 2
  next_actions = np.zeros([num_policies, 30, 1], np.float32)
  sampler = sampler_lib.InGraphSampler(
      dataset.transitions, next_actions, batch_size=8, seed=0, counts=counts,
      transition_episode=dataset.episodes.transition_episode)
  batch, actions, weights = sampler.sample(tf.constant(4))
  assert actions.shape == (num_policies * 3 * 8, 1)
  # The first observation feature is t / L, and rows are in episode order,
  # so the sampled row's index (hence its episode) follows from the batch.
  rows = [int(np.flatnonzero(np.all(
      dataset.transitions.observation == o, axis=1))[0])
          for o in batch.observation.numpy()]
  episode = dataset.episodes.transition_episode[rows]
  want = np.tile(counts[:, episode], [num_policies, 1]).reshape(-1)
  np.testing.assert_array_equal(weights.numpy(), want)


def test_replicates_with_their_own_batches_draw_their_own_rows():
  dataset = synthetic.constant_reward_dataset(1.0, num_episodes=6, length=5,
                                              terminal=False)
  counts = bootstrap.episode_counts(6, 3, seed=0)
  num_policies, n = 2, 30
  # pi_p(s') of row i is p * 100 + i, so each member's actions name its rows.
  next_actions = (np.arange(num_policies)[:, None, None] * 100 +
                  np.arange(n)[None, :, None]).astype(np.float32)
  make = lambda own: sampler_lib.InGraphSampler(
      dataset.transitions, next_actions, batch_size=8, seed=0, counts=counts,
      transition_episode=dataset.episodes.transition_episode,
      own_batches=own)
  shared, own = make(False), make(True)
  assert (shared.batch_groups, own.batch_groups) == (1, 3)
  batch0, _, _ = shared.sample(tf.constant(4))
  batch, actions, weights = own.sample(tf.constant(4))
  rows = np.array([int(np.flatnonzero(np.all(
      dataset.transitions.observation == o, axis=1))[0])
                   for o in batch.observation.numpy()]).reshape(3, 8)
  # Replicate 0 keeps the shared stream; the others draw other rows.
  np.testing.assert_array_equal(batch.observation.numpy()[:8],
                                batch0.observation.numpy())
  assert not np.array_equal(rows[1], rows[0])
  assert not np.array_equal(rows[2], rows[1])
  # Member p * R + r: policy p's pi(s') and replicate r's weights, its rows.
  got = actions.numpy().reshape(num_policies, 3, 8)
  episode = dataset.episodes.transition_episode
  for p in range(num_policies):
    for r in range(3):
      np.testing.assert_array_equal(got[p, r], p * 100 + rows[r])
      np.testing.assert_array_equal(
          weights.numpy().reshape(num_policies, 3, 8)[p, r],
          counts[r, episode[rows[r]]])


def _episode_reward_dataset(num_episodes=40, length=60, seed=0):
  """Episode e has constant reward r_e, and its states carry r_e.

  Q(s, a) = r_e / (1 - gamma) in episode e (time-limit ends), so V(s0) is
  mean(r) / (1 - gamma), and over resamples of the episodes its standard
  deviation is std(r) / sqrt(E) / (1 - gamma).
  """
  rng = np.random.default_rng(seed)
  rewards = rng.uniform(0.2, 1.0, size=num_episodes)
  observations = rng.normal(size=[num_episodes, length + 1, 3])
  observations[..., 0] = rewards[:, None] * 4.0
  actions = rng.uniform(-1, 1, size=[num_episodes, length, 1])
  per_step = np.repeat(rewards[:, None], length, 1)
  return synthetic.from_episodes(observations, actions, per_step,
                                 terminal=False), rewards


def test_resample_spread_matches_the_closed_form():
  _, rewards = _episode_reward_dataset()
  counts = bootstrap.episode_counts(len(rewards), 500, seed=0)
  resample_means = counts @ rewards / len(rewards)
  assert np.std(resample_means) == pytest.approx(
      rewards.std() / np.sqrt(len(rewards)), rel=0.1)


@pytest.mark.heavy
def test_each_replicate_fits_its_own_resample():
  dataset, rewards = _episode_reward_dataset()
  replicates = 8
  config = fqe.FQEConfig(num_replicates=replicates, num_steps=3000)
  (result,) = fqe.vectorized_fitted_q_evaluation(
      [lambda o: tf.zeros([tf.shape(o)[0], 1])], dataset, config)
  stats = result.statistics
  assert stats.replicates.num_replicates == replicates
  # Replicate r's exact V(s0): mean r_e / (1 - gamma) over its resample.
  counts = bootstrap.episode_counts(len(rewards), replicates, config.seed)
  exact = counts @ rewards / len(rewards) / (1 - GAMMA)
  np.testing.assert_allclose(stats.replicates.v_s0_replicates, exact,
                             rtol=0.03)
  assert stats.v_s0 == pytest.approx(exact.mean(), rel=0.02)
  assert stats.v_s0_std == pytest.approx(np.std(exact, ddof=1), rel=0.15)
  low, high = stats.replicates.v_s0_ci
  assert low < rewards.mean() / (1 - GAMMA) < high


@pytest.mark.heavy
def test_diverse_replicates_disagree_where_the_policy_leaves_the_data():
  """Logged actions lie in [-0.1, 0.1] and every episode is alike in
  distribution, so resampling episodes moves V(s0) little; a policy acting
  at 1.0 makes FQE extrapolate Q(s', 1.0), which critics of other initial
  weights and batches extrapolate differently."""
  rng = np.random.default_rng(0)
  observations = rng.normal(size=[40, 61, 3])
  actions = rng.uniform(-0.1, 0.1, size=[40, 60, 1])
  rewards = 0.5 + 2.0 * actions[..., 0] + 0.1 * observations[:, :-1, 1]
  dataset = synthetic.from_episodes(observations, actions, rewards,
                                    terminal=False)
  far = lambda o: tf.ones([tf.shape(o)[0], 1])
  near = lambda o: tf.zeros([tf.shape(o)[0], 1])
  std = {}
  for diverse in (False, True):
    config = fqe.FQEConfig(num_replicates=8, num_steps=1500,
                           diverse_replicates=diverse)
    results = fqe.vectorized_fitted_q_evaluation([far, near], dataset,
                                                 config)
    std[diverse] = [r.statistics.v_s0_std for r in results]
  # The far policy's spread grows with diverse replicates; the near one's,
  # which the data pins down, stays a small fraction of it.
  assert std[True][0] > 1.3 * std[False][0]
  assert std[True][1] < 0.1 * std[True][0]
