"""index.html: report.json's content and the figures as one self-contained page.

`render_html(report, rendered_figures)` fills `report_template.TEMPLATE`
(jinja2, autoescaped) with the report's content, each figure's PNG embedded
as base64 beside its title and caption from the figure catalogue. Numbers are
shown to 4 significant digits; sortable cells carry their exact value.
Intervals show as "low to high"; a policy whose FQE stopped before it
converged is marked wherever it is listed. Policies trained elsewhere have no
hyperparameters or learner steps of ours: theirs show as '-', and the columns
are left out when no policy was trained here.
"""

import base64
import html
import math
import numbers
from typing import Any, Dict, List, Mapping, Sequence

import jinja2

from common import critics
from evaluation.report import figures
from evaluation.report import data as report_data
from evaluation.report import catalogue
from evaluation.report import recommendation
from evaluation.report import records
from evaluation.report import template as report_template


def _figure_context(
    rendered: Sequence[catalogue.RenderedFigure]) -> List[Dict[str, Any]]:
  """What the template shows of each figure, its PNG read back and encoded."""
  out = []
  for figure in rendered:
    entry = figure.entry
    with open(figure.path, 'rb') as f:
      out.append({
          'name': entry.name, 'file': entry.file, 'title': entry.title,
          'caption': figure.caption or entry.caption, 'width': figure.width,
          'data': base64.b64encode(f.read()).decode('ascii')})
  return out


def render_html(
    report: Mapping[str, Any],
    rendered: Sequence[catalogue.RenderedFigure]) -> str:
  """The text of index.html.

  Args:
    report: report.json's content (with its `figures`).
    rendered: the saved figures (`catalogue.render_figures`), in page
      order.

  Returns:
    The page, one self-contained HTML file.
  """
  markup = jinja2.utils.markupsafe.Markup

  def fmt(x):
    if x is None:
      return '-'
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
      return str(x)
    if isinstance(x, numbers.Integral):
      return str(x)
    return '-' if not math.isfinite(x) else f'{x:.4g}'

  def num(x):
    v = '' if x is None or (isinstance(x, float) and not math.isfinite(x)) \
        else repr(x)
    return markup(f'<td data-v="{html.escape(v)}">{html.escape(fmt(x))}</td>')

  def hp(hparams):
    return ', '.join(f'{k}={v}' for k, v in sorted(
        (hparams or {}).items())) or '-'

  def steps_cell(algorithm, steps):
    """Learner steps; '-' for a policy trained elsewhere (its 0 is no count)."""
    if records.is_external(algorithm) or not report_data.is_number(steps):
      return markup('<td class="muted" data-v="">-</td>')
    return num(steps)

  def interval_name(confidence):
    return (f'{100 * confidence:.0f}% interval'
            if isinstance(confidence, numbers.Real) else 'interval')

  def interval_text(interval, confidence=False):
    """'low to high', named by its confidence when one is given."""
    if not interval:
      return '-'
    text = f'{fmt(interval[0])} to {fmt(interval[1])}'
    return text if confidence is False else (
        f'{interval_name(confidence)} {text}')

  def converged_cell(status):
    if status['converged'] is None:
      return markup('<td class="l muted">-</td>')
    if status['converged']:
      return markup('<td class="l">yes</td>')
    return markup('<td class="l unconv" title="FQE stopped at its cap">'
                  '&#9888; not converged</td>')

  policies = records.of_report(report)
  shown = report.get('critics', list(critics.CRITICS))
  columns = [(c, k) for c in shown for k in report.get(
      'critic_statistic_keys', {}).get(c, report['statistic_keys'])]
  ranks = {c: {k: {pid: i + 1 for i, pid in enumerate(ids)}
               for k, ids in by_key.items()}
           for c, by_key in report['rankings'].items()}
  with_gt = sorted((p for p in policies if p.has_ground_truth),
                   key=lambda p: -p.actual_value)
  actual_ranks = {p.policy_id: i + 1 for i, p in enumerate(with_gt)}
  dataset = report.get('dataset') or {}
  context = dict(report, dataset_path=dataset.get('path'),
                 failed_tasks=report['run'].get('failed_tasks') or [],
                 partial=report['run'].get('partial'),
                 stages=report['run'].get('stages') or [])
  env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
  template = env.from_string(report_template.TEMPLATE)
  summary = dataset.get('summary') if isinstance(dataset, Mapping) else None
  summary = ', '.join(
      f'{k.replace("_", " ")} {fmt(summary[k])}'
      for k in ('episodes', 'transitions', 'mean_episode_return',
                'max_episode_return')
      if isinstance(summary, Mapping) and summary.get(k) is not None)
  data_value = dataset.get('mean_discounted_return')
  if data_value is not None:
    # The data's own discounted return, beside what the grid reached.
    summary += (', ' if summary else '') + (
        f'mean discounted return {fmt(data_value)}' + (
            f' (the best policy: {fmt(with_gt[0].actual_value)})'
            if with_gt else ''))
  return template.render(
      r=context, rec=report['recommendation'], policies=policies,
      summary=summary,
      critics=shown, notes=report.get('notes') or [],
      # Hyperparameter and learner-step columns only when some policy has
      # them: policies trained elsewhere have neither.
      trained=any(not p.is_external for p in policies),
      external=records.is_external, steps_cell=steps_cell,
      figures=_figure_context(rendered), columns=columns, ranks=ranks,
      actual_ranks=actual_ranks,
      strategy_ks=recommendation.shown_ks(report['k']),
      strategy_groups=[report_data.ALL] + report['algorithms'],
      calibration_all=report['calibration']['by_algorithm'].get(
          report_data.ALL, {}),
      interval_name=interval_name, interval_text=interval_text,
      converged_cell=converged_cell, fqe=recommendation.fqe_status,
      interval=recommendation.v_s0_interval,
      model_confidence=recommendation.MODEL_INTERVAL_CONFIDENCE,
      colours=figures.algorithm_colours(report['algorithms']),
      name=figures.display_name,
      label=lambda k: figures.statistic_label(k, math_text=False),
      critic_name=critics.display_name, fmt=fmt, num=num, hp=hp)

