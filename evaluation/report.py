"""The ranking report: report.json, policies.csv, metrics.csv, PNGs, index.html.

`write_report(out_dir, run, policies, fqe_curves, learner_curves)` is pure of
any database: `ohs-report` and the coordinator read results.sqlite and call it.
It works at any point of a sweep (policies without FQE or ground truth are
left out of what needs them) and without any ground truth at all, where it
writes a selection-only report: every policy ranked by every statistic and
the recommended pick (OPE V(s0)), with no metrics.
"""

import base64
import csv
import datetime
import html
import json
import math
import numbers
import os
from typing import Any, Dict, List, Mapping, Optional, Sequence

from evaluation import metrics
from evaluation import report_data
from evaluation import report_schema

SCHEMA_VERSION = 1
FULL = 'full'
SELECTION_ONLY = 'selection_only'


class ReportError(ValueError):
  """Bad input to the report, named in one sentence."""


def _json_safe(x):
  """Plain JSON types; NaN and infinities become null."""
  if isinstance(x, Mapping):
    return {str(k): _json_safe(v) for k, v in x.items()}
  if isinstance(x, (list, tuple)):
    return [_json_safe(v) for v in x]
  if isinstance(x, bool) or x is None or isinstance(x, str):
    return x
  if isinstance(x, numbers.Integral):
    return int(x)
  if isinstance(x, numbers.Real):
    return float(x) if math.isfinite(x) else None
  if hasattr(x, 'tolist'):
    return _json_safe(x.tolist())
  return str(x)


def _check_policies(policies) -> List[Dict[str, Any]]:
  if not isinstance(policies, (list, tuple)):
    raise ReportError(f'policies must be a list of policy objects, got '
                      f'{type(policies).__name__}.')
  seen = set()
  for i, policy in enumerate(policies):
    if not isinstance(policy, Mapping):
      raise ReportError(f'policies[{i}] is a {type(policy).__name__}, not a '
                        'policy object; see docs/contracts.md.')
    for key in ('policy_id', 'algorithm'):
      if not isinstance(policy.get(key), str) or not policy.get(key):
        raise ReportError(
            f'policies[{i}] has no {key!r} string; every policy object needs '
            'policy_id and algorithm (docs/contracts.md).')
    if policy['policy_id'] in seen:
      raise ReportError(f'policy_id {policy["policy_id"]!r} appears twice; '
                        'give each policy a unique id.')
    seen.add(policy['policy_id'])
  # Sorted by id: the tie rule (first listed wins) then does not depend on
  # the order the caller happened to pass.
  return sorted((dict(_json_safe(p),
                      statistics=_json_safe(p.get('statistics') or {}))
                 for p in policies), key=lambda p: p['policy_id'])


def build_report(run: Mapping[str, Any], policies: Sequence[Mapping[str, Any]],
                 fqe_curves: Optional[Sequence[Mapping[str, Any]]] = None,
                 ks: Sequence[int] = metrics.DEFAULT_K,
                 num_resamples: int = metrics.BOOTSTRAP_RESAMPLES,
                 confidence: float = metrics.CONFIDENCE,
                 seed: int = 0) -> Dict[str, Any]:
  """The content of report.json (see docs/contracts.md), without writing it."""
  if not isinstance(run, Mapping):
    raise ReportError('run must be a dict with task, grid, discount and '
                      'dataset.')
  policies = _check_policies(policies)
  table = report_data.metrics_table(policies, ks, num_resamples, confidence,
                                    seed)
  all_spearman = {(m['critic'], m['statistic']): m for m in table
                  if m['algorithm'] == report_data.ALL}
  chosen = report_data.selection(policies)
  for entry in chosen:
    m = all_spearman.get((entry['critic'], entry['statistic']))
    entry['spearman_all'] = m['spearman'] if m else None
    entry['regret5_all'] = (m['normalized_regret_at_k'].get('5')
                            if m else None)
  best = report_data.best_policy(policies)
  dataset = run.get('dataset')
  known = {'task', 'grid', 'discount', 'dataset'}
  report = {
      'schema_version': SCHEMA_VERSION,
      'task': run.get('task'),
      'grid': run.get('grid'),
      'discount': run.get('discount'),
      'dataset': dict({'path': None, 'summary': None}, **dataset)
                 if isinstance(dataset, Mapping) else {
                     'path': dataset, 'summary': None},
      'created': datetime.datetime.now(datetime.timezone.utc).isoformat(
          timespec='seconds'),
      'run': {k: v for k, v in run.items() if k not in known},
      'mode': FULL if best else SELECTION_ONLY,
      'counts': {
          'policies': len(policies),
          'with_ground_truth': sum(
              report_data.has_ground_truth(p) for p in policies),
          'with_orl': sum(bool(p['statistics'].get('orl')) for p in policies),
          'with_ope': sum(bool(p['statistics'].get('ope')) for p in policies),
      },
      'k': list(ks),
      'bootstrap': {'resamples': num_resamples, 'confidence': confidence,
                    'seed': seed, 'method': 'percentile'},
      'algorithms': report_data.algorithms(policies),
      'statistic_keys': report_data.statistic_keys(policies),
      'soft_opc_best_threshold': report_data.best_soft_opc(table, policies),
      'policies': policies,
      'metrics': table,
      'selection': chosen,
      'recommendation': report_data.recommendation(policies, k=max(ks)),
      'best_policy': ({'policy_id': best['policy_id'],
                       'algorithm': best['algorithm'],
                       'actual_value': best['actual_value']}
                      if best else None),
      'rankings': {
          c: {k: [policies[i]['policy_id']
                  for i in report_data.ranking(policies, c, k)]
              for k in report_data.statistic_keys(policies)}
          for c in report_data.CRITICS},
      'fqe_rank_correlation': report_data.fqe_rank_correlation(
          policies, fqe_curves or []),
  }
  return _json_safe(report)


