"""The ranking report: report.json, the CSVs, PNGs, index.html.

`write_report(out_dir, run, policies, fqe_curves, learner_curves)` is pure of
any database: `ohs-report` and the coordinator read results.sqlite and call it.
It works at any point of a sweep (policies without FQE or ground truth are
left out of what needs them) and without any ground truth at all, where it
writes a selection-only report: every policy ranked by every statistic and
the recommended pick (by a selection strategy over OPE V(s0) and its
bootstrap interval, `evaluation.selection`), with no metrics.

This module only orchestrates; one module makes each part:
`json_file` the content and report.json, `catalogue` the figure catalogue
and PNGs (drawn by `figures`), `csv_files` the CSVs and `html_page`
index.html.
"""

import os
from typing import Any, Dict, Mapping, Optional, Sequence, Union

from evaluation import metrics
from evaluation.report import csv_files as report_csv
from evaluation.report import json_file as report_json
from evaluation.report import records
from evaluation.report import schema as report_schema
from evaluation import selection


def write_report(out_dir: str, run: Mapping[str, Any],
                 policies: Sequence[Union[records.ReportPolicy,
                                          Mapping[str, Any]]],
                 fqe_curves: Optional[Sequence[Mapping[str, Any]]] = None,
                 learner_curves: Optional[Mapping[str, Sequence[
                     Mapping[str, float]]]] = None,
                 ks: Sequence[int] = metrics.DEFAULT_K,
                 num_resamples: int = metrics.BOOTSTRAP_RESAMPLES,
                 seed: int = 0,
                 strategy: str = selection.DEFAULT_STRATEGY) -> Dict[str, str]:
  """Writes the report into `out_dir` and returns the written paths.

  Args:
    out_dir: directory to write (created if missing; files are replaced).
    run: `task`, `grid`, `discount`, `dataset` (path and summary); other keys
      (e.g. `workdir`, `failed_tasks`) are kept under report.json's `run`.
    policies: the report's policies (`records.ReportPolicy`, or report.json
      policy objects, docs/contracts.md).
    fqe_curves: `{"policy_id", "fqe_steps", "statistics"}` of the OPE critic
      at several FQE step counts (Fig. 8).
    learner_curves: `{cell_id: [{"step", "critic_loss", "policy_loss", ...}]}`.
    ks: the k of regret@k.
    num_resamples: bootstrap resamples of the policy set.
    seed: bootstrap seed.
    strategy: the selection strategy to recommend by
      (`evaluation.selection.STRATEGIES`).

  Returns:
    `{"index_html", "report_json", "policies_csv", "metrics_csv",
    "strategies_csv", <figure name>: path, ...}`.

  Raises:
    report_json.ReportError: malformed `run` or policy objects.
  """
  # Imported here: matplotlib and jinja2 are only needed to write the files.
  # pylint: disable=g-import-not-at-top
  from evaluation.report import catalogue
  from evaluation.report import html_page as report_html
  # pylint: enable=g-import-not-at-top
  report = report_json.build_report(run, policies, fqe_curves, ks,
                                    num_resamples, seed=seed,
                                    strategy=strategy)
  os.makedirs(out_dir, exist_ok=True)
  rendered = catalogue.render_figures(report, learner_curves, out_dir)
  paths = {figure.entry.name: figure.path for figure in rendered}
  report['figures'] = {figure.entry.name: figure.entry.file
                       for figure in rendered}
  report_schema.validate_report(report)
  paths['report_json'] = _write_text(os.path.join(out_dir, 'report.json'),
                                     report_json.to_json(report))
  paths['policies_csv'] = report_csv.write_policies_csv(
      os.path.join(out_dir, 'policies.csv'), report)
  paths['metrics_csv'] = report_csv.write_metrics_csv(
      os.path.join(out_dir, 'metrics.csv'), report)
  paths['strategies_csv'] = report_csv.write_strategies_csv(
      os.path.join(out_dir, 'strategies.csv'), report)
  paths['index_html'] = _write_text(os.path.join(out_dir, 'index.html'),
                                    report_html.render_html(report, rendered))
  return paths


def _write_text(path, text):
  tmp = path + '.tmp'
  with open(tmp, 'w') as f:
    f.write(text)
  os.replace(tmp, path)  # Readers never see a half-written file.
  return path
