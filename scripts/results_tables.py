#!/usr/bin/env python3
"""RESULTS.md's tables and claim checks from a sweep's report.json.

  scripts/results_tables.py WORKDIR/report/report.json

Prints, in Markdown: Spearman and normalised regret@5 with their bootstrap
intervals per critic, statistic and algorithm; V(s0) over-estimation and
absolute error; the spread of actual values; the wall time per stage; and the
numbers behind each of the paper's claims, each with a held / not
held verdict computed from the same numbers.
"""

import argparse
import os
import sys
from typing import Any, Dict, List, Optional

import numpy as np
from scipy import stats as scipy_stats

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(
    __file__))))
# pylint: disable=g-import-not-at-top,wrong-import-position
from evaluation.report import json_file as report_json
# pylint: enable=g-import-not-at-top,wrong-import-position

STATISTICS = ('v_s0', 'soft_opc_p50', 'soft_opc_p75', 'soft_opc_p90',
              'avg_q', 'td_err')


def _f(x: Optional[float], digits: int = 2) -> str:
  return '-' if x is None else f'{x:.{digits}f}'


def _index(report) -> Dict[Any, Dict[str, Any]]:
  return {(m['critic'], m['statistic'], m['algorithm']): m
          for m in report['metrics']}


def _critics(report) -> List[str]:
  """The critic sources the report shows; both for older reports.

  A sweep of policies trained elsewhere has no ORL (they have no critic of
  their own), so its tables have no ORL rows.
  """
  return report.get('critics', ['orl', 'ope'])


def ranking_table(report) -> List[str]:
  by = _index(report)
  groups = report['algorithms'] + ['all']
  lines = ['| critic | statistic | ' + ' | '.join(
      f'{g} Spearman [CI]' for g in groups) + ' | ' + ' | '.join(
          f'{g} nregret@5 [CI]' for g in groups) + ' |',
           '|' + ' --- |' * (2 + 2 * len(groups))]
  for critic in _critics(report):
    for statistic in STATISTICS:
      if critic == 'model' and statistic != 'v_s0':
        continue  # the model-based estimator gives V(s0) alone
      cells = []
      for g in groups:
        m = by.get((critic, statistic, g))
        cells.append('-' if m is None else
                     f"{_f(m['spearman'])} [{_f(m['spearman_ci'][0])}, "
                     f"{_f(m['spearman_ci'][1])}]")
      for g in groups:
        m = by.get((critic, statistic, g))
        if m is None:
          cells.append('-')
          continue
        ci = m['normalized_regret_at_k_ci']['5']
        cells.append(f"{_f(m['normalized_regret_at_k']['5'])} "
                     f"[{_f(ci[0])}, {_f(ci[1])}] "
                     f"(median {_f(m['normalized_median_regret'])})")
      lines.append(f'| {critic.upper()} | {statistic} | ' +
                   ' | '.join(cells) + ' |')
  return lines


def error_table(report) -> List[str]:
  by = _index(report)
  lines = ['| critic | algorithm | mean over-estimation of V(s0) | '
           'mean abs error |', '| --- | --- | --- | --- |']
  for critic in _critics(report):
    for g in report['algorithms'] + ['all']:
      m = by.get((critic, 'v_s0', g))
      if m:
        lines.append(f"| {critic.upper()} | {g} | {_f(m['overestimation'])} "
                     f"| {_f(m['abs_error'])} |")
  return lines


def top_five(report, top: int = 5) -> List[str]:
  """Per critic: the V(s0) of the `top` policies it ranks highest, summed,
  over their actual values summed (1: unbiased on the policies it would
  pick; the model-based estimator's target is at most 1.5)."""
  lines = ['| critic | top-5 policies by its V(s0) | estimates / actual values '
           '(sums) |', '| --- | --- | --- |']
  for critic in _critics(report):
    rows = [(p['statistics'][critic]['v_s0'], p['actual_value'], p['policy_id'])
            for p in report['policies']
            if (p['statistics'].get(critic) or {}).get('v_s0') is not None
            and p['actual_value'] is not None]
    rows.sort(key=lambda r: -r[0])
    chosen = rows[:top]
    if not chosen:
      continue
    actual = sum(r[1] for r in chosen)
    ratio = sum(r[0] for r in chosen) / actual if actual else None
    lines.append(f'| {critic.upper()} | ' + ', '.join(
        f'{r[0]:.1f} ({r[1]:.1f})' for r in chosen) + f' | {_f(ratio)}x |')
  return lines