def _policy_rows(report) -> List[Dict[str, Any]]:
  keys = report['statistic_keys']
  hparams = sorted({h for p in report['policies']
                    for h in (p.get('hparams') or {})})
  rows = []
  for p in report['policies']:
    row = {k: p.get(k) for k in (
        'policy_id', 'algorithm', 'cell_id', 'learner_steps', 'actual_value',
        'actual_value_stderr', 'gt_episodes')}
    for h in hparams:
      row[f'hparams.{h}'] = (p.get('hparams') or {}).get(h)
    for critic in report_data.CRITICS:
      for key in keys:
        row[f'{critic}_{key}'] = report_data.statistic_value(p, critic, key)
        if report_data.base_statistic(key) == report_data.SOFT_OPC:
          row[f'{critic}_{key}_threshold'] = report_data.soft_opc_threshold(
              [p], critic, key)
    rows.append(row)
  return rows


def _metric_columns(ks) -> List[str]:
  return (['critic', 'statistic', 'algorithm', 'n_policies', 'spearman',
           'spearman_ci_low', 'spearman_ci_high'] +
          [f'regret_at_{k}' for k in ks] +
          [f'normalized_regret_at_{k}' for k in ks] +
          [f'normalized_regret_at_{k}_ci_{s}' for k in ks
           for s in ('low', 'high')] +
          ['median_regret', 'normalized_median_regret', 'abs_error',
           'overestimation', 'threshold', 'threshold_value'])


def _metric_rows(report) -> List[Dict[str, Any]]:
  rows = []
  for m in report['metrics']:
    row = {k: m.get(k) for k in _metric_columns(report['k'])}
    row['spearman_ci_low'], row['spearman_ci_high'] = m['spearman_ci']
    for k in report['k']:
      row[f'regret_at_{k}'] = m['regret_at_k'][str(k)]
      row[f'normalized_regret_at_{k}'] = m['normalized_regret_at_k'][str(k)]
      low, high = m['normalized_regret_at_k_ci'][str(k)]
      row[f'normalized_regret_at_{k}_ci_low'] = low
      row[f'normalized_regret_at_{k}_ci_high'] = high
    rows.append(row)
  return rows


def _write_csv(path, columns, rows):
  with open(path, 'w', newline='') as f:
    writer = csv.DictWriter(f, fieldnames=columns)
    writer.writeheader()
    for row in rows:
      writer.writerow({k: _csv_value(row.get(k)) for k in columns})


def _csv_value(x):
  if x is None or (isinstance(x, float) and math.isnan(x)):
    return ''
  if isinstance(x, (dict, list)):
    return json.dumps(x, sort_keys=True)
  return x


