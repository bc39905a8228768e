#!/usr/bin/env python3
"""RESULTS.md's summary across tasks, in the form of the paper's Figs. 6 and 7.

  scripts/summary_table.py REPORT.json [REPORT.json ...] [--figure OUT.png]

For each report (one sweep's `report/report.json`, one task), prints in
Markdown the Spearman rank correlation (Fig. 6) and the normalised regret@5
(Fig. 7) of each critic's statistics against the actual values, per algorithm
and over all policies: one row per task and algorithm, one column per critic
and statistic. A task whose report warns that its ground truth does not rank
the policies (split-half check) is marked with a star and named below the
tables. Soft OPC is shown at the threshold the report marks as best
across all algorithms (the paper's choice; needs ground truth). With
--figure it also draws the two tables as heat maps side by side.
"""

import argparse
import json
import sys
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

ALL = 'all'
CRITICS = ('orl', 'ope')
# The statistic columns; 'soft_opc' means the report's best threshold.
STATISTICS = ('v_s0', 'soft_opc', 'avg_q', 'td_err')
LABELS = {'v_s0': 'V(s0)', 'soft_opc': 'Soft OPC', 'avg_q': 'avg Q',
          'td_err': 'TD err'}


def _statistic_key(report: Mapping[str, Any], critic: str,
                   statistic: str) -> str:
  """The report's statistic key; Soft OPC at the critic's best threshold."""
  if statistic == 'soft_opc':
    best = report.get('soft_opc_best_threshold') or {}
    return best.get(critic) or 'soft_opc_p50'
  return statistic


def cell(report: Mapping[str, Any], critic: str, statistic: str,
         algorithm: str) -> Optional[Mapping[str, Any]]:
  """The report's metric row for one (critic, statistic, algorithm)."""
  key = _statistic_key(report, critic, statistic)
  for m in report['metrics']:
    if (m['critic'], m['statistic'], m['algorithm']) == (critic, key,
                                                          algorithm):
      return m
  return None


def value(metric: Optional[Mapping[str, Any]], what: str) -> Optional[float]:
  """'spearman' or 'regret5' (normalised regret@5) of a metric row."""
  if metric is None:
    return None
  if what == 'spearman':
    return metric.get('spearman')
  return (metric.get('normalized_regret_at_k') or {}).get('5')


UNRELIABLE = ' *'


def unreliable(report: Mapping[str, Any]) -> Optional[float]:
  """The split-half Spearman of a report whose ground truth does not rank
  its policies (the report's warning), else None."""
  check = report.get('ground_truth_reliability') or {}
  if not check.get('warning'):
    return None
  overall = [g['split_half_spearman'] for g in check.get('groups') or []
             if g['algorithm'] == ALL]
  return overall[0] if overall and overall[0] is not None else float('nan')


def rows(reports: Sequence[Mapping[str, Any]], what: str
         ) -> Tuple[List[str], List[List[Optional[float]]]]:
  """(row labels 'task / algorithm', values [row][critic x statistic])."""
  labels, values = [], []
  for report in reports:
    mark = UNRELIABLE if unreliable(report) is not None else ''
    for algorithm in list(report['algorithms']) + [ALL]:
      labels.append(f"{report.get('task') or '?'} / {algorithm}{mark}")
      values.append([value(cell(report, c, s, algorithm), what)
                     for c in CRITICS for s in STATISTICS])
  return labels, values


def _f(x: Optional[float]) -> str:
  return '-' if x is None else f'{x:.2f}'


def markdown(reports: Sequence[Mapping[str, Any]], what: str) -> List[str]:
  """One Markdown table: rows task / algorithm, columns critic statistic."""
  columns = [f'{c.upper()} {LABELS[s]}' for c in CRITICS for s in STATISTICS]
  lines = ['| task / algorithm | ' + ' | '.join(columns) + ' |',
           '|' + ' --- |' * (1 + len(columns))]
  labels, values = rows(reports, what)
  for label, row in zip(labels, values):
    lines.append(f'| {label} | ' + ' | '.join(_f(v) for v in row) + ' |')
  return lines


def figure(reports: Sequence[Mapping[str, Any]], path: str) -> None:
  """Both tables as heat maps (Spearman: higher is better; regret: lower)."""
  import matplotlib  # pylint: disable=g-import-not-at-top
  matplotlib.use('Agg')
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  columns = [f'{c.upper()}\n{LABELS[s]}' for c in CRITICS for s in STATISTICS]
  panels = (('spearman', 'Rank correlation (Fig. 6)', 'RdYlGn', (-1, 1)),
            ('regret5', 'Normalised regret@5 (Fig. 7)', 'RdYlGn_r', (0, 1)))
  labels, _ = rows(reports, 'spearman')
  fig, axes = plt.subplots(1, 2, figsize=(13, 0.42 * len(labels) + 1.6))
  for ax, (what, title, cmap, (lo, hi)) in zip(axes, panels):
    _, values = rows(reports, what)
    data = np.array([[np.nan if v is None else v for v in r] for r in values])
    ax.imshow(data, cmap=cmap, vmin=lo, vmax=hi, aspect='auto')
    for i in range(data.shape[0]):
      for j in range(data.shape[1]):
        if not np.isnan(data[i, j]):
          ax.text(j, i, f'{data[i, j]:.2f}', ha='center', va='center',
                  fontsize=8)
    ax.set_xticks(range(len(columns)))
    ax.set_xticklabels(columns, fontsize=8)
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels(labels, fontsize=8)
    ax.set_title(title)
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


def load(path: str) -> Dict[str, Any]:
  try:
    with open(path) as f:
      return json.load(f)
  except (OSError, json.JSONDecodeError) as e:
    raise SystemExit(f'{path}: cannot read a report ({e}); pass the '
                     'report.json of a finished sweep.') from None


def main(argv: Optional[Sequence[str]] = None) -> int:
  parser = argparse.ArgumentParser(
      description=__doc__.splitlines()[0],
      formatter_class=argparse.RawDescriptionHelpFormatter,
      epilog='\n'.join(__doc__.splitlines()[2:]))
  parser.add_argument('reports', nargs='+', help='report.json files')
  parser.add_argument('--figure', default=None,
                      help='also write both tables as heat maps (PNG)')
  args = parser.parse_args(argv)
  reports = [load(p) for p in args.reports]
  print('Rank correlation (Spearman, Fig. 6):\n')
  print('\n'.join(markdown(reports, 'spearman')))
  print('\nNormalised regret@5 (Fig. 7):\n')
  print('\n'.join(markdown(reports, 'regret5')))
  for report in reports:
    split_half = unreliable(report)
    if split_half is not None:
      print(f"\n{UNRELIABLE.strip()} {report.get('task') or '?'}: its ground "
            'truth does not rank its policies (split-half Spearman '
            f'{round(split_half, 2) + 0.0:.2f}), so its rows are noise.')
  if args.figure:
    figure(reports, args.figure)
    print(f'\nFigure: {args.figure}')
  return 0


if __name__ == '__main__':
  sys.exit(main())
