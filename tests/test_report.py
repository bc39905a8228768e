"""The report: hand-checked metrics, files, selection-only and mid-run modes."""

import base64
import copy
import csv
import json
import os
import shutil
import tempfile

from absl.testing import absltest
import markupsafe
import numpy as np
import pytest
from scipy import stats as scipy_stats

from evaluation.report import figures
from evaluation import report
from evaluation.report import data as report_data
from evaluation.report import demo as report_demo
from evaluation.report import catalogue
from evaluation.report import json_file as report_json
from evaluation.report import schema as report_schema
from evaluation.report import recommendation
from evaluation.report import records
from tests import html_text

RUN = {'task': 'cartpole_swingup', 'grid': 'tiny', 'discount': 0.99,
       'dataset': {'path': '/data/cartpole', 'summary': {'episodes': 3}}}


def _stats(v, td=1.0, opc=None):
  return {'v_s0': v, 'avg_q': v, 'td_err': td,
          'soft_opc': {'p50': {'threshold': 1.0,
                               'value': v if opc is None else opc}}}


def _policy(pid, algorithm, actual, orl, ope, td=1.0):
  return {'policy_id': pid, 'algorithm': algorithm, 'hparams': {'lr': 1e-3},
          'learner_steps': 100, 'actual_value': actual,
          'actual_value_stderr': None if actual is None else 0.1,
          'gt_episodes': 0 if actual is None else 10,
          'statistics': {'orl': _stats(orl, td), 'ope': _stats(ope, td)}}


def _hand_policies():
  return [_policy('a', 'bc', 10.0, orl=20.0, ope=9.0, td=3.0),
          _policy('b', 'bc', 5.0, orl=30.0, ope=6.0, td=1.0),
          _policy('c', 'crr', 8.0, orl=9.0, ope=8.5, td=2.0),
          _policy('d', 'crr', None, orl=1.0, ope=100.0, td=0.5)]


def _hand_records():
  return [records.ReportPolicy.from_json(p) for p in _hand_policies()]


def _tempdir(test):
  path = tempfile.mkdtemp(prefix='ohs_report_')
  test.addCleanup(shutil.rmtree, path, ignore_errors=True)
  return path


def _metric(rep, critic, statistic, algorithm):
  [m] = [m for m in rep['metrics'] if (m['critic'], m['statistic'],
                                       m['algorithm']) ==
         (critic, statistic, algorithm)]
  return m


def _selection(rep, critic, statistic):
  [s] = [s for s in rep['selection']
         if (s['critic'], s['statistic']) == (critic, statistic)]
  return s


class HandBuiltReportTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    self.rep = report_json.build_report(RUN, _hand_policies(), num_resamples=50)

  def test_metrics_use_the_policies_with_ground_truth(self):
    rep = self.rep
    report_schema.validate_report(rep)
    self.assertEqual(rep['mode'], 'full')
    # 2 critics x (v_s0, soft_opc_p50, avg_q, td_err) x (bc, crr, all).
    self.assertLen(rep['metrics'], 2 * 4 * 3)
    ope = _metric(rep, 'ope', 'v_s0', 'all')
    self.assertEqual(ope['n_policies'], 3)
    self.assertAlmostEqual(ope['spearman'], 1.0)
    self.assertAlmostEqual(ope['abs_error'], 2.5 / 3)
    self.assertAlmostEqual(ope['overestimation'], 0.5 / 3)
    orl = _metric(rep, 'orl', 'v_s0', 'all')
    # Ranks [2, 3, 1] vs [3, 1, 2]: 1 - 6 * 6 / (3 * 8) = -0.5.
    self.assertAlmostEqual(orl['spearman'], -0.5)
    self.assertEqual(orl['regret_at_k'], {'1': 5.0, '3': 0.0, '5': 0.0})
    self.assertAlmostEqual(orl['normalized_regret_at_k']['1'], 0.5)
    self.assertAlmostEqual(orl['median_regret'], 2.0)
    self.assertAlmostEqual(orl['normalized_median_regret'], 0.2)
    self.assertIsNone(_metric(rep, 'orl', 'avg_q', 'all')['abs_error'])

  def test_td_err_ranks_ascending(self):
    m = _metric(self.rep, 'orl', 'td_err', 'all')
    # td_err [3, 1, 2] against actual [10, 5, 8]: ascending ranks reversed.
    self.assertAlmostEqual(m['spearman'], -1.0)
    self.assertEqual(m['regret_at_k']['1'], 5.0)
    self.assertEqual(_selection(self.rep, 'orl', 'td_err')['policy_id'], 'd')

  def test_per_algorithm_groups(self):
    bc = _metric(self.rep, 'ope', 'v_s0', 'bc')
    self.assertEqual(bc['n_policies'], 2)
    self.assertAlmostEqual(bc['spearman'], 1.0)
    crr = _metric(self.rep, 'ope', 'v_s0', 'crr')
    self.assertEqual(crr['n_policies'], 1)
    self.assertIsNone(crr['spearman'])
    self.assertEqual(crr['regret_at_k']['1'], 0.0)

  def test_selection_and_recommendation_rank_every_policy(self):
    pick = _selection(self.rep, 'ope', 'v_s0')
    self.assertEqual(pick['policy_id'], 'd')  # No ground truth, still picked.
    self.assertIsNone(pick['regret'])
    pick = _selection(self.rep, 'orl', 'v_s0')
    self.assertEqual((pick['policy_id'], pick['actual_value'],
                      pick['regret']), ('b', 5.0, 5.0))
    self.assertAlmostEqual(pick['normalized_regret'], 0.5)
    rec = self.rep['recommendation']
    self.assertEqual((rec['critic'], rec['statistic'], rec['fallback']),
                     ('ope', 'v_s0', False))
    self.assertEqual([t['policy_id'] for t in rec['top_k']],
                     ['d', 'a', 'c', 'b'])
    self.assertEqual(self.rep['best_policy']['policy_id'], 'a')
    self.assertEqual(self.rep['rankings']['orl']['v_s0'],
                     ['b', 'a', 'c', 'd'])

  def test_ties_go_to_the_smaller_id_whatever_the_input_order(self):
    policies = _hand_policies()
    policies[1]['statistics']['ope']['v_s0'] = 100.0  # b ties with d.
    picks = []
    for order in (policies, policies[::-1]):
      rep = report_json.build_report(RUN, order, num_resamples=10)
      picks.append(_selection(rep, 'ope', 'v_s0')['policy_id'])
      self.assertEqual([p['policy_id'] for p in rep['policies']],
                       ['a', 'b', 'c', 'd'])
    self.assertEqual(picks, ['b', 'b'])

  def test_best_soft_opc_threshold_is_the_best_correlated(self):
    policies = _hand_policies()
    for p, good, bad in zip(policies, (3, 1, 2, 0), (1, 3, 2, 0)):
      for critic in ('orl', 'ope'):
        p['statistics'][critic]['soft_opc'] = {
            'p50': {'threshold': 1.0, 'value': bad},
            'p90': {'threshold': 2.0, 'value': good}}
    rep = report_json.build_report(RUN, policies, num_resamples=10)
    self.assertEqual(rep['soft_opc_best_threshold'],
                     {'orl': 'soft_opc_p90', 'ope': 'soft_opc_p90'})
    self.assertAlmostEqual(
        _metric(rep, 'ope', 'soft_opc_p90', 'all')['spearman'], 1.0)
    self.assertAlmostEqual(
        _metric(rep, 'ope', 'soft_opc_p50', 'all')['spearman'], -1.0)
    self.assertEqual(_metric(rep, 'ope', 'soft_opc_p90', 'all')[
        'threshold_value'], 2.0)

  def test_fqe_rank_correlation_per_step_count(self):
    curves = [{'policy_id': pid, 'fqe_steps': steps,
               'statistics': _stats(v)}
              for steps, values in ((10, (1, 3, 2)), (20, (3, 1, 2)))
              for pid, v in zip('abc', values)]
    rows = report_data.fqe_rank_correlation(_hand_records(), curves)
    got = {(r['fqe_steps'], r['algorithm']): r['spearman'] for r in rows}
    self.assertAlmostEqual(got[(10, 'all')], -1.0)
    self.assertAlmostEqual(got[(20, 'all')], 1.0)
    self.assertAlmostEqual(got[(20, 'bc')], 1.0)
    self.assertIsNone(got[(20, 'crr')])  # One policy: undefined.

  def test_a_converged_fit_keeps_its_last_estimate_at_later_steps(self):
    # Actual values a 10, b 5, c 8. 'a' converged at 10 steps (estimate 9);
    # b and c go on to 20.
    curves = [{'policy_id': pid, 'fqe_steps': steps, 'statistics': _stats(v)}
              for pid, steps, v in (('a', 10, 9.0), ('b', 10, 8.5),
                                    ('c', 10, 8.0), ('b', 20, 4.0),
                                    ('c', 20, 6.0))]
    rows = report_data.fqe_rank_correlation(_hand_records(), curves)
    got = {r['fqe_steps']: r for r in rows if r['algorithm'] == 'all'}
    self.assertEqual(got[20]['n_policies'], 3)
    # At 20: a 9, b 4, c 6 against 10, 5, 8: the same order.
    self.assertAlmostEqual(got[20]['spearman'], 1.0)
    self.assertAlmostEqual(got[20]['mean_v_s0'], (9 + 4 + 6) / 3)
    self.assertAlmostEqual(got[10]['spearman'], 0.5)  # 9, 8.5, 8

  def test_bad_input_is_one_clear_error(self):
    policies = _hand_policies()
    del policies[1]['algorithm']
    with self.assertRaisesRegex(ValueError, r"policies\[1\] has no "
                                r"'algorithm'"):
      report_json.build_report(RUN, policies)
    policies = _hand_policies() + _hand_policies()[:1]
    with self.assertRaisesRegex(ValueError, "'a' appears twice"):
      report_json.build_report(RUN, policies)

  def test_schema_names_what_is_broken(self):
    broken = copy.deepcopy(self.rep)
    del broken['metrics'][3]['spearman_ci']
    with self.assertRaisesRegex(ValueError, r'metrics\[3\] lacks spearman_ci'):
      report_schema.validate_report(broken)
    broken = copy.deepcopy(self.rep)
    del broken['policies'][0]['statistics']['ope']['td_err']
    with self.assertRaisesRegex(ValueError, 'statistics.ope lacks td_err'):
      report_schema.validate_report(broken)
    broken = copy.deepcopy(self.rep)
    broken['policies'][0]['actual_value'] = 'high'
    with self.assertRaisesRegex(ValueError, 'actual_value must be a number'):
      report_schema.validate_report(broken)


