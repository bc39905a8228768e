"""The model-based estimator as the report's third critic, `model`: V(s0)
only, in every metric, table and figure that shows V(s0)."""

import os

import numpy as np
import pytest
from scipy import stats as scipy_stats

from evaluation import report
from evaluation.report import json_file as report_json
from evaluation.report import recommendation
from evaluation.report import records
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
      # Five members whose standard deviation (ddof 1) is 0.5.
      statistics['model'] = {'v_s0': model, 'v_s0_std': 0.5,
                             'member_v_s0': [model + 0.5 * d for d in (
                                 -1.6 ** 0.5, -0.4 ** 0.5, 0.0, 0.4 ** 0.5,
                                 1.6 ** 0.5)],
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
                              num_resamples=20, strategy='model_mean')
  page = open(paths['index_html']).read()
  assert 'Model V(s0)' in page or 'Model V(s<sub>0</sub>)' in page
  # The pick (p0): the model's 9.5 +- 1.1677 for one more member, and its
  # value from both estimators (FQE's point 9 lies inside the model's).
  assert ('model-based V(s0) = 9.5 (members\' spread 0.5, 90% interval 8.332 '
          'to 10.67 for one more member)') in page
  assert ('id="pick-value">its value, from both estimators together: 8.332 '
          'to 10.67</span>') in page
  header = open(paths['policies_csv']).readline().strip().split(',')
  assert 'model_v_s0' in header
  assert 'model_avg_q' not in header
  assert os.path.exists(paths['report_json'])


def test_pessimistic_min_counts_each_policy_by_its_lower_estimate(rep):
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
  assert strategies['pessimistic_min']['regret']['all'][
      'normalized_regret_at_k']['1'] == 0.0


def test_the_default_ranks_by_the_lower_estimate(rep):
  strategies = {s['name']: s for s in rep['strategies']}
  assert [strategies['model_mean']['scores'][f'p{i}'] for i in range(5)] == (
      MODEL)
  rec = rep['recommendation']
  assert rec['strategy'] == 'pessimistic_min'
  # min(OPE, model): 9, 4, 8, 3, 1; p0 (actual 10, the best) first, p3 (OPE
  # 20, actual 2) capped by its model V(s0) 3.
  assert rec['policy']['policy_id'] == 'p0'
  assert rec['policy']['model_v_s0'] == 9.5
  assert rec['policy']['model_v_s0_std'] == 0.5
  assert 'the lower of its two estimates' in rec['why']
  assert 'default strategy' in rec['why']
  assert 'passes over p3' in rec['why']
  # Where FQE under-estimates the best policy (the `make demo` report's
  # case), the lower estimate passes it over and the model alone does not:
  # p2 is made the best (actual 12), its model V(s0) 11 above p0's 9.5, its
  # OPE V(s0) 8.5 below p0's 9.
  policies = _policies()
  policies[2]['actual_value'] = 12.0
  policies[2]['statistics']['model']['v_s0'] = 11.0
  again = report_json.build_report(RUN, policies, num_resamples=20)
  picks = {s['name']: s['pick']['policy_id'] for s in again['strategies']}
  assert (picks['model_mean'], picks['pessimistic_min']) == ('p2', 'p0')
  assert again['recommendation']['policy']['policy_id'] == 'p0'
  by_model = report_json.build_report(RUN, policies, num_resamples=20,
                                      strategy='model_mean')
  assert by_model['recommendation']['policy']['policy_id'] == 'p2'
  assert 'members agree on the order' in by_model['recommendation']['why']


def test_members_that_disagree_on_the_order_set_the_model_aside():
  # Member j of 5 values policy i at (i + j) mod 5: five cyclic shifts of one
  # order, each pair's Spearman from scipy, their mean below 0.5.
  policies = _policies()
  values = [[float((i + j) % 5) for j in range(5)] for i in range(5)]
  for policy, members in zip(policies, values):
    policy['statistics']['model'].update(
        v_s0=float(np.mean(members)), v_s0_std=float(np.std(members, ddof=1)),
        member_v_s0=members)
  pairs = [scipy_stats.spearmanr([v[a] for v in values],
                                 [v[b] for v in values])[0]
           for a in range(5) for b in range(a + 1, 5)]
  assert np.mean(pairs) < 0.5
  rep = report_json.build_report(RUN, policies, num_resamples=20,
                                 strategy='model_mean')
  rec = rep['recommendation']
  assert rec['model_agreement'] == pytest.approx(np.mean(pairs))
  # The model alone, asked for, ranks as without a model: FQE's mean here (no
  # distance, no bootstrap), so p3 (OPE 20), not the model's highest.
  assert rec['strategy'] == 'model_mean'
  assert rec['policy']['policy_id'] == 'p3'
  assert 'with the model-based estimate set aside' in rec['why']
  assert f'{np.mean(pairs):.2f}' in rec['why']
  assert all('score_interval' not in t for t in rec['top_k'])
  assert all(t['value_interval'] for t in rec['top_k'])
  strategies = {s['name']: s for s in rep['strategies']}
  assert strategies['model_mean']['pick']['policy_id'] == 'p3'
  # The default, the lower estimate, keeps the model: FQE caps what it
  # over-estimates. min(OPE, members' mean 2) = 2 for every policy but p4
  # (OPE 1); ties go to the first, p0.
  default = report_json.build_report(RUN, policies, num_resamples=20)
  assert default['recommendation']['strategy'] == 'pessimistic_min'
  assert default['recommendation']['policy']['policy_id'] == 'p0'
  assert 'set aside' not in default['recommendation']['why']
  # The agreeing members of the module's report leave the model in charge.
  agreeing = report_json.build_report(RUN, _policies(), num_resamples=20)
  assert agreeing['recommendation']['model_agreement'] == pytest.approx(1.0)


