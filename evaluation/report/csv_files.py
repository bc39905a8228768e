"""policies.csv, metrics.csv, strategies.csv: report.json's content as tables.

One row per policy (its hyperparameters as `hparams.<name>` columns, every
statistic of each critic the report shows as `<critic>_<statistic>` (no ORL
columns when no policy has ORL: policies trained elsewhere have no critic of
their own, nor learner steps: empty cells), OPE V(s0)'s bootstrap
std and interval, FQE's steps and convergence, and each selection strategy's
score as `score_<strategy>`), one row per metric object (per-k values as
`regret_at_<k>` and so on) and one row per (strategy, algorithm group) with
the strategy's pick and its regret@k. Missing values and NaN are empty cells;
nested values are JSON.
"""

import csv
import json
import math
from typing import Any, Dict, List, Mapping

from common import critics
from evaluation.report import data as report_data
from evaluation.report import recommendation
from evaluation.report import records


def write_policies_csv(path: str, report: Mapping[str, Any]) -> str:
  """Writes policies.csv from the report's content and returns `path`."""
  rows = _policy_rows(report)
  _write_csv(path, list(rows[0]) if rows else ['policy_id', 'algorithm'],
             rows)
  return path


def write_metrics_csv(path: str, report: Mapping[str, Any]) -> str:
  """Writes metrics.csv from the report's content and returns `path`."""
  _write_csv(path, _metric_columns(report['k']), _metric_rows(report))
  return path


def write_strategies_csv(path: str, report: Mapping[str, Any]) -> str:
  """Writes strategies.csv from the report's content and returns `path`."""
  ks = report['k']
  columns = (['strategy', 'recommended', 'algorithm', 'n_policies'] +
             [f'regret_at_{k}' for k in ks] +
             [f'normalized_regret_at_{k}' for k in ks] +
             [f'worst_at_{k}' for k in ks] +
             [f'sharpe_ratio_at_{k}' for k in ks] +
             [f'pick_{c}' for c in _PICK_COLUMNS])
  rows = []
  for s in report['strategies']:
    pick = s['pick'] or {}
    low, high = pick.get('interval') or (None, None)
    for group, r in s['regret'].items():
      row = {'strategy': s['name'], 'recommended': s['recommended'],
             'algorithm': group, 'n_policies': r['n_policies'],
             'pick_interval_low': low, 'pick_interval_high': high}
      row.update({f'pick_{c}': pick.get(c) for c in _PICK_COLUMNS
                  if c not in ('interval_low', 'interval_high')})
      for k in ks:
        row[f'regret_at_{k}'] = r['regret_at_k'][str(k)]
        row[f'normalized_regret_at_{k}'] = r['normalized_regret_at_k'][str(k)]
        row[f'worst_at_{k}'] = (r.get('worst_at_k') or {}).get(str(k))
        row[f'sharpe_ratio_at_{k}'] = (r.get('sharpe_ratio_at_k') or
                                       {}).get(str(k))
      rows.append(row)
  _write_csv(path, columns, rows)
  return path


_PICK_COLUMNS = ('policy_id', 'algorithm', 'estimate', 'interval_low',
                 'interval_high', 'score', 'actual_value', 'regret',
                 'normalized_regret')


def _policy_rows(report) -> List[Dict[str, Any]]:
  keys = report['statistic_keys']
  policies = records.of_report(report)
  hparams = sorted({h for p in policies for h in p.hparams})
  rows = []
  for p in policies:
    row = {k: getattr(p, k) for k in (
        'policy_id', 'algorithm', 'cell_id', 'learner_steps', 'actual_value',
        'actual_value_stderr', 'gt_episodes', 'data_distance')}
    if p.is_external:
      row['learner_steps'] = None  # Trained elsewhere: its 0 counts nothing.
    for h in hparams:
      row[f'hparams.{h}'] = p.hparams.get(h)
    for critic in report.get('critics', critics.CRITICS):
      for key in report.get('critic_statistic_keys', {}).get(critic, keys):
        row[f'{critic}_{key}'] = p.statistic(critic, key)
        if report_data.base_statistic(key) == report_data.SOFT_OPC:
          row[f'{critic}_{key}_threshold'] = report_data.soft_opc_threshold(
              [p], critic, key)
    ope = p.critic_statistics(critics.OPE)
    low, high = recommendation.v_s0_interval(p) or (None, None)
    row.update({'ope_v_s0_std': recommendation.v_s0_std(p),
                'ope_v_s0_ci_low': low, 'ope_v_s0_ci_high': high,
                'ope_confidence': ope.get('confidence'),
                'ope_num_replicates': ope.get('num_replicates')})
    row.update(recommendation.fqe_status(p))
    for s in report['strategies']:
      row[f'score_{s["name"]}'] = s['scores'].get(p.policy_id)
    rows.append(row)
  return rows


def _metric_columns(ks) -> List[str]:
  return (['critic', 'statistic', 'algorithm', 'n_policies', 'spearman',
           'spearman_ci_low', 'spearman_ci_high'] +
          [f'regret_at_{k}' for k in ks] +
          [f'normalized_regret_at_{k}' for k in ks] +
          [f'normalized_regret_at_{k}_ci_{s}' for k in ks
           for s in ('low', 'high')] +
          ['median_regret', 'normalized_median_regret', 'abs_error',
           'overestimation', 'threshold', 'threshold_value'])


def _metric_rows(report) -> List[Dict[str, Any]]:
  rows = []
  for m in report['metrics']:
    row = {k: m.get(k) for k in _metric_columns(report['k'])}
    row['spearman_ci_low'], row['spearman_ci_high'] = m['spearman_ci']
    for k in report['k']:
      row[f'regret_at_{k}'] = m['regret_at_k'][str(k)]
      row[f'normalized_regret_at_{k}'] = m['normalized_regret_at_k'][str(k)]
      low, high = m['normalized_regret_at_k_ci'][str(k)]
      row[f'normalized_regret_at_{k}_ci_low'] = low
      row[f'normalized_regret_at_{k}_ci_high'] = high
    rows.append(row)
  return rows


def _write_csv(path, columns, rows):
  with open(path, 'w', newline='') as f:
    writer = csv.DictWriter(f, fieldnames=columns)
    writer.writeheader()
    for row in rows:
      writer.writerow({k: _csv_value(row.get(k)) for k in columns})


def _csv_value(x):
  if x is None or (isinstance(x, float) and math.isnan(x)):
    return ''
  if isinstance(x, (dict, list)):
    return json.dumps(x, sort_keys=True)
  return x