class MidRunTest(absltest.TestCase):

  def test_missing_fqe_and_ground_truth_are_left_out(self):
    policies = _hand_policies()
    del policies[0]['statistics']['ope']
    rep = report_json.build_report(RUN, policies, num_resamples=10)
    report_schema.validate_report(rep)
    self.assertEqual(rep['counts'], {'policies': 4, 'with_ground_truth': 3,
                                     'with_orl': 4, 'with_ope': 3,
                                     'with_model': 0})
    self.assertEqual(_metric(rep, 'ope', 'v_s0', 'all')['n_policies'], 2)
    self.assertEqual(_metric(rep, 'orl', 'v_s0', 'all')['n_policies'], 3)
    self.assertEqual(rep['rankings']['ope']['v_s0'], ['d', 'c', 'b'])

  def test_without_any_fqe_the_pick_falls_back_to_orl(self):
    policies = _hand_policies()
    for p in policies:
      p['statistics'].pop('ope')
    rec = report_json.build_report(RUN, policies, num_resamples=10)[
        'recommendation']
    self.assertEqual((rec['critic'], rec['fallback']), ('orl', True))
    self.assertEqual(rec['policy']['policy_id'], 'b')


class ColourTest(absltest.TestCase):

  def test_paper_colours_and_a_new_algorithm(self):
    colours = figures.algorithm_colours(['bc', 'crr', 'd4pg', 'iql', 'td3bc'])
    self.assertEqual(
        [colours[a] for a in ('bc', 'crr', 'd4pg')],
        ['#e53935', '#44a047', '#1e88e5'])
    self.assertEqual([colours['iql'], colours['td3bc']],
                     list(figures.FALLBACK_PALETTE[:2]))
    self.assertEqual(figures.algorithm_colours(['BC'])['BC'], '#e53935')
    policies = _hand_policies()
    policies[2]['algorithm'] = policies[3]['algorithm'] = 'iql'
    rep = report_json.build_report(RUN, policies, num_resamples=10)
    self.assertEqual(rep['algorithms'], ['bc', 'iql'])
    self.assertEqual(_metric(rep, 'ope', 'v_s0', 'iql')['n_policies'], 1)


class WrittenReportTest(absltest.TestCase):

  @pytest.mark.heavy
  def test_full_report_files_agree(self):
    run, policies, fqe_curves, curves = report_demo.synthetic_sweep(
        cells_per_algorithm=2)
    run = dict(run, stages=[{'kind': 'train', 'stage': 'training',
                             'tasks': 6, 'span_minutes': 12.25,
                             'mean_task_seconds': 40.0}])
    out = _tempdir(self)
    paths = report.write_report(out, run, policies, fqe_curves, curves,
                                num_resamples=100)
    for name in ('index_html', 'report_json', 'policies_csv', 'metrics_csv',
                 'estimates_vs_actual', 'overestimation', 'rank_correlation',
                 'regret_at_5', 'rank_vs_fqe_steps', 'learner_curves'):
      self.assertTrue(os.path.getsize(paths[name]) > 0, name)
    with open(paths['report_json']) as f:
      rep = json.load(f)
    report_schema.validate_report(rep)
    # Spearman and regret@1 of OPE V(s0) over all policies, by hand.
    ope = np.array([p.statistics['ope']['v_s0'] for p in policies])
    actual = np.array([p.actual_value for p in policies])
    m = _metric(rep, 'ope', 'v_s0', 'all')
    self.assertAlmostEqual(m['spearman'],
                           scipy_stats.spearmanr(ope, actual).correlation)
    self.assertAlmostEqual(m['regret_at_k']['1'],
                           actual.max() - actual[np.argmax(ope)])
    low, high = m['spearman_ci']
    self.assertLessEqual(low, m['spearman'])
    self.assertLessEqual(m['spearman'], high)
    # CSVs hold the same content.
    with open(paths['policies_csv']) as f:
      rows = list(csv.DictReader(f))
    self.assertEqual([r['policy_id'] for r in rows],
                     [p.policy_id for p in policies])
    self.assertAlmostEqual(float(rows[0]['ope_v_s0']), ope[0], places=6)
    self.assertEqual(rows[0]['hparams.hidden_size'], '64')
    with open(paths['metrics_csv']) as f:
      rows = list(csv.DictReader(f))
    self.assertLen(rows, len(rep['metrics']))
    [row] = [r for r in rows if (r['critic'], r['statistic'],
                                 r['algorithm']) == ('ope', 'v_s0', 'all')]
    self.assertAlmostEqual(float(row['spearman']), m['spearman'])
    # The page embeds every PNG it lists, byte for byte.
    with open(paths['index_html']) as f:
      page = f.read()
    self.assertEqual(page.count('src="data:image/png;base64,'),
                     len(rep['figures']))
    with open(paths['rank_correlation'], 'rb') as f:
      self.assertIn(base64.b64encode(f.read()).decode(), page)
    self.assertIn(rep['recommendation']['policy']['policy_id'], page)
    self.assertIn('Recommended policy', page)
    self.assertNotIn('Selection only', page)
    self.assertIn('training 12.2 min (6 tasks, 40 s each).',
                  html_text.text_of(page))
    # One catalogue names the files, report.json and the page's figures
    # (all but those of sections this report has none of).
    drawn = [f for f in catalogue.FIGURES if f.applies(rep)]
    self.assertEqual(rep['figures'], {f.name: f.file for f in drawn})
    for entry in drawn:
      self.assertEqual(paths[entry.name], os.path.join(out, entry.file))
      self.assertIn(f'<div class="fig" id="{entry.name}"', page)
      caption = (f'<b>{markupsafe.escape(entry.title)}.</b> '
                 f'{markupsafe.escape(entry.caption)}')
      self.assertTrue(caption in page, caption)

  def test_failed_tasks_are_listed_at_the_top(self):
    run, policies, _, _ = report_demo.synthetic_sweep(
        cells_per_algorithm=1, ground_truth=False)
    run = dict(run, failed_tasks=[
        {'task_id': 'fqe/bc_x-20', 'error': 'FQEDivergedError: NaN at step 2'},
        {'task_id': 'train/crr_y', 'error': 'its worker died each time'}])
    out = _tempdir(self)
    paths = report.write_report(out, run, policies, num_resamples=10)
    with open(paths['index_html']) as f:
      page = f.read()
    self.assertIn('2 task(s) failed for good', page)
    listed = page.index('id="failed-tasks"')
    for task in run['failed_tasks']:
      self.assertIn(f'<li><code>{task["task_id"]}</code>: {task["error"]}',
                    page)
    # Above the recommendation, the first thing after the header.
    self.assertLess(listed, page.index('Recommended policy'))

  def test_selection_only_report(self):
    run, policies, _, _ = report_demo.synthetic_sweep(
        cells_per_algorithm=2, ground_truth=False)
    out = _tempdir(self)
    paths = report.write_report(out, run, policies, num_resamples=100)
    with open(paths['report_json']) as f:
      rep = json.load(f)
    report_schema.validate_report(rep)
    self.assertEqual(rep['mode'], 'selection_only')
    self.assertEqual(rep['metrics'], [])
    self.assertIsNone(rep['best_policy'])
    self.assertNotIn('estimates_vs_actual', paths)
    self.assertIn('orl_vs_ope', paths)
    ope = [p.statistics['ope']['v_s0'] for p in policies]
    self.assertEqual(rep['recommendation']['policy']['policy_id'],
                     policies[int(np.argmax(ope))].policy_id)
    for critic in ('orl', 'ope'):
      for key in rep['statistic_keys']:
        self.assertLen(rep['rankings'][critic][key], len(policies))
    with open(paths['metrics_csv']) as f:
      self.assertLen(list(csv.reader(f)), 1)  # Header only.
    with open(paths['index_html']) as f:
      page = f.read()
    self.assertIn('no metric', page)
    self.assertIn('Rank of each policy by every statistic', page)


