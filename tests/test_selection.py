"""Each selection strategy against a hand computation."""

import math
import os

from absl.testing import absltest
import numpy as np

from evaluation import selection

NAN = float('nan')


def _estimates():
  # Policy 0: good and sure; 1: highest mean, widest spread; 2: no bootstrap
  # (screened out of the bootstrap candidates); 3: FQE not finished.
  return selection.Estimates.of(
      mean=[10.0, 12.0, 11.0, NAN],
      std=[1.0, 4.0, NAN, 1.0],
      replicates=[[8.0, 9.0, 10.0, 11.0, 12.0],
                  [2.0, 6.0, 12.0, 18.0, 22.0],
                  [NAN] * 5,
                  [NAN] * 5],
      orl=[30.0, 5.0, 40.0, 0.0])


class StrategyTest(absltest.TestCase):

  def assertScores(self, got, want):
    self.assertEqual(np.isnan(got).tolist(), np.isnan(want).tolist())
    np.testing.assert_allclose(got[~np.isnan(want)],
                               np.asarray(want)[~np.isnan(want)])

  def test_argmax_mean_is_the_mean(self):
    got = selection.argmax_mean(_estimates())
    self.assertScores(got, [10.0, 12.0, 11.0, NAN])
    self.assertEqual(selection.pick(got), 1)

  def test_lower_confidence_bound(self):
    got = selection.lower_confidence_bound(_estimates())
    # 10 - 1.645 * 1, 12 - 1.645 * 4; policy 2 is no candidate.
    self.assertScores(got, [8.355, 5.42, NAN, NAN])
    self.assertEqual(selection.pick(got), 0)
    got = selection.lower_confidence_bound(_estimates(), z=0.25)
    self.assertScores(got, [9.75, 11.0, NAN, NAN])
    self.assertEqual(selection.pick(got), 1)
    tied = selection.Estimates.of([10.0, 11.0], std=[2.0, 6.0])
    # 10 - 1 = 11 - 3 = 9 at z = 0.5: the first wins.
    self.assertEqual(selection.pick(
        selection.lower_confidence_bound(tied, z=0.5)), 0)

  def test_replicate_quantile(self):
    # Linear interpolation at position q * (B - 1): 0.2 for q = 0.05.
    got = selection.replicate_quantile(_estimates())
    self.assertScores(got, [8.0 + 0.2 * 1.0, 2.0 + 0.2 * 4.0, NAN, NAN])
    self.assertEqual(selection.pick(got), 0)
    got = selection.replicate_quantile(_estimates(), q=0.5)  # The medians.
    self.assertScores(got, [10.0, 12.0, NAN, NAN])
    with self.assertRaisesRegex(ValueError, r'q must be a quantile'):
      selection.replicate_quantile(_estimates(), q=5)

  def test_rank_consensus(self):
    # Over policies 0-2: OPE ranks [3, 1, 2], ORL ranks [2, 3, 1].
    got = selection.rank_consensus(_estimates())
    self.assertScores(got, [-2.5, -2.0, -1.5, NAN])
    self.assertEqual(selection.pick(got), 2)
    # Without ORL for policy 2: OPE rank alone (2); ORL ranks 0, 1: [1, 2].
    e = _estimates()
    e = selection.Estimates.of(e.mean, e.std, e.replicates,
                               orl=[30.0, 5.0, NAN, 0.0])
    self.assertScores(selection.rank_consensus(e), [-2.0, -1.5, -2.0, NAN])

  def test_without_bootstrap_every_strategy_is_the_mean_or_its_rank(self):
    mean = [3.0, 1.0, 2.0]
    e = selection.Estimates.of(mean)
    for name in ('argmax_mean', 'lower_confidence_bound',
                 'replicate_quantile'):
      self.assertScores(selection.scores(name, e), mean)
    self.assertScores(selection.scores('rank_consensus', e),
                      [-1.0, -3.0, -2.0])

  def test_near_data_keeps_the_nearer_half_by_the_median(self):
    e = _estimates()
    # Policy 3 (no OPE mean) is left out of the median: median of
    # [0.2, 0.9, 0.5] is 0.5, so policies 0 and 2 are near.
    e = selection.Estimates.of(e.mean, e.std, e.replicates, e.orl,
                               data_distance=[0.2, 0.9, 0.5, 0.1])
    self.assertEqual(selection.near_data(e).tolist(),
                     [True, False, True, False])
    # Near and a bootstrap candidate: only policy 0, by its LCB; policy 1's
    # higher mean is far from the data.
    self.assertScores(selection.near_data_lcb(e), [8.355, NAN, NAN, NAN])
    # No near policy has a spread: the near ones rank by their mean.
    far = selection.Estimates.of(e.mean, e.std, e.replicates, e.orl,
                                 data_distance=[0.9, 0.2, 0.5, None])
    self.assertEqual(selection.near_data(far).tolist(),
                     [False, True, True, False])
    self.assertScores(selection.near_data_lcb(
        selection.Estimates.of(far.mean, [NAN, NAN, NAN, 1.0],
                               data_distance=far.data_distance)),
                      [NAN, 12.0, 11.0, NAN])
    # Without any distance it is the lower confidence bound.
    self.assertScores(selection.near_data_lcb(_estimates()),
                      selection.lower_confidence_bound(_estimates()))

  def test_registry_and_pick(self):
    self.assertIn(selection.DEFAULT_STRATEGY, selection.STRATEGIES)
    for name, (fn, description) in selection.STRATEGIES.items():
      self.assertTrue(callable(fn) and description, name)
      self.assertLen(selection.scores(name, _estimates()), 4)
    with self.assertRaisesRegex(ValueError, r"'best' is unknown; choose one "
                                r'of argmax_mean, '):
      selection.scores('best', _estimates())
    self.assertIsNone(selection.pick([NAN, NAN]))
    self.assertIsNone(selection.pick([]))
    self.assertEqual(selection.pick([NAN, 1.0, 3.0, 3.0]), 2)

  def test_model_agreement_is_the_mean_pairwise_spearman_of_the_members(self):
    # Members A and B order four policies alike (rho 1); C swaps the top two:
    # rho(A, C) = 1 - 6 * (1 + 1) / (4 * 15) = 0.8, so the mean is 2.6 / 3.
    # Policy 4 has no OPE mean, so it does not count (its values would break
    # the agreement).
    members = [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [3.0, 3.0, 4.0],
               [4.0, 4.0, 3.0], [0.0, 9.0, -9.0]]
    agree = selection.Estimates.of(
        mean=[1.0, 2.0, 3.0, 4.0, NAN], model=np.mean(members, 1),
        model_members=members)
    self.assertAlmostEqual(selection.model_agreement(agree), 2.6 / 3)
    self.assertTrue(selection.model_usable(agree))
    self.assertScores(selection.model_mean(agree),
                      [1.0, 2.0, 10 / 3, 11 / 3, NAN])
    # C reversed: rho(A, C) = rho(B, C) = -1, mean (1 - 1 - 1) / 3 = -1/3,
    # below the threshold: the default is FQE's near_data_lcb, here the
    # mean (no distance, no bootstrap spread).
    members = [[1.0, 1.0, 4.0], [2.0, 2.0, 3.0], [3.0, 3.0, 2.0],
               [4.0, 4.0, 1.0]]
    disagree = selection.Estimates.of(
        mean=[5.0, 1.0, 2.0, 3.0], model=np.mean(members, 1),
        model_std=np.std(members, 1, ddof=1), model_members=members)
    self.assertAlmostEqual(selection.model_agreement(disagree), -1 / 3)
    self.assertFalse(selection.model_usable(disagree))
    self.assertScores(selection.model_mean(disagree), [5.0, 1.0, 2.0, 3.0])
    # The lower estimate keeps the disagreeing model (FQE caps it): min(OPE,
    # the members' mean 2, 7/3, 8/3, 3).
    self.assertScores(selection.pessimistic_min(disagree),
                      [2.0, 1.0, 2.0, 3.0])
    self.assertTrue(selection.model_ranks('pessimistic_min', disagree))
    self.assertFalse(selection.model_ranks('model_mean', disagree))
    # model_lcb is asked for by name and ranks by the model regardless:
    # 7/3 - 1.645 * 0.577 and 8/3 - 1.645 * 0.577 lead 2 - 1.645 * 1.732.
    self.assertEqual(selection.pick(selection.model_lcb(disagree)), 2)
    # Not known (no members recorded, one member, too few policies): the
    # model ranks, as before the rule.
    for unknown in (
        selection.Estimates.of(mean=[1.0, 2.0, 3.0], model=[3.0, 2.0, 1.0]),
        selection.Estimates.of(mean=[1.0, 2.0, 3.0], model=[3.0, 2.0, 1.0],
                               model_members=[[3.0], [2.0], [1.0]]),
        selection.Estimates.of(mean=[1.0, 2.0], model=[2.0, 1.0],
                               model_members=[[2.0, 1.0], [1.0, 2.0]])):
      self.assertIsNone(selection.model_agreement(unknown))
      self.assertTrue(selection.model_usable(unknown))
      self.assertEqual(selection.pick(selection.model_mean(unknown)), 0)

  def test_ohs_report_help_names_every_strategy_and_the_default(self):
    import subprocess  # pylint: disable=g-import-not-at-top
    import sys  # pylint: disable=g-import-not-at-top
    result = subprocess.run(
        [sys.executable, '-m', 'launch.report_cli', '--helpfull'],
        capture_output=True, text=True, check=False,
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    text = ' '.join((result.stdout + result.stderr).split())
    for name in selection.STRATEGIES:
      self.assertIn(name, text)
    self.assertIn(f'DEFAULT_STRATEGY, {selection.DEFAULT_STRATEGY}', text)
    self.assertTrue(math.isnan(selection.rank_consensus(
        selection.Estimates.of([NAN]))[0]))


if __name__ == '__main__':
  absltest.main()
