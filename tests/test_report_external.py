"""Reports of policies trained elsewhere: OPE only, no learner, by hand.

`ohs-sweep --policies=DIR` evaluates policies it did not train: their
algorithm is 'external', they have no hyperparameters, learner steps 0 and
only OPE (FQE) statistics, since they have no critic of their own. A sweep of
them only must show no ORL column, row or panel and say why in one sentence;
a sweep that mixes them with trained policies computes ORL over the trained
ones.
"""

import csv
import importlib.util
import json
import os
import shutil
import tempfile

from absl.testing import absltest
from PIL import Image
from scipy import stats as scipy_stats

from evaluation.report import figures
from evaluation import report
from evaluation.report import data as report_data
from evaluation.report import catalogue
from evaluation.report import json_file as report_json
from evaluation.report import schema as report_schema
from tests import html_text

RUN = {'task': 'cartpole_swingup', 'grid': 'tiny', 'discount': 0.99,
       'dataset': {'path': '/data/cartpole', 'summary': {'episodes': 3}}}
_SCRIPTS = os.path.join(os.path.dirname(os.path.dirname(__file__)), 'scripts')


def _stats(v, td=1.0):
  return {'v_s0': v, 'avg_q': v, 'td_err': td,
          'soft_opc': {'p50': {'threshold': 1.0, 'value': v}}}


def _external(pid, actual, ope):
  """A policy as ohs-sweep --policies stores it: OPE only, no learner."""
  return {'policy_id': pid, 'cell_id': pid, 'algorithm': 'external',
          'hparams': {}, 'learner_steps': 0, 'actual_value': actual,
          'actual_value_stderr': 0.1, 'gt_episodes': 10,
          'statistics': {'ope': _stats(ope)}}


def _trained(pid, algorithm, actual, orl, ope):
  return {'policy_id': pid, 'cell_id': pid, 'algorithm': algorithm,
          'hparams': {'lr': 1e-3}, 'learner_steps': 100,
          'actual_value': actual, 'actual_value_stderr': 0.1,
          'gt_episodes': 10,
          'statistics': {'orl': _stats(orl), 'ope': _stats(ope)}}


def _all_external():
  return [_external('p1', 1.0, 2.0), _external('p2', 3.0, 1.0),
          _external('p3', 2.0, 3.0), _external('p4', 5.0, 4.0)]


def _mixed():
  return [_trained('a', 'bc', 10.0, orl=20.0, ope=9.0),
          _trained('b', 'bc', 5.0, orl=30.0, ope=6.0),
          _trained('c', 'crr', 8.0, orl=9.0, ope=8.5),
          _external('x', 7.0, 12.0), _external('y', 2.0, 1.0),
          _external('z', 9.0, 10.0)]


def _written(add_cleanup, policies):
  """(paths, report.json, index.html, {csv name: rows}) of a written report.

  `add_cleanup` is a test's addCleanup or a class's addClassCleanup: one
  report serves every test of a class, which keeps them fast.
  """
  out = tempfile.mkdtemp(prefix='ohs_report_external_')
  add_cleanup(shutil.rmtree, out, ignore_errors=True)
  paths = report.write_report(out, RUN, policies, num_resamples=10)
  with open(paths['report_json']) as f:
    rep = json.load(f)
  report_schema.validate_report(rep)  # The file as other tools read it.
  with open(paths['index_html']) as f:
    page = f.read()
  tables = {}
  for name in ('policies_csv', 'metrics_csv', 'strategies_csv'):
    with open(paths[name]) as f:
      tables[name] = list(csv.DictReader(f))
  return paths, rep, page, tables


def _metric(rep, critic, statistic, algorithm):
  [m] = [m for m in rep['metrics'] if (m['critic'], m['statistic'],
                                       m['algorithm']) ==
         (critic, statistic, algorithm)]
  return m


def _strategy(rep, name):
  [s] = [s for s in rep['strategies'] if s['name'] == name]
  return s


def _load_results_tables():
  spec = importlib.util.spec_from_file_location(
      'results_tables', os.path.join(_SCRIPTS, 'results_tables.py'))
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


