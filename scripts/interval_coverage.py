#!/usr/bin/env python3
"""How often the intervals hold the actual value, per report and pooled.

  scripts/interval_coverage.py REPORT.json [REPORT.json ...]

For each report (a sweep's `report/report.json` with ground truth), prints in
Markdown how many actual values lie inside FQE's bootstrap interval (given for
the bootstrap candidates) and inside the default's interval of a policy's
value (`evaluation.report.recommendation.value_interval`: both estimators'
intervals together; given for every policy with FQE's and the model's V(s0)),
over all policies and over the bootstrap candidates, then the same pooled over
the reports. The intervals are computed from each report's policies with
today's code, so a report written before an interval rule changed is counted
by the current rule.
"""

import argparse
import os
import sys
from typing import Any, List, Mapping, Sequence, Tuple

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(
    __file__))))
# pylint: disable=g-import-not-at-top,wrong-import-position
from evaluation.report import data as report_data
from evaluation.report import json_file as report_json
from evaluation.report import recommendation
from evaluation.report import records
# pylint: enable=g-import-not-at-top,wrong-import-position

COLUMNS = ('FQE bootstrap, candidates', "default's, candidates",
           "default's, all policies")


def counts(policies: Sequence[Mapping[str, Any]]
           ) -> List[Tuple[int, int, float]]:
  """(inside, given, summed width) for each of COLUMNS (ground truth only).

  From the report's own calibration (`recommendation.calibration`), computed
  again from the policies so that every report counts by today's rule.
  """
  calibration = recommendation.calibration(
      [records.ReportPolicy.from_json(p) for p in policies])
  default = calibration.get('default') or {}
  shares = [calibration['by_algorithm'].get(report_data.ALL),
            default.get('candidates'),
            (default.get('by_algorithm') or {}).get(report_data.ALL)]
  return [(s['n_inside'], s['n_policies'],
           s['n_policies'] * (s['mean_width'] or 0.0)) if s else (0, 0, 0.0)
          for s in shares]


def _cell(inside: int, given: int, width: float) -> str:
  if not given:
    return '-'
  return (f'{inside} of {given} ({100 * inside / given:.0f}%), mean width '
          f'{width / given:.1f}')


def table(reports: Sequence[Tuple[str, Mapping[str, Any]]]) -> List[str]:
  lines = ['| report | ' + ' | '.join(COLUMNS) + ' |',
           '| --- |' + ' --- |' * len(COLUMNS)]
  pooled = [[0, 0, 0.0] for _ in COLUMNS]
  for name, report in reports:
    row = counts(report.get('policies') or [])
    for total, cell in zip(pooled, row):
      for j, value in enumerate(cell):
        total[j] += value
    lines.append(f'| {name} | ' + ' | '.join(_cell(*c) for c in row) + ' |')
  lines.append('| **pooled** | ' + ' | '.join(
      f'**{_cell(*c)}**' for c in pooled) + ' |')
  return lines


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(
      description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('reports', nargs='+', metavar='REPORT.json',
                      help="sweeps' WORKDIR/report/report.json")
  args = parser.parse_args(argv)
  reports = []
  for path in args.reports:
    try:
      reports.append((os.path.dirname(path) or path,
                      report_json.read_report(path)))
    except ValueError as e:
      parser.error(str(e))
  print('\n'.join(table(reports)))
  return 0


if __name__ == '__main__':
  sys.exit(main())