def spread(report) -> List[str]:
  lines = []
  for g in report['algorithms'] + ['all']:
    values = sorted(p['actual_value'] for p in report['policies']
                    if p['actual_value'] is not None and
                    (g == 'all' or p['algorithm'] == g))
    if values:
      lines.append(f'- {g}: {len(values)} policies, actual value '
                   f'{values[0]:.2f} to {values[-1]:.2f} '
                   f'(median {values[len(values) // 2]:.2f})')
  reliability = report.get('ground_truth_reliability')
  if reliability:
    lines.append(
        '- ground truth split-half Spearman (even vs odd episodes, '
        f"{reliability['episodes_per_half']} each): " + ', '.join(
            f"{g['algorithm']} {_f(g['split_half_spearman'])}"
            for g in reliability['groups']))
    if reliability.get('warning'):
      lines.append(f"- **{reliability['warning']}**")
  return lines


def stages(report) -> List[str]:
  lines = ['| stage | tasks | span (first start to last finish) | '
           'mean task time | CPU time | peak memory per process |',
           '| --- | --- | --- | --- | --- | --- |']
  for s in report.get('run', {}).get('stages') or []:
    peak = s.get('peak_rss_mib')
    peak = f'{peak:.0f} MiB' if peak else 'not recorded'
    cpu = s.get('cpu_minutes')
    cpu = f'{cpu:.1f} min' if cpu is not None else 'not recorded'
    lines.append(f"| {s['stage']} | {s['tasks']} | {s['span_minutes']:.1f} min"
                 f" | {s['mean_task_seconds']:.0f} s | {cpu} | {peak} |")
  return lines


def _descending(*values) -> Optional[bool]:
  """values[0] > values[1] > ...; None when one is missing."""
  if any(v is None for v in values):
    return None
  return all(a > b for a, b in zip(values, values[1:]))


def _yes(held: Optional[bool]) -> str:
  return {True: 'yes', False: 'no'}.get(held, 'n/a (values missing)')


