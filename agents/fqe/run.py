"""Fitted Q Evaluation of K policies: train, record the curve, collect results.

`run_fqe` drives one `learning.FQELearner` to each of `config.eval_steps`,
records the statistics of every policy that has not diverged (or converged)
at each of them, and returns one `FQEResult` per policy; `fitted_q_evaluation` is the
single-policy call (K = 1) that raises instead of returning an error, and
`vectorized.vectorized_fitted_q_evaluation` runs longer lists in groups.
"""

import dataclasses
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence

from acme import types
from acme.utils import loggers
import numpy as np
import tensorflow as tf

from agents import critic_statistics
from agents import encoders
from agents import networks
from agents import statistics as statistics_lib
from agents.fqe import bootstrap
from agents.fqe import config as config_lib
from agents.fqe import convergence
from agents.fqe import errors
from agents.fqe import learning
from agents.fqe import policies as policies_lib
from offline import observations


@dataclasses.dataclass
class FQEResult:
  """What FQE of one policy produced.

  Attributes:
    critic: the fitted critic (of the first bootstrap replicate), a plain
      `networks.Critic` (saveable; see `saving.save_fqe_critic`).
    q_fn: numpy callable (observation [B, O], action [B, A]) -> mean Q [B].
    statistics: the final `agents.statistics.compute_statistics` record
      with the `replicates` of `bootstrap.estimate` (v_s0 the replicates'
      mean) and its `fit` (fqe_steps, converged); None if the loss diverged.
    curve: `critic_statistics.CurvePoint`s at `config.eval_steps` reached
      before any divergence or convergence; the last point holds the final
      statistics.
    fqe_steps: updates this policy's critics took (its convergence step
      when the rule stopped it).
    config: the FQEConfig used.
    error: the FQEDivergedError if the loss became NaN, else None.
    policy_name: the snapshot path or a given name, for messages.
    observation_size: the critic's flat observation size (0 for nested
      observations, a pixel task's).
    action_size: the critic's action size.
    observation_spec: the critic's observation TensorSpecs ([None, O]
      float32, or the pixel task's dict with uint8 images).
    converged: whether the convergence rule stopped the fit before the cap
      (None when the config does not converge).
  """
  critic: networks.Critic
  q_fn: Callable[[np.ndarray, np.ndarray], np.ndarray]
  statistics: Optional[critic_statistics.CriticStatistics]
  curve: List[critic_statistics.CurvePoint]
  fqe_steps: int
  config: config_lib.FQEConfig
  error: Optional[errors.FQEDivergedError] = None
  policy_name: Optional[str] = None
  observation_size: int = 0
  action_size: int = 0
  converged: Optional[bool] = None
  observation_spec: Any = None


def _full_statistics(learner: learning.FQELearner, evaluated, dataset,
                     config: config_lib.FQEConfig,
                     policies: Sequence[int]
                     ) -> Dict[int, critic_statistics.CriticStatistics]:
  """Every listed policy's statistics, from all its replicates' critics."""
  members = [m for p in policies for m in learner.members_of(p)]
  if not members:
    return {}
  if learner.member_statistics is not None:
    member_stats, q_s0 = learner.member_statistics.statistics_and_initial_values(
        members)
    replicate_v_s0 = learner.replicate_v_s0(q_s0)
  else:  # An iterator run: one replicate, evaluated through numpy.
    member_stats = [statistics_lib.compute_statistics(
        learner.q_fn(m), evaluated[m].numpy_fn, dataset, config.discount)
                    for m in members]
    replicate_v_s0 = np.array([s.v_s0 for s in member_stats])
  replicates = learner.num_replicates
  out = {}
  for i, policy in enumerate(policies):
    rows = slice(i * replicates, (i + 1) * replicates)
    out[policy] = bootstrap.policy_statistics(
        member_stats[rows], replicate_v_s0[rows], config.confidence)
  return out


def _check_point(replicate_v_s0: np.ndarray, residual: float,
                 config: config_lib.FQEConfig
                 ) -> critic_statistics.CriticStatistics:
  """A curve point's statistics between full evaluations: V(s0) and the
  residual."""
  return bootstrap.estimate(replicate_v_s0, config.confidence).replace(
      bellman_residual=float(residual))