# name, file, title, caption (figures drawn when their data exists).
_FIGURE_TEXT = {
    'estimates_vs_actual': (
        'fig4_estimates_vs_actual.png', 'Value estimates vs actual values',
        'Each point is a policy (horizontal bar: standard error of its actual '
        'value); top: the learner\'s own critic (ORL), bottom: the FQE critic '
        '(OPE). Points above the dashed diagonal over-estimate.'),
    'overestimation': (
        'fig5_overestimation.png', 'Distribution of over-estimation',
        'V(s0) minus actual value per algorithm, ORL (top) and OPE (bottom); '
        'boxes span the quartiles, dots are policies.'),
    'rank_correlation': (
        'fig6_rank_correlation.png',
        'Rank correlation within algorithm and across all algorithms',
        'Spearman rank correlation between each statistic and the actual '
        'value, with bootstrap intervals. Soft OPC shows the threshold with '
        'the best correlation across all algorithms, which needs ground '
        'truth (the paper\'s choice); metrics.csv has every threshold.'),
    'regret_at_5': (
        'fig7_regret_at_5.png',
        'Regret@5 within algorithm and across all algorithms',
        'Normalised regret@5 (best actual value minus the best among the '
        'statistic\'s top 5, over the best value) with bootstrap intervals; '
        'the black line is the regret of the policy of median value.'),
    'rank_vs_fqe_steps': (
        'fig8_rank_vs_fqe_steps.png', 'Rank correlation vs FQE learner steps',
        'Spearman of OPE V(s0) against the actual value with the FQE critic '
        'after each recorded number of FQE steps.'),
    'abs_error': (
        'figA_abs_error.png', 'Absolute error',
        'Mean |V(s0) - actual value| per algorithm for the ORL and OPE '
        'critics (paper Appendix A).'),
    'top_policies': (
        'top_policies.png', 'Top policies by the recommended statistic',
        'Bars: the estimate, coloured by algorithm; diamonds: actual values '
        'where ground truth exists.'),
    'orl_vs_ope': (
        'orl_vs_ope.png', 'ORL vs OPE V(s0)',
        'Each policy\'s value estimate from its own critic against the FQE '
        'critic; ORL points right of the diagonal estimate more than FQE.'),
    'learner_curves': (
        'learner_curves.png', 'Learner curves per cell',
        'Losses logged by each cell\'s learner (one line per cell, columns '
        'per algorithm).'),
}


def _draw_figures(report, learner_curves):
  from evaluation import figures  # pylint: disable=g-import-not-at-top
  policies, table = report['policies'], report['metrics']
  best = report['soft_opc_best_threshold']
  rec = report['recommendation'] or {}
  drawn = {
      'estimates_vs_actual': lambda: figures.estimates_vs_actual(
          policies, report['task'] or ''),
      'overestimation': lambda: figures.overestimation(policies),
      'rank_correlation': lambda: figures.rank_correlation(table, best),
      'regret_at_5': lambda: figures.regret_at_k(table, best, k=5),
      'rank_vs_fqe_steps': lambda: figures.rank_vs_fqe_steps(
          report['fqe_rank_correlation']),
      'abs_error': lambda: figures.abs_error(table),
      'top_policies': lambda: figures.top_policies(
          policies, rec['critic'], rec['statistic']) if rec else None,
      'orl_vs_ope': lambda: figures.orl_vs_ope(policies),
      'learner_curves': lambda: figures.learner_curves(
          learner_curves or {}, policies),
  }
  if 5 not in report['k']:
    del drawn['regret_at_5']
  return drawn, figures


