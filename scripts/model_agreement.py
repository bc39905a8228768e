#!/usr/bin/env python3
"""Whether the dynamics ensemble's members agree on the order, per report.

  scripts/model_agreement.py REPORT.json [REPORT.json ...]

For each report with the model-based estimator (a sweep's
`report/report.json`), prints in Markdown the members' agreement
(`evaluation.selection.model_agreement`: the mean pairwise Spearman
correlation of their V(s0) over the policies; below
`MODEL_AGREEMENT_THRESHOLD` the default sets the model aside), with ground
truth the range of the single members' Spearman against the actual values,
the Spearman of the model's mean and of FQE's V(s0), and the normalised
regret@1 of `model_mean` ranking by the model alone against the default's
(the model set aside where the members disagree). Scores are recomputed from
the policies with today's rule, so a report rendered before it counts alike.
"""

import dataclasses
import os
import sys
from typing import Any, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from scipy import stats as scipy_stats

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(
    __file__))))
# pylint: disable=g-import-not-at-top,wrong-import-position
from evaluation import selection
from evaluation.report import json_file as report_json
from evaluation.report import recommendation
from evaluation.report import records
# pylint: enable=g-import-not-at-top,wrong-import-position


def _spearman(x, y) -> Optional[float]:
  keep = np.isfinite(x) & np.isfinite(y)
  if keep.sum() < 3:
    return None
  return float(scipy_stats.spearmanr(np.asarray(x)[keep],
                                     np.asarray(y)[keep])[0])


def _regret(score, actual) -> Optional[float]:
  i = selection.pick(score)
  best = np.nanmax(actual) if np.isfinite(actual).any() else np.nan
  if i is None or not best > 0 or not np.isfinite(actual[i]):
    return None
  return float((best - actual[i]) / best)


def row(report: Mapping[str, Any]) -> Mapping[str, Any]:
  """The report's numbers (None where it lacks them)."""
  policies = records.of_report(report)
  estimates = recommendation.ope_estimates(policies)
  actual = np.array([p.actual_value if p.has_ground_truth else np.nan
                     for p in policies])
  members = estimates.model_members
  singles = [_spearman(members[:, j], actual) for j in range(members.shape[1])]
  singles = [s for s in singles if s is not None]
  model_alone = dataclasses.replace(estimates, model_members=np.zeros(
      [len(policies), 0]))  # no members known: the model always ranks
  return {
      'agreement': selection.model_agreement(estimates),
      'members': (min(singles), max(singles)) if singles else None,
      'model': _spearman(estimates.model, actual),
      'fqe': _spearman(estimates.mean, actual),
      'model_alone': _regret(selection.model_mean(model_alone), actual),
      'default': _regret(selection.scores(selection.DEFAULT_STRATEGY,
                                          estimates), actual),
      'usable': selection.model_usable(estimates),
  }


def table(reports: Sequence[Tuple[str, Mapping[str, Any]]]) -> List[str]:
  number = lambda x: 'n/a' if x is None else f'{x:.2f}'
  lines = ['| report | members\' agreement | single members\' Spearman | '
           'model Spearman | FQE Spearman | model alone, regret@1 | '
           'the default, regret@1 |',
           '| --- | --- | --- | --- | --- | --- | --- |']
  for name, report in reports:
    r = row(report)
    spread = ('n/a' if r['members'] is None else
              f'{r["members"][0]:.2f} to {r["members"][1]:.2f}')
    aside = '' if r['usable'] else ' (model set aside)'
    lines.append(f'| {name} | {number(r["agreement"])} | {spread} | '
                 f'{number(r["model"])} | {number(r["fqe"])} | '
                 f'{number(r["model_alone"])} | {number(r["default"])}'
                 f'{aside} |')
  return lines


def main(argv=None) -> int:
  return report_json.print_report_table(__doc__, table, argv)


if __name__ == '__main__':
  sys.exit(main())
