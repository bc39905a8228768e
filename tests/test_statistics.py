"""Offline statistics against hand computations on a five-transition dataset."""

import collections

from absl.testing import absltest
import numpy as np

from agents import statistics

# Duck-typed stand-ins with the attribute names of offline.dataset.
Transitions = collections.namedtuple(
    'Transitions', 'observation action reward discount next_observation')
Episodes = collections.namedtuple(
    'Episodes', 'initial_observations returns lengths transition_episode')
Dataset = collections.namedtuple('Dataset', 'task path transitions episodes')


def _tiny_dataset():
  """Three episodes: returns 1, 2, 0; one true terminal (the second step)."""
  col = lambda *v: np.array(v, np.float32)[:, None]
  transitions = Transitions(
      observation=col(0, 1, 3, -1, 0),
      action=col(0.5, -0.5, 1.0, 0, 0),
      reward=np.array([1, 0, 2, 0, 0], np.float32),
      discount=np.array([1, 0, 1, 1, 1], np.float32),
      next_observation=col(1, 2, 4, 0, 1))
  episodes = Episodes(
      initial_observations=col(0, 3, -1),
      returns=np.array([1, 2, 0], np.float32),
      lengths=np.array([2, 1, 2]),
      transition_episode=np.array([0, 0, 1, 2, 2]))
  return Dataset('toy', '/nowhere', transitions, episodes)


def q_fn(obs, act):  # Q(s, a) = s + 2a
  return obs[:, 0] + 2 * act[:, 0]


def policy_fn(obs):  # pi_e(s) = s / 4, so Q(s, pi_e(s)) = 1.5 s
  return 0.25 * obs