def _bootstrapped_policies():
  """Five policies with FQE's bootstrap keys; d's FQE stopped at the cap."""
  rows = (  # id, algorithm, actual, ORL, OPE replicates, std, 90% CI.
      ('a', 'bc', 10.0, 20.0, [8.0, 9.0, 10.0], 1.0, [8.0, 11.0]),
      ('b', 'bc', 5.0, 30.0, [5.5, 6.0, 6.5], 0.5, [5.5, 6.5]),
      ('c', 'crr', 8.0, 9.0, [8.0, 8.5, 9.0], 0.5, [7.5, 9.0]),
      ('d', 'crr', 3.0, 1.0, [2.0, 14.0, 26.0], 6.0, [4.0, 24.0]),
      ('e', 'd4pg', 7.0, 50.0, [8.0, 12.0, 16.0], 4.0, [6.0, 18.0]))
  policies = []
  for pid, algorithm, actual, orl, replicates, std, ci in rows:
    policy = _policy(pid, algorithm, actual, orl=orl,
                     ope=float(np.mean(replicates)))
    policy['statistics']['ope'].update(
        v_s0_std=std, v_s0_ci=ci, confidence=0.9,
        v_s0_replicates=replicates, num_replicates=len(replicates),
        fqe_steps=12000 if pid == 'd' else 4000, converged=pid != 'd')
    policies.append(policy)
  return policies


def _written(test, policies):
  """(paths, report.json, index.html) of a report written for the policies."""
  paths = report.write_report(_tempdir(test), RUN, policies, num_resamples=10)
  with open(paths['report_json']) as f:
    rep = json.load(f)
  report_schema.validate_report(rep)
  with open(paths['index_html']) as f:
    return paths, rep, f.read()


def _strategy(rep, name):
  [s] = [s for s in rep['strategies'] if s['name'] == name]
  return s


