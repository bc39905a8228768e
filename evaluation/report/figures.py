"""The paper's figures (4 to 8, Appendix A) for one task, drawn with matplotlib.

Also the figures of the selection: each policy's interval against its actual
value (calibration) and each selection strategy's regret.

Each function takes the report's data and returns a `matplotlib.figure.Figure`
(or None when there is nothing to draw). Figures are built with the object
API on the Agg canvas, so importing this module never changes the user's
pyplot backend. Algorithms are coloured as in the paper: BC red, CRR green,
D4PG blue; policies trained elsewhere (`common.critics.EXTERNAL`) cyan;
algorithms the paper does not name take colours from a fallback palette in
the order they appear; "all" is grey. A figure with a row per critic draws
only the critics its data has (no ORL row for policies trained elsewhere).
"""

import math
from typing import Dict, List, Mapping, Optional, Sequence

import matplotlib
from matplotlib import patches
from matplotlib import figure as mpl_figure
from matplotlib.backends import backend_agg
import numpy as np

from common import critics
from evaluation.report import data as report_data
from evaluation.report import recommendation

ALGORITHM_COLOURS = {'bc': '#e53935', 'crr': '#44a047', 'd4pg': '#1e88e5'}
# Its own colour (none of the fallback palette's), so that it does not change
# with the other algorithms of the sweep.
EXTERNAL_COLOUR = '#00acc1'
FALLBACK_PALETTE = ('#8e24aa', '#fb8c00', '#00897b', '#6d4c41', '#d81b60',
                    '#3949ab', '#c0ca33', '#546e7a')
ALL_COLOUR = '#757575'
MEDIAN_COLOUR = 'black'
DPI = 110

_RC = {
    'font.size': 9, 'axes.titlesize': 10, 'axes.labelsize': 9,
    'xtick.labelsize': 8, 'ytick.labelsize': 8, 'legend.fontsize': 8,
    'axes.spines.top': False, 'axes.spines.right': False,
    'axes.grid': True, 'grid.alpha': 0.3, 'grid.linewidth': 0.6,
    'axes.axisbelow': True, 'legend.frameon': False,
}
_CRITIC_NAMES = {c: critics.display_name(c) for c in critics.CRITICS}
_BASE_STATISTICS = ('v_s0', report_data.SOFT_OPC, 'avg_q', 'td_err')


def algorithm_colours(names: Sequence[str]) -> Dict[str, str]:
  """Colour of each algorithm name, the paper's where it has one."""
  colours, unknown = {report_data.ALL: ALL_COLOUR}, 0
  for name in names:
    if name in colours:
      continue
    colours[name] = ALGORITHM_COLOURS.get(name.lower())
    if name == critics.EXTERNAL:
      colours[name] = EXTERNAL_COLOUR
    if colours[name] is None:
      colours[name] = FALLBACK_PALETTE[unknown % len(FALLBACK_PALETTE)]
      unknown += 1
  return colours


def display_name(algorithm: str) -> str:
  if algorithm == report_data.ALL:
    return 'All'
  if algorithm == critics.EXTERNAL:
    return 'External'
  return algorithm.upper() if algorithm.lower() in ALGORITHM_COLOURS else (
      algorithm)


def statistic_label(key: str, math_text: bool = True) -> str:
  """'V(s0)', 'Soft OPC (p75)', 'avg_q', 'td_err' (mathtext for figures)."""
  if key == 'v_s0':
    return r'$\hat{V}(s_0)$' if math_text else 'V(s0)'
  if key.startswith(report_data.SOFT_OPC + '_'):
    return f'Soft OPC ({key[len(report_data.SOFT_OPC) + 1:]})'
  if key == report_data.SOFT_OPC:
    return 'Soft OPC'
  return key.replace('_', r'\_') if math_text and '$' in key else key


def save(fig: mpl_figure.Figure, path: str) -> str:
  backend_agg.FigureCanvasAgg(fig)
  with matplotlib.rc_context(_RC):
    fig.savefig(path, dpi=DPI, facecolor='white')
  return path


def _new_figure(rows, cols, width, height, **kwargs):
  with matplotlib.rc_context(_RC):
    fig = mpl_figure.Figure(figsize=(width, height), layout='constrained')
    axes = fig.subplots(rows, cols, squeeze=False, **kwargs)
  return fig, axes


