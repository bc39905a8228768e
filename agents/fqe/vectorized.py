"""Vectorised FQE: critics for K policies fitted at once on the same batches.

One `learning.FQELearner` (driven by `run.run_fqe`) holds the K critics as
one `stacked.StackedCritic` (weights stacked on a leading axis, every layer
one batched matmul), takes every update for all K in one XLA-compiled graph
and shares the sampled batches, the compilation and the per-call overhead
among them. Every critic
starts from the same weights and sees the same batches as a single-policy
run with the same FQEConfig, so a policy's result does not depend on which
policies it was batched with (tests/test_fqe_vectorized.py).

A policy whose loss becomes NaN gets an FQEResult with `error` set and
`statistics` None; the other policies of the batch are unaffected.
"""

from typing import Any, Callable, Iterator, List, Optional, Sequence

from acme import types
from acme.utils import loggers

from agents.fqe import config as config_lib
from agents.fqe import run

DEFAULT_MAX_POLICIES = config_lib.DEFAULT_MAX_POLICIES


def vectorized_fitted_q_evaluation(
    policies: Sequence[Any],
    dataset,
    config: Optional[config_lib.FQEConfig] = None,
    iterator: Optional[Iterator[types.Transition]] = None,
    logger: Optional[loggers.Logger] = None,
    max_policies: int = DEFAULT_MAX_POLICIES,
    on_progress: Optional[Callable[[int, int], None]] = None
) -> List[run.FQEResult]:
  """Fitted Q Evaluation of many policies, K at a time in one graph.

  Args:
    policies: Snapshots (`agents.snapshots.load_snapshot`), policy modules
      with `pi_e`, or TF callables observation [B, O] -> action [B, A].
    dataset: the `offline.dataset.OfflineDataset` to evaluate on.
    config: FQE settings (FQEConfig() if None).
    iterator: optional source of Transition batches (for example Reverb)
      instead of sampling the in-memory dataset inside the graph.
    logger: Acme logger for the training fetches.
    max_policies: critics per graph (memory grows with it): that many
      policies, or with `config.num_replicates` R > 1, max(1, max_policies //
      R) policies of R critics each.
    on_progress: called as on_progress(updates, max_updates) at each check,
      counted over all groups (each group's updates are its critics'
      shared steps, up to `config.eval_steps[-1]`); a run that converges
      ends below max_updates.

  Returns:
    One FQEResult per policy, in order; check `result.error` (an
    FQEDivergedError naming the step) before using `result.statistics`.

  Raises:
    errors.PolicySpecError: a policy does not fit the dataset's sizes.
  """
  config = config or config_lib.FQEConfig()
  if max_policies < 1:
    raise ValueError(f'max_policies must be positive, got {max_policies}.')
  policies = list(policies)
  group_size = config_lib.policies_per_graph(config.num_replicates,
                                             max_policies)
  starts = range(0, len(policies), group_size)
  max_updates = len(starts) * config.eval_steps[-1]
  results = []
  for group_index, start in enumerate(starts):
    on_check = None
    if on_progress is not None:
      on_check = _counted_over_groups(
          on_progress, group_index * config.eval_steps[-1], max_updates)
    group = policies[start:start + group_size]
    results.extend(run.run_fqe(group, dataset, config, iterator=iterator,
                               logger=logger, first_index=start,
                               on_check=on_check))
  return results


def _counted_over_groups(on_progress: Callable[[int, int], None],
                         updates_before: int,
                         max_updates: int) -> Callable[[int, int], None]:
  """A group's on_check(step, _) as on_progress(updates so far, max)."""
  def on_check(step: int, unused_group_max: int) -> None:
    on_progress(updates_before + step, max_updates)
  return on_check