class StrategiesReportTest(absltest.TestCase):
  """Strategies, calibration and convergence on five policies, by hand."""

  def setUp(self):
    super().setUp()
    self.rep = report_json.build_report(RUN, _bootstrapped_policies(),
                                        num_resamples=10)

  def test_each_strategy_picks_and_regrets_as_by_hand(self):
    report_schema.validate_report(self.rep)
    self.assertEqual(self.rep['schema_version'], 2)
    # The best actual value is a's 10. argmax_mean: means [9, 6, 8.5, 14,
    # 12] pick d (3); within CRR d over c: regret 8 - 3 over 8.
    # lower_confidence_bound: [7.355, 5.1775, 7.6775, 4.13, 5.42] picks c (8).
    # replicate_quantile (0.05, position 0.1 of 3): [8.1, 5.55, 8.05, 3.2,
    # 8.4] picks e (7). rank_consensus: OPE ranks [3, 5, 4, 1, 2], ORL ranks
    # [3, 2, 4, 5, 1], means [3, 3.5, 4, 3, 1.5]: e (and d over c in CRR).
    want = {'argmax_mean': ('d', 0.7, {'bc': 0.0, 'crr': 0.625}),
            'lower_confidence_bound': ('c', 0.2, {'bc': 0.0, 'crr': 0.0}),
            'replicate_quantile': ('e', 0.3, {'bc': 0.0, 'crr': 0.0}),
            'rank_consensus': ('e', 0.3, {'bc': 0.0, 'crr': 0.625}),
            # No distance from the data is known here: the LCB's pick.
            'near_data_lcb': ('c', 0.2, {'bc': 0.0, 'crr': 0.0}),
            # No model-based estimate: near_data_lcb's pick for the default
            # and pessimistic_min (and model_lcb is left out).
            'model_mean': ('c', 0.2, {'bc': 0.0, 'crr': 0.0}),
            'pessimistic_min': ('c', 0.2, {'bc': 0.0, 'crr': 0.0})}
    self.assertEqual([s['name'] for s in self.rep['strategies']], list(want))
    for name, (pick, regret1, within) in want.items():
      s = _strategy(self.rep, name)
      self.assertEqual(s['pick']['policy_id'], pick, name)
      self.assertAlmostEqual(s['pick']['normalized_regret'], regret1,
                             msg=name)
      got = s['regret']
      self.assertEqual(got['all']['n_policies'], 5)
      self.assertAlmostEqual(got['all']['normalized_regret_at_k']['1'],
                             regret1, msg=name)
      self.assertEqual(got['all']['normalized_regret_at_k']['5'], 0.0)
      for group, value in within.items():
        self.assertAlmostEqual(got[group]['normalized_regret_at_k']['1'],
                               value, msg=(name, group))
    self.assertAlmostEqual(
        _strategy(self.rep, 'lower_confidence_bound')['scores']['d'],
        14.0 - 1.645 * 6.0)
    self.assertEqual(_strategy(self.rep, 'argmax_mean')['regret']['all'][
        'regret_at_k']['1'], 7.0)

  def test_near_data_strategy_ranks_the_near_half_against_the_best_of_all(
      self):
    policies = _bootstrapped_policies()
    for p, d in zip(policies, (0.1, 0.2, 0.9, 0.3, 1.0)):
      p['data_distance'] = d
    run = dict(RUN, dataset=dict(RUN['dataset'], mean_discounted_return=4.0))
    rep = report_json.build_report(run, policies, num_resamples=10)
    report_schema.validate_report(rep)
    # Median distance 0.3: a, b, d are near; their LCBs 7.355, 5.1775, 4.13.
    s = _strategy(rep, 'near_data_lcb')
    self.assertEqual(s['pick']['policy_id'], 'a')
    self.assertIsNone(s['scores']['c'])
    got = s['regret']['all']
    self.assertEqual((got['n_policies'], got['n_ranked']), (5, 3))
    self.assertEqual(got['normalized_regret_at_k']['1'], 0.0)
    self.assertEqual(got['worst_at_k']['3'], 3.0)  # min(10, 5, 3)
    self.assertAlmostEqual(got['sharpe_ratio_at_k']['3'],
                           (10.0 - 4.0) / np.sqrt(26.0 / 3.0))
    self.assertIsNone(got['sharpe_ratio_at_k']['1'])
    # Within CRR only d is near: regret against c, the best CRR (8).
    crr = s['regret']['crr']
    self.assertEqual((crr['n_policies'], crr['n_ranked']), (2, 1))
    self.assertAlmostEqual(crr['normalized_regret_at_k']['1'], 5.0 / 8.0)
    self.assertEqual(rep['recommendation']['policy']['policy_id'], 'a')
    self.assertEqual([p['data_distance'] for p in rep['policies']],
                     [0.1, 0.2, 0.9, 0.3, 1.0])
    # d, the highest mean (14), far from the data: the why says so.
    for p, dist in zip(policies, (0.1, 0.2, 0.9, 1.0, 0.3)):
      p['data_distance'] = dist
    rec = report_json.build_report(run, policies,
                                   num_resamples=10)['recommendation']
    self.assertEqual(rec['policy']['policy_id'], 'a')
    self.assertIn('it passes over d, whose mean V(s0) 14 is higher than the '
                  "pick's 9 but which acts farther from the data (distance 1)",
                  rec['why'])
    self.assertNotIn('bootstrap candidate', rec['why'])
    # No near policy has an interval: ranked by the mean, and the why says so.
    for p in policies:
      if p['policy_id'] in 'abe':
        p['statistics']['ope'].update(v_s0_std=None, v_s0_ci=None,
                                      v_s0_replicates=[], num_replicates=1)
    rec = report_json.build_report(run, policies,
                                   num_resamples=10)['recommendation']
    self.assertEqual(rec['policy']['policy_id'], 'e')  # means 9, 6, 12
    self.assertIn('none of the policies near the data is a bootstrap '
                  'candidate', rec['why'])

  def test_recommendation_uses_the_default_strategy_with_its_interval(self):
    rec = self.rep['recommendation']
    self.assertEqual((rec['strategy'], rec['fallback'], rec['confidence']),
                     ('pessimistic_min', False, 0.9))  # no model: near_data_lcb
    self.assertEqual(rec['policy']['policy_id'], 'c')
    self.assertEqual(rec['policy']['interval'], [7.5, 9.0])
    self.assertEqual(rec['policy']['v_s0_std'], 0.5)
    self.assertEqual([t['policy_id'] for t in rec['top_k']],
                     ['c', 'a', 'e', 'b', 'd'])
    # c's interval starts at 7.5; a's (to 11), e's (18) and d's (24) reach
    # it, b's (to 6.5) does not: four near-ties, settled online.
    self.assertEqual(rec['decision']['shortlist'], ['c', 'a', 'e', 'd'])
    self.assertIs(rec['decision']['settled'], False)
    self.assertIn('The top 4 cannot be told apart offline',
                  rec['decision']['sentence'])
    self.assertEqual(rec['decision']['command'],
                     'ohs-select --workdir=WORKDIR --online_episodes=50')
    self.assertIn('passes over d, whose mean V(s0) 14 is higher than the '
                  "pick's 8.5 but which this strategy ranks at 5.", rec['why'])
    self.assertTrue(rec['why'].endswith('.'))
    self.assertNotRegex(rec['why'][:-1], r'\.\s')  # One sentence.
    rep = report_json.build_report(RUN, _bootstrapped_policies(),
                                   num_resamples=10, strategy='argmax_mean')
    self.assertEqual(rep['recommendation']['policy']['policy_id'], 'd')
    self.assertIn('asked to use', rep['recommendation']['why'])
    with self.assertRaisesRegex(report_json.ReportError,
                                r"strategy 'best' is unknown; choose one of "):
      report_json.build_report(RUN, _bootstrapped_policies(), strategy='best')

  def test_calibration_counts_the_intervals_that_hold_the_actual_value(self):
    # Inside: a (10 in [8, 11]), c (8 in [7.5, 9]), e (7 in [6, 18]); out:
    # b (5 below 5.5), d (3 below 4).
    cal = self.rep['calibration']
    self.assertEqual(cal['confidence'], 0.9)
    got = {g: (v['n_inside'], v['n_policies'], v['share_inside'])
           for g, v in cal['by_algorithm'].items()}
    self.assertEqual(got, {'all': (3, 5, 0.6), 'bc': (1, 2, 0.5),
                           'crr': (1, 2, 0.5), 'd4pg': (1, 1, 1.0)})
    self.assertAlmostEqual(cal['by_algorithm']['all']['mean_width'],
                           (3 + 1 + 1.5 + 20 + 12) / 5)

  def test_convergence_lists_the_policies_stopped_at_the_cap(self):
    self.assertEqual(self.rep['convergence'], {
        'n_fqe': 5, 'n_reported': 5, 'n_converged': 4, 'n_not_converged': 1,
        'not_converged': [{'policy_id': 'd', 'algorithm': 'crr',
                           'fqe_steps': 12000}]})

  @pytest.mark.heavy
  def test_page_and_csvs_show_strategies_intervals_and_convergence(self):
    paths, _, page = _written(self, _bootstrapped_policies())
    table = page[page.index('id="strategies_table"'):]
    table = table[:table.index('</table>')]
    # Header and 7 strategies (model_lcb needs model estimates).
    self.assertEqual(table.count('<tr'), 1 + 7)
    self.assertIn('<td class="l">lower_confidence_bound</td>', table)
    self.assertIn('id="pick-interval">90% interval 7.5 to 9</span>', page)
    self.assertIn(self.rep['recommendation']['why'].replace("'", '&#39;'),
                  page)
    text = html_text.text_of(page)
    self.assertIn('FQE did not converge for 1 of 5 policies', text)
    policies = page[page.index('id="policies_table"'):]
    self.assertEqual(policies.count('<tr class="unconverged">'), 1)
    row = policies[policies.index('<tr class="unconverged">'):]
    self.assertIn('<code>d</code>', row[:row.index('</tr>')])
    self.assertIn('&#9888; not converged', row[:row.index('</tr>')])
    self.assertIn('Calibration: 3 of 5 policies (60%)', text)
    self.assertIn('calibration', paths)
    self.assertIn('strategies', paths)
    with open(paths['strategies_csv']) as f:
      rows = {(r['strategy'], r['algorithm']): r for r in csv.DictReader(f)}
    self.assertLen(rows, 7 * 4)  # Strategies x (bc, crr, d4pg, all).
    row = rows[('lower_confidence_bound', 'all')]
    self.assertEqual((row['recommended'], row['pick_policy_id']),
                     ('False', 'c'))
    self.assertEqual(rows[('near_data_lcb', 'all')]['recommended'], 'False')
    self.assertEqual(rows[('pessimistic_min', 'all')]['recommended'],
                     'True')
    self.assertEqual(rows[('model_mean', 'all')]['recommended'], 'False')
    self.assertAlmostEqual(float(row['normalized_regret_at_1']), 0.2)
    self.assertEqual(float(row['pick_interval_low']), 7.5)
    with open(paths['policies_csv']) as f:
      [d] = [r for r in csv.DictReader(f) if r['policy_id'] == 'd']
    self.assertEqual((d['converged'], d['fqe_steps'], d['ope_v_s0_ci_high']),
                     ('False', '12000', '24.0'))
    self.assertAlmostEqual(float(d['score_lower_confidence_bound']), 4.13)

  def test_old_statistics_without_bootstrap_still_render(self):
    paths, rep, page = _written(self, _hand_policies())
    rec = rep['recommendation']
    self.assertEqual((rec['policy']['policy_id'], rec['policy']['interval']),
                     ('d', None))
    self.assertIn('no policy has bootstrap replicates', rec['why'])
    # Without a spread every strategy but rank_consensus is the mean.
    for name in ('argmax_mean', 'lower_confidence_bound',
                 'replicate_quantile'):
      self.assertEqual(_strategy(rep, name)['pick']['policy_id'], 'd')
    self.assertEqual(rep['calibration']['by_algorithm']['all'],
                     {'n_policies': 0, 'n_inside': 0, 'share_inside': None,
                      'mean_width': None})
    self.assertEqual(rep['convergence']['n_reported'], 0)
    self.assertNotIn('calibration', paths)
    self.assertIn('strategies', paths)
    self.assertIn('id="strategies_table"', page)
    self.assertNotIn('id="pick-interval"', page)
    self.assertNotIn('id="convergence"', page)
    self.assertNotIn('class="unconverged"', page)

  def test_selection_only_shows_the_picks_interval(self):
    policies = _bootstrapped_policies()
    for p in policies:
      p['actual_value'] = p['actual_value_stderr'] = None
    paths, rep, page = _written(self, policies)
    self.assertEqual(rep['mode'], 'selection_only')
    self.assertEqual(rep['recommendation']['policy']['interval'], [7.5, 9.0])
    self.assertIsNone(_strategy(rep, 'argmax_mean')['regret']['all'][
        'normalized_regret_at_k']['1'])
    self.assertNotIn('calibration', paths)
    self.assertNotIn('strategies', paths)
    self.assertIn('Selection only', page)
    self.assertIn('id="pick-interval">90% interval 7.5 to 9</span>', page)
    self.assertIn('id="strategies_table"', page)
    self.assertNotIn('norm. regret@1', page)


