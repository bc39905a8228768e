"""Vectorised FQE equals single runs; bad policies fail alone and clearly."""

import numpy as np
import pytest
import tensorflow as tf

from agents import fqe
from agents import networks
from agents import statistics
from agents.fqe import learning
from agents.fqe import policies as policies_lib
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


@pytest.mark.heavy
def test_vectorised_results_equal_single_runs(dataset):
  together = fqe.vectorized_fitted_q_evaluation([policy_a, policy_b],
                                                dataset, TINY)
  for policy, result in zip([policy_a, policy_b], together):
    alone = fqe.fitted_q_evaluation(policy, dataset, TINY)
    assert [p.fqe_steps for p in result.curve] == [100, 200]
    for key in ('v_s0', 'avg_q', 'td_err'):
      assert getattr(result.statistics, key) == pytest.approx(
          getattr(alone.statistics, key), rel=1e-5, abs=1e-6)
    # Before the last point only V(s0) and the residual (Fig. 8's curve):
    # the dataset-wide statistics are computed once, at the end.
    first = result.curve[0].statistics
    assert first.v_s0 == pytest.approx(
        alone.curve[0].statistics.v_s0, rel=1e-5, abs=1e-6)
    assert first.bellman_residual >= 0
    assert first.avg_q is None and result.curve[-1].statistics.avg_q is not None
  # Different policies get different values.
  assert (together[0].statistics.v_s0 !=
          pytest.approx(together[1].statistics.v_s0, rel=1e-3))


def test_groups_of_max_policies_give_the_same_results(dataset):
  grouped = fqe.vectorized_fitted_q_evaluation(
      [policy_a, policy_b, policy_a], dataset, TINY, max_policies=2)
  assert len(grouped) == 3
  assert grouped[2].statistics.v_s0 == pytest.approx(
      grouped[0].statistics.v_s0, rel=1e-4)


@pytest.mark.heavy
def test_progress_counts_updates_over_groups(dataset):
  """on_progress sees each check, counted over all groups: 3 policies in
  groups of 2 are 2 groups of 200 updates, so 400 in all."""
  calls = []
  fqe.vectorized_fitted_q_evaluation(
      [policy_a, policy_b, policy_a], dataset, TINY, max_policies=2,
      on_progress=lambda done, total: calls.append((done, total)))
  assert calls == [(100, 400), (200, 400), (300, 400), (400, 400)]


def test_a_nan_policy_fails_alone_naming_the_step(dataset):
  results = fqe.vectorized_fitted_q_evaluation([policy_a, nan_policy],
                                               dataset, TINY)
  assert results[0].error is None and np.isfinite(
      results[0].statistics.v_s0)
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


def _fqe_learner(policies, data, config, iterator_seed=None):
  evaluated = [policies_lib.as_evaluated_policy(p, i)
               for i, p in enumerate(policies)]
  tf.random.set_seed(config.seed)  # The iterator's sampling depends on it.
  iterator = None if iterator_seed is None else tf_dataset.make_iterator(
      data, config.batch_size, seed=iterator_seed)
  return learning.FQELearner(evaluated, data, config, iterator=iterator)


@pytest.mark.heavy
@pytest.mark.parametrize('source', ['in_graph', 'iterator'])
def test_vectorised_update_is_each_single_policy_update(dataset, source):
  # Same seed, same batches: each member's losses and weights are those of
  # FQE of its policy alone, to float precision, after several updates.
  # The stacked and the single critic sum their rows in different orders
  # (under XLA too, on some CPUs: bit for bit on one machine, 3e-7 apart on
  # an AMD EPYC), and Adam divides each gradient element by its own size, so
  # a gradient element at noise level can move its weight by a fraction of
  # the learning rate (3e-4); atol 1e-6 is 0.3% of one step, while a wrong
  # member's gradient would be off by whole steps.
  config = TINY.replace(steps_per_call=10, jit_compile=True)
  seed = None if source == 'in_graph' else 1
  together = _fqe_learner([policy_a, policy_b], dataset, config, seed)
  alone = [_fqe_learner([p], dataset, config, seed)
           for p in (policy_a, policy_b)]
  for _ in range(3):
    fetches = together.step()
    for k, single in enumerate(alone):
      own = single.step()
      for key in ('critic_loss', 'q_mean'):
        np.testing.assert_allclose(fetches[key][k], own[key][0], rtol=1e-5)
  assert together.num_steps == alone[0].num_steps == 30
  for k, single in enumerate(alone):
    got = together.critic.member(k).variables
    want = single.critic.member(0).variables
    assert len(got) == len(want)
    for x, y in zip(got, want):
      np.testing.assert_allclose(x.numpy(), y.numpy(), rtol=1e-5, atol=1e-6)
  # The two policies' critics did move apart.
  assert not np.allclose(together.critic.member(0).variables[-1].numpy(),
                         together.critic.member(1).variables[-1].numpy())


