"""The model-based estimator as the report's third critic, `model`: V(s0)
only, in every metric, table and figure that shows V(s0)."""

import os

import pytest
from scipy import stats as scipy_stats

from evaluation import report
from evaluation.report import json_file as report_json
from evaluation.report import schema as report_schema

RUN = {'task': 'cartpole_swingup', 'grid': 'tiny', 'discount': 0.99,
       'dataset': {'path': 'data', 'summary': {'episodes': 3}}}
ACTUAL = [10.0, 5.0, 8.0, 2.0, 7.0]
OPE = [9.0, 6.0, 8.5, 20.0, 1.0]
MODEL = [9.5, 4.0, 8.0, 3.0, 6.0]


def _stats(v):
  return {'v_s0': v, 'avg_q': v, 'td_err': 1.0,
          'soft_opc': {'p50': {'threshold': 1.0, 'value': v}}}


def _policies(with_model=True):
  out = []
  for i, (actual, ope, model) in enumerate(zip(ACTUAL, OPE, MODEL)):
    statistics = {'orl': _stats(ope + 1), 'ope': _stats(ope)}
    if with_model:
      statistics['model'] = {'v_s0': model, 'v_s0_std': 0.5,
                             'member_v_s0': [model - 0.5, model + 0.5],
                             'horizon': 1000, 'num_starts': 50}
    out.append({'policy_id': f'p{i}', 'algorithm': 'bc' if i < 3 else 'crr',
                'hparams': {}, 'learner_steps': 100, 'actual_value': actual,
                'actual_value_stderr': 0.1, 'gt_episodes': 10,
                'statistics': statistics})
  return out


@pytest.fixture(scope='module')
def rep():
  return report_json.build_report(RUN, _policies(), num_resamples=20)


def test_the_model_has_v_s0_rows_only(rep):
  report_schema.validate_report(rep)
  assert rep['critics'] == ['orl', 'ope', 'model']
  assert rep['critic_statistic_keys']['model'] == ['v_s0']
  rows = [m for m in rep['metrics'] if m['critic'] == 'model']
  assert sorted((m['statistic'], m['algorithm']) for m in rows) == [
      ('v_s0', 'all'), ('v_s0', 'bc'), ('v_s0', 'crr')]
  assert rep['counts']['with_model'] == 5
  assert list(rep['rankings']['model']) == ['v_s0']


def test_model_metrics_match_a_hand_computation(rep):
  (row,) = [m for m in rep['metrics']
            if (m['critic'], m['algorithm']) == ('model', 'all')]
  assert row['spearman'] == pytest.approx(
      scipy_stats.spearmanr(MODEL, ACTUAL)[0])
  # The model ranks p0 (actual 10, the best) first: no regret at 1.
  assert row['normalized_regret_at_k']['1'] == pytest.approx(0.0)
  assert row['abs_error'] == pytest.approx(
      sum(abs(m - a) for m, a in zip(MODEL, ACTUAL)) / 5)
  (pick,) = [s for s in rep['selection'] if s['critic'] == 'model']
  assert pick['policy_id'] == 'p0'
  assert rep['rankings']['model']['v_s0'] == ['p0', 'p2', 'p4', 'p1', 'p3']


def test_without_model_statistics_the_report_has_no_model_critic():
  rep = report_json.build_report(RUN, _policies(with_model=False),
                                 num_resamples=20)
  assert 'model' not in rep['critics']
  assert not [m for m in rep['metrics'] if m['critic'] == 'model']


def test_bad_model_statistics_are_refused_by_the_schema(rep):
  broken = dict(rep, policies=[dict(p) for p in rep['policies']])
  broken['policies'][0] = dict(broken['policies'][0], statistics=dict(
      broken['policies'][0]['statistics'], model={'v_s0': 1.0}))
  with pytest.raises(report_schema.ReportSchemaError, match='member_v_s0'):
    report_schema.validate_report(broken)


def test_the_page_and_csv_show_the_model_column(tmp_path):
  paths = report.write_report(str(tmp_path), RUN, _policies(),
                              num_resamples=20)
  page = open(paths['index_html']).read()
  assert 'Model V(s0)' in page or 'Model V(s<sub>0</sub>)' in page
  header = open(paths['policies_csv']).readline().strip().split(',')
  assert 'model_v_s0' in header
  assert 'model_avg_q' not in header
  assert os.path.exists(paths['report_json'])


def test_the_default_counts_each_policy_by_its_lower_estimate(rep):
  strategies = {s['name']: s for s in rep['strategies']}
  assert {'model_mean', 'model_lcb', 'pessimistic_min'} <= set(strategies)
  scores = strategies['pessimistic_min']['scores']
  assert [scores[f'p{i}'] for i in range(5)] == [
      min(o, m) for o, m in zip(OPE, MODEL)]
  # OPE's argmax lands on p3 (estimated 20, actual 2); the lower estimate
  # of each policy puts p0 (9.0, actual 10, the best) first.
  assert strategies['argmax_mean']['pick']['policy_id'] == 'p3'
  assert strategies['pessimistic_min']['pick']['policy_id'] == 'p0'
  assert strategies['model_lcb']['scores']['p1'] == pytest.approx(
      4.0 - 1.645 * 0.5)
  rec = rep['recommendation']
  assert rec['strategy'] == 'pessimistic_min'
  assert rec['policy']['policy_id'] == 'p0'
  assert rec['policy']['model_v_s0'] == 9.5
  assert rec['policy']['model_v_s0_std'] == 0.5
  assert 'lower of its two estimates' in rec['why']
  assert strategies['pessimistic_min']['regret']['all'][
      'normalized_regret_at_k']['1'] == 0.0


def test_the_decision_compares_intervals_of_the_lower_estimate(rep):
  rec = rep['recommendation']
  top = {t['policy_id']: t for t in rec['top_k']}
  # p0: OPE 9 (no bootstrap: the point), model 9.5 +- 1.645 * 0.5.
  assert top['p0']['score_interval'] == pytest.approx([8.6775, 9.0])
  # p2: OPE 8.5, model 8 +- 0.8225; its upper end 8.5 is below p0's lower
  # end 8.6775, so p0 stands out.
  assert top['p2']['score_interval'] == pytest.approx([7.1775, 8.5])
  assert rec['decision']['shortlist'] == ['p0']
  assert rec['decision']['settled'] is True