def run_fqe(policies: Sequence[Any], dataset, config: config_lib.FQEConfig,
            iterator: Optional[Iterator[types.Transition]] = None,
            logger: Optional[loggers.Logger] = None,
            first_index: int = 0,
            on_check: Optional[Callable[[int, int], None]] = None
            ) -> List[FQEResult]:
  """FQE of K policies at once, with statistics along `config.eval_steps`.

  A policy whose loss becomes NaN gets no further statistics (its result
  carries the FQEDivergedError); the others are unaffected, since the K
  critics share no weights, gradients or clipping. With
  `config.convergence_tolerance` set, each policy stops at the check where
  `convergence.ConvergenceRule` accepts it (its critics frozen from then
  on) and the run ends when all have; curve points then hold V(s0) as the
  mean of each replicate's last `convergence_window` checks (the estimate
  the rule judges) and the Bellman residual (cheap, from
  `FQELearner.check`), and the last point of each policy also its full
  statistics (V(s0) that window mean). Without it, the points before the
  last hold the critics' V(s0) (the replicates' mean) and Bellman residual
  at that step, from the same cheap check, and the last point the full
  statistics: avg_q, td_err and Soft OPC pass over the whole dataset, and
  on pixels (convolutions per frame and critic) a pass at every point made
  the fit 2x slower (benchmarks/pixel_fqe_statistics.py).

  Args:
    policies: Snapshots, policy modules with `pi_e`, or TF callables.
    dataset: the `OfflineDataset` (statistics are always computed on it).
    config: FQE settings.
    iterator: optional batch source instead of in-graph sampling.
    logger: Acme logger for the training fetches.
    first_index: position of policies[0] in the caller's list (messages).
    on_check: called as on_check(updates, max_updates) after each step of
      `config.eval_steps` (progress; with convergence the run may end before
      max_updates, `config.eval_steps[-1]`).

  Returns:
    One FQEResult per policy, in order.
  """
  evaluated = [policies_lib.as_evaluated_policy(p, first_index + i)
               for i, p in enumerate(policies)]
  learner = learning.FQELearner(evaluated, dataset, config,
                                iterator=iterator, logger=logger)
  if config.converges:
    curves, steps_taken, converged = _run_to_convergence(
        learner, evaluated, dataset, config, on_check)
  else:
    curves, steps_taken = _run_fixed_length(learner, evaluated, dataset,
                                            config, on_check)
    converged = None
  return _results(learner, evaluated, config, curves, steps_taken, converged,
                  first_index)


def _train_to(learner: learning.FQELearner, eval_step: int,
              config: config_lib.FQEConfig,
              on_check: Optional[Callable[[int, int], None]]) -> None:
  """Runs the learner's updates up to `eval_step`, then reports progress."""
  while learner.num_steps < eval_step:
    learner.step(min(config.steps_per_call, eval_step - learner.num_steps))
  if on_check is not None:
    on_check(eval_step, config.eval_steps[-1])


def _run_fixed_length(learner, evaluated, dataset, config, on_check):
  """Every policy to `config.eval_steps[-1]`: ([P] curves, [P] steps taken).

  Points before the last hold the cheap check (V(s0), Bellman residual),
  the last the full statistics.
  """
  num_policies = len(evaluated)
  curves = [[] for _ in range(num_policies)]
  steps_taken = np.zeros(num_policies, np.int64)
  for eval_step in config.eval_steps:
    _train_to(learner, eval_step, config, on_check)
    diverged = learner.diverged_at() > 0
    live = [p for p in range(num_policies) if not diverged[p]]
    steps_taken[live] = eval_step
    if eval_step == config.eval_steps[-1]:
      for p, stats in _full_statistics(learner, evaluated, dataset, config,
                                       live).items():
        curves[p].append(critic_statistics.CurvePoint(eval_step, stats))
    else:  # Fig. 8 needs V(s0) along the way, not the whole dataset's.
      replicate_v_s0, residual = learner.check()
      for p in live:
        curves[p].append(critic_statistics.CurvePoint(eval_step, _check_point(
            replicate_v_s0[p], residual[p], config)))
  return curves, steps_taken