def _gt_points(policies, critic, key='v_s0'):
  out = []
  for p in policies:
    value = p.statistic(critic, key)
    if p.has_ground_truth and not math.isnan(value):
      out.append((float(p.actual_value), value,
                  float(p.actual_value_stderr or 0.0), p.algorithm))
  return out


def estimates_vs_actual(policies, task: str = '') -> Optional[
    mpl_figure.Figure]:
  """Fig. 4: V(s0) estimate against actual value, ORL top row, OPE bottom.

  A critic no policy has (ORL of policies trained elsewhere) has no row.
  """
  names = report_data.algorithms(policies)
  colours = algorithm_colours(names)
  shown = report_data.critics(policies)
  points = {c: _gt_points(policies, c) for c in shown}
  if not any(points.values()):
    return None
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(len(shown), 1, 4.6, 4.0 * len(shown))
    for ax, critic in zip(axes[:, 0], shown):
      pts = points[critic]
      for name in names:
        mine = [p for p in pts if p[3] == name]
        if mine:
          x, y, err, _ = zip(*mine)
          ax.errorbar(x, y, xerr=err, fmt='o', ms=4.5, color=colours[name],
                      alpha=0.85, elinewidth=0.8, capsize=0,
                      label=display_name(name), markeredgecolor='white',
                      markeredgewidth=0.4)
      if pts:
        lims = _diagonal(ax, [p[0] for p in pts] + [p[1] for p in pts])
        ax.set_xlim(lims)
        ax.set_ylim(lims)
        # Below the diagonal (under-estimated and good): the corner offline
        # critics leave empty, where upper left holds the over-estimates.
        ax.legend(loc='lower right')
      else:
        _no_data(ax, 'no policy has this critic and ground truth')
      ax.set_xlabel('actual value')
      ax.set_ylabel(f'{_CRITIC_NAMES[critic]} ' + statistic_label('v_s0'))
      ax.set_title(f'{task}  ({_CRITIC_NAMES[critic]})' if task else
                   _CRITIC_NAMES[critic])
  return fig


def overestimation(policies) -> Optional[mpl_figure.Figure]:
  """Fig. 5: distribution of V(s0) - actual value per algorithm.

  One row per critic some policy has; an algorithm without the critic
  (policies trained elsewhere, in the ORL row) keeps its empty slot, so the
  rows' columns line up.
  """
  names = report_data.algorithms(policies)
  colours = algorithm_colours(names)
  shown = report_data.critics(policies)
  points = {c: _gt_points(policies, c) for c in shown}
  if not any(points.values()):
    return None
  rng = np.random.default_rng(0)
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(len(shown), 1, 4.6, 3.2 * len(shown))
    for ax, critic in zip(axes[:, 0], shown):
      data = [[p[1] - p[0] for p in points[critic] if p[3] == n]
              for n in names]
      positions = [i for i, d in enumerate(data) if d]
      if positions:
        parts = ax.boxplot([data[i] for i in positions], positions=positions,
                           widths=0.55, patch_artist=True, showfliers=False,
                           medianprops={'color': 'black', 'lw': 1.2})
        for box, i in zip(parts['boxes'], positions):
          box.set_facecolor(colours[names[i]])
          box.set_alpha(0.35)
          box.set_edgecolor(colours[names[i]])
          y = np.asarray(data[i])
          ax.scatter(i + rng.uniform(-0.18, 0.18, size=y.size), y, s=12,
                     color=colours[names[i]], alpha=0.9, zorder=3,
                     edgecolors='white', linewidths=0.3)
      else:
        _no_data(ax, 'no policy has this critic and ground truth')
      ax.axhline(0.0, color='black', lw=0.9, ls='--', zorder=0)
      ax.set_xticks(range(len(names)))
      ax.set_xticklabels([display_name(n) for n in names])
      ax.set_xlim(-0.6, len(names) - 0.4)
      ax.set_ylabel(f'{_CRITIC_NAMES[critic]} over-estimation\n'
                    + statistic_label('v_s0') + ' - actual value')
  return fig


def _diagonal(ax, values):
  """The dashed y = x line over the values' range (padded 5%); its limits."""
  low, high = min(values), max(values)
  pad = 0.05 * (high - low or 1.0)
  lims = (low - pad, high + pad)
  ax.plot(lims, lims, color='black', ls='--', lw=0.9, zorder=0)
  return lims