class StatisticsTest(absltest.TestCase):

  def test_each_statistic_matches_hand_computation(self):
    stats = statistics.compute_statistics(
        q_fn, policy_fn, _tiny_dataset(), discount=0.9,
        soft_opc_percentiles=(25, 50))
    # Q(s0, pi(s0)) = 1.5 * [0, 3, -1].
    self.assertAlmostEqual(stats.v_s0, 1.0)
    # Q(s, pi(s)) = 1.5 * [0, 1, 3, -1, 0].
    self.assertAlmostEqual(stats.avg_q, 0.9)
    # Q(s,a) = [1, 0, 5, -1, 0]; targets r + 0.9 d 1.5 s' =
    # [2.35, 0, 7.4, 0, 1.35]; squared errors sum to 10.405.
    self.assertAlmostEqual(stats.td_err, 10.405 / 5, places=5)
    # Returns [1, 2, 0]: p25 = 0.5 (episodes 0, 1 succeed), p50 = 1 (only 1).
    self.assertEqual(set(stats.soft_opc), {'p25', 'p50'})
    self.assertAlmostEqual(stats.soft_opc['p25'].threshold, 0.5)
    self.assertAlmostEqual(stats.soft_opc['p25'].value, 2.0 - 1.0)
    self.assertAlmostEqual(stats.soft_opc['p50'].threshold, 1.0)
    self.assertAlmostEqual(stats.soft_opc['p50'].value, 5.0 - 1.0)

  def test_the_offline_dataset_class_works_as_is(self):
    from acme import types  # pylint: disable=g-import-not-at-top
    from offline import dataset  # pylint: disable=g-import-not-at-top
    toy = _tiny_dataset()
    data = dataset.OfflineDataset(
        task='toy', path='/nowhere',
        transitions=types.Transition(*toy.transitions, extras=()),
        episodes=dataset.EpisodeView(*toy.episodes))
    stats = statistics.compute_statistics(q_fn, policy_fn, data, 0.9)
    self.assertAlmostEqual(stats.v_s0, 1.0)
    self.assertAlmostEqual(stats.td_err, 10.405 / 5, places=5)

  def test_default_percentiles_follow_the_contract(self):
    stats = statistics.compute_statistics(q_fn, policy_fn, _tiny_dataset(),
                                          discount=0.9)
    self.assertEqual(list(stats.soft_opc), ['p50', 'p75', 'p90'])
    self.assertAlmostEqual(stats.soft_opc['p75'].threshold, 1.5)

  def test_terminal_discount_cuts_bootstrap(self):
    data = _tiny_dataset()
    no_terminal = data._replace(transitions=data.transitions._replace(
        discount=np.ones(5, np.float32)))
    stats = statistics.compute_statistics(q_fn, policy_fn, no_terminal, 0.9)
    # Step 2 now bootstraps 0.9 * 1.5 * 2 = 2.7: error 2.7 instead of 0.
    self.assertAlmostEqual(stats.td_err, (10.405 + 2.7**2) / 5, places=5)

  def test_chunking_gives_the_same_numbers(self):
    rng = np.random.default_rng(0)
    n, e = 103, 7
    obs = rng.normal(size=[n, 3]).astype(np.float32)
    episode = np.sort(rng.integers(0, e, size=n))
    episode[:e] = np.arange(e)
    episode.sort()
    returns = rng.normal(size=[e]).astype(np.float32)
    data = Dataset('toy', '', Transitions(
        obs, rng.uniform(-1, 1, size=[n, 2]).astype(np.float32),
        rng.normal(size=[n]).astype(np.float32),
        (rng.uniform(size=[n]) > 0.1).astype(np.float32),
        rng.normal(size=[n, 3]).astype(np.float32)), Episodes(
            obs[np.searchsorted(episode, np.arange(e))], returns,
            np.bincount(episode), episode))
    w = rng.normal(size=[3, 2]).astype(np.float32)
    calls = []

    def critic(o, a):
      calls.append(o.shape[0])
      return np.sum(o[:, :2] * a, axis=1) + o[:, 2]

    def policy(o):
      return np.tanh(o @ w)

    whole = statistics.compute_statistics(critic, policy, data, 0.99,
                                          chunk_size=1000)
    # One critic call per chunk; next states that do not continue into the
    # next row (all, here) get their own pass; s0 are rows, reused.
    self.assertEqual(calls, [2 * n, n])
    chunked = statistics.compute_statistics(critic, policy, data, 0.99,
                                            chunk_size=10)
    for key in ('v_s0', 'avg_q', 'td_err'):
      self.assertAlmostEqual(getattr(whole, key), getattr(chunked, key),
                             places=5)
    for key, value in whole.soft_opc.items():
      self.assertAlmostEqual(value.value, chunked.soft_opc[key].value,
                             places=5)
    # Direct evaluation, unchunked, of V(s0).
    s0 = data.episodes.initial_observations
    self.assertAlmostEqual(whole.v_s0,
                           float(np.mean(critic(s0, policy(s0)))), places=5)

  def test_next_states_of_continuing_episodes_are_reused(self):
    rng = np.random.default_rng(1)
    lengths = np.array([5, 1, 7, 3])
    n, e = lengths.sum(), lengths.size
    episode = np.repeat(np.arange(e), lengths)
    states = rng.normal(size=[n + e, 2]).astype(np.float32)
    # Episode i owns states[start + i : start + i + length + 1].
    begin = np.concatenate([[0], np.cumsum(lengths)[:-1]]) + np.arange(e)
    rows = np.concatenate([b + np.arange(l) for b, l in zip(begin, lengths)])
    data = Dataset('toy', '', Transitions(
        states[rows], rng.uniform(-1, 1, size=[n, 1]).astype(np.float32),
        rng.normal(size=[n]).astype(np.float32),
        np.where(np.arange(n) == n - 1, 0., 1.).astype(np.float32),
        states[rows + 1]), Episodes(
            states[begin], rng.normal(size=[e]).astype(np.float32), lengths,
            episode))
    calls = []

    def critic(o, a):
      calls.append(o.shape[0])
      return o[:, 0] * a[:, 0] + o[:, 1] ** 2

    def policy(o):
      return np.tanh(o[:, :1] - o[:, 1:])

    got = statistics.compute_statistics(critic, policy, data, 0.9)
    self.assertEqual(calls, [2 * n, e])  # Only the e episode ends again.
    t = data.transitions
    q_sa = critic(t.observation, t.action)
    q_next = critic(t.next_observation, policy(t.next_observation))
    s0 = data.episodes.initial_observations
    self.assertAlmostEqual(got.v_s0, np.mean(critic(s0, policy(s0))),
                           places=5)
    self.assertAlmostEqual(got.avg_q, np.mean(critic(
        t.observation, policy(t.observation))), places=5)
    self.assertAlmostEqual(got.td_err, np.mean(
        (t.reward + 0.9 * t.discount * q_next - q_sa) ** 2), places=5)

  def test_soft_opc_without_successful_episode_is_nan(self):
    value = statistics.soft_opc(np.array([1., 2.]), np.array([0, 1]),
                                np.array([3., 3.]), threshold=3.)
    self.assertTrue(np.isnan(value))

  def test_soft_opc_is_nan_in_production_when_no_episode_succeeds(self):
    # compute_statistics' streaming path (ValueSums), all returns equal: no
    # return is strictly above any percentile threshold, so every Soft OPC is
    # NaN, and the other three statistics are still numbers.
    toy = _tiny_dataset()
    flat = toy._replace(episodes=toy.episodes._replace(
        returns=np.array([2, 2, 2], np.float32)))
    stats = statistics.compute_statistics(q_fn, policy_fn, flat, 0.9)
    self.assertEqual(sorted(stats.soft_opc), ['p50', 'p75', 'p90'])
    for entry in stats.soft_opc.values():
      self.assertEqual(entry.threshold, 2.0)
      self.assertTrue(np.isnan(entry.value))
    self.assertAlmostEqual(stats.v_s0, 1.5 * np.mean([0, 3, -1]), places=5)

  def test_soft_opc_from_sums_is_the_hand_formula(self):
    # Successful rows' Q(s, a) sum 6 over 3 rows, overall mean 1: 6 / 3 - 1.
    self.assertAlmostEqual(statistics.soft_opc_from_sums(6.0, 3, 1.0), 1.0)
    self.assertTrue(np.isnan(statistics.soft_opc_from_sums(0.0, 0, 1.0)))

  def test_column_critic_output_is_accepted(self):
    stats = statistics.compute_statistics(
        lambda o, a: q_fn(o, a)[:, None], policy_fn, _tiny_dataset(), 0.9)
    self.assertAlmostEqual(stats.v_s0, 1.0)

  def test_critic_with_wrong_shape_is_a_clear_error(self):
    with self.assertRaisesRegex(ValueError, 'one mean Q value per row'):
      statistics.compute_statistics(lambda o, a: np.zeros([2]), policy_fn,
                                    _tiny_dataset(), 0.9)


if __name__ == '__main__':
  absltest.main()