def write_report(out_dir: str, run: Mapping[str, Any],
                 policies: Sequence[Mapping[str, Any]],
                 fqe_curves: Optional[Sequence[Mapping[str, Any]]] = None,
                 learner_curves: Optional[Mapping[str, Sequence[
                     Mapping[str, float]]]] = None,
                 ks: Sequence[int] = metrics.DEFAULT_K,
                 num_resamples: int = metrics.BOOTSTRAP_RESAMPLES,
                 seed: int = 0) -> Dict[str, str]:
  """Writes the report into `out_dir` and returns the written paths.

  Args:
    out_dir: directory to write (created if missing; files are replaced).
    run: `task`, `grid`, `discount`, `dataset` (path and summary); other keys
      (e.g. `workdir`, `failed_tasks`) are kept under report.json's `run`.
    policies: the report.json policy objects (docs/contracts.md).
    fqe_curves: `{"policy_id", "fqe_steps", "statistics"}` of the OPE critic
      at several FQE step counts (Fig. 8).
    learner_curves: `{cell_id: [{"step", "critic_loss", "policy_loss", ...}]}`.
    ks: the k of regret@k.
    num_resamples: bootstrap resamples of the policy set.
    seed: bootstrap seed.

  Returns:
    `{"index_html", "report_json", "policies_csv", "metrics_csv", <figure
    name>: path, ...}`.
  """
  report = build_report(run, policies, fqe_curves, ks, num_resamples,
                        seed=seed)
  os.makedirs(out_dir, exist_ok=True)
  paths = {}
  drawn, figures = _draw_figures(report, learner_curves)
  figure_entries = []
  report['figures'] = {}
  for name, draw in drawn.items():
    fig = draw()
    file, title, caption = _FIGURE_TEXT[name]
    path = os.path.join(out_dir, file)
    if fig is None:
      if os.path.exists(path):
        os.remove(path)  # Stale from an earlier render.
      continue
    figures.save(fig, path)
    width = int(round(fig.get_figwidth() * figures.DPI))
    paths[name] = path
    report['figures'][name] = file
    with open(path, 'rb') as f:
      figure_entries.append({
          'name': name, 'file': file, 'title': title, 'caption': caption,
          'width': width,
          'data': base64.b64encode(f.read()).decode('ascii')})
  report_schema.validate_report(report)
  paths['report_json'] = _write_text(
      os.path.join(out_dir, 'report.json'),
      json.dumps(report, indent=1, allow_nan=False))
  paths['policies_csv'] = os.path.join(out_dir, 'policies.csv')
  rows = _policy_rows(report)
  _write_csv(paths['policies_csv'], list(rows[0]) if rows else [
      'policy_id', 'algorithm'], rows)
  paths['metrics_csv'] = os.path.join(out_dir, 'metrics.csv')
  _write_csv(paths['metrics_csv'], _metric_columns(report['k']),
             _metric_rows(report))
  paths['index_html'] = _write_text(
      os.path.join(out_dir, 'index.html'),
      render_html(report, figure_entries, figures))
  return paths


def _write_text(path, text):
  tmp = path + '.tmp'
  with open(tmp, 'w') as f:
    f.write(text)
  os.replace(tmp, path)  # Readers never see a half-written file.
  return path


def render_html(report, figure_entries, figures) -> str:
  """index.html from report.json's content and the encoded figures."""
  import jinja2  # pylint: disable=g-import-not-at-top
  from evaluation import report_template  # pylint: disable=g-import-not-at-top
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
    return ', '.join(f'{k}={v}' for k, v in sorted((hparams or {}).items()))

  policies = report['policies']
  columns = [(c, k) for c in report_data.CRITICS
             for k in report['statistic_keys']]
  ranks = {c: {k: {pid: i + 1 for i, pid in enumerate(ids)}
               for k, ids in by_key.items()}
           for c, by_key in report['rankings'].items()}
  with_gt = sorted((p for p in policies if report_data.has_ground_truth(p)),
                   key=lambda p: -p['actual_value'])
  actual_ranks = {p['policy_id']: i + 1 for i, p in enumerate(with_gt)}
  dataset = report.get('dataset') or {}
  context = dict(report, dataset_path=dataset.get('path'),
                 failed_tasks=report['run'].get('failed_tasks') or [],
                 stages=report['run'].get('stages') or [])
  env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
  template = env.from_string(report_template.TEMPLATE)
  summary = dataset.get('summary') if isinstance(dataset, Mapping) else None
  summary = ', '.join(
      f'{k.replace("_", " ")} {fmt(summary[k])}'
      for k in ('episodes', 'transitions', 'mean_episode_return',
                'max_episode_return')
      if isinstance(summary, Mapping) and summary.get(k) is not None)
  return template.render(
      r=context, rec=report['recommendation'], summary=summary,
      figures=figure_entries, columns=columns, ranks=ranks,
      actual_ranks=actual_ranks,
      colours=figures.algorithm_colours(report['algorithms']),
      name=figures.display_name,
      label=lambda k: figures.statistic_label(k, math_text=False),
      critic_name=lambda c: c.upper(), fmt=fmt, num=num, hp=hp,
      value=report_data.statistic_value)

