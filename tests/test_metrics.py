"""Ranking metrics against hand-computed examples, ties and bootstrap CIs."""

from absl.testing import absltest
import numpy as np
from scipy import stats as scipy_stats

from evaluation import metrics


class SpearmanTest(absltest.TestCase):

  def test_one_swap(self):
    # Ranks [1, 2, 3, 4] vs [1, 3, 2, 4]: 1 - 6 * 2 / (4 * 15) = 0.8.
    self.assertAlmostEqual(
        metrics.spearman([1, 2, 3, 4], [10, 30, 20, 40]), 0.8)

  def test_ties_get_average_ranks(self):
    # Ranks [1.5, 1.5, 3, 4] vs [1, 2, 3, 4]: 4.5 / sqrt(4.5 * 5).
    self.assertAlmostEqual(metrics.spearman([1, 1, 2, 3], [1, 2, 3, 4]),
                           np.sqrt(0.9))

  def test_lower_is_better_ranks_ascending(self):
    self.assertAlmostEqual(
        metrics.spearman([4, 3, 2, 1], [1, 2, 3, 4], higher_is_better=False),
        1.0)
    self.assertAlmostEqual(metrics.spearman([4, 3, 2, 1], [1, 2, 3, 4]), -1.0)

  def test_undefined_cases_are_nan(self):
    self.assertTrue(np.isnan(metrics.spearman([1, 1, 1], [1, 2, 3])))
    self.assertTrue(np.isnan(metrics.spearman([1], [1])))

  def test_bad_inputs_are_clear_errors(self):
    with self.assertRaisesRegex(ValueError, 'one of each per policy'):
      metrics.spearman([1, 2], [1, 2, 3])
    with self.assertRaisesRegex(ValueError, 'without ground truth'):
      metrics.spearman([1, 2], [1, np.nan])
    with self.assertRaisesRegex(ValueError, 'k must be at least 1'):
      metrics.regret_at_k([1, 2], [1, 2], k=0)


class RegretTest(absltest.TestCase):

  STATISTIC = [0.9, 0.8, 0.1, 0.5, 0.2]
  ACTUAL = [3., 1., 10., 4., 2.]

  def test_regret_at_k(self):
    # Best is 10. Top 1 = {3}, top 3 = {3, 1, 4}, top 5 = everything.
    got = [metrics.regret_at_k(self.STATISTIC, self.ACTUAL, k)
           for k in (1, 3, 5, 50)]
    self.assertEqual(got, [7.0, 6.0, 0.0, 0.0])
    got = [metrics.normalized_regret_at_k(self.STATISTIC, self.ACTUAL, k)
           for k in (1, 3, 5)]
    np.testing.assert_allclose(got, [0.7, 0.6, 0.0])

  def test_ties_go_to_the_policy_given_first(self):
    self.assertEqual(metrics.regret_at_k([1, 1, 0], [0, 5, 2], k=1), 5.0)
    self.assertEqual(metrics.regret_at_k([1, 1, 0], [5, 0, 2], k=1), 0.0)
    np.testing.assert_array_equal(metrics.top_k([2, 1, 2, 1], 3), [0, 2, 1])

  def test_nan_statistic_ranks_last(self):
    self.assertEqual(metrics.regret_at_k([np.nan, 0.1], [10, 1], k=1), 9.0)
    np.testing.assert_array_equal(
        metrics.selection_order([np.nan, 3, 1], higher_is_better=False),
        [2, 1, 0])

  def test_a_policy_not_ranked_is_never_in_the_top_k(self):
    # Only policies 1 and 2 are ranked: top 3 is those two, and regret is
    # against the best of all (10, unranked).
    stat, actual = [np.nan, 0.5, 0.2, np.nan], [10., 4., 6., 1.]
    np.testing.assert_array_equal(metrics.top_k(stat, 3), [1, 2])
    self.assertEqual(metrics.regret_at_k(stat, actual, k=1), 6.0)
    self.assertEqual(metrics.regret_at_k(stat, actual, k=3), 4.0)
    self.assertTrue(np.isnan(metrics.regret_at_k([np.nan] * 2, [1., 2.], 1)))

  def test_worst_and_sharpe_ratio_at_k(self):
    # Top 3 by STATISTIC: actual 3, 1, 4. worst@3 = 1; best@3 = 4, std@3 =
    # std([3, 1, 4]) = sqrt(14/9); behaviour value 2: (4 - 2) / std.
    self.assertEqual(metrics.worst_at_k(self.STATISTIC, self.ACTUAL, 3), 1.0)
    self.assertEqual(metrics.worst_at_k(self.STATISTIC, self.ACTUAL, 1), 3.0)
    self.assertAlmostEqual(
        metrics.sharpe_ratio_at_k(self.STATISTIC, self.ACTUAL, 3, 2.0),
        2.0 / np.sqrt(14.0 / 9.0))
    # One policy, equal values or no behaviour value: undefined.
    for args in ((self.STATISTIC, self.ACTUAL, 1, 2.0),
                 ([1., 2.], [5., 5.], 2, 0.0),
                 (self.STATISTIC, self.ACTUAL, 3, float('nan'))):
      self.assertTrue(np.isnan(metrics.sharpe_ratio_at_k(*args)), args)

  def test_lower_is_better_picks_the_smallest(self):
    self.assertEqual(
        metrics.regret_at_k([0.1, 5.0], [1, 10], k=1, higher_is_better=False),
        9.0)

  def test_median_policy_regret(self):
    self.assertEqual(metrics.median_regret([1, 2, 3, 10]), 7.5)
    self.assertEqual(metrics.normalized_median_regret([1, 2, 3, 10]), 0.75)
    self.assertEqual(metrics.median_regret([10, 1, 5]), 5.0)

  def test_zero_best_value_normalises_to_nan(self):
    self.assertTrue(np.isnan(metrics.normalized_regret_at_k([1, 2], [0, -1],
                                                            k=1)))


