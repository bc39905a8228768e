"""The report's active-selection figures: regret against online episodes, and
where live episodes went.

Both draw from report.json's `run.active_selection` (launch/select_report.py
computes it: replay curves from the sweep's stored ground-truth returns, and
the live run's episodes from results.sqlite), in the style of
evaluation/report/figures.py. Each returns None when its part is missing, so the
report simply leaves the figure out.
"""

from typing import Any, Mapping, Optional

import matplotlib
from matplotlib import figure as mpl_figure
import numpy as np

from evaluation.active import aops as active_selection
from evaluation.report import figures

# pylint: disable=protected-access
_RC = figures._RC
_new_figure = figures._new_figure
# pylint: enable=protected-access

STYLES = {
    active_selection.A_OPS: ('A-OPS (GP + kernel, UCB)', '#d81b60', '-'),
    active_selection.GP_NO_KERNEL: ('GP without kernel, UCB', '#1e88e5', '-'),
    active_selection.GP_UNIFORM: ('GP + kernel, round-robin', '#8e24aa',
                                  ':'),
    active_selection.UNIFORM: ('uniform online evaluation', '#44a047', '--'),
    active_selection.OPE_ARGMAX: ('the offline pick alone', '#757575', '--'),
}


def section(report: Mapping[str, Any]) -> Mapping[str, Any]:
  """report.json's run.active_selection ({} if absent)."""
  return (report.get('run') or {}).get('active_selection') or {}


def applies(report: Mapping[str, Any]) -> bool:
  """Whether the report comes with the section (a workdir's report does)."""
  return 'active_selection' in (report.get('run') or {})


def regret_vs_budget(replay: Optional[Mapping[str, Any]]
                     ) -> Optional[mpl_figure.Figure]:
  """Mean normalised regret of each strategy's pick against the budget."""
  if not replay or not replay.get('strategies'):
    return None
  budget = np.asarray(replay['budget'])
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(1, 1, 5.6, 3.4)
    ax = axes[0, 0]
    for name, curves in replay['strategies'].items():
      label, colour, style = STYLES.get(name, (name, None, '-'))
      mean = _array(curves['mean_normalized_regret'])
      low, high = (_array(x) for x in curves['normalized_regret_ci'])
      ax.plot(budget, mean, color=colour, ls=style, lw=1.6, label=label)
      ax.fill_between(budget, low, high, color=colour, alpha=0.15, lw=0)
    ax.set_xlim(0, budget[-1])
    ax.set_ylim(bottom=0)
    ax.set_xlabel('online episodes')
    ax.set_ylabel('normalised regret of the pick')
    ax.set_title(f'{replay.get("repetitions")} repetitions of '
                 f'{replay.get("subset")} of {replay.get("policies")} '
                 'policies', fontsize=8)
    ax.legend(loc='upper right')
  return fig


def live_allocation(live: Optional[Mapping[str, Any]]
                    ) -> Optional[mpl_figure.Figure]:
  """Online episodes per policy in the live run, the pick highlighted."""
  if not live or not live.get('episodes_per_policy'):
    return None
  counts = sorted(live['episodes_per_policy'].items(), key=lambda kv: -kv[1])
  names = [k for k, _ in counts]
  with matplotlib.rc_context(_RC):
    fig, axes = _new_figure(1, 1, 5.6, 0.8 + 0.22 * len(names))
    ax = axes[0, 0]
    colours = ['#d81b60' if n == live['pick'] else '#90a4ae' for n in names]
    ax.barh(range(len(names)), [v for _, v in counts], color=colours)
    ax.set_yticks(range(len(names)))
    ax.set_yticklabels(names)
    ax.invert_yaxis()
    ax.set_xlabel('online episodes')
    ax.set_title(f'{live["episodes"]} episodes; pick {live["pick"]} '
                 '(highlighted)', fontsize=8)
  return fig


def _array(values):
  return np.array([np.nan if v is None else v for v in values], np.float64)
