"""report.json: its content (`build_report`) and its text (`to_json`).

`build_report(run, policies, fqe_curves)` checks the policies (records,
`evaluation.report.records.ReportPolicy`) and assembles everything
report.json holds (see docs/contracts.md): the metrics
table, each statistic's pick, rankings and the FQE-step curve from
`evaluation.report.data`; the selection strategies compared, the
recommendation, the intervals' calibration and FQE's convergence from
`evaluation.report.recommendation`. Values are plain JSON types, NaN and
infinities null; `evaluation.report.schema` is the file's contract. Every
other format of the report is drawn from this content (its policies read
back as records, `records.of_report`).
"""

import argparse
import datetime
import json
import math
import numbers
import os
from typing import (Any, Callable, Dict, List, Mapping, Optional, Sequence,
                    Tuple, Union)

from common import critics
from evaluation import metrics
from evaluation.report import data as report_data
from evaluation.report import recommendation
from evaluation.report import records
from evaluation import selection

# 2: strategies, calibration, convergence; the recommendation's strategy,
# why and intervals. Added since, optionally: `critics` (the sources shown;
# `metrics`, `selection` and `rankings` hold only these) and `notes`.
SCHEMA_VERSION = 2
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


def _check_policies(policies) -> List[records.ReportPolicy]:
  """The policies as JSON-safe records sorted by id; ReportError if malformed.

  Each is a `records.ReportPolicy`, or a report.json policy object (a
  mapping), read with `ReportPolicy.from_json`.
  """
  if not isinstance(policies, (list, tuple)):
    raise ReportError(f'policies must be a list of policy objects, got '
                      f'{type(policies).__name__}.')
  seen = set()
  checked = []
  for i, policy in enumerate(policies):
    if isinstance(policy, records.ReportPolicy):
      policy = policy.to_json()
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
    checked.append(records.ReportPolicy.from_json(_json_safe(policy)))
  # Sorted by id: the tie rule (first listed wins) then does not depend on
  # the order the caller happened to pass.
  return sorted(checked, key=lambda p: p.policy_id)


def build_report(run: Mapping[str, Any],
                 policies: Sequence[Union[records.ReportPolicy,
                                          Mapping[str, Any]]],
                 fqe_curves: Optional[Sequence[Mapping[str, Any]]] = None,
                 ks: Sequence[int] = metrics.DEFAULT_K,
                 num_resamples: int = metrics.BOOTSTRAP_RESAMPLES,
                 confidence: float = metrics.CONFIDENCE,
                 seed: int = 0,
                 strategy: str = selection.DEFAULT_STRATEGY) -> Dict[str, Any]:
  """The content of report.json (see docs/contracts.md), without writing it.

  Args:
    run: `task`, `grid`, `discount`, `dataset` (path and summary); other keys
      are kept under the report's `run`.
    policies: the report's policies (`records.ReportPolicy`, or report.json
      policy objects, docs/contracts.md).
    fqe_curves: `{"policy_id", "fqe_steps", "statistics"}` of the OPE critic
      at several FQE step counts.
    ks: the k of regret@k.
    num_resamples: bootstrap resamples of the policy set.
    confidence: coverage of the bootstrap intervals.
    seed: bootstrap seed.
    strategy: the `evaluation.selection.STRATEGIES` name to recommend by.

  Returns:
    The report as plain JSON types, without `figures` (write_report adds the
    figures it draws).

  Raises:
    ReportError: `run` is not a dict, a policy object lacks its id or
      algorithm or repeats an id, or `strategy` is unknown.
  """
  if not isinstance(run, Mapping):
    raise ReportError('run must be a dict with task, grid, discount and '
                      'dataset.')
  try:
    selection.check_strategy(strategy)
  except ValueError as e:
    raise ReportError(str(e)) from None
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
          'with_ground_truth': sum(p.has_ground_truth for p in policies),
          'with_orl': sum(p.has_critic(critics.ORL) for p in policies),
          'with_ope': sum(p.has_critic(critics.OPE) for p in policies),
          'with_model': sum(p.has_critic(critics.MODEL) for p in policies),
      },
      'k': list(ks),
      'bootstrap': {'resamples': num_resamples, 'confidence': confidence,
                    'seed': seed, 'method': 'percentile'},
      'algorithms': report_data.algorithms(policies),
      # The critic sources shown (ORL is absent from a sweep of policies
      # trained elsewhere) and the sentences that say why.
      'critics': report_data.critics(policies),
      'notes': report_data.notes(policies),
      'statistic_keys': report_data.statistic_keys(policies),
      # Per critic shown, the statistics it gives (the model: V(s0) alone).
      'critic_statistic_keys': {
          c: report_data.critic_keys(policies, c)
          for c in report_data.critics(policies)},
      'soft_opc_best_threshold': report_data.best_soft_opc(table, policies),
      'policies': [p.to_json() for p in policies],
      'metrics': table,
      'selection': chosen,
      'strategies': recommendation.strategies(
          policies, ks, strategy,
          behaviour_value=(dataset.get('mean_discounted_return')
                           if isinstance(dataset, Mapping) else None)),
      'recommendation': recommendation.recommendation(
          policies, k=max(ks), strategy=strategy),
      'calibration': recommendation.calibration(policies),
      'convergence': recommendation.convergence(policies),
      'ground_truth_reliability': report_data.ground_truth_reliability(
          policies),
      'best_policy': ({'policy_id': best.policy_id,
                       'algorithm': best.algorithm,
                       'actual_value': best.actual_value}
                      if best else None),
      'rankings': {
          c: {k: [policies[i].policy_id
                  for i in report_data.ranking(policies, c, k)]
              for k in report_data.critic_keys(policies, c)}
          for c in report_data.critics(policies)},
      'fqe_rank_correlation': report_data.fqe_rank_correlation(
          policies, fqe_curves or []),
  }
  return _json_safe(report)


