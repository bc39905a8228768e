"""The report.json contract, checked: `validate_report(report)` raises on drift.

Other tools read report.json; this module is its executable definition (no
jsonschema dependency). Extra keys anywhere are allowed (extend, never break);
the keys listed here must be present with the types given. A policy's
`statistics` may lack a critic source (FQE not finished yet) but a source
that is present has all four statistics; the bootstrap keys of an OPE source
(`v_s0_std`, `v_s0_ci`, `converged`, `fqe_steps`, ...) are optional, and
typed when present. Schema version 2 added `strategies`, `calibration` and
`convergence`. Optional since: `critics`, the sources the report shows (a
sweep of policies trained elsewhere has no ORL; its metrics, selection and
rankings then name none), `notes`, sentences about the content, and the
`model` source (the model-based estimator: `v_s0`, `v_s0_std`, `member_v_s0`
only; `critic_statistic_keys` says which statistics each critic gives).
"""

import numbers
from typing import Any, Mapping

from common import critics

TOP_LEVEL = ('task', 'grid', 'discount', 'dataset', 'created', 'policies',
             'metrics', 'selection', 'strategies', 'calibration',
             'convergence')
POLICY = ('policy_id', 'algorithm', 'hparams', 'learner_steps',
          'actual_value', 'actual_value_stderr', 'gt_episodes', 'statistics')
STATISTICS = ('v_s0', 'soft_opc', 'avg_q', 'td_err')
METRIC = ('critic', 'statistic', 'algorithm', 'spearman', 'spearman_ci',
          'regret_at_k', 'normalized_regret_at_k', 'median_regret',
          'abs_error', 'overestimation')
SELECTION = ('critic', 'statistic', 'policy_id', 'actual_value')
STRATEGY = ('name', 'description', 'recommended', 'pick', 'regret', 'scores')
STRATEGY_REGRET = ('n_policies', 'regret_at_k', 'normalized_regret_at_k')
PICK = ('policy_id', 'algorithm', 'estimate', 'score', 'interval',
        'actual_value', 'regret', 'normalized_regret')
SHARE = ('n_policies', 'n_inside', 'share_inside')
CONVERGENCE = ('n_fqe', 'n_reported', 'n_converged', 'n_not_converged',
               'not_converged')


class ReportSchemaError(ValueError):
  """report.json does not follow its contract."""


def _number_or_none(x) -> bool:
  return x is None or (isinstance(x, numbers.Real) and
                       not isinstance(x, bool))


def _need(obj: Any, keys, where: str) -> None:
  if not isinstance(obj, Mapping):
    raise ReportSchemaError(f'{where} must be an object, got '
                            f'{type(obj).__name__}.')
  missing = [k for k in keys if k not in obj]
  if missing:
    raise ReportSchemaError(f'{where} lacks {", ".join(missing)}.')


def _numbers(obj, keys, where):
  for key in keys:
    if not _number_or_none(obj[key]):
      raise ReportSchemaError(f'{where}.{key} must be a number or null, got '
                              f'{obj[key]!r}.')


def _statistics(stats, where):
  _need(stats, STATISTICS, where)
  _numbers(stats, ('v_s0', 'avg_q', 'td_err'), where)
  if not isinstance(stats['soft_opc'], Mapping):
    raise ReportSchemaError(f'{where}.soft_opc must map thresholds to '
                            '{threshold, value}.')
  for key, entry in stats['soft_opc'].items():
    _need(entry, ('threshold', 'value'), f'{where}.soft_opc.{key}')
    _numbers(entry, ('threshold', 'value'), f'{where}.soft_opc.{key}')


def _model_statistics(stats, where):
  """The model source: V(s0), the members' spread and their values."""
  _need(stats, ('v_s0', 'v_s0_std', 'member_v_s0'), where)
  _numbers(stats, ('v_s0', 'v_s0_std'), where)
  if not (isinstance(stats['member_v_s0'], list) and all(
      _number_or_none(x) for x in stats['member_v_s0'])):
    raise ReportSchemaError(f'{where}.member_v_s0 must be a list of numbers.')


def _bootstrap(stats, where):
  """The optional bootstrap and convergence keys of an OPE source."""
  _numbers({k: stats.get(k) for k in ('v_s0_std', 'confidence', 'fqe_steps')},
           ('v_s0_std', 'confidence', 'fqe_steps'), where)
  _interval(stats.get('v_s0_ci'), f'{where}.v_s0_ci')
  if stats.get('converged') not in (None, True, False):
    raise ReportSchemaError(f'{where}.converged must be true, false or '
                            'null.')