class GroundTruthReliabilityTest(absltest.TestCase):
  """The split-half check of the ground truth, by hand."""

  def _policies(self, second_halves):
    firsts = [1.0, 2.0, 3.0, 4.0]
    policies = []
    for i, (first, second) in enumerate(zip(firsts, second_halves)):
      policy = _policy(f'p{i}', 'bc' if i < 2 else 'crr', (first + second) / 2,
                       orl=float(i), ope=float(i))
      policy['gt_episodes'] = 100
      policy['actual_value_halves'] = [first, second]
      policies.append(policy)
    return policies

  def test_halves_that_agree_rank_and_do_not_warn(self):
    # Ranks 1 2 3 4 against 1 3 2 4: 1 - 6 * 2 / (4 * 15) = 0.8.
    rep = report_json.build_report(RUN, self._policies([1.0, 3.0, 2.0, 4.0]),
                                   num_resamples=10)
    reliability = rep['ground_truth_reliability']
    groups = {g['algorithm']: g for g in reliability['groups']}
    self.assertAlmostEqual(groups['all']['split_half_spearman'], 0.8)
    self.assertEqual(groups['all']['n_policies'], 4)
    self.assertIsNone(groups['bc']['split_half_spearman'])  # 2 policies
    self.assertEqual(reliability['episodes_per_half'], 50)
    self.assertIsNone(reliability['warning'])

  @pytest.mark.heavy
  def test_halves_that_disagree_warn_in_json_html_and_tables(self):
    policies = self._policies([4.0, 3.0, 2.0, 1.0])  # reversed: -1
    _, rep, html = _written(self, policies)
    reliability = rep['ground_truth_reliability']
    self.assertAlmostEqual(reliability['groups'][-1]['split_half_spearman'],
                           -1.0)
    self.assertIn('Spearman -1.00', reliability['warning'])
    self.assertIn('--gt_episodes, now 100', reliability['warning'])
    self.assertIn('id="gt-reliability"', html)
    _, _, quiet = _written(self, self._policies([1.0, 2.0, 3.0, 4.0]))
    self.assertNotIn('id="gt-reliability"', quiet)

  def test_without_halves_there_is_no_check(self):
    rep = report_json.build_report(RUN, _hand_policies(), num_resamples=10)
    self.assertIsNone(rep['ground_truth_reliability'])

  def test_the_results_database_halves_even_and_odd_episodes(self):
    from launch import report_policies  # pylint: disable=g-import-not-at-top
    from launch import results_store  # pylint: disable=g-import-not-at-top
    store = results_store.ResultsStore(
        results_store.results_path(_tempdir(self)))
    store.add_policy('p', 'c', 'bc', {}, 10, '/nowhere')
    store.add_ground_truth('p', {'mean': 5.5, 'stderr': 1.0,
                                 'discounted_returns': [0.0, 10.0, 2.0, 10.0,
                                                        4.0]})
    store.add_policy('q', 'c', 'bc', {}, 10, '/nowhere')
    store.add_ground_truth('q', {'mean': 1.0, 'stderr': None,
                                 'discounted_returns': [1.0]})
    by_id = {p.policy_id: p for p in report_policies.from_store(store)}
    self.assertEqual(by_id['p'].actual_value_halves, [2.0, 10.0])
    self.assertIsNone(by_id['q'].actual_value_halves)
    store.close()


