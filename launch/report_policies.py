"""A sweep's report policies, assembled from the rows of its results store.

`from_store(store)` is the one place the store's rows become
`evaluation.report.records.ReportPolicy` records, for the report, the
coordinator's bootstrap and model stages and active selection. It applies the
two rules that turn rows into what the report states: a bootstrap candidate's
OPE statistics merge its screen with its bootstrap replicates
(`agents.fqe.bootstrap.with_bootstrap`), and its ground-truth episodes give
the two halves the report checks its ground truth by
(`evaluation.metrics.split_halves`). Each policy's distance from the data, a
statistics source of its own in the store, becomes `data_distance`.
"""

from typing import Any, Dict, List, Mapping, Optional

from agents.fqe import bootstrap
from common import critics
from evaluation import metrics
from evaluation.report import records
from launch import results_store


def from_store(store: results_store.ResultsStore
               ) -> List[records.ReportPolicy]:
  """The report policies of every policy found so far, by id."""
  statistics = store.latest_statistics()
  truth = store.ground_truth()
  return [report_policy(row, statistics.get(row['policy_id'], {}),
                        truth.get(row['policy_id']))
          for row in store.policies()]


def report_policy(row: Mapping[str, Any],
                  sources: Mapping[str, Mapping[str, Any]],
                  truth: Optional[Mapping[str, Any]]
                  ) -> records.ReportPolicy:
  """One policy's record from its rows.

  Args:
    row: its policy row (`ResultsStore.policies`).
    sources: {source: statistics} of its latest rows
      (`ResultsStore.latest_statistics`).
    truth: its ground-truth row (`ResultsStore.ground_truth`), or None.
  """
  statistics: Dict[str, Any] = dict(sources)
  distance = (statistics.pop(results_store.DATA_SOURCE, None) or {}).get(
      'distance')
  boot = statistics.pop(results_store.BOOTSTRAP_SOURCE, None)
  if boot is not None and statistics.get(critics.OPE):
    statistics[critics.OPE] = bootstrap.with_bootstrap(
        statistics[critics.OPE], boot)
  return records.ReportPolicy(
      policy_id=row['policy_id'], cell_id=row['cell_id'],
      algorithm=row['algorithm'], hparams=row['hparams'],
      learner_steps=row['learner_steps'], path=row['path'],
      actual_value=truth['mean'] if truth else None,
      actual_value_stderr=truth['stderr'] if truth else None,
      gt_episodes=truth['episodes'] if truth else 0,
      actual_value_halves=metrics.split_halves(
          truth['result'].get('discounted_returns') if truth else None),
      statistics=statistics, data_distance=distance)