def _no_data(ax, text):
  ax.text(0.5, 0.5, text, transform=ax.transAxes, ha='center', va='center',
          color='#9e9e9e')


def _panel_keys(best_soft_opc, critic):
  """The statistic key of each figure column for a critic."""
  keys = []
  for base in _BASE_STATISTICS:
    if base == report_data.SOFT_OPC:
      if best_soft_opc.get(critic):
        keys.append(best_soft_opc[critic])
    else:
      keys.append(base)
  return keys


def _column_title(key):
  """A panel's title; a Soft OPC panel shows the best threshold's."""
  if key.startswith(report_data.SOFT_OPC + '_'):
    threshold = key[len(report_data.SOFT_OPC) + 1:]
    return f'Soft OPC ({threshold}, best threshold)'
  return statistic_label(key)


def _metric_groups(metric_rows):
  """The rows' algorithm groups in their order, "all" last.

  A group may lack the first critic's rows (policies trained elsewhere have
  no ORL), so first appearance alone would put it after "all".
  """
  found = list(dict.fromkeys(m['algorithm'] for m in metric_rows))
  return ([g for g in found if g != report_data.ALL] +
          [g for g in found if g == report_data.ALL])


def _shown_critics(metric_rows):
  """The critics of CRITICS the metric rows have, in that order."""
  found = {m['critic'] for m in metric_rows}
  return [c for c in critics.CRITICS if c in found]


def _metric_bars(metric_rows, value, interval, best_soft_opc, ylabel,
                 ylim=None, baseline=None):
  """Rows ORL/OPE, one column per statistic, one bar per algorithm group.

  Only the critics the rows have: a report without ORL has the OPE row only.
  """
  if not metric_rows:
    return None
  groups = _metric_groups(metric_rows)
  colours = algorithm_colours(groups)
  index = {(m['critic'], m['statistic'], m['algorithm']): m
           for m in metric_rows}
  shown = _shown_critics(metric_rows)
  # Each critic's panels: the statistics it has rows for (the model: V(s0)).
  panels = {c: [k for k in _panel_keys(best_soft_opc, c)
                if any((c, k, g) in index for g in groups)] for c in shown}
  cols = max(len(keys) for keys in panels.values())
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(len(shown), cols, 2.35 * cols + 0.6,
                            2.7 * len(shown), sharey=True)
    for r, critic in enumerate(shown):
      keys = panels[critic]
      for c in range(cols):
        ax = axes[r, c]
        if c >= len(keys):
          ax.set_visible(False)
          continue
        key = keys[c]
        for i, group in enumerate(groups):
          m = index.get((critic, key, group))
          v = value(m) if m else None
          if v is None:
            ax.text(i, 0, 'n/a', ha='center', va='bottom', fontsize=7,
                    color='#9e9e9e')
            continue
          low, high = interval(m) if interval else (None, None)
          yerr = None
          if low is not None and high is not None:
            yerr = [[max(v - low, 0.0)], [max(high - v, 0.0)]]
          ax.bar(i, v, width=0.72, color=colours[group], yerr=yerr,
                 error_kw={'elinewidth': 0.9, 'capsize': 2.5,
                           'ecolor': '#212121'})
          if v == 0:  # A zero bar is invisible: say it.
            ax.text(i, 0, '0', ha='center', va='bottom', fontsize=7,
                    color=colours[group])
          if baseline is not None and baseline(m) is not None:
            ax.hlines(baseline(m), i - 0.42, i + 0.42, color=MEDIAN_COLOUR,
                      lw=1.8, zorder=4)
        ax.axhline(0.0, color='black', lw=0.6)
        ax.set_xticks(range(len(groups)))
        ax.set_xticklabels([display_name(g) for g in groups], rotation=0)
        ax.grid(axis='x', visible=False)
        if ylim:
          ax.set_ylim(*ylim)
        ax.set_title(_column_title(key))
        if c == 0:
          ax.set_ylabel(f'{_CRITIC_NAMES[critic]}\n{ylabel}')
  return fig


def rank_correlation(metric_rows, best_soft_opc) -> Optional[
    mpl_figure.Figure]:
  """Fig. 6: Spearman per statistic, critic and algorithm, with 95% CIs."""
  return _metric_bars(
      metric_rows, lambda m: m['spearman'],
      lambda m: tuple(m['spearman_ci']), best_soft_opc, 'rank correlation',
      ylim=(-1.05, 1.05))


