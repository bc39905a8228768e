#!/usr/bin/env python3
"""What FQE's convergence rule buys over a fixed-length fit, per report.

  scripts/convergence_gain.py [--steps=4000] REPORT.json [REPORT.json ...]

For each report (a sweep's `report/report.json` with ground truth, its FQE
run by the convergence rule), prints in Markdown OPE V(s0)'s Spearman over all
policies after `--steps` updates (the curve point of Fig. 8, the V(s0) a fit of
that length gives: the learning rate is constant, so a longer fit passes
through it) against the Spearman of the converged estimates, and what the
rule costs: the mean of the policies' FQE updates over `--steps`. A report
whose curve has no point at `--steps` prints n/a.
"""

import argparse
import os
import sys
from typing import Any, Mapping, Optional, Sequence, Tuple

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(
    __file__))))
# pylint: disable=g-import-not-at-top,wrong-import-position
from common import critics
from evaluation.report import data as report_data
from evaluation.report import json_file as report_json
# pylint: enable=g-import-not-at-top,wrong-import-position

FIXED_STEPS = 4000


def gain(report: Mapping[str, Any], steps: int = FIXED_STEPS
         ) -> Tuple[Optional[float], Optional[float], Optional[float]]:
  """(Spearman after `steps` updates, converged Spearman, mean updates).

  Over all policies, V(s0); None where the report lacks the number.
  """
  at_steps = [row['spearman'] for row in report.get(
      'fqe_rank_correlation') or [] if row['algorithm'] == report_data.ALL
              and row['statistic'] == 'v_s0' and row['fqe_steps'] == steps]
  final = [m['spearman'] for m in report.get('metrics') or []
           if (m['critic'], m['statistic'], m['algorithm']) == (
               critics.OPE, 'v_s0', report_data.ALL)]
  updates = [p['statistics'][critics.OPE]['fqe_steps']
             for p in report.get('policies') or []
             if report_data.is_number((p.get('statistics') or {}).get(
                 critics.OPE, {}).get('fqe_steps'))]
  return (at_steps[0] if at_steps else None, final[0] if final else None,
          sum(updates) / len(updates) if updates else None)


def table(reports: Sequence[Tuple[str, Mapping[str, Any]]],
          steps: int = FIXED_STEPS):
  number = lambda x, f: 'n/a' if x is None else format(x, f)
  lines = [f'| report | V(s0) Spearman after {steps} updates | converged | '
           'gain | mean FQE updates (x the fixed fit) |',
           '| --- | --- | --- | --- | --- |']
  for name, report in reports:
    fixed, final, updates = gain(report, steps)
    delta = None if fixed is None or final is None else final - fixed
    cost = None if updates is None else updates / steps
    lines.append(f'| {name} | {number(fixed, ".2f")} | {number(final, ".2f")}'
                 f' | {number(delta, "+.2f")} | {number(updates, ".0f")} '
                 f'({number(cost, ".1f")}x) |')
  return lines


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(
      description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('--steps', type=int, default=FIXED_STEPS,
                      help='the fixed-length fit compared (a curve point)')
  args, reports = report_json.parse_report_arguments(parser, argv)
  if args.steps <= 0:
    parser.error(f'--steps must be positive, got {args.steps}.')
  print('\n'.join(table(reports, args.steps)))
  return 0


if __name__ == '__main__':
  sys.exit(main())
