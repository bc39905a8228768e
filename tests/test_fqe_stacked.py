"""The stacked critics and their update equal the plain critic and Eq. 1."""

from acme import types
import numpy as np
import pytest
import tensorflow as tf

from agents import critic as critic_lib
from agents import networks
from agents.fqe import stacked

SUPPORT = networks.value_support((0.0, 1.0), 0.99)
OBS, ACT = 5, 2


def _critic(seed, distributional=True):
  tf.random.set_seed(seed)
  critic = networks.Critic(16, 2, SUPPORT, distributional)
  networks.create_variables(None, critic, OBS, ACT)
  return critic


def _batch(size, seed=0):
  rng = np.random.default_rng(seed)
  return types.Transition(
      observation=tf.constant(rng.normal(size=[size, OBS]), tf.float32),
      action=tf.constant(rng.uniform(-1, 1, [size, ACT]), tf.float32),
      reward=tf.constant(rng.uniform(0, 1, size), tf.float32),
      discount=tf.constant(rng.uniform(size=size) > 0.2, tf.float32),
      next_observation=tf.constant(rng.normal(size=[size, OBS]), tf.float32),
      extras=())


def test_members_compute_what_their_critics_compute():
  critics = [_critic(seed) for seed in range(3)]
  stack = stacked.StackedCritic.from_critics(critics, 16, 2)
  batch = _batch(4)
  rows = stack(tf.tile(batch.observation, [3, 1]),
               tf.tile(batch.action, [3, 1]))
  want = np.concatenate([c.mean(batch.observation, batch.action).numpy()
                         for c in critics])
  np.testing.assert_allclose(rows.mean().numpy(), want, rtol=1e-5)
  for k, critic in enumerate(critics):
    one = stack.member_mean(tf.constant(k), batch.observation, batch.action)
    np.testing.assert_allclose(one.numpy(), want[4 * k:4 * k + 4], rtol=1e-5)
    copy = stack.member(k)
    np.testing.assert_allclose(
        copy.mean(batch.observation, batch.action).numpy(),
        critic.mean(batch.observation, batch.action).numpy(), rtol=1e-6)


@pytest.mark.parametrize('distributional', [True, False])
def test_one_member_update_is_the_shared_critic_update(distributional):
  plain = _critic(0, distributional)
  stack = stacked.StackedCritic.from_critics([_critic(0, distributional)],
                                             16, 2)
  kwargs = dict(learning_rate=1e-3, discount=0.99, target_update_period=3)
  reference = critic_lib.CriticUpdate(plain, critic_lib.make_target(plain),
                                      **kwargs)
  update = stacked.StackedCriticUpdate(stack, critic_lib.make_target(stack),
                                       **kwargs)
  batch = _batch(32)
  next_actions = tf.random.uniform([32, ACT], -1, 1, seed=1)
  losses = []
  for _ in range(7):  # Crosses two target copies.
    want = reference(batch, next_actions)
    got = update(batch, next_actions)
    losses.append(float(want['critic_loss']))
    assert float(got['critic_loss'][0]) == pytest.approx(
        float(want['critic_loss']), rel=1e-4)
  assert losses[-1] < losses[0]
  np.testing.assert_allclose(
      stack.member(0).mean(batch.observation, batch.action).numpy(),
      plain.mean(batch.observation, batch.action).numpy(), rtol=1e-4)


def test_members_train_independently_even_when_clipped():
  """Member 1's huge rewards (clipped gradients) leave member 0's step alone."""
  batch = _batch(16)
  next_actions = tf.random.uniform([16, ACT], -1, 1, seed=2)
  big = batch._replace(reward=batch.reward * 500.0)
  kwargs = dict(learning_rate=1e-3, clip_norm=1.0)
  singles = []
  for data in (batch, big):
    critic = _critic(0, distributional=False)
    update = critic_lib.CriticUpdate(critic, critic_lib.make_target(critic),
                                     **kwargs)
    for _ in range(3):
      update(data, next_actions)
    singles.append(critic.mean(batch.observation, batch.action).numpy())
  stack = stacked.StackedCritic.from_critics(
      [_critic(0, False), _critic(0, False)], 16, 2)
  update = stacked.StackedCriticUpdate(stack, critic_lib.make_target(stack),
                                       **kwargs)
  both = types.Transition(*[tf.concat([a, b], 0) for a, b in
                            zip(batch[:5], big[:5])], extras=())
  for _ in range(3):
    update(both, tf.concat([next_actions, next_actions], 0))
  for k in range(2):
    np.testing.assert_allclose(
        stack.member(k).mean(batch.observation, batch.action).numpy(),
        singles[k], rtol=1e-4, atol=1e-5)
  assert not np.allclose(singles[0], singles[1], atol=1e-3)
