"""BC, CRR and D4PG learners on toy datasets with known answers."""

import numpy as np
import pytest
import tensorflow as tf
from acme import types

from agents import networks
from agents.bc import learning as bc_learning
from agents.crr import learning as crr_learning
from agents.d4pg import learning as d4pg_learning
from offline import tf_dataset

OBS = 3
SUPPORT = networks.value_support((0.0, 1.0), 0.5)  # [-0.1, 2.1]


def _dataset(actions_fn, reward_fn, n=2048, seed=0):
  """Terminal transitions (discount 0): Q(s, a) is the expected reward."""
  rng = np.random.RandomState(seed)
  obs = rng.uniform(-1, 1, (n, OBS)).astype(np.float32)
  actions = actions_fn(rng, obs).astype(np.float32)
  return types.Transition(
      observation=obs, action=actions,
      reward=reward_fn(obs, actions).astype(np.float32),
      discount=np.zeros(n, np.float32),
      next_observation=rng.uniform(-1, 1, (n, OBS)).astype(np.float32),
      extras=())


def _learner(learner_cls, config_cls, data, policy_kind, steps_per_call=25,
             hidden=32, learning_rate=3e-3, **config):
  tf.random.set_seed(0)
  policy, q = networks.make_networks(policy_kind, OBS, 1, hidden, 1, SUPPORT)
  config = config_cls(learning_rate=learning_rate, discount=0.5,
                      jit_compile=False, steps_per_call=steps_per_call,
                      **config)
  iterator = tf_dataset.make_iterator(data, batch_size=128, seed=0)
  return learner_cls(policy, q, iterator, config)


def _train(learner, calls):
  return [learner.step() for _ in range(calls)]


@pytest.mark.heavy
def test_bc_recovers_linear_behaviour_policy():
  weights = np.array([0.5, -0.3, 0.2], np.float32)
  data = _dataset(
      lambda rng, o: o @ weights[:, None] + 0.05 * rng.randn(len(o), 1),
      lambda o, a: np.zeros(len(o)))
  learner = _learner(bc_learning.BCLearner, bc_learning.BCConfig, data,
                     'gaussian')
  logs = _train(learner, 16)
  assert learner.num_steps == 400
  assert logs[-1]['policy_loss'] < logs[0]['policy_loss']
  # Its critic trains alongside (rewards 0 at terminals: Q -> 0).
  assert logs[-1]['critic_loss'] < 0.5 * logs[0]['critic_loss']
  obs = np.random.RandomState(1).uniform(-1, 1, (256, OBS)).astype(np.float32)
  error = np.abs(learner.policy_network.pi_e(obs).numpy()[:, 0] - obs @ weights)
  assert error.mean() < 0.08


def _two_action_data():
  # Two dataset actions per state, equally often, at the ends of the action
  # range: a = sign(s_0) earns 1, a = -sign(s_0) earns 0. So A(s, a) > 0
  # exactly for the rewarded action.
  return _dataset(
      lambda rng, o: rng.choice([-1.0, 1.0], (len(o), 1)),
      lambda o, a: (a[:, 0] * o[:, 0] > 0).astype(np.float32))