def regret_at_k(metric_rows, best_soft_opc, k: int = 5) -> Optional[
    mpl_figure.Figure]:
  """Fig. 7: normalised regret@k bars, black line at the median policy."""
  key = str(k)
  rows = [m for m in metric_rows if key in m['normalized_regret_at_k']]
  if not rows:
    return None
  top = [m['normalized_regret_at_k'][key] for m in rows] + [
      m['normalized_median_regret'] for m in rows] + [
          (m['normalized_regret_at_k_ci'][key] or [None, None])[1]
          for m in rows]
  top = max([t for t in top if t is not None] + [0.1])
  return _metric_bars(
      rows, lambda m: m['normalized_regret_at_k'][key],
      lambda m: tuple(m['normalized_regret_at_k_ci'][key]), best_soft_opc,
      f'normalized regret@{k}', ylim=(0.0, 1.08 * top),
      baseline=lambda m: m['normalized_median_regret'])


def abs_error(metric_rows) -> Optional[mpl_figure.Figure]:
  """Appendix A: mean |V(s0) - actual| per algorithm, ORL and OPE."""
  rows = [m for m in metric_rows
          if m['statistic'] == 'v_s0' and m['abs_error'] is not None]
  if not rows:
    return None
  groups = _metric_groups(metric_rows)
  colours = algorithm_colours(groups)
  shown = _shown_critics(rows)
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(1, len(shown), 3.2 * len(shown), 2.8,
                            sharey=True)
    for ax, critic in zip(axes[0], shown):
      for i, group in enumerate(groups):
        m = [r for r in rows if r['critic'] == critic
             and r['algorithm'] == group]
        if m:
          ax.bar(i, m[0]['abs_error'], width=0.72, color=colours[group])
      ax.set_xticks(range(len(groups)))
      ax.set_xticklabels([display_name(g) for g in groups])
      ax.grid(axis='x', visible=False)
      ax.set_title(f'{_CRITIC_NAMES[critic]} ' + statistic_label('v_s0'))
    axes[0, 0].set_ylabel('absolute error')
  return fig


def rank_vs_fqe_steps(curve_rows) -> Optional[mpl_figure.Figure]:
  """Fig. 8: Spearman of OPE V(s0) against FQE learner steps."""
  rows = [r for r in curve_rows if r['spearman'] is not None]
  if not rows:
    return None
  groups = list(dict.fromkeys(r['algorithm'] for r in curve_rows))
  colours = algorithm_colours(groups)
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(1, 1, 4.6, 3.2)
    ax = axes[0, 0]
    for group in groups:
      mine = sorted((r['fqe_steps'], r['spearman']) for r in rows
                    if r['algorithm'] == group)
      if mine:
        x, y = zip(*mine)
        ax.plot(x, y, marker='o', ms=4, lw=1.6, color=colours[group],
                label=display_name(group),
                ls='--' if group == report_data.ALL else '-')
    ax.set_ylim(-1.05, 1.05)
    ax.axhline(0.0, color='black', lw=0.6)
    ax.set_xlabel('FQE learner steps')
    ax.set_ylabel('rank correlation (OPE ' + statistic_label('v_s0') + ')')
    ax.legend(loc='lower right', ncol=2)
  return fig


def _loss_keys(curves) -> List[str]:
  keys = set()
  for rows in curves.values():
    for row in rows:
      keys.update(k for k in row if 'loss' in k)
  first = [k for k in ('critic_loss', 'policy_loss') if k in keys]
  return (first + sorted(keys - set(first)))[:4]


