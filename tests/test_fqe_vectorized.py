"""Vectorised FQE equals single runs; bad policies fail alone and clearly."""

import numpy as np
import pytest
import tensorflow as tf

from agents import fqe
from agents import networks
from agents.fqe import synthetic
from offline import tf_dataset

TINY = fqe.FQEConfig(hidden_size=16, num_steps=200, batch_size=32,
                     steps_per_call=50, eval_every=100, jit_compile=False)


@pytest.fixture(scope='module')
def dataset():
  rng = np.random.default_rng(0)
  observations = rng.normal(size=[6, 21, 5]).astype(np.float32)
  actions = rng.uniform(-1, 1, size=[6, 20, 1])
  rewards = rng.uniform(0, 1, size=[6, 20]).astype(np.float32)
  return synthetic.from_episodes(observations, actions, rewards,
                                 terminal=False)


def policy_a(observation):
  return tf.tanh(observation[:, :1])


def policy_b(observation):
  return -tf.ones([tf.shape(observation)[0], 1])


def nan_policy(observation):
  return tf.fill([tf.shape(observation)[0], 1], float('nan'))


def test_vectorised_results_equal_single_runs(dataset):
  together = fqe.vectorized_fitted_q_evaluation([policy_a, policy_b],
                                                dataset, TINY)
  for policy, result in zip([policy_a, policy_b], together):
    alone = fqe.fitted_q_evaluation(policy, dataset, TINY)
    assert [p['fqe_steps'] for p in result.curve] == [100, 200]
    for key in ('v_s0', 'avg_q', 'td_err'):
      assert result.statistics[key] == pytest.approx(
          alone.statistics[key], rel=1e-3, abs=1e-4)
  # Different policies get different values.
  assert (together[0].statistics['v_s0'] !=
          pytest.approx(together[1].statistics['v_s0'], rel=1e-3))


def test_groups_of_max_policies_give_the_same_results(dataset):
  grouped = fqe.vectorized_fitted_q_evaluation(
      [policy_a, policy_b, policy_a], dataset, TINY, max_policies=2)
  assert len(grouped) == 3
  assert grouped[2].statistics['v_s0'] == pytest.approx(
      grouped[0].statistics['v_s0'], rel=1e-4)


def test_a_nan_policy_fails_alone_naming_the_step(dataset):
  results = fqe.vectorized_fitted_q_evaluation([policy_a, nan_policy],
                                               dataset, TINY)
  assert results[0].error is None and np.isfinite(
      results[0].statistics['v_s0'])
  error = results[1].error
  assert isinstance(error, fqe.FQEDivergedError)
  assert isinstance(error, ValueError)
  assert error.step == 1 and error.policy_index == 1
  assert 'FQE step 1' in str(error) and results[1].statistics is None
  with pytest.raises(fqe.FQEDivergedError, match='FQE step 1'):
    fqe.fitted_q_evaluation(nan_policy, dataset, TINY)


def test_a_policy_of_another_size_is_refused(dataset):
  def wide_policy(observation):
    return tf.zeros([tf.shape(observation)[0], 3])
  with pytest.raises(fqe.PolicySpecError, match='actions of size 1'):
    fqe.fitted_q_evaluation(wide_policy, dataset, TINY)
  module = networks.DeterministicPolicy(1, 8, 1)
  networks.create_variables(module, None, 7, 1)
  with pytest.raises(fqe.PolicySpecError, match='observations of size 5'):
    fqe.fitted_q_evaluation(module, dataset, TINY)


def test_an_iterator_feeds_the_same_update(dataset):
  iterator = tf_dataset.make_iterator(dataset, TINY.batch_size, seed=1)
  config = TINY.replace(jit_compile=False)
  result = fqe.fitted_q_evaluation(policy_a, dataset, config,
                                   iterator=iterator)
  sampled = fqe.fitted_q_evaluation(policy_a, dataset, TINY)
  assert result.fqe_steps == 200
  # Other batches, same estimator: close, not equal.
  assert result.statistics['v_s0'] == pytest.approx(
      sampled.statistics['v_s0'], rel=0.1)
  assert result.statistics['td_err'] < result.curve[0]['statistics'][
      'td_err'] * 1.5


def test_saved_fqe_critic_has_the_snapshot_signature(dataset, tmp_path):
  from agents import snapshots  # pylint: disable=g-import-not-at-top
  result = fqe.fitted_q_evaluation(policy_a, dataset, TINY)
  path = fqe.save_fqe_critic(result, str(tmp_path))
  critic_tf, logits_tf = snapshots.load_critic(path)
  obs = dataset.transitions.observation[:7]
  act = dataset.transitions.action[:7]
  np.testing.assert_allclose(critic_tf(obs, act).numpy(),
                             result.q_fn(obs, act), rtol=1e-5)
  assert logits_tf(obs, act).shape == (7, 51)
  assert (tmp_path / 'fqe.json').exists()


def _irregular(dataset):
  """The dataset with one initial state that is no row and rows reordered,
  so that the batched statistics take their fallback paths too."""
  import dataclasses  # pylint: disable=g-import-not-at-top
  episodes = dataset.episodes
  initial = np.array(episodes.initial_observations)
  initial[2] += 0.5
  order = np.random.default_rng(1).permutation(
      dataset.transitions.reward.shape[0])
  transitions = type(dataset.transitions)(*[
      np.asarray(getattr(dataset.transitions, f))[order]
      for f in ('observation', 'action', 'reward', 'discount',
                'next_observation')], extras=())
  episodes = dataclasses.replace(
      episodes, initial_observations=initial,
      transition_episode=np.asarray(episodes.transition_episode)[order])
  return dataclasses.replace(dataset, transitions=transitions,
                             episodes=episodes)


@pytest.mark.parametrize('irregular', [False, True])
def test_all_members_statistics_equal_each_members_own(dataset, irregular):
  from agents.fqe import learning  # pylint: disable=g-import-not-at-top
  from agents.fqe import policies  # pylint: disable=g-import-not-at-top
  from agents import statistics  # pylint: disable=g-import-not-at-top
  data = _irregular(dataset) if irregular else dataset
  evaluated = [policies.as_evaluated_policy(p, i)
               for i, p in enumerate([policy_a, policy_b])]
  learner = learning.FQELearner(evaluated, data, TINY)
  learner.step(100)
  batched = learner.member_statistics([0, 1])
  for k, policy in enumerate(evaluated):
    own = statistics.compute_statistics(learner.q_fn(k), policy.numpy_fn,
                                        data, TINY.discount)
    for key in ('v_s0', 'avg_q', 'td_err'):
      assert batched[k][key] == pytest.approx(own[key], rel=1e-5, abs=1e-6)
    for key, entry in own['soft_opc'].items():
      assert batched[k]['soft_opc'][key]['value'] == pytest.approx(
          entry['value'], rel=1e-5, abs=1e-6)
  assert batched[0]['v_s0'] != pytest.approx(batched[1]['v_s0'], rel=1e-3)