@pytest.mark.heavy
def test_crr_binary_puts_mass_on_positive_advantage_action():
  data = _two_action_data()
  crr = _learner(crr_learning.CRRLearner, crr_learning.CRRConfig, data,
                 'gaussian', crr_mode='binary')
  bc = _learner(bc_learning.BCLearner, bc_learning.BCConfig, data, 'gaussian')
  crr_logs = _train(crr, 16)
  _train(bc, 16)
  obs = data.observation[:512]
  good = np.sign(obs[:, :1])
  # The critic learnt Q(s, good) ~ 1 and Q(s, bad) ~ 0.
  q_gap = (crr.critic_network.mean(obs, good) -
           crr.critic_network.mean(obs, -good)).numpy()
  assert q_gap.mean() > 0.7
  assert crr_logs[-1]['critic_loss'] < crr_logs[0]['critic_loss']
  # CRR's mode sits on the rewarded action; BC's between the two.
  crr_mode = crr.policy_network.pi_e(obs).numpy()
  bc_mode = bc.policy_network.pi_e(obs).numpy()
  assert np.mean(crr_mode * good) > 0.7
  assert np.mean(np.abs(bc_mode)) < 0.2
  # And its density: pi(good | s) far above pi(bad | s).
  dist = crr.policy_network(obs)
  log_ratio = (dist.log_prob(good.astype(np.float32)) -
               dist.log_prob(-good.astype(np.float32))).numpy()
  assert np.mean(log_ratio > 2.0) > 0.9


def test_crr_weights_follow_the_paper():
  advantage = tf.constant([-1.0, 0.0, 0.5, 10.0])
  np.testing.assert_allclose(
      crr_learning.crr_weight(advantage, 'exp', 1.0, 20.0).numpy(),
      [np.exp(-1.0), 1.0, np.exp(0.5), 20.0], rtol=1e-6)
  np.testing.assert_array_equal(
      crr_learning.crr_weight(advantage, 'binary', 1.0, 20.0).numpy(),
      [0.0, 0.0, 1.0, 1.0])
  with pytest.raises(ValueError, match='crr_mode'):
    crr_learning.CRRConfig(crr_mode='softmax')


def test_d4pg_moves_action_to_the_critics_optimum():
  # Q(s, a) = 1 - (a - 0.3)^2 from random behaviour actions.
  data = _dataset(lambda rng, o: rng.uniform(-1, 1, (len(o), 1)),
                  lambda o, a: 1.0 - (a[:, 0] - 0.3)**2)
  learner = _learner(d4pg_learning.D4PGLearner, d4pg_learning.D4PGConfig,
                     data, 'deterministic')
  obs = data.observation[:256]
  start = learner.policy_network.pi_e(obs).numpy()
  assert np.abs(start - 0.3).mean() > 0.25  # Starts near 0.
  logs = _train(learner, 24)
  assert logs[-1]['critic_loss'] < logs[0]['critic_loss']
  assert np.abs(learner.policy_network.pi_e(obs).numpy() - 0.3).mean() < 0.1
  assert logs[-1]['policy_q'] > 0.9


@pytest.mark.heavy
def test_xla_multi_step_learner_matches_single_steps():
  data = _two_action_data()
  kwargs = dict(learner_cls=d4pg_learning.D4PGLearner,
                config_cls=d4pg_learning.D4PGConfig, data=data,
                policy_kind='deterministic')
  single = _learner(steps_per_call=1, **kwargs)
  for _ in range(6):
    single.step()
  tf.random.set_seed(0)
  policy, q = networks.make_networks('deterministic', OBS, 1, 32, 1, SUPPORT)
  multi = d4pg_learning.D4PGLearner(
      policy, q, tf_dataset.make_iterator(data, batch_size=128, seed=0),
      d4pg_learning.D4PGConfig(learning_rate=3e-3, discount=0.5,
                               steps_per_call=3, jit_compile=True))
  multi.step()
  multi.step()
  assert multi.num_steps == single.num_steps == 6
  for a, b in zip(single.get_variables(['policy', 'critic']),
                  multi.get_variables(['policy', 'critic'])):
    for x, y in zip(a, b):
      np.testing.assert_allclose(x, y, rtol=2e-3, atol=2e-4)


def test_diverged_learner_raises_floating_point_error():
  data = _two_action_data()
  data = data._replace(reward=np.full_like(data.reward, np.nan))
  learner = _learner(bc_learning.BCLearner, bc_learning.BCConfig, data,
                     'gaussian', steps_per_call=2)
  with pytest.raises(FloatingPointError, match='critic_loss'):
    learner.step()