def to_json(report: Mapping[str, Any]) -> str:
  """The text of report.json (NaN is refused: build_report made it null)."""
  return json.dumps(report, indent=1, allow_nan=False)


def read_report(path: str) -> Dict[str, Any]:
  """A report.json as written here.

  Raises:
    ValueError: one sentence naming the file, when it cannot be read or is
      not JSON.
  """
  try:
    with open(path) as f:
      return json.load(f)
  except OSError as e:
    raise ValueError(f'cannot read {path!r} ({e.strerror}); pass the '
                     "report.json under a sweep's WORKDIR/report/.") from e
  except json.JSONDecodeError as e:
    raise ValueError(f'{path!r} is not JSON ({e.msg}, line {e.lineno}); '
                     'pass the report.json ohs-sweep or ohs-report wrote.'
                     ) from e


def read_named_reports(paths: Sequence[str]
                       ) -> List[Tuple[str, Dict[str, Any]]]:
  """(name, report) for each report.json, named by its directory.

  Raises:
    ValueError: as `read_report`, for the first file that cannot be read.
  """
  return [(os.path.dirname(path) or path, read_report(path))
          for path in paths]


def parse_report_arguments(parser: argparse.ArgumentParser, argv=None
                           ) -> Tuple[argparse.Namespace,
                                      List[Tuple[str, Dict[str, Any]]]]:
  """A script's REPORT.json arguments: (its parsed flags, named reports).

  Adds the positional `reports` to `parser`, parses `argv`, and reads each
  file (`read_named_reports`); an unreadable one is the parser's error.
  """
  parser.add_argument('reports', nargs='+', metavar='REPORT.json',
                      help="sweeps' WORKDIR/report/report.json")
  args = parser.parse_args(argv)
  try:
    return args, read_named_reports(args.reports)
  except ValueError as e:
    parser.error(str(e))


def print_report_table(description: str,
                       table: Callable[[List[Tuple[str, Dict[str, Any]]]],
                                       Sequence[str]],
                       argv=None) -> int:
  """A report script's whole main: its REPORT.json arguments, one table.

  `description` is the script's --help (its docstring); `table` maps the
  named reports to Markdown lines, printed.
  """
  parser = argparse.ArgumentParser(
      description=description,
      formatter_class=argparse.RawDescriptionHelpFormatter)
  _, reports = parse_report_arguments(parser, argv)
  print('\n'.join(table(reports)))
  return 0
