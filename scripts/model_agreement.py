#!/usr/bin/env python3
"""Whether the dynamics ensemble's members agree on the order, per report.

  scripts/model_agreement.py REPORT.json [REPORT.json ...]

For each report with the model-based estimator (a sweep's
`report/report.json`), prints in Markdown the members' agreement
(`evaluation.selection.model_agreement`: the mean pairwise Spearman
correlation of their V(s0) over the policies; below
`MODEL_AGREEMENT_THRESHOLD` `model_mean` sets the model aside), with ground
truth the range of the single members' Spearman against the actual values,
the Spearman of the model's mean and of FQE's V(s0), and the normalised
regret@1 of the model alone against the default's (marked where the default
sets the model aside). Scores are recomputed from
the policies with today's rule, so a report rendered before it counts alike.
"""

import dataclasses
import os
import sys
from typing import Any, List, Mapping, Sequence, Tuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(
    __file__))))
# pylint: disable=g-import-not-at-top,wrong-import-position
from common import numbers
from evaluation import metrics
from evaluation import selection
from evaluation.report import json_file as report_json
from evaluation.report import recommendation
from evaluation.report import records
# pylint: enable=g-import-not-at-top,wrong-import-position


def row(report: Mapping[str, Any]) -> Mapping[str, Any]:
  """The report's numbers (None where it lacks them)."""
  policies = records.of_report(report)
  estimates = recommendation.ope_estimates(policies)
  # Estimates and scores over every policy, as the report ranks them; the
  # metrics over those with ground truth.
  truth = np.array([p.has_ground_truth for p in policies], bool)
  actual = np.array([p.actual_value for p in policies], np.float64)[truth]

  def spearman(statistic):
    statistic = np.asarray(statistic, np.float64)[truth]
    keep = np.isfinite(statistic)
    return numbers.finite_or_none(metrics.spearman(statistic[keep],
                                                   actual[keep]))

  def regret(score):
    return numbers.finite_or_none(metrics.normalized_regret_at_k(
        np.asarray(score)[truth], actual, 1)) if actual.size else None

  members = estimates.model_members
  singles = [s for s in (spearman(members[:, j])
                         for j in range(members.shape[1])) if s is not None]
  model_alone = dataclasses.replace(estimates, model_members=np.zeros(
      [len(policies), 0]))  # no members known: the model always ranks
  return {
      'agreement': selection.model_agreement(estimates),
      'members': (min(singles), max(singles)) if singles else None,
      'model': spearman(estimates.model),
      'fqe': spearman(estimates.mean),
      'model_alone': regret(selection.model_mean(model_alone)),
      'default': regret(selection.scores(selection.DEFAULT_STRATEGY,
                                         estimates)),
      'usable': selection.model_ranks(selection.DEFAULT_STRATEGY, estimates),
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
