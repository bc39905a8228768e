"""The shared critic update: projection, targets, copies, losses that fall."""

import numpy as np
import pytest
import tensorflow as tf
from acme import types
from acme.tf import losses as acme_losses
from acme.tf.losses import distributional as acme_distributional
from acme.tf.networks import distributions as acme_distributions

from agents import critic
from agents import networks


def _dist(values, probs):
  probs = np.asarray(probs, np.float32)
  return acme_distributions.DiscreteValuedDistribution(
      values=tf.constant(values, tf.float32),
      logits=tf.math.log(tf.constant(probs) + 1e-30))


def _transitions(n, obs_size=3, act_size=1, seed=0, reward=None,
                 discount=1.0):
  rng = np.random.RandomState(seed)
  r = rng.rand(n) if reward is None else reward(rng, n)
  return types.Transition(
      observation=tf.constant(rng.randn(n, obs_size), tf.float32),
      action=tf.constant(rng.uniform(-1, 1, (n, act_size)), tf.float32),
      reward=tf.constant(r, tf.float32),
      discount=tf.constant(np.full(n, discount), tf.float32),
      next_observation=tf.constant(rng.randn(n, obs_size), tf.float32),
      extras=())


def test_value_support_covers_discounted_returns():
  support = networks.value_support((0.0, 1.0), 0.99)
  assert (support.vmin, support.vmax, support.num_atoms) == (-5.0, 105.0, 51)
  support = networks.value_support((-1.0, 1.0), 0.9, margin=0.0)
  assert (support.vmin, support.vmax) == (-10.0, 10.0)
  with pytest.raises(ValueError, match='discount'):
    networks.value_support((0.0, 1.0), 1.0)


def test_categorical_projection_matches_hand_computation():
  # Support {0, 1, 2}; Q'(s') puts all mass on the atom 1.
  values = [0.0, 1.0, 2.0]
  q_t = _dist([values], [[0.0, 1.0, 0.0]])
  q_tm1 = _dist([values], [[0.2, 0.5, 0.3]])
  # r + gamma * d * z = 0.5 + 1.0 * 1 = 1.5: half on atom 1, half on atom 2.
  loss = critic.td_loss(q_tm1, tf.constant([0.5]), tf.constant([1.0]), q_t)
  expected = -(0.5 * np.log(0.5) + 0.5 * np.log(0.3))
  np.testing.assert_allclose(loss.numpy(), [expected], rtol=1e-5)
  # A terminal (discount 0) target is r itself: 0.25 -> 0.75 @0, 0.25 @1.
  q_t = _dist([values], [[0.3, 0.3, 0.4]])
  loss = critic.td_loss(q_tm1, tf.constant([0.25]), tf.constant([0.0]), q_t)
  expected = -(0.75 * np.log(0.2) + 0.25 * np.log(0.5))
  np.testing.assert_allclose(loss.numpy(), [expected], rtol=1e-5)
  # Targets beyond the support land on its end atom: 3 -> all on atom 2.
  loss = critic.td_loss(q_tm1, tf.constant([3.0]), tf.constant([0.0]), q_t)
  np.testing.assert_allclose(loss.numpy(), [-np.log(0.3)], rtol=1e-5)


def test_projection_equals_acme_l2_project():
  rng = np.random.default_rng(0)
  support = networks.value_support((0.0, 1.0), 0.99)
  values = tf.linspace(support.vmin, support.vmax, support.num_atoms)
  size = 64
  # Rewards inside, below and above the support's reach; d = 0, gamma, 1.
  reward = rng.uniform(-20, 30, size).astype(np.float32)
  reward[::9] = np.round(reward[::9])
  discount = rng.choice([0.0, 0.99, 1.0, 0.5], size).astype(np.float32)
  probs = tf.nn.softmax(rng.normal(size=[size, 51]) * 3).numpy()
  probs = tf.constant(probs, tf.float32)
  z = reward[:, None] + discount[:, None] * values.numpy()[None]
  want = acme_distributional.l2_project(tf.constant(z), probs, values)
  got = critic.project_categorical(reward, discount, probs, values)
  np.testing.assert_allclose(got.numpy(), want.numpy(), atol=2e-5)
  np.testing.assert_allclose(got.numpy().sum(1), 1.0, atol=1e-5)


def test_td_loss_equals_acme_categorical_loss():
  rng = np.random.default_rng(1)
  values = tf.linspace(-5.0, 105.0, 51)
  size = 32
  q_tm1 = acme_distributions.DiscreteValuedDistribution(
      values=values, logits=tf.constant(rng.normal(size=[size, 51]) * 2,
                                        tf.float32))
  q_t = acme_distributions.DiscreteValuedDistribution(
      values=values, logits=tf.constant(rng.normal(size=[size, 51]) * 2,
                                        tf.float32))
  reward = tf.constant(rng.uniform(-3, 3, size), tf.float32)
  discount = tf.constant(rng.choice([0.0, 0.99], size), tf.float32)
  want = acme_losses.categorical(q_tm1, reward, discount, q_t)
  got = critic.td_loss(q_tm1, reward, discount, q_t)
  np.testing.assert_allclose(got.numpy(), want.numpy(), rtol=1e-4, atol=1e-5)