class ResultsDatabaseTest(absltest.TestCase):
  """Renders from a synthetic results.sqlite the way `ohs-report` does."""

  @pytest.mark.heavy
  def test_workdir_report_with_and_without_ground_truth(self):
    from launch import workdir_report  # pylint: disable=g-import-not-at-top
    from launch import results_store  # pylint: disable=g-import-not-at-top
    run, policies, fqe_curves, _ = report_demo.synthetic_sweep(
        cells_per_algorithm=1)
    policies = [p.to_json() for p in policies]  # written as a sweep's rows
    workdir = _tempdir(self)
    store = results_store.ResultsStore(results_store.results_path(workdir))
    data_path = os.path.join(workdir, 'data')  # a machine path, as a sweep's
    store.init_run({'task': run['task'], 'grid': {'name': 'tiny'},
                    'discount': 0.99, 'dataset': {
                        'path': data_path,
                        'summary': {'episodes': 3, 'path': data_path}}})
    for p in policies:
      store.add_policy(p['policy_id'], p['cell_id'], p['algorithm'],
                       p['hparams'], p['learner_steps'],
                       os.path.join(workdir, 'policies', p['policy_id']))
      store.add_statistics(p['policy_id'], 'orl', 0, p['statistics']['orl'])
    for point in fqe_curves:
      store.add_statistics(point['policy_id'], 'ope', point['fqe_steps'],
                           point['statistics'])
    paths = workdir_report.write_workdir_report(workdir, store)
    with open(paths['report_json']) as f:
      rep = json.load(f)
    self.assertEqual(rep['mode'], 'selection_only')
    self.assertEqual((rep['task'], rep['grid']), (run['task'], 'tiny'))
    for p in policies:
      store.add_ground_truth(p['policy_id'], {
          'mean': p['actual_value'], 'stderr': 1.0,
          'discounted_returns': [p['actual_value']] * 4})
    paths = workdir_report.write_workdir_report(workdir, store)
    with open(paths['report_json']) as f:
      rep = json.load(f)
    report_schema.validate_report(rep)
    self.assertEqual(rep['mode'], 'full')
    self.assertEqual(rep['counts']['with_ground_truth'], len(policies))
    steps = sorted({r['fqe_steps'] for r in rep['fqe_rank_correlation']})
    self.assertEqual(steps, [250, 500, 1000])
    self.assertIn('rank_vs_fqe_steps', paths)
    self.assertNotIn('mean_discounted_return', rep['dataset'])
    # Policy paths are relative to the workdir: no machine path is shared.
    self.assertEqual({p['path'] for p in rep['policies']},
                     {f'policies/{p["policy_id"]}' for p in policies})
    self.assertNotIn(workdir, json.dumps(rep))
    self.assertEqual((rep['dataset']['path'],
                      rep['dataset']['summary']['path']), ('data', 'data'))
    with open(paths['policies_csv']) as f:
      self.assertNotIn(workdir, f.read())
    with open(paths['index_html']) as f:
      self.assertNotIn(workdir, f.read())
    # The data's value, as the coordinator stores it, beside the best policy.
    store.set_run_value(results_store.DATASET_VALUES,
                        {'mean_discounted_return': 12.5})
    paths = workdir_report.write_workdir_report(workdir, store)
    with open(paths['report_json']) as f:
      rep = json.load(f)
    self.assertEqual(rep['dataset']['mean_discounted_return'], 12.5)
    best = max(p['actual_value'] for p in policies)
    with open(paths['index_html']) as f:
      page = ' '.join(f.read().split())
    self.assertIn('mean discounted return 12.5 (the best policy: '
                  f'{best:.4g})', page)
    store.close()


