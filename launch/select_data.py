"""A sweep's policies as active selection sees them, read from its workdir.

`ohs-select`, the live selector and the report all need the same arrays of a
sweep: which policies, the offline estimate active selection starts from (the
model-based V(s0), `prior_estimates`), their snapshots' actions on shared dataset
states (evaluation/policy_actions.py, cached in WORKDIR/selection/) and, for
replay, their stored ground-truth returns. This module reads them from
results.sqlite once, in one order (by policy id).
"""

import dataclasses
import os
from typing import Dict, List, Optional, Sequence, Tuple

from absl import logging
import numpy as np

from common import critics
from evaluation import policy_actions
from evaluation.active import replay as selection_replay
from evaluation.report import recommendation
from evaluation.report import records
from launch import report_policies
from launch import results_store


@dataclasses.dataclass(frozen=True)
class WorkdirPolicies:
  """The candidate policies of a sweep.

  Attributes:
    policy_ids: [P], sorted.
    paths: [P] snapshot directories.
    ope: [P] the offline estimates the selection starts from
      (`prior_estimates`).
    returns: {policy_id: ground-truth discounted returns} (may be empty).
    task: the run's task.
    discount: its gamma.
    time_limit: episode length in seconds (None: the task's).
    dataset_path: the run's dataset.
  """
  policy_ids: List[str]
  paths: List[str]
  ope: np.ndarray
  returns: Dict[str, List[float]]
  task: str
  discount: float
  time_limit: Optional[float]
  dataset_path: str

  def actions(self, workdir: str) -> np.ndarray:
    """[S, P, A] actions on the sweep's fixed state sample (cached)."""
    return policy_actions.workdir_actions(workdir, self.policy_ids,
                                          self.paths, self.dataset_path,
                                          self.task)

  def true_values(self) -> Optional[np.ndarray]:
    """Mean ground-truth return per policy, or None unless all have one."""
    if not all(self.returns.get(p) for p in self.policy_ids):
      return None
    return np.array([np.mean(self.returns[p]) for p in self.policy_ids])


def open_store(workdir: str, readonly: bool = True
               ) -> results_store.ResultsStore:
  """The workdir's results store; FileNotFoundError naming what to pass."""
  path = results_store.results_path(workdir)
  if not os.path.exists(path):
    raise FileNotFoundError(
        f'{path} does not exist; give the --workdir of a sweep (ohs-sweep '
        'writes results.sqlite there).')
  return results_store.ResultsStore(path, readonly=readonly)


def workdir_policies(store: results_store.ResultsStore) -> WorkdirPolicies:
  """Every policy of the sweep with an OPE estimate, by id.

  Raises:
    ValueError: the workdir has no run or no policy with an OPE estimate.
  """
  config = store.run_config()
  if not config:
    raise ValueError('The workdir holds no sweep yet; run ohs-sweep first.')
  chosen = [p for p in report_policies.from_store(store)
            if p.critic_statistics(critics.OPE).get('v_s0') is not None]
  if not chosen:
    raise ValueError('No policy of the workdir has an OPE estimate yet; wait '
                     'for its FQE tasks to finish.')
  return WorkdirPolicies(
      policy_ids=[p.policy_id for p in chosen],
      paths=[p.path for p in chosen],
      ope=prior_estimates(chosen),
      returns=store.ground_truth_returns(),
      task=config['task'], discount=float(config['discount']),
      time_limit=config.get('time_limit'),
      dataset_path=config['dataset']['path'])