class ErrorTest(absltest.TestCase):

  def test_absolute_and_signed_error(self):
    self.assertEqual(metrics.abs_error([2, 0], [1, 1]), 1.0)
    self.assertEqual(metrics.overestimation([2, 0], [1, 1]), 0.0)
    self.assertEqual(metrics.overestimation([3, 2], [1, 1]), 1.5)


class BootstrapTest(absltest.TestCase):

  def _policies(self, n, seed):
    rng = np.random.default_rng(seed)
    actual = rng.uniform(0, 100, size=n)
    return actual + rng.normal(0, 25, size=n), actual

  def test_intervals_contain_the_point_estimate(self):
    statistic, actual = self._policies(40, seed=1)
    ci = metrics.bootstrap_intervals(statistic, actual, ks=(1, 5))
    rho = metrics.spearman(statistic, actual)
    self.assertLess(ci['spearman'][0], rho)
    self.assertLess(rho, ci['spearman'][1])
    for k in (1, 5):
      low, high = ci['normalized_regret_at_k'][k]
      point = metrics.normalized_regret_at_k(statistic, actual, k)
      self.assertLessEqual(low, point)
      self.assertLessEqual(point, high)
      self.assertLess(low, high)

  def test_intervals_shrink_with_more_policies(self):
    widths = []
    for n in (10, 40, 160):
      statistic, actual = self._policies(n, seed=2)
      low, high = metrics.bootstrap_intervals(statistic, actual)['spearman']
      widths.append(high - low)
    self.assertGreater(widths[0], widths[1])
    self.assertGreater(widths[1], widths[2])
    self.assertLess(widths[2], widths[0] / 2)

  def test_perfect_statistic_and_seeds(self):
    actual = np.arange(8.0)
    ci = metrics.bootstrap_intervals(actual * 2, actual, ks=(1,))
    self.assertEqual(ci['spearman'], (1.0, 1.0))
    self.assertEqual(ci['normalized_regret_at_k'][1], (0.0, 0.0))
    statistic, actual = self._policies(20, seed=3)
    a = metrics.bootstrap_intervals(statistic, actual, seed=7)
    b = metrics.bootstrap_intervals(statistic, actual, seed=7)
    c = metrics.bootstrap_intervals(statistic, actual, seed=8)
    self.assertEqual(a, b)
    self.assertNotEqual(a['spearman'], c['spearman'])

  def test_lower_is_better_interval_mirrors(self):
    statistic, actual = self._policies(30, seed=4)
    up = metrics.bootstrap_intervals(statistic, actual)['spearman']
    down = metrics.bootstrap_intervals(-statistic, actual,
                                       higher_is_better=False)['spearman']
    np.testing.assert_allclose(up, down)

  def test_rowwise_spearman_matches_scipy_with_ties(self):
    rng = np.random.default_rng(5)
    statistic = rng.integers(0, 4, size=[6, 9]).astype(float)
    actual = rng.normal(size=[6, 9])
    # pylint: disable=protected-access
    got = metrics._rowwise_spearman(statistic, actual)
    want = [scipy_stats.spearmanr(s, a).correlation
            for s, a in zip(statistic, actual)]
    np.testing.assert_allclose(got, want)
    np.testing.assert_array_equal(
        metrics._average_ranks(statistic),  # pylint: disable=protected-access
        scipy_stats.rankdata(statistic, axis=1))


class SplitHalvesTest(absltest.TestCase):

  def test_even_and_odd_episodes_by_hand(self):
    # Episodes 0, 2 (1 and 5) and 1, 3 (3 and 7).
    self.assertEqual(metrics.split_halves([1.0, 3.0, 5.0, 7.0]), [3.0, 5.0])
    # An odd count gives the even half one more episode: (1 + 3) / 2 and 2.
    self.assertEqual(metrics.split_halves([1.0, 2.0, 3.0]), [2.0, 2.0])

  def test_fewer_than_two_returns_have_no_halves(self):
    self.assertIsNone(metrics.split_halves([4.0]))
    self.assertIsNone(metrics.split_halves([]))
    self.assertIsNone(metrics.split_halves(None))


if __name__ == '__main__':
  absltest.main()