if __name__ == '__main__':
  absltest.main()


def test_decision_settles_only_when_no_interval_reaches_the_pick():
  top = [{'policy_id': 'p', 'interval': [5.0, 7.0]},
         {'policy_id': 'q', 'interval': [1.0, 4.9]},
         {'policy_id': 'r', 'interval': None}]
  got = recommendation.decision(top)
  assert (got['shortlist'], got['settled'], got['command']) == (['p'], True,
                                                                None)
  top[1]['interval'] = [1.0, 5.0]  # reaches the pick's lower end exactly
  got = recommendation.decision(top)
  assert got['shortlist'] == ['p', 'q'] and got['settled'] is False
  assert got['sentence'].startswith('The top 2 cannot be told apart')
  got = recommendation.decision([{'policy_id': 'p', 'interval': None}])
  assert got['shortlist'] is None and 'No interval' in got['sentence']


class ModelFitTimeTest(absltest.TestCase):

  def test_a_loaded_model_s_stage_names_its_fit_time(self):
    """A rerun that only loaded the kept model shows the load (1 s) in the
    model fit stage; the page says the fit itself took 35.6 min."""
    from evaluation.report import html_page  # pylint: disable=g-import-not-at-top
    run = dict(RUN, model_fit={'steps': 15000, 'seconds': 2137.0,
                               'mean_validation_log_likelihood': 75.6,
                               'train_episodes': 1800,
                               'validation_episodes': 200},
               stages=[{'kind': 'model', 'stage': 'model fit', 'tasks': 1,
                        'span_minutes': 0.02, 'mean_task_seconds': 1.0}])
    rep = report_json.build_report(run, _hand_policies(), num_resamples=10)
    text = html_text.text_of(html_page.render_html(rep, []))
    self.assertIn('The dynamics model: 15000 updates in 35.6 min', text)
    self.assertIn('model fit 0.0 min (1 tasks, 1 s each: the kept model '
                  'loaded, its fit took 35.6 min)', text)
    # A run that fitted it says nothing of a load.
    run['stages'][0].update(span_minutes=35.6, mean_task_seconds=2137.0)
    rep = report_json.build_report(run, _hand_policies(), num_resamples=10)
    text = html_text.text_of(html_page.render_html(rep, []))
    self.assertNotIn('kept model loaded', text)
