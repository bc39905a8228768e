"""Fitted Q Evaluation of K policies: train, record the curve, collect results.

`run_fqe` drives one `learning.FQELearner` to each of `config.eval_steps`,
records the statistics of every member that has not diverged at each of
them, and returns one `FQEResult` per policy; `fitted_q_evaluation` is the
single-policy call (K = 1) that raises instead of returning an error, and
`vectorized.vectorized_fitted_q_evaluation` runs longer lists in groups.
"""

import dataclasses
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence

from acme import types
from acme.utils import loggers
import numpy as np
import tensorflow as tf

from agents import networks
from agents import statistics as statistics_lib
from agents.fqe import config as config_lib
from agents.fqe import errors
from agents.fqe import learning
from agents.fqe import policies as policies_lib


@dataclasses.dataclass
class FQEResult:
  """What FQE of one policy produced.

  Attributes:
    critic: the fitted critic, a plain `networks.Critic` (saveable; see
      `saving.save_fqe_critic`).
    q_fn: numpy callable (observation [B, O], action [B, A]) -> mean Q [B].
    statistics: the final `agents.statistics.compute_statistics` dict
      (None if the loss diverged).
    curve: [{'fqe_steps': int, 'statistics': dict}] at `config.eval_steps`
      reached before any divergence.
    fqe_steps: updates taken.
    config: the FQEConfig used.
    error: the FQEDivergedError if the loss became NaN, else None.
    policy_name: the snapshot path or a given name, for messages.
    observation_size: the critic's observation size.
    action_size: the critic's action size.
  """
  critic: networks.Critic
  q_fn: Callable[[np.ndarray, np.ndarray], np.ndarray]
  statistics: Optional[Dict[str, Any]]
  curve: List[Dict[str, Any]]
  fqe_steps: int
  config: config_lib.FQEConfig
  error: Optional[errors.FQEDivergedError] = None
  policy_name: Optional[str] = None
  observation_size: int = 0
  action_size: int = 0


def run_fqe(policies: Sequence[Any], dataset, config: config_lib.FQEConfig,
            iterator: Optional[Iterator[types.Transition]] = None,
            logger: Optional[loggers.Logger] = None,
            first_index: int = 0) -> List[FQEResult]:
  """FQE of K policies at once, with statistics along `config.eval_steps`.

  A policy whose loss becomes NaN gets no further statistics (its result
  carries the FQEDivergedError); the others are unaffected, since the K
  critics share no weights, gradients or clipping.

  Args:
    policies: Snapshots, policy modules with `pi_e`, or TF callables.
    dataset: the `OfflineDataset` (statistics are always computed on it).
    config: FQE settings.
    iterator: optional batch source instead of in-graph sampling.
    logger: Acme logger for the training fetches.
    first_index: position of policies[0] in the caller's list (messages).

  Returns:
    One FQEResult per policy, in order.
  """
  evaluated = [policies_lib.as_evaluated_policy(p, first_index + i)
               for i, p in enumerate(policies)]
  learner = learning.FQELearner(evaluated, dataset, config,
                                iterator=iterator, logger=logger)
  num_members = len(evaluated)
  curves = [[] for _ in range(num_members)]
  final = [None] * num_members
  for eval_step in config.eval_steps:
    while learner.num_steps < eval_step:
      learner.step(min(config.steps_per_call, eval_step - learner.num_steps))
    diverged = learner.diverged_at()
    live = [k for k in range(num_members) if not diverged[k]]
    if learner.member_statistics is not None:
      live_stats = learner.member_statistics(live)
    else:
      live_stats = [statistics_lib.compute_statistics(
          learner.q_fn(k), evaluated[k].numpy_fn, dataset, config.discount)
                    for k in live]
    for k, stats in zip(live, live_stats):
      curves[k].append({'fqe_steps': eval_step, 'statistics': stats})
      final[k] = stats
  diverged = learner.diverged_at()
  results = []
  for k, policy in enumerate(evaluated):
    error = None
    if diverged[k]:
      error = errors.FQEDivergedError(diverged[k], first_index + k, policy.name)
    critic = learner.critic.member(k)
    results.append(FQEResult(
        critic=critic,
        q_fn=critic_q_fn(critic, learner.observation_size,
                         learner.action_size),
        statistics=None if error else final[k], curve=curves[k],
        fqe_steps=learner.num_steps, config=config, error=error,
        policy_name=policy.name, observation_size=learner.observation_size,
        action_size=learner.action_size))
  return results


def critic_q_fn(critic: networks.Critic, observation_size: int,
                action_size: int) -> Callable[[np.ndarray, np.ndarray],
                                              np.ndarray]:
  """Numpy mean Q(s, a) [B] of a plain critic."""
  mean = tf.function(critic.mean, input_signature=[
      tf.TensorSpec([None, observation_size], tf.float32),
      tf.TensorSpec([None, action_size], tf.float32)])

  def q(observation, action):
    return mean(tf.constant(observation, tf.float32),
                tf.constant(action, tf.float32)).numpy()
  return q


def fitted_q_evaluation(policy, dataset, config: config_lib.FQEConfig = None,
                        iterator: Optional[Iterator[types.Transition]] = None,
                        logger: Optional[loggers.Logger] = None) -> FQEResult:
  """Fitted Q Evaluation of one policy on a dataset.

  Args:
    policy: an `agents.snapshots.Snapshot`, a policy module with `pi_e`, or a
      TF callable pi_e(observation [B, O]) -> action [B, A].
    dataset: an `offline.dataset.OfflineDataset`.
    config: FQE settings (FQEConfig() if None).
    iterator: optional source of Transition batches instead of sampling the
      dataset in the graph.
    logger: Acme logger for the training fetches.

  Returns:
    The FQEResult: critic, final statistics and the curve.

  Raises:
    FQEDivergedError: the loss became NaN or infinite (names the step).
    PolicySpecError: the policy's observation or action size does not match
      the dataset.
  """
  (result,) = run_fqe([policy], dataset, config or config_lib.FQEConfig(),
                      iterator=iterator, logger=logger)
  if result.error is not None:
    raise result.error
  return result