def validate_report(report: Mapping[str, Any]) -> None:
  """Raises ReportSchemaError naming the first part that breaks the contract."""
  _need(report, TOP_LEVEL, 'report')
  _need(report['dataset'], ('path', 'summary'), 'report.dataset')
  _numbers(report, ('discount',), 'report')
  for name in ('policies', 'metrics', 'selection'):
    if not isinstance(report[name], list):
      raise ReportSchemaError(f'report.{name} must be a list.')
  for i, policy in enumerate(report['policies']):
    where = f'policies[{i}]'
    _need(policy, POLICY, where)
    _numbers(policy, ('actual_value', 'actual_value_stderr'), where)
    if 'data_distance' in policy:  # optional: reports before it lack it
      _numbers(policy, ('data_distance',), where)
    if not isinstance(policy['statistics'], Mapping):
      raise ReportSchemaError(f'{where}.statistics must be an object.')
    for critic, stats in policy['statistics'].items():
      if critic not in critics.CRITICS:
        raise ReportSchemaError(f'{where}.statistics has source {critic!r}; '
                                'sources are orl, ope and model.')
      if stats and critic == critics.MODEL:
        _model_statistics(stats, f'{where}.statistics.{critic}')
      elif stats:
        _statistics(stats, f'{where}.statistics.{critic}')
    _bootstrap(policy['statistics'].get(critics.OPE) or {},
               f'{where}.statistics.ope')
  shown = _critics(report)
  for i, m in enumerate(report['metrics']):
    where = f'metrics[{i}]'
    _need(m, METRIC, where)
    if m['critic'] not in shown:
      raise ReportSchemaError(f'{where}.critic is {m["critic"]!r}; the '
                              f'report shows {", ".join(shown) or "none"}.')
    _numbers(m, ('spearman', 'median_regret', 'abs_error', 'overestimation'),
             where)
    if not (isinstance(m['spearman_ci'], list) and len(m['spearman_ci']) == 2
            and all(_number_or_none(x) for x in m['spearman_ci'])):
      raise ReportSchemaError(f'{where}.spearman_ci must be [low, high].')
    _by_k(m, where)
  for i, s in enumerate(report['selection']):
    _need(s, SELECTION, f'selection[{i}]')
    _numbers(s, ('actual_value',), f'selection[{i}]')
    if s['critic'] not in shown:
      raise ReportSchemaError(f'selection[{i}].critic is {s["critic"]!r}; '
                              f'the report shows {", ".join(shown) or "none"}.')
  for critic in report.get('rankings') or {}:
    if critic not in shown:
      raise ReportSchemaError(f'report.rankings has critic {critic!r}; the '
                              f'report shows {", ".join(shown) or "none"}.')
  notes = report.get('notes', [])
  if not (isinstance(notes, list) and all(isinstance(n, str) for n in notes)):
    raise ReportSchemaError('report.notes must be a list of sentences.')
  _strategies(report['strategies'])
  _calibration(report['calibration'])
  _need(report['convergence'], CONVERGENCE, 'report.convergence')
  if not isinstance(report['convergence']['not_converged'], list):
    raise ReportSchemaError('report.convergence.not_converged must be a '
                            'list.')


def _critics(report):
  """The critic sources the report shows: its `critics`, else both."""
  shown = report.get('critics', list(critics.CRITICS))
  if not (isinstance(shown, list) and all(c in critics.CRITICS for c in shown)):
    raise ReportSchemaError(f'report.critics must list sources among orl and '
                            f'ope, got {shown!r}.')
  return shown


def _by_k(obj, where):
  for key in ('regret_at_k', 'normalized_regret_at_k'):
    if not isinstance(obj[key], Mapping) or not obj[key]:
      raise ReportSchemaError(f'{where}.{key} must be an object keyed by k.')
    for k, v in obj[key].items():
      if not str(k).isdigit() or not _number_or_none(v):
        raise ReportSchemaError(f'{where}.{key}[{k!r}] must be a number or '
                                'null keyed by an integer k.')


def _interval(x, where):
  if x is not None and not (isinstance(x, list) and len(x) == 2 and
                            all(_number_or_none(v) for v in x)):
    raise ReportSchemaError(f'{where} must be [low, high] or null.')


def _strategies(strategies):
  if not isinstance(strategies, list):
    raise ReportSchemaError('report.strategies must be a list.')
  for i, s in enumerate(strategies):
    where = f'strategies[{i}]'
    _need(s, STRATEGY, where)
    if s['pick'] is not None:
      _need(s['pick'], PICK, f'{where}.pick')
      _numbers(s['pick'], ('estimate', 'score', 'actual_value', 'regret'),
               f'{where}.pick')
      _interval(s['pick']['interval'], f'{where}.pick.interval')
    if not isinstance(s['regret'], Mapping):
      raise ReportSchemaError(f'{where}.regret must map algorithms to '
                              'regrets.')
    for group, r in s['regret'].items():
      _need(r, STRATEGY_REGRET, f'{where}.regret.{group}')
      _by_k(r, f'{where}.regret.{group}')


def _calibration(calibration):
  _need(calibration, ('confidence', 'by_algorithm'), 'report.calibration')
  _numbers(calibration, ('confidence',), 'report.calibration')
  for group, share in calibration['by_algorithm'].items():
    where = f'report.calibration.by_algorithm.{group}'
    _need(share, SHARE, where)
    _numbers(share, SHARE, where)
  if 'default' in calibration:
    default = calibration['default']
    _need(default, ('interval', 'by_algorithm', 'candidates'),
          'report.calibration.default')
    shares = dict(default['by_algorithm'], candidates=default['candidates'])
    for group, share in shares.items():
      where = f'report.calibration.default.{group}'
      _need(share, SHARE, where)
      _numbers(share, SHARE, where)