def prior_estimates(policies: Sequence[records.ReportPolicy]) -> np.ndarray:
  """[P] what active selection starts from: the model-based V(s0).

  Each policy's model-based V(s0) (the dynamics model's mean over its
  members), OPE V(s0) for a policy without one (pixel tasks, --nomodel_ope).
  Not the default's pessimistic score: the online episodes correct
  over-estimates themselves, and what they need from the prior is the order,
  which the minimum of two estimates loses where one of them under-estimates
  the best policy. On cheetah_run's `cpu` grid the best policy is 10th by
  min(OPE, model) and 3rd by the model's V(s0); A-OPS replayed on the stored
  returns stays at a mean normalised regret of 0.17 after 50 episodes from
  the minimum, 0.005 from the model (docs/active_selection.md, "Where the
  episodes start"). From FQE's V(s0) alone it begins at the policies FQE
  over-estimates most.
  """
  estimates = recommendation.ope_estimates(policies)
  return np.where(np.isfinite(estimates.model), estimates.model,
                  estimates.mean)


def replay_policy_set(workdir: str, policies: WorkdirPolicies,
                      min_returns: int = 2,
                      with_actions: bool = True
                      ) -> selection_replay.PolicySet:
  """The policies with at least `min_returns` stored returns, for replay.

  Policies keep their first M returns, M the smallest count among them, so
  `returns` is a [P, M] array.

  Raises:
    ValueError: fewer than two policies have `min_returns` returns.
  """
  keep = [i for i, p in enumerate(policies.policy_ids)
          if len(policies.returns.get(p) or ()) >= min_returns]
  if len(keep) < 2:
    raise ValueError(
        f'Only {len(keep)} policies of the workdir have an OPE estimate and '
        f'at least {min_returns} ground-truth returns; replay needs two or '
        'more (wait for the ground-truth tasks, or raise --gt_episodes).')
  ids = [policies.policy_ids[i] for i in keep]
  m = min(len(policies.returns[p]) for p in ids)
  returns = np.array([policies.returns[p][:m] for p in ids], np.float64)
  actions = None
  if with_actions:
    actions = policies.actions(workdir)[:, keep]
  return selection_replay.make_policy_set(
      returns, policies.ope[keep], actions, ids, where=workdir)


def attach_data_distances(workdir: str,
                          policies: Sequence[records.ReportPolicy],
                          dataset_path: Optional[str], task: Optional[str],
                          compute: bool = True
                          ) -> Tuple[List[records.ReportPolicy], Optional[str]]:
  """The report policies with their `data_distance` (None where unknown).

  The distance is `evaluation.policy_kernel.data_distances` on the sweep's
  fixed state sample. A sweep's FQE nodes measure it as they screen each
  snapshot (`launch.report_policies.from_store` already carries it); for the
  policies of an older workdir it comes from the policy kernel's actions
  cache, filled here if `compute`. With `compute` False (a mid-sweep report)
  only the cache is read, since computing loads every new snapshot.

  Args:
    workdir: the sweep's directory.
    policies: report policies (`launch.report_policies.from_store`); those
      with a snapshot `path` get a distance.
    dataset_path: the run's dataset.
    task: its task.
    compute: compute what the store and the cache lack.

  Returns:
    (the policies, in their order, each with its distance; None, or one
    sentence on why the distances could not be computed).
  """
  policies = list(policies)
  known = {p.policy_id: p.data_distance for p in policies
           if p.data_distance is not None}
  if all(p.policy_id in known for p in policies if p.path):
    return policies, None
  known = {**policy_actions.cached_data_distances(workdir), **known}
  missing = [p for p in policies if p.path and p.policy_id not in known]
  problem = None
  if missing and compute and dataset_path and task:
    try:  # fills the cache with the missing policies' actions
      policy_actions.workdir_actions(
          workdir, [p.policy_id for p in missing],
          [p.path for p in missing], dataset_path, task)
      known = {**policy_actions.cached_data_distances(workdir), **known}
    except Exception as e:  # pylint: disable=broad-except
      # Never the report's end: a missing dataset, a snapshot TF cannot load.
      # The report is shared, so its sentence names no machine path; the
      # log (--verbose) has the whole error.
      logging.warning('Distances from the data not computed: %s', e)
      problem = (f'The distances from the data could not be computed '
                 f'({type(e).__name__}; ohs-report --verbose shows why).')
  return [p.replace(data_distance=known.get(p.policy_id))
          for p in policies], problem