def learner_curves(curves: Mapping[str, Sequence[Mapping[str, float]]],
                   policies) -> Optional[mpl_figure.Figure]:
  """Learner losses against steps: rows per loss, columns per algorithm."""
  keys = _loss_keys(curves or {})
  if not keys:
    return None
  cell_algorithm = {p.cell_id: p.algorithm for p in policies if p.cell_id}
  names = report_data.ordered_algorithms(
      cell_algorithm.get(c, 'other') for c in curves)
  colours = algorithm_colours(names)
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(len(keys), len(names), 3.0 * len(names) + 0.4,
                            2.3 * len(keys) + 0.3)
    for c, name in enumerate(names):
      cells = [cell for cell in sorted(curves)
               if cell_algorithm.get(cell, 'other') == name]
      shades = np.linspace(0.45, 1.0, max(len(cells), 1))
      for r, key in enumerate(keys):
        ax = axes[r, c]
        values = []
        for cell, shade in zip(cells, shades):
          pts = [(row['step'], row[key]) for row in curves[cell]
                 if key in row and row.get('step') is not None
                 and math.isfinite(row[key])]
          if pts:
            x, y = zip(*pts)
            values.extend(y)
            ax.plot(x, y, lw=1.0, color=colours[name], alpha=float(shade),
                    label=cell)
        if not values:
          _no_data(ax, 'not logged')
        elif min(values) > 0 and max(values) / min(values) > 50:
          ax.set_yscale('log')
        if r == 0:
          ax.set_title(f'{display_name(name)} ({len(cells)} cells)')
        if r == len(keys) - 1:
          ax.set_xlabel('learner steps')
        if c == 0:
          ax.set_ylabel(key)
        if 0 < len(cells) <= 6 and r == 0 and values:
          ax.legend(fontsize=6, loc='upper right')
  return fig


def orl_vs_ope(policies) -> Optional[mpl_figure.Figure]:
  """ORL against OPE V(s0) for every policy (useful without ground truth)."""
  names = report_data.algorithms(policies)
  colours = algorithm_colours(names)
  pts = [(p.statistic(critics.ORL, 'v_s0'), p.statistic(critics.OPE, 'v_s0'),
          p.algorithm) for p in policies]
  pts = [p for p in pts if not (math.isnan(p[0]) or math.isnan(p[1]))]
  if not pts:
    return None
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(1, 1, 4.6, 4.2)
    ax = axes[0, 0]
    for name in names:
      mine = [p for p in pts if p[2] == name]
      if mine:
        x, y, _ = zip(*mine)
        ax.scatter(x, y, s=22, color=colours[name], label=display_name(name),
                   edgecolors='white', linewidths=0.4, alpha=0.9)
    _diagonal(ax, [p[0] for p in pts] + [p[1] for p in pts])
    ax.set_xlabel('ORL ' + statistic_label('v_s0') + ' (learner critic)')
    ax.set_ylabel('OPE ' + statistic_label('v_s0') + ' (FQE critic)')
    ax.legend(loc='upper left')
  return fig


def top_policies(policies, critic: str, key: str, top: int = 25) -> Optional[
    mpl_figure.Figure]:
  """The top policies by one statistic, estimate bars and actual values."""
  order = report_data.ranking(policies, critic, key)[:top]
  if not order:
    return None
  names = report_data.algorithms(policies)
  colours = algorithm_colours(names)
  chosen = [policies[i] for i in order]
  values = [p.statistic(critic, key) for p in chosen]
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(1, 1, 6.4, 0.24 * len(chosen) + 1.1)
    ax = axes[0, 0]
    y = np.arange(len(chosen))[::-1]
    ax.barh(y, values, color=[colours[p.algorithm] for p in chosen],
            height=0.7)
    actual = [(yy, p.actual_value) for yy, p in zip(y, chosen)
              if p.has_ground_truth]
    handles = [patches.Patch(color=colours[n], label=display_name(n))
               for n in names if any(p.algorithm == n for p in chosen)]
    if actual:
      ya, xa = zip(*actual)
      handles.append(ax.scatter(xa, ya, marker='D', s=16, color='black',
                                zorder=4, label='actual value'))
    fig.legend(handles=handles, loc='outside right lower')
    ax.set_ylim(-0.6, len(chosen) - 0.4)
    ax.set_yticks(y)
    ax.set_yticklabels([p.policy_id for p in chosen], fontsize=6.5)
    ax.grid(axis='y', visible=False)
    ax.set_xlabel(f'{_CRITIC_NAMES[critic]} ' + statistic_label(key))
    ax.set_title(f'Top {len(chosen)} policies by {_CRITIC_NAMES[critic]} '
                 + statistic_label(key))
  return fig


