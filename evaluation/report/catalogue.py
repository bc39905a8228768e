"""The report's figure catalogue: one entry per figure, drawn and saved.

`FIGURES` is the one list of the report's figures, in page order: each entry
names the figure, its PNG file, the title and caption the page shows, and how
to draw it from report.json's content (with `evaluation.report.figures`). A figure
is drawn when its data exists; `render_figures` saves those, removes stale
PNGs of the others, and returns what report.json and index.html need.
"""

import dataclasses
import os
from typing import Any, Callable, List, Mapping, Optional, Sequence

from matplotlib import figure as mpl_figure

from common import critics
from evaluation.report import figures
from evaluation.report import data as report_data
from evaluation.report import recommendation
from evaluation.report import records
from evaluation.active import figures as selection_figures

# {cell_id: [{"step", "critic_loss", ...}]}, as write_report takes them.
LearnerCurves = Optional[Mapping[str, Sequence[Mapping[str, float]]]]
# (report, learner_curves) -> the figure, or None when there is nothing to draw.
DrawFn = Callable[[Mapping[str, Any], LearnerCurves],
                  Optional[mpl_figure.Figure]]


@dataclasses.dataclass(frozen=True)
class FigureEntry:
  """One figure of the report.

  Attributes:
    name: its key in report.json's `figures` and write_report's paths, and
      the page element's id.
    file: the PNG's file name in the report directory.
    title: the title shown above its caption.
    caption: what the figure shows.
    draw: (report, learner_curves) -> Figure, or None without data.
    applies: report -> whether the figure belongs in this report at all
      (an entry that does not apply is neither drawn nor removed).
    ope_only_caption: the caption of a report without ORL statistics
      (policies trained elsewhere), for a figure whose caption names the
      ORL panels it then lacks; None: `caption` fits either.
  """
  name: str
  file: str
  title: str
  caption: str
  draw: DrawFn
  applies: Callable[[Mapping[str, Any]], bool] = lambda report: True
  ope_only_caption: Optional[str] = None

  def caption_for(self, report: Mapping[str, Any]) -> str:
    """The caption that describes the figure drawn for this report."""
    if (self.ope_only_caption is not None and
        critics.ORL not in report.get('critics', critics.CRITICS)):
      return self.ope_only_caption
    return self.caption


@dataclasses.dataclass(frozen=True)
class RenderedFigure:
  """A figure saved for one report: its entry, PNG path, pixel width, caption.

  `caption` is the entry's caption for this report (`caption_for`).
  """
  entry: FigureEntry
  path: str
  width: int
  caption: str = ''


def _top_policies(report, learner_curves):
  del learner_curves
  rec = report['recommendation'] or {}
  if not rec:
    return None
  return figures.top_policies(records.of_report(report), rec['critic'],
                              rec['statistic'])