class AllExternalTest(absltest.TestCase):
  """Four policies trained elsewhere, OPE only."""

  @classmethod
  def setUpClass(cls):
    super().setUpClass()
    cls.paths, cls.rep, cls.page, cls.tables = _written(cls.addClassCleanup,
                                                        _all_external())

  def test_report_json_has_no_orl_and_says_why(self):
    rep = self.rep
    self.assertEqual(rep['critics'], ['ope'])
    self.assertEqual(rep['notes'], [report_data.NO_ORL_NOTE])
    self.assertEqual(
        report_data.NO_ORL_NOTE,
        'ORL statistics do not exist for policies trained elsewhere (they '
        'have no critic of their own), so only OPE (FQE) statistics are '
        'shown.')
    self.assertEqual({m['critic'] for m in rep['metrics']}, {'ope'})
    self.assertEqual({s['critic'] for s in rep['selection']}, {'ope'})
    self.assertEqual(list(rep['rankings']), ['ope'])
    self.assertEqual(rep['soft_opc_best_threshold'], {'ope': 'soft_opc_p50'})
    self.assertEqual(rep['counts']['with_orl'], 0)
    # 4 statistics x (external, all), none of them empty.
    self.assertLen(rep['metrics'], 4 * 2)
    self.assertEqual({m['n_policies'] for m in rep['metrics']}, {4})
    self.assertNotIn('"orl":', json.dumps(rep['metrics']))

  def test_external_is_a_group_and_spearman_is_by_hand(self):
    rep = self.rep
    self.assertEqual(rep['algorithms'], ['external'])
    # After the algorithms trained here, whatever their names; its colour
    # does not depend on theirs.
    self.assertEqual(report_data.ordered_algorithms(
        ['external', 'iql', 'crr', 'zeta']),
                     ['crr', 'iql', 'zeta', 'external'])
    for names in (['external'], ['bc', 'iql', 'external']):
      self.assertEqual(figures.algorithm_colours(names)['external'],
                       figures.EXTERNAL_COLOUR)
    self.assertNotIn(figures.EXTERNAL_COLOUR, figures.FALLBACK_PALETTE)
    self.assertEqual(figures.display_name('external'), 'External')
    # OPE [2, 1, 3, 4] against actual [1, 3, 2, 5]: ranks [2, 1, 3, 4] and
    # [1, 3, 2, 4], d^2 = 1 + 4 + 1 = 6: 1 - 6 * 6 / (4 * 15) = 0.4.
    for group in ('external', 'all'):
      self.assertAlmostEqual(
          _metric(rep, 'ope', 'v_s0', group)['spearman'], 0.4)
    self.assertAlmostEqual(
        _metric(rep, 'ope', 'v_s0', 'all')['spearman'],
        scipy_stats.spearmanr([2, 1, 3, 4], [1, 3, 2, 5]).correlation)
    m = _metric(rep, 'ope', 'v_s0', 'all')
    self.assertEqual(m['regret_at_k']['1'], 0.0)  # p4: highest both ways.
    self.assertAlmostEqual(m['abs_error'], (1 + 2 + 1 + 1) / 4)
    self.assertEqual(rep['best_policy']['policy_id'], 'p4')
    self.assertEqual(rep['calibration']['by_algorithm']['external'][
        'n_policies'], 0)  # No bootstrap intervals here.
    self.assertIn('external', _strategy(rep, 'argmax_mean')['regret'])

  def test_rank_consensus_falls_back_to_the_ope_ranks(self):
    consensus = _strategy(self.rep, 'rank_consensus')
    # OPE ranks, best first: p4 1, p3 2, p1 3, p2 4.
    self.assertEqual(consensus['scores'],
                     {'p1': -3.0, 'p2': -4.0, 'p3': -2.0, 'p4': -1.0})
    self.assertEqual(consensus['pick']['policy_id'],
                     _strategy(self.rep, 'argmax_mean')['pick']['policy_id'])
    self.assertIn('the OPE ranks alone', consensus['description'])

  def test_page_has_no_orl_column_no_learner_steps_and_the_sentence(self):
    page = self.page
    self.assertEqual(page.count(report_data.NO_ORL_NOTE), 1)
    self.assertIn('id="notes"', page)
    self.assertNotIn('<th>ORL ', page)
    self.assertNotIn('<td class="l">ORL</td>', page)
    self.assertNotIn('with ORL statistics', page)
    self.assertNotIn('the learner\'s own', page)
    text = html_text.text_of(page)
    self.assertNotIn('from both critics', text)
    self.assertIn('<th>OPE V(s0)</th>', page)
    # No learner here: no steps or hyperparameter columns, no "0 steps".
    self.assertNotIn('learner steps</th>', page)
    self.assertNotIn('hyperparameters</th>', page)
    self.assertNotIn('0 learner steps', page)
    self.assertNotIn('Hyperparameters:', page)
    self.assertIn('External, trained elsewhere),', text)
    self.assertIn(f'background: {figures.EXTERNAL_COLOUR}', page)
    self.assertIn('<th>External<br>norm. regret@1</th>', page)
    self.assertNotIn('>nan<', page.lower())

  def test_figures_have_no_orl_panels(self):
    self.assertNotIn('orl_vs_ope', self.paths)
    for name in ('estimates_vs_actual', 'overestimation', 'rank_correlation',
                 'regret_at_5', 'abs_error', 'strategies'):
      self.assertIn(name, self.paths)
    # One row (the OPE one) where a report with ORL has two: half the height.
    heights = {name: Image.open(self.paths[name]).size[1]
               for name in ('estimates_vs_actual', 'overestimation',
                            'rank_correlation')}
    self.assertEqual(heights, {
        'estimates_vs_actual': round(4.0 * figures.DPI),
        'overestimation': round(3.2 * figures.DPI),
        'rank_correlation': round(2.7 * figures.DPI)})
    self.assertEqual(Image.open(self.paths['abs_error']).size[0],
                     round(3.2 * figures.DPI))  # One panel wide.
    by_name = {f.name: f for f in catalogue.FIGURES}
    for name in ('estimates_vs_actual', 'overestimation', 'abs_error'):
      caption = by_name[name].caption_for(self.rep)
      self.assertNotIn('ORL', caption)
      self.assertIn(caption, self.page.replace('&#39;', '\''))

  def test_csvs_have_no_orl_columns_or_rows_and_no_zero_steps(self):
    policies = self.tables['policies_csv']
    self.assertEqual([r['policy_id'] for r in policies],
                     ['p1', 'p2', 'p3', 'p4'])
    self.assertEqual([c for c in policies[0] if c.startswith('orl_')], [])
    self.assertEqual([c for c in policies[0] if c.startswith('hparams.')],
                     [])
    self.assertEqual({r['learner_steps'] for r in policies}, {''})
    self.assertEqual([float(r['ope_v_s0']) for r in policies],
                     [2.0, 1.0, 3.0, 4.0])
    metrics = self.tables['metrics_csv']
    self.assertEqual({r['critic'] for r in metrics}, {'ope'})
    [row] = [r for r in metrics if (r['statistic'], r['algorithm']) ==
             ('v_s0', 'all')]
    self.assertAlmostEqual(float(row['spearman']), 0.4)
    self.assertEqual({r['algorithm'] for r in self.tables['strategies_csv']},
                     {'all', 'external'})

  def test_schema_rejects_orl_rows_the_report_does_not_show(self):
    broken = json.loads(json.dumps(self.rep))
    broken['metrics'][0]['critic'] = 'orl'
    with self.assertRaisesRegex(ValueError,
                                r"metrics\[0\]\.critic is 'orl'; the report "
                                'shows ope'):
      report_schema.validate_report(broken)
    broken = json.loads(json.dumps(self.rep))
    broken['notes'] = 'not a list'
    with self.assertRaisesRegex(ValueError, 'notes must be a list'):
      report_schema.validate_report(broken)
    older = json.loads(json.dumps(self.rep))
    del older['critics'], older['notes']
    report_schema.validate_report(older)  # Reports from before still pass.

  def test_results_tables_show_no_orl_rows_and_the_external_group(self):
    tables = _load_results_tables()
    ranking = tables.ranking_table(self.rep)
    self.assertEqual([line.split('|')[1].strip() for line in ranking[2:]],
                     ['OPE'] * len(tables.STATISTICS))
    self.assertEqual(
        [line.split('|')[1].strip() for line in tables.error_table(
            self.rep)[2:]], ['OPE', 'OPE'])
    claims = tables.claims(self.rep)
    self.assertIn('n/a (values missing)', claims[2])
    lonely = report_json.build_report(RUN, _all_external()[:1],
                                      num_resamples=10)
    self.assertIn('best cell - - - (-)', '\n'.join(tables.claims(lonely)))
    self.assertIn('external nregret@1 / @5',
                  tables.strategies_table(self.rep)[0])


