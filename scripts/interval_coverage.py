#!/usr/bin/env python3
"""How often the intervals hold the actual value, per report and pooled.

  scripts/interval_coverage.py REPORT.json [REPORT.json ...]

For each report (a sweep's `report/report.json` with ground truth), prints in
Markdown how many actual values lie inside FQE's bootstrap interval (given for
the bootstrap candidates) and inside the default's interval of a policy's
value (`evaluation.report.recommendation.value_interval`: both estimators'
intervals together; given for every policy with FQE's and the model's V(s0)),
over all policies and over the bootstrap candidates, then the same pooled over
the reports. Two more columns say what each part of the default's interval
buys on the candidates: the same interval with FQE's V(s0) in place of its
bootstrap interval (what the bootstrap stage adds), and the model's
prediction interval alone (what FQE adds). The intervals are computed from each report's policies with
today's code, so a report written before an interval rule changed is counted
by the current rule.
"""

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
           "default's, all policies",
           "default's with FQE's V(s0) for its bootstrap interval, candidates",
           "the model's alone, candidates")


def counts(policies: Sequence[Mapping[str, Any]]
           ) -> List[Tuple[int, int, float]]:
  """(inside, given, summed width) for each of COLUMNS (ground truth only).

  From the report's own calibration (`recommendation.calibration`), computed
  again from the policies so that every report counts by today's rule.
  """
  policies = [records.ReportPolicy.from_json(p) for p in policies]
  calibration = recommendation.calibration(policies)
  default = calibration.get('default') or {}
  shares = [calibration['by_algorithm'].get(report_data.ALL),
            default.get('candidates'),
            (default.get('by_algorithm') or {}).get(report_data.ALL)]
  candidates = [p for p in policies if recommendation.v_s0_interval(p)]
  shares += [
      recommendation.interval_share(candidates, lambda p: (
          recommendation.value_interval(_without_bootstrap_interval(p)))),
      recommendation.interval_share(candidates,
                                    recommendation.model_interval)]
  return [(s['n_inside'], s['n_policies'],
           s['n_policies'] * (s['mean_width'] or 0.0)) if s else (0, 0, 0.0)
          for s in shares]


def _without_bootstrap_interval(policy: records.ReportPolicy
                                ) -> records.ReportPolicy:
  """The policy with FQE's V(s0) alone (its bootstrap interval removed)."""
  statistics = dict(policy.statistics)
  statistics['ope'] = {k: v for k, v in statistics['ope'].items()
                       if k not in ('v_s0_ci', 'v_s0_std')}
  return policy.replace(statistics=statistics)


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
  return report_json.print_report_table(__doc__, table, argv)


if __name__ == '__main__':
  sys.exit(main())