FIGURES = (
    FigureEntry(
        'estimates_vs_actual', 'fig4_estimates_vs_actual.png',
        'Value estimates vs actual values',
        'Each point is a policy (horizontal bar: standard error of its actual '
        'value); top: the learner\'s own critic (ORL), bottom: the FQE critic '
        '(OPE). Points above the dashed diagonal over-estimate.',
        lambda r, _: figures.estimates_vs_actual(records.of_report(r),
                                                 r['task'] or ''),
        ope_only_caption=(
            'Each point is a policy (horizontal bar: standard error of its '
            'actual value) by the FQE critic (OPE). Points above the dashed '
            'diagonal over-estimate.')),
    FigureEntry(
        'overestimation', 'fig5_overestimation.png',
        'Distribution of over-estimation',
        'V(s0) minus actual value per algorithm, ORL (top) and OPE (bottom); '
        'boxes span the quartiles, dots are policies.',
        lambda r, _: figures.overestimation(records.of_report(r)),
        ope_only_caption=(
            'OPE V(s0) minus actual value per algorithm; boxes span the '
            'quartiles, dots are policies.')),
    FigureEntry(
        'rank_correlation', 'fig6_rank_correlation.png',
        'Rank correlation within algorithm and across all algorithms',
        'Spearman rank correlation between each statistic and the actual '
        'value, with bootstrap intervals. Soft OPC shows the threshold with '
        'the best correlation across all algorithms, which needs ground '
        'truth (the paper\'s choice); metrics.csv has every threshold.',
        lambda r, _: figures.rank_correlation(r['metrics'],
                                              r['soft_opc_best_threshold'])),
    FigureEntry(
        'regret_at_5', 'fig7_regret_at_5.png',
        'Regret@5 within algorithm and across all algorithms',
        'Normalised regret@5 (best actual value minus the best among the '
        'statistic\'s top 5, over the best value) with bootstrap intervals; '
        'the black line is the regret of the policy of median value.',
        lambda r, _: figures.regret_at_k(r['metrics'],
                                         r['soft_opc_best_threshold'], k=5),
        applies=lambda r: 5 in r['k']),
    FigureEntry(
        'rank_vs_fqe_steps', 'fig8_rank_vs_fqe_steps.png',
        'Rank correlation vs FQE learner steps',
        'Spearman of OPE V(s0) against the actual value with the FQE critic '
        'after each recorded number of FQE steps.',
        lambda r, _: figures.rank_vs_fqe_steps(r['fqe_rank_correlation'])),
    FigureEntry(
        'abs_error', 'figA_abs_error.png', 'Absolute error',
        'Mean |V(s0) - actual value| per algorithm for the ORL and OPE '
        'critics (paper Appendix A).',
        lambda r, _: figures.abs_error(r['metrics']),
        ope_only_caption=(
            'Mean |V(s0) - actual value| per algorithm for the OPE critic '
            '(paper Appendix A).')),
    FigureEntry(
        'calibration', 'calibration.png',
        'Calibration of the OPE intervals',
        'Each policy\'s OPE V(s0) (the mean over FQE\'s bootstrap '
        'replicates) with its bootstrap interval, against its actual value; '
        'an interval that crosses the dashed diagonal contains the actual '
        'value. Hollow points: FQE did not converge.',
        lambda r, _: figures.calibration(records.of_report(r),
                                         r['calibration'])),
    FigureEntry(
        'strategies', 'strategies.png', 'Selection strategies compared',
        'Normalised regret@1 (solid) and @5 (light) of each selection '
        'strategy, over all policies and within each algorithm; * marks the '
        'strategy the recommendation uses.',
        lambda r, _: figures.strategies(
            r['strategies'], [report_data.ALL] + r['algorithms'],
            recommendation.shown_ks(r['k']))),
    FigureEntry(
        'top_policies', 'top_policies.png',
        'Top policies by the recommended statistic',
        'Bars: the estimate, coloured by algorithm; diamonds: actual values '
        'where ground truth exists.',
        _top_policies),
    FigureEntry(
        'orl_vs_ope', 'orl_vs_ope.png', 'ORL vs OPE V(s0)',
        'Each policy\'s value estimate from its own critic against the FQE '
        'critic; ORL points right of the diagonal estimate more than FQE.',
        lambda r, _: figures.orl_vs_ope(records.of_report(r))),
    FigureEntry(
        'learner_curves', 'learner_curves.png', 'Learner curves per cell',
        'Losses logged by each cell\'s learner (one line per cell, columns '
        'per algorithm).',
        lambda r, curves: figures.learner_curves(curves or {},
                                                 records.of_report(r))),
    FigureEntry(
        'selection_regret', 'selection_regret.png',
        'Active selection: regret against online episodes',
        'Normalised regret of the pick after each number of online episodes, '
        'replayed on the stored ground-truth returns (mean over repetitions, '
        'band: its 95% interval); A-OPS against uniform online evaluation, '
        'the offline pick alone (by the default\'s estimate, where active '
        'selection starts) and the GP without the policy kernel '
        '(ohs-select).',
        lambda r, _: selection_figures.regret_vs_budget(
            selection_figures.section(r).get('replay')),
        applies=selection_figures.applies),
    FigureEntry(
        'selection_live', 'selection_live.png',
        'Active selection: where the live episodes went',
        'Online episodes per policy of ohs-select --online_episodes; the '
        'highlighted bar is its pick.',
        lambda r, _: selection_figures.live_allocation(
            selection_figures.section(r).get('live')),
        applies=selection_figures.applies),
)


def render_figures(report: Mapping[str, Any], learner_curves: LearnerCurves,
                   out_dir: str) -> List[RenderedFigure]:
  """Draws every figure that has data into `out_dir`, in catalogue order.

  Args:
    report: report.json's content (`report_json.build_report`).
    learner_curves: `{cell_id: [{"step", "critic_loss", ...}]}` or None.
    out_dir: the report directory (must exist).

  Returns:
    The saved figures. The PNG of an applicable figure without data is
    removed, so an earlier render's file never outlives its data.
  """
  rendered = []
  for entry in FIGURES:
    if not entry.applies(report):
      continue
    fig = entry.draw(report, learner_curves)
    path = os.path.join(out_dir, entry.file)
    if fig is None:
      if os.path.exists(path):
        os.remove(path)  # Stale from an earlier render.
      continue
    figures.save(fig, path)
    width = int(round(fig.get_figwidth() * figures.DPI))
    rendered.append(RenderedFigure(entry, path, width,
                                   entry.caption_for(report)))
  return rendered