# The model's 90% interval over its 5 members: V(s0) +- t(0.95, 4) *
# sqrt(1 + 1/5) * 0.5 = +- 2.1318 * 1.0954 * 0.5.
HALF = 2.131847 * 1.2 ** 0.5 * 0.5


def test_the_model_interval_is_the_t_prediction_interval_of_its_members():
  policies = _policies()
  assert np.std(policies[0]['statistics']['model']['member_v_s0'],
                ddof=1) == pytest.approx(0.5)
  assert recommendation.model_interval(records.ReportPolicy.from_json(
      policies[0])) == pytest.approx([9.5 - HALF, 9.5 + HALF], abs=1e-5)
  single = dict(policies[0], statistics=dict(
      policies[0]['statistics'], model={'v_s0': 9.5, 'v_s0_std': None,
                                        'member_v_s0': [9.5]}))
  assert recommendation.model_interval(
      records.ReportPolicy.from_json(single)) == [9.5, 9.5]


def test_the_decision_compares_the_score_intervals(rep):
  rec = rep['recommendation']
  top = {t['policy_id']: t for t in rec['top_k']}
  # The lower estimate's: p0 min(9, 9.5 +- HALF (1.1677)) = [8.33, 9.0];
  # p2 min(8.5, 8 +- HALF) = [6.83, 8.5] reaches 8.33, p1 min(6, 4 +- HALF)
  # = [2.83, 5.17] does not.
  assert top['p0']['score_interval'] == pytest.approx([9.5 - HALF, 9.0],
                                                      abs=1e-5)
  assert top['p2']['score_interval'] == pytest.approx([8 - HALF, 8.5],
                                                      abs=1e-5)
  assert rec['decision']['shortlist'] == ['p0', 'p2']
  assert rec['decision']['settled'] is False
  # The model alone's: p0 [8.33, 10.67]; p2's 8 + HALF = 9.17 reaches 8.33,
  # p4's 6 + HALF = 7.17 does not.
  by_model = report_json.build_report(RUN, _policies(), num_resamples=20,
                                      strategy='model_mean')['recommendation']
  top = {t['policy_id']: t for t in by_model['top_k']}
  assert top['p0']['score_interval'] == pytest.approx(
      [9.5 - HALF, 9.5 + HALF], abs=1e-5)
  assert by_model['decision']['shortlist'] == ['p0', 'p2']


def test_the_lower_estimate_s_interval_is_the_minimum_s():
  policies = [records.ReportPolicy.from_json(p) for p in _policies()]
  # p0: OPE 9 (no bootstrap: the point), model 9.5 +- HALF.
  assert recommendation.score_interval(
      policies[0], 'pessimistic_min') == pytest.approx([9.5 - HALF, 9.0],
                                                       abs=1e-5)
  # p1: OPE 6, model 4 +- HALF: min(6, 4 + HALF) = 5.17 at the top.
  assert recommendation.score_interval(
      policies[1], 'pessimistic_min') == pytest.approx(
          [4 - HALF, 4 + HALF], abs=1e-5)
  with pytest.raises(ValueError, match='argmax_mean'):
    recommendation.score_interval(policies[0], 'argmax_mean')


def test_the_default_interval_spans_both_estimators_and_is_calibrated(rep):
  rec = rep['recommendation']
  top = {t['policy_id']: t for t in rec['top_k']}
  # p3: OPE 20 (the point), model 3 +- HALF: from 3 - HALF to 20.
  assert top['p3']['value_interval'] == pytest.approx([3 - HALF, 20.0],
                                                      abs=1e-5)
  # Actual values 10, 5, 8, 2, 7 against [8.33, 10.67], [2.83, 6],
  # [6.83, 9.17], [1.83, 20], [1, 7.17]: all five inside.
  default = rep['calibration']['default']
  assert default['by_algorithm']['all']['n_policies'] == 5
  assert default['by_algorithm']['all']['n_inside'] == 5
  assert default['by_algorithm']['bc']['n_inside'] == 3
  assert default['candidates']['n_policies'] == 0  # no bootstrap here
  moved = _policies()
  moved[0]['actual_value'] = 11.0  # above p0's 10.67
  again = report_json.build_report(RUN, moved, num_resamples=20)
  assert again['calibration']['default']['by_algorithm']['all'][
      'n_inside'] == 4
  assert 'default' not in report_json.build_report(
      RUN, _policies(with_model=False), num_resamples=20)['calibration']