def calibration(policies, calibration_entry) -> Optional[mpl_figure.Figure]:
  """Each policy's OPE V(s0) interval against its actual value, y = x line.

  Args:
    policies: the report's policies (`records.ReportPolicy`).
    calibration_entry: report.json's `calibration` (for the title's share).

  Returns:
    The figure, None when no policy has both ground truth and an interval.
    Policies whose FQE did not converge are drawn hollow.
  """
  rows = [(p, recommendation.v_s0_interval(p)) for p in policies
          if p.has_ground_truth]
  rows = [(p, ci) for p, ci in rows
          if ci and not math.isnan(p.statistic(critics.OPE, 'v_s0'))]
  if not rows:
    return None
  names = report_data.algorithms(policies)
  colours = algorithm_colours(names)
  share = calibration_entry['by_algorithm'][report_data.ALL]
  confidence = calibration_entry.get('confidence')
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(1, 1, 4.8, 4.4)
    ax = axes[0, 0]
    for name in names:
      for hollow in (False, True):
        mine = [(p, ci) for p, ci in rows if p.algorithm == name and
                (recommendation.fqe_status(p)['converged'] is False) ==
                hollow]
        if not mine:
          continue
        x = [p.actual_value for p, _ in mine]
        y = [p.statistic(critics.OPE, 'v_s0') for p, _ in mine]
        err = [[max(v - ci[0], 0.0) for v, (_, ci) in zip(y, mine)],
               [max(ci[1] - v, 0.0) for v, (_, ci) in zip(y, mine)]]
        ax.errorbar(x, y, yerr=err, fmt='o', ms=4.5, color=colours[name],
                    mfc='white' if hollow else colours[name], elinewidth=0.9,
                    capsize=2, alpha=0.9,
                    label=(display_name(name) +
                           (' (FQE not converged)' if hollow else '')))
    _diagonal(ax, [p.actual_value for p, _ in rows] +
              [v for _, ci in rows for v in ci])
    ax.set_xlabel('actual value')
    ax.set_ylabel('OPE ' + statistic_label('v_s0') + ' and its interval')
    level = (f'{100 * confidence:.0f}% intervals' if confidence is not None
             else 'Intervals')
    ax.set_title(f'{level}: {share["n_inside"]} of {share["n_policies"]} '
                 f'({100 * share["share_inside"]:.0f}%) contain the actual '
                 'value')
    ax.legend(loc='upper left')
  return fig


def strategies(strategy_rows, groups: Sequence[str],
               ks: Sequence[int] = (1, 5)) -> Optional[mpl_figure.Figure]:
  """Normalised regret@k of every selection strategy, a panel per group.

  Args:
    strategy_rows: report.json's `strategies`.
    groups: the panels: "all" and the algorithms.
    ks: the k of each strategy's bars (solid, then lighter).

  Returns:
    The figure, None when no strategy has a regret (no ground truth).
  """
  keys = [str(k) for k in ks]
  if not any(s['regret'].get(g, {}).get('normalized_regret_at_k', {}).get(k)
             is not None for s in strategy_rows for g in groups for k in keys):
    return None
  names = [s['name'] + (' *' if s['recommended'] else '')
           for s in strategy_rows]
  colours = algorithm_colours([g for g in groups if g != report_data.ALL])
  width = 0.8 / len(keys)
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(1, len(groups), 2.6 * len(groups) + 0.6, 3.4,
                            sharey=True)
    for ax, group in zip(axes[0], groups):
      for j, k in enumerate(keys):
        values = [s['regret'].get(group, {}).get(
            'normalized_regret_at_k', {}).get(k) for s in strategy_rows]
        x = [i + (j - (len(keys) - 1) / 2) * width
             for i in range(len(values))]
        ax.bar(x, [np.nan if v is None else v for v in values], width=width,
               color=colours[group], alpha=1.0 - 0.5 * j)
        for xi, v in zip(x, values):
          if v is None or v == 0:  # A zero or missing bar is invisible: say it.
            ax.text(xi, 0, 'n/a' if v is None else '0', ha='center',
                    va='bottom', fontsize=6.5, color='#616161')
      ax.set_xticks(range(len(names)))
      ax.set_xticklabels(names, rotation=35, ha='right', fontsize=7)
      ax.grid(axis='x', visible=False)
      ax.axhline(0.0, color='black', lw=0.6)
      ax.set_title(display_name(group))
    axes[0, 0].set_ylabel('normalised regret')
    axes[0, 0].legend(handles=[
        patches.Patch(color=ALL_COLOUR, alpha=1.0 - 0.5 * j,
                      label=f'regret@{k}') for j, k in enumerate(keys)],
                      loc='upper right')
  return fig