def claims(report) -> List[str]:
  """The paper's claims with this run's numbers and verdicts."""
  by = _index(report)

  def value(critic, statistic, group, key='spearman'):
    m = by.get((critic, statistic, group))
    return None if m is None else m[key]

  def regret5(critic, statistic, group):
    m = by.get((critic, statistic, group))
    return (None, None) if m is None else (
        m['normalized_regret_at_k']['5'], m['normalized_median_regret'])

  lines = ['| claim | held? | numbers |', '| --- | --- | --- |']
  over = {a: value('orl', 'v_s0', a, 'overestimation')
          for a in ('d4pg', 'crr', 'bc')}
  held = _descending(over['d4pg'], over['crr'], over['bc'], 0.0)
  lines.append(
      '| ORL critics over-estimate, most for D4PG, then CRR, then BC | '
      f"{_yes(held)} | mean over-estimation D4PG "
      f"{_f(over['d4pg'])}, CRR {_f(over['crr'])}, BC {_f(over['bc'])} |")
  pairs = {a: (value('orl', 'v_s0', a, 'overestimation'),
               value('ope', 'v_s0', a, 'overestimation'))
           for a in ('bc', 'crr', 'd4pg')}
  held = (None if None in sum(pairs.values(), ()) else
          all(abs(o) < abs(r) for r, o in pairs.values()))
  lines.append(
      '| FQE re-evaluation reduces over-estimation for every algorithm | '
      f"{_yes(held)} | " + ', '.join(
          f'{a.upper()} {_f(r)} -> {_f(o)}' for a, (r, o) in pairs.items())
      + ' |')
  soft = max((value('orl', k, 'all') or -1, k) for k in STATISTICS
             if k.startswith('soft_opc'))
  ope_v, orl_v = value('ope', 'v_s0', 'all'), value('orl', 'v_s0', 'all')
  held = _descending(ope_v, orl_v, soft[0])
  lines.append(
      '| OPE V(s0) ranks best, then ORL V(s0), then Soft OPC | '
      f"{_yes(held)} | Spearman over all: OPE V(s0) "
      f'{_f(ope_v)}, ORL V(s0) {_f(orl_v)}, best ORL Soft OPC ({soft[1]}) '
      f'{_f(soft[0])} |')
  per = {a: value('ope', 'v_s0', a) for a in ('bc', 'crr', 'd4pg')}
  cells = [(m['spearman'], m['critic'], m['statistic'], m['algorithm'])
           for m in report['metrics']
           if m['algorithm'] != 'all' and m['spearman'] is not None]
  # None when no group ranks two policies (an external sweep of one policy,
  # no ground truth yet): the verdict is then n/a, not a crash.
  best_cell = max(cells, default=(None, '-', '-', '-'))
  held = (None if None in per.values() else
          min(per['bc'], per['crr']) > per['d4pg'] and
          best_cell[1:] == ('ope', 'v_s0', 'crr'))
  lines.append(
      '| BC and CRR rank better than D4PG; CRR with FQE and V(s0) ranks best '
      f"of all | {_yes(held)} | OPE V(s0) Spearman BC "
      f"{_f(per['bc'])}, CRR {_f(per['crr'])}, D4PG {_f(per['d4pg'])}; best "
      f'cell {best_cell[1].upper()} {best_cell[2]} {best_cell[3].upper()} '
      f'({_f(best_cell[0])}) |')
  above = [a.upper() for a in ('bc', 'crr')
           if per[a] is not None and per[a] > 0.9]
  verdict = ('yes' if len(above) == 2 else
             f'for {above[0]} only' if above else 'no')
  lines.append(
      f'| OPE V(s0) Spearman above 0.9 for BC and CRR | {verdict} | BC '
      f"{_f(per['bc'], 3)}, CRR {_f(per['crr'], 3)} |")
  regrets = {a: regret5('ope', 'v_s0', a) for a in ('bc', 'crr')}
  held = all(r is not None and r < 0.5 * m for r, m in regrets.values())
  lines.append(
      '| regret@5 of BC and CRR well below the median-policy regret | '
      f"{_yes(held)} | OPE V(s0) normalised regret@5: " +
      ', '.join(f'{a.upper()} {_f(r)} (median policy {_f(m)})'
                for a, (r, m) in regrets.items()) + ' |')
  return lines


def strategies_table(report) -> List[str]:
  """Each selection strategy's pick, its regret, regret@1 / @5, worst@5, Sharpe@5.

  Regret is against the best policy of the group (all, or one algorithm)
  whether the strategy ranks it or not; a strategy's top k are among the
  policies it ranks (the bootstrap strategies rank only the candidates,
  near_data_lcb only the near half). Reports written before that change
  held regret over the ranked policies only.
  """
  rows = report.get('strategies') or []
  if not rows:
    return ['(no strategies in this report)']
  groups = [g for g in ['all'] + list(report.get('algorithms') or
                                      ('bc', 'crr', 'd4pg'))
            if g in (rows[0].get('regret') or {})]
  lines = ['| strategy | pick | pick nregret | ' +
           ' | '.join(f'{g} nregret@1 / @5' for g in groups) +
           ' | worst@5 | SharpeRatio@5 |',
           '| --- | --- | --- | ' + ' | '.join('---' for _ in groups) +
           ' | --- | --- |']
  for row in rows:
    regret = row.get('regret') or {}
    cells = [f"{_f(regret[g]['normalized_regret_at_k'].get('1'))} / "
             f"{_f(regret[g]['normalized_regret_at_k'].get('5'))}"
             for g in groups]
    every = regret.get('all') or {}
    cells += [_f((every.get('worst_at_k') or {}).get('5')),
              _f((every.get('sharpe_ratio_at_k') or {}).get('5'))]
    name = row['name'] + (' (recommended)' if row.get('recommended') else '')
    pick = row.get('pick') or {}
    lines.append(f"| {name} | {pick.get('policy_id')} | "
                 f"{_f(pick.get('normalized_regret'))} | " +
                 ' | '.join(cells) + ' |')
  return lines