class MixedTest(absltest.TestCase):
  """Three trained policies (ORL and OPE) and three external ones (OPE)."""

  @classmethod
  def setUpClass(cls):
    super().setUpClass()
    cls.paths, cls.rep, cls.page, cls.tables = _written(cls.addClassCleanup,
                                                        _mixed())

  def test_orl_is_over_the_trained_policies_ope_over_all(self):
    rep = self.rep
    self.assertEqual(rep['critics'], ['orl', 'ope'])
    self.assertEqual(rep['algorithms'], ['bc', 'crr', 'external'])
    orl = _metric(rep, 'orl', 'v_s0', 'all')
    self.assertEqual(orl['n_policies'], 3)
    # ORL [20, 30, 9] against actual [10, 5, 8]: 1 - 6 * 6 / (3 * 8).
    self.assertAlmostEqual(orl['spearman'], -0.5)
    ope = _metric(rep, 'ope', 'v_s0', 'all')
    self.assertEqual(ope['n_policies'], 6)
    # OPE ranks a 4 b 2 c 3 x 6 y 1 z 5, actual 6 2 4 3 1 5: d^2 = 14,
    # 1 - 6 * 14 / (6 * 35) = 0.6.
    self.assertAlmostEqual(ope['spearman'], 0.6)
    self.assertAlmostEqual(ope['regret_at_k']['1'], 3.0)  # x: 7 of best 10.
    external = _metric(rep, 'ope', 'v_s0', 'external')
    # x y z: OPE [12, 1, 10] against [7, 2, 9]: 1 - 6 * 2 / (3 * 8) = 0.5.
    self.assertEqual(external['n_policies'], 3)
    self.assertAlmostEqual(external['spearman'], 0.5)
    # No ORL row for the group that has no ORL; every other row is filled.
    self.assertEqual([m for m in rep['metrics'] if m['critic'] == 'orl' and
                      m['algorithm'] == 'external'], [])
    self.assertLen(rep['metrics'], 4 * 4 + 4 * 3)
    self.assertEqual({m['n_policies'] > 0 for m in rep['metrics']}, {True})
    self.assertEqual(rep['rankings']['orl']['v_s0'], ['b', 'a', 'c'])
    self.assertEqual([s['policy_id'] for s in rep['selection']
                      if s['statistic'] == 'v_s0'], ['b', 'x'])

  def test_the_note_counts_both_kinds(self):
    self.assertEqual(self.rep['notes'], [
        'ORL statistics do not exist for the 3 policies trained elsewhere '
        '(they have no critic of their own), so their ORL cells are empty '
        'and every ORL metric is over the 3 policies trained here that have '
        'them.'])
    self.assertIn(self.rep['notes'][0], self.page)

  def test_rank_consensus_averages_where_orl_exists(self):
    consensus = _strategy(self.rep, 'rank_consensus')
    # OPE ranks x 1 z 2 a 3 c 4 b 5 y 6; ORL ranks b 1 a 2 c 3.
    self.assertEqual(consensus['scores'], {
        'a': -2.5, 'b': -3.0, 'c': -3.5, 'x': -1.0, 'y': -6.0, 'z': -2.0})
    self.assertEqual(consensus['pick']['policy_id'], 'x')
    self.assertNotIn('alone', consensus['description'])

  def test_page_and_csvs_show_a_dash_where_external_policies_lack_a_value(
      self):
    page = self.page
    self.assertIn('<th>ORL V(s0)</th>', page)
    self.assertIn('learner steps</th>', page)
    self.assertIn('<td data-v="100">100</td>', page)  # trained policies' steps
    self.assertIn('<td class="muted" data-v="">-</td>', page)
    rows = {r['policy_id']: r for r in self.tables['policies_csv']}
    self.assertEqual((rows['a']['learner_steps'], rows['x']['learner_steps']),
                     ('100', ''))
    self.assertEqual((rows['a']['orl_v_s0'], rows['x']['orl_v_s0']),
                     ('20.0', ''))
    self.assertEqual((rows['a']['hparams.lr'], rows['x']['hparams.lr']),
                     ('0.001', ''))
    self.assertIn('orl_vs_ope', self.paths)  # drawn from the trained ones
    self.assertEqual(
        {(r['critic'], r['algorithm']) for r in self.tables['metrics_csv']},
        {(c, g) for c in ('orl', 'ope') for g in ('bc', 'crr', 'all')} |
        {('ope', 'external')})
    self.assertEqual(Image.open(self.paths['estimates_vs_actual']).size[1],
                     round(8.0 * figures.DPI))  # Both rows.

  def test_every_panel_lists_the_groups_in_one_order_all_last(self):
    # The ORL rows come first and have no external group: "all" must not
    # take its place.
    order = ['BC', 'CRR', 'External', 'All']
    for fig in (figures.rank_correlation(self.rep['metrics'],
                                         self.rep['soft_opc_best_threshold']),
                figures.abs_error(self.rep['metrics'])):
      for ax in fig.axes:
        if ax.get_visible():
          self.assertEqual([t.get_text() for t in ax.get_xticklabels()],
                           order)


class UnfinishedExternalTest(absltest.TestCase):

  def test_before_any_fqe_and_without_ground_truth_nothing_crashes(self):
    policies = _all_external()
    for p in policies:
      p['actual_value'] = p['actual_value_stderr'] = None
    policies[0]['statistics'] = {}
    policies[1]['statistics'] = {}
    _, rep, page, _ = _written(self.addCleanup, policies)
    self.assertEqual(rep['mode'], 'selection_only')
    self.assertEqual(rep['notes'], [report_data.NO_ORL_NOTE])
    self.assertEqual(rep['recommendation']['policy']['policy_id'], 'p4')
    self.assertIn(report_data.NO_ORL_NOTE, page)
    for p in policies:
      p['statistics'] = {}
    rep = report_json.build_report(RUN, policies, num_resamples=10)
    report_schema.validate_report(rep)
    self.assertEqual((rep['critics'], rep['recommendation'], rep['metrics']),
                     ([], None, []))
    self.assertEqual(rep['notes'], [report_data.NO_ORL_NOTE])


if __name__ == '__main__':
  absltest.main()
