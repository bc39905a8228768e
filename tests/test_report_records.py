"""evaluation.report.records: the report's policy record and its JSON."""

import json
import math

from common import critics
from evaluation.report import json_file as report_json
from evaluation.report import records

_STATS = {'v_s0': 9.0, 'avg_q': 8.0, 'td_err': 0.5,
          'soft_opc': {'p50': {'threshold': 1.0, 'value': 0.25}}}


def _policy(**changes):
  fields = dict(
      policy_id='crr_b1-40', cell_id='crr_b1', algorithm='crr',
      hparams={'beta': 0.1, 'hidden_size': 16}, learner_steps=40,
      path='policies/crr_b1-40', actual_value=7.5, actual_value_stderr=0.25,
      gt_episodes=4, actual_value_halves=[7.0, 8.0],
      statistics={'model': {'v_s0': 6.0, 'v_s0_std': 0.5,
                            'member_v_s0': [5.5, 6.5]},
                  'ope': dict(_STATS, v_s0_ci=[8.0, 10.0]),
                  'orl': _STATS},
      data_distance=0.3)
  fields.update(changes)
  return records.ReportPolicy(**fields)


def test_from_json_of_to_json_is_the_record():
  for policy in (_policy(), _policy(actual_value=None, gt_episodes=0,
                                    actual_value_halves=None, statistics={},
                                    data_distance=None)):
    assert records.ReportPolicy.from_json(policy.to_json()) == policy
    # Through report.json's text too.
    text = json.dumps(policy.to_json())
    assert records.ReportPolicy.from_json(json.loads(text)) == policy


def test_to_json_is_the_report_json_policy_object_in_its_key_order():
  obj = _policy().to_json()
  assert list(obj) == [
      'policy_id', 'cell_id', 'algorithm', 'hparams', 'learner_steps', 'path',
      'actual_value', 'actual_value_stderr', 'gt_episodes',
      'actual_value_halves', 'statistics', 'data_distance']
  assert obj['statistics']['ope']['v_s0_ci'] == [8.0, 10.0]
  obj['statistics']['ope']['v_s0'] = 0.0  # a copy: the record is unchanged
  assert _policy().statistics['ope']['v_s0'] == 9.0
  # build_report writes it as it is (sorted by id, JSON-safe).
  rep = report_json.build_report(
      {'task': 't', 'grid': 'g', 'discount': 0.99, 'dataset': None},
      [_policy()], num_resamples=5)
  assert rep['policies'] == [_policy().to_json()]


def test_from_json_ignores_unknown_keys_and_fills_missing_ones():
  policy = records.ReportPolicy.from_json(
      {'policy_id': 'a', 'algorithm': 'bc', 'later_key': 1,
       'statistics': {'ope': _STATS}})
  assert policy == records.ReportPolicy('a', 'bc', statistics={'ope': _STATS})
  assert policy.hparams == {} and policy.gt_episodes == 0


def test_lookups():
  policy = _policy()
  assert policy.has_ground_truth and not policy.is_external
  assert not _policy(actual_value=None).has_ground_truth
  assert not _policy(actual_value=float('nan')).has_ground_truth
  assert _policy(algorithm=critics.EXTERNAL).is_external
  assert policy.statistic('ope', 'v_s0') == 9.0
  assert policy.statistic('orl', 'soft_opc_p50') == 0.25
  assert math.isnan(policy.statistic('orl', 'soft_opc_p90'))
  assert math.isnan(policy.statistic('model', 'avg_q'))
  assert policy.has_critic('model') and not _policy(
      statistics={'orl': {}}).has_critic('orl')
  assert policy.critic_statistics('nope') == {}
  assert policy.replace(path=None).path is None and policy.path