def test_an_iterator_feeds_the_whole_run(dataset):
  iterator = tf_dataset.make_iterator(dataset, TINY.batch_size, seed=1)
  result = fqe.fitted_q_evaluation(policy_a, dataset, TINY,
                                   iterator=iterator)
  assert result.fqe_steps == 200
  assert [p.fqe_steps for p in result.curve] == [100, 200]
  assert np.isfinite(result.statistics.v_s0)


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
  data = _irregular(dataset) if irregular else dataset
  evaluated = [policies_lib.as_evaluated_policy(p, i)
               for i, p in enumerate([policy_a, policy_b])]
  learner = learning.FQELearner(evaluated, data, TINY)
  learner.step(100)
  batched = learner.member_statistics([0, 1])
  for k, policy in enumerate(evaluated):
    own = statistics.compute_statistics(learner.q_fn(k), policy.numpy_fn,
                                        data, TINY.discount)
    for key in ('v_s0', 'avg_q', 'td_err'):
      assert getattr(batched[k], key) == pytest.approx(
          getattr(own, key), rel=1e-5, abs=1e-6)
    for key, entry in own.soft_opc.items():
      assert batched[k].soft_opc[key].value == pytest.approx(
          entry.value, rel=1e-5, abs=1e-6)
  assert batched[0].v_s0 != pytest.approx(batched[1].v_s0, rel=1e-3)


@pytest.mark.heavy
@pytest.mark.parametrize('chunk_size', [1, 7])
def test_statistics_do_not_depend_on_the_chunks(dataset, chunk_size):
  # The statistics are summed chunk by chunk (memory O(K), not O(K * N)):
  # chunks of 2 and 14 rows cut through episodes, so a chunk's last Q(s',
  # pi(s')) comes from the next chunk's first row, and initial states fall
  # in every chunk; the irregular rows send ends and starts to the fallbacks.
  from agents.fqe import member_statistics  # pylint: disable=g-import-not-at-top
  data = _irregular(dataset)
  evaluated = [policies_lib.as_evaluated_policy(p, i)
               for i, p in enumerate([policy_a, policy_b])]
  learner = learning.FQELearner(evaluated, data, TINY)
  learner.step(100)
  next_actions = np.stack([
      policies_lib.policy_actions(p, np.asarray(
          data.transitions.next_observation, np.float32)) for p in evaluated])
  chunked = member_statistics.MemberStatistics(
      learner.critic, evaluated, data, next_actions, TINY.discount,
      chunk_size=chunk_size)
  whole, whole_s0 = learner.member_statistics.statistics_and_initial_values(
      [0, 1])
  got, got_s0 = chunked.statistics_and_initial_values([0, 1])
  # To float32 precision: the critic's rows in calls of other sizes.
  np.testing.assert_allclose(got_s0, whole_s0, rtol=1e-5)
  for k in range(2):
    for key in ('v_s0', 'avg_q', 'td_err'):
      assert getattr(got[k], key) == pytest.approx(
          getattr(whole[k], key), rel=1e-5, abs=1e-6)
    for key, entry in whole[k].soft_opc.items():
      assert got[k].soft_opc[key].value == pytest.approx(
          entry.value, rel=1e-5, abs=1e-6)


@pytest.mark.heavy
def test_replicates_count_against_the_critics_per_graph(dataset,
                                                       monkeypatch):
  from agents.fqe import run  # pylint: disable=g-import-not-at-top
  sizes = []
  real = run.run_fqe

  def recording(group, *args, **kwargs):
    sizes.append(len(group))
    return real(group, *args, **kwargs)

  monkeypatch.setattr(run, 'run_fqe', recording)
  config = TINY.replace(num_replicates=2)
  grouped = fqe.vectorized_fitted_q_evaluation(
      [policy_a, policy_b, policy_a], dataset, config, max_policies=4)
  assert sizes == [2, 1]  # 4 critics a graph: 2 policies of 2 replicates
  # A policy's replicates do not depend on its graph mates.
  first, third = (grouped[i].statistics.replicates for i in (0, 2))
  np.testing.assert_allclose(first.v_s0_replicates, third.v_s0_replicates,
                             rtol=1e-4)