def trust(report) -> List[str]:
  """Calibration of the intervals, FQE convergence and Fig. 8's last points."""
  lines = []
  calibration = (report.get('calibration') or {}).get('by_algorithm') or {}
  for group, c in calibration.items():
    if c.get('n_policies'):
      lines.append(f"- {group}: {c['n_inside']} of {c['n_policies']} actual "
                   f"values inside their {report['calibration']['confidence']:g}"
                   f" interval (mean width {_f(c.get('mean_width'))})")
  default = (report.get('calibration') or {}).get('default') or {}
  for group, c in dict(default.get('by_algorithm') or {},
                       **{'bootstrap candidates': default.get(
                           'candidates') or {}}).items():
    if c.get('n_policies'):
      lines.append(f"- {group}: {c['n_inside']} of {c['n_policies']} actual "
                   "values inside the default's interval of their value "
                   f"(mean width {_f(c.get('mean_width'))})")
  conv = report.get('convergence') or {}
  if conv:
    lines.append(f"- FQE converged: {conv.get('n_converged')} of "
                 f"{conv.get('n_reported')} policies")
  curve = [c for c in report.get('fqe_rank_correlation') or []
           if c['algorithm'] == 'all']
  if len(curve) >= 2:
    (a, b) = curve[-2:]
    lines.append(
        f"- Fig. 8, last two points: {a['fqe_steps']} steps Spearman "
        f"{_f(a['spearman'], 3)} mean V(s0) {_f(a.get('mean_v_s0'))}; "
        f"{b['fqe_steps']} steps {_f(b['spearman'], 3)}, "
        f"{_f(b.get('mean_v_s0'))}")
  return lines or ['(nothing to report)']


def distance_table(report) -> List[str]:
  """Distance from the data against FQE's error, per algorithm and over all.

  The premise of the default strategy: the farther a policy acts from the
  data, the more OPE V(s0) over-estimates it. Spearman over the policies
  with a distance, an OPE V(s0) and ground truth.
  """
  rows = [(p['algorithm'], p['data_distance'],
           p['statistics']['ope']['v_s0'] - p['actual_value'])
          for p in report.get('policies') or []
          if p.get('data_distance') is not None
          and p.get('actual_value') is not None
          and (p['statistics'].get('ope') or {}).get('v_s0') is not None]
  if not rows:
    return ['(no policy has a distance from the data, OPE V(s0) and ground '
            'truth)']
  lines = ['| algorithm | policies | mean distance from the data | mean OPE '
           'V(s0) - actual | Spearman(distance, over-estimation) |',
           '| --- | --- | --- | --- | --- |']
  groups = sorted({a for a, _, _ in rows}) + ['all']
  for group in groups:
    mine = [(d, e) for a, d, e in rows if group in ('all', a)]
    dist, err = (np.array(x, np.float64) for x in zip(*mine))
    rho = (scipy_stats.spearmanr(dist, err).correlation if len(mine) > 2
           else None)
    lines.append(f'| {group} | {len(mine)} | {_f(dist.mean(), 3)} | '
                 f'{_f(err.mean())} | {_f(rho)} |')
  return lines


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(
      description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('report', help="a sweep's WORKDIR/report/report.json")
  args = parser.parse_args(argv)
  try:
    report = report_json.read_report(args.report)
  except ValueError as e:
    parser.error(str(e))
  sections = [('Ranking', ranking_table), ('Errors', error_table),
              ('Top five by each critic', top_five),
              ('Actual values', spread), ('Wall time', stages),
              ('Claims', claims), ('Selection strategies', strategies_table),
              ('Distance from the data', distance_table),
              ('Intervals and convergence', trust)]
  for title, fn in sections:
    print(f'### {title}\n')
    print('\n'.join(fn(report)))
    print()
  return 0


if __name__ == '__main__':
  sys.exit(main())