def test_mse_td_loss_is_half_squared_error():
  loss = critic.td_loss(tf.constant([1.0, 2.0]), tf.constant([0.5, 1.0]),
                        tf.constant([0.5, 0.0]), tf.constant([3.0, 7.0]))
  np.testing.assert_allclose(loss.numpy(), [0.5 * 1.0**2, 0.5 * 1.0**2])


def test_mixture_target_over_sampled_actions():
  tf.random.set_seed(0)
  support = networks.ValueSupport(0.0, 10.0, 11)
  q = networks.Critic(8, 1, support)
  obs = tf.random.normal([4, 3])
  actions = tf.random.uniform([3, 4, 2], -1, 1)
  mixture = critic.target_output(q, obs, actions)
  probs = np.mean([tf.nn.softmax(q(obs, actions[n]).logits).numpy()
                   for n in range(3)], axis=0)
  np.testing.assert_allclose(tf.nn.softmax(mixture.logits).numpy(), probs,
                             rtol=1e-4, atol=1e-5)
  scalar = networks.Critic(8, 1, support, distributional=False)
  mean = critic.target_output(scalar, obs, actions)
  expected = np.mean([scalar(obs, actions[n]).numpy() for n in range(3)], 0)
  np.testing.assert_allclose(mean.numpy(), expected, rtol=1e-4, atol=1e-5)


def _critic_pair(distributional=True, hidden=16):
  tf.random.set_seed(0)
  support = networks.ValueSupport(-0.5, 2.0, 51)
  q = networks.Critic(hidden, 1, support, distributional)
  networks.create_variables(None, q, 3, 1)
  return q, critic.make_target(q)


def test_hard_target_copy_every_period():
  q, target = _critic_pair()
  update = critic.CriticUpdate(q, target, learning_rate=1e-2,
                               target_update_period=3)
  batch = _transitions(32)
  next_actions = tf.zeros([32, 1])

  def values(module):
    return [v.numpy().copy() for v in module.variables]

  copied = None
  for call in range(7):
    before = values(q)
    update(batch, next_actions)
    if call % 3 == 0:  # Copied before this call's step.
      copied = before
    for got, want in zip(values(target), copied):
      np.testing.assert_array_equal(got, want)
  assert int(update.num_steps.numpy()) == 7
  # The online critic moved away from the last copy.
  assert any(np.abs(a - b).max() > 0 for a, b in zip(values(q), copied))


@pytest.mark.parametrize('distributional', [True, False])
def test_critic_learns_expected_reward_at_terminals(distributional):
  # Terminal transitions (discount 0): Q(s, a) -> E[r] = 0.75.
  q, target = _critic_pair(distributional)
  update = critic.CriticUpdate(q, target, learning_rate=3e-3)
  batch = _transitions(128, reward=lambda rng, n: rng.choice([0.5, 1.0], n),
                       discount=0.0)
  step = tf.function(update, autograph=False)
  losses = [float(step(batch, tf.zeros([128, 1]))['critic_loss'])
            for _ in range(300)]
  assert np.mean(losses[-20:]) < np.mean(losses[:20])
  q_mean = q.mean(batch.observation, batch.action).numpy()
  np.testing.assert_allclose(q_mean.mean(), 0.75, atol=0.05)


@pytest.mark.heavy
def test_several_updates_in_one_xla_graph_equal_separate_updates():
  batches = [_transitions(16, seed=s) for s in range(3)]
  tf.random.set_seed(0)
  q_a, t_a = _critic_pair()
  q_b = critic.make_target(q_a)
  t_b = critic.make_target(t_a)
  update_a = critic.CriticUpdate(q_a, t_a, learning_rate=1e-2,
                                 target_update_period=2)
  update_b = critic.CriticUpdate(q_b, t_b, learning_rate=1e-2,
                                 target_update_period=2)
  for batch in batches:
    update_a(batch, tf.zeros([16, 1]))

  @tf.function(jit_compile=True, autograph=False)
  def three_updates():
    for batch in batches:
      update_b(batch, tf.zeros([16, 1]))

  three_updates()
  assert int(update_b.num_steps.numpy()) == 3
  # Adam at lr 1e-2 moves a weight by up to 1e-2 a step whatever its gradient's
  # size, so rounding differences (XLA vs eager) on near-zero gradient entries
  # show up to ~1e-4; a missed or extra step or target copy would be ~1e-2.
  for a, b in zip(q_a.variables, q_b.variables):
    np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-4, atol=1e-4)
  for a, b in zip(t_a.variables, t_b.variables):
    np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=1e-4, atol=1e-4)