def _run_to_convergence(learner, evaluated, dataset, config, on_check):
  """Each policy until `ConvergenceRule` accepts it (or it diverges).

  Returns:
    ([P] curves, [P] steps taken, [P] bool converged). A policy's points
    hold the window-mean V(s0) the rule judges and the Bellman residual; its
    last point also its full statistics, computed once at the end (its
    critics were frozen at that check).
  """
  num_policies = len(evaluated)
  rule = convergence.ConvergenceRule(
      num_policies, config.convergence_tolerance, config.residual_tolerance,
      config.convergence_window, config.min_steps, learner.value_floor,
      config.discount, contraction=config.discount ** (
          config.eval_steps[0] / config.target_update_period))
  curves = [[] for _ in range(num_policies)]
  steps_taken = np.zeros(num_policies, np.int64)
  done = np.zeros(num_policies, bool)  # converged or diverged
  history = []  # [P, R] replicate V(s0) at each check
  for eval_step in config.eval_steps:
    _train_to(learner, eval_step, config, on_check)
    diverged = learner.diverged_at() > 0
    live = [p for p in range(num_policies) if not diverged[p] and not done[p]]
    steps_taken[live] = eval_step
    replicate_v_s0, residual = learner.check()
    history.append(replicate_v_s0)
    # The estimate at a check: each replicate's mean over the last window.
    averaged = convergence.window_mean(history, config.convergence_window)
    for p in live:
      curves[p].append(critic_statistics.CurvePoint(eval_step, _check_point(
          averaged[p], residual[p], config)))
    rule.check(eval_step, replicate_v_s0.mean(1), residual)
    stopped = (rule.converged | diverged) & ~done
    learner.freeze(np.flatnonzero(stopped))
    done |= stopped
    if done.all():
      break
  diverged = learner.diverged_at()
  final = _full_statistics(learner, evaluated, dataset, config,
                           [p for p in range(num_policies) if not diverged[p]])
  for p, stats in final.items():
    # V(s0) is the window mean at the policy's last check; the final
    # critic's own value is kept beside.
    last = curves[p][-1]
    curves[p][-1] = dataclasses.replace(last, statistics=stats.replace(
        v_s0=last.statistics.v_s0, replicates=last.statistics.replicates,
        v_s0_final_critic=stats.v_s0,
        bellman_residual=last.statistics.bellman_residual))
  return curves, steps_taken, rule.converged


def _results(learner, evaluated, config, curves, steps_taken, converged,
             first_index) -> List[FQEResult]:
  """One FQEResult per policy: its critic, last statistics, curve, error."""
  diverged = learner.diverged_at()
  results = []
  for k, policy in enumerate(evaluated):
    error = None
    if diverged[k]:
      error = errors.FQEDivergedError(diverged[k], first_index + k, policy.name)
    policy_converged = None if converged is None else bool(converged[k])
    statistics = None
    if error is None and curves[k]:
      statistics = curves[k][-1].statistics.replace(
          fit=critic_statistics.FitLength(fqe_steps=int(steps_taken[k]),
                                          converged=policy_converged))
      curves[k][-1] = dataclasses.replace(curves[k][-1],
                                          statistics=statistics)
    critic = learner.critic.member(learner.members_of(k)[0])
    results.append(FQEResult(
        critic=critic,
        q_fn=critic_q_fn(critic, learner.observation_spec,
                         learner.action_size),
        statistics=statistics, curve=curves[k],
        fqe_steps=int(steps_taken[k]), config=config, error=error,
        policy_name=policy.name, observation_size=learner.observation_size,
        action_size=learner.action_size, converged=policy_converged,
        observation_spec=learner.observation_spec))
  return results


def critic_q_fn(critic: networks.Critic, observation_spec,
                action_size: int) -> Callable[[np.ndarray, np.ndarray],
                                              np.ndarray]:
  """Numpy mean Q(s, a) [B] of a plain critic.

  Args:
    critic: the critic.
    observation_spec: an int O (flat float32 observations) or the
      TensorSpec nest of nested ones (uint8 images stay uint8).
    action_size: A.
  """
  observation_spec = encoders.observation_tensor_spec(
      observations.flat_observation_spec(observation_spec))
  mean = tf.function(critic.mean, input_signature=[
      observation_spec, tf.TensorSpec([None, action_size], tf.float32)])

  def q(observation, action):
    observation = tf.nest.map_structure(
        lambda x, spec: tf.constant(np.asarray(x), spec.dtype), observation,
        observation_spec)
    return mean(observation, tf.constant(action, tf.float32)).numpy()
  return q


def fitted_q_evaluation(policy, dataset, config: config_lib.FQEConfig = None,
                        iterator: Optional[Iterator[types.Transition]] = None,
                        logger: Optional[loggers.Logger] = None,
                        on_check: Optional[Callable[[int, int], None]] = None
                        ) -> FQEResult:
  """Fitted Q Evaluation of one policy on a dataset.

  Args:
    policy: an `agents.snapshots.Snapshot`, a policy module with `pi_e`, or a
      TF callable pi_e(observation [B, O]) -> action [B, A].
    dataset: an `offline.dataset.OfflineDataset`.
    config: FQE settings (FQEConfig() if None).
    iterator: optional source of Transition batches instead of sampling the
      dataset in the graph.
    logger: Acme logger for the training fetches.
    on_check: as in `run_fqe` (updates done, most updates), for progress.

  Returns:
    The FQEResult: critic, final statistics and the curve.

  Raises:
    FQEDivergedError: the loss became NaN or infinite (names the step).
    PolicySpecError: the policy's observation or action size does not match
      the dataset.
  """
  (result,) = run_fqe([policy], dataset, config or config_lib.FQEConfig(),
                      iterator=iterator, logger=logger, on_check=on_check)
  if result.error is not None:
    raise result.error
  return result
