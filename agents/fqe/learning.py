"""The FQE learner: the shared critic update with pi_e frozen, for K policies.

Fitted Q Evaluation (Le et al., 2019; paper Algorithm 1 and Appendix E) is
Eq. 1 with the policy fixed: a' = pi_e(s') of the evaluated policy in the
target r + gamma d Q'(s', a'), a hard target copy every
`target_update_period` updates (the paper's 100; 10 in the CPU default). The
`FQELearner` fits one critic per evaluated policy, all K in one
`stacked.StackedCritic`, on the same batches:

- From an in-memory dataset (the default), pi_e(s') is computed once for
  every transition (pi_e is frozen and deterministic), the dataset lives in
  variables, and batches are sampled inside the compiled graph
  (`sampler.InGraphSampler`), so `steps_per_call` updates are one XLA call
  with no Python in between.
- From an `iterator` of `Transition` batches (for example Reverb), each
  policy's pi_e(s') is computed on every batch.

`run.run_fqe` drives it along the curve points.
"""

import time
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence

import acme
from acme import types
from acme.utils import counting
from acme.utils import loggers
import numpy as np
import tensorflow as tf

from agents import critic as critic_lib
from agents import learning as agents_learning
from agents.fqe import config as config_lib
from agents.fqe import initial_critic
from agents.fqe import member_statistics
from agents.fqe import policies as policies_lib
from agents.fqe import sampler as sampler_lib
from agents.fqe import stacked


class FQELearner(acme.Learner):
  """Fits K critics, one per frozen evaluation policy, with Eq. 1.

  `step()` runs up to `config.steps_per_call` updates in one compiled call
  and returns the fetches; `diverged_at()` gives, per policy, the first FQE
  step whose loss was not finite (0: none).
  """

  def __init__(self,
               policies: Sequence[policies_lib.EvaluatedPolicy],
               dataset,
               config: config_lib.FQEConfig,
               iterator: Optional[Iterator[types.Transition]] = None,
               counter: Optional[counting.Counter] = None,
               logger: Optional[loggers.Logger] = None):
    """Builds the critics and the update.

    Args:
      policies: the evaluation policies (see `policies.as_evaluated_policy`).
      dataset: an `offline.dataset.OfflineDataset`: its transitions feed the
        updates unless `iterator` is given; it fixes the sizes and support.
      config: the FQE settings.
      iterator: optional source of `Transition` batches of
        `config.batch_size` (Reverb or tf.data) instead of in-graph sampling.
      counter: Acme counter ('fqe_steps'); a fresh one if None.
      logger: Acme logger for the fetches; a no-op if None.
    """
    self._config = config
    self._policies = list(policies)
    self._iterator = iterator
    self._counter = counter or counting.Counter()
    self._logger = logger or loggers.NoOpLogger()
    transitions = dataset.transitions
    self.observation_size = int(transitions.observation.shape[1])
    self.action_size = int(transitions.action.shape[1])
    for policy in self._policies:
      policies_lib.check_policy_fits(policy, self.observation_size, self.action_size)
    num_members = len(self._policies)
    support = initial_critic.critic_support(dataset, config.discount)
    template = initial_critic.make_initial_critic(
        config, support, self.observation_size, self.action_size)
    self.critic = stacked.make_stacked_critic(
        template, num_members, config.hidden_size, config.num_blocks)
    self._target_critic = critic_lib.make_target(self.critic)
    self._update = stacked.StackedCriticUpdate(
        self.critic, self._target_critic,
        learning_rate=config.learning_rate, discount=config.discount,
        target_update_period=config.target_update_period,
        clip_norm=config.clip_norm)
    # Adam's slots now, so that the compiled loop creates no variables.
    # pylint: disable-next=protected-access
    self._update.optimizer._initialize(self.critic.trainable_variables)
    self._diverged_at = tf.Variable(tf.zeros([num_members], tf.int64),
                                    trainable=False)
    if iterator is None:
      next_obs = np.asarray(transitions.next_observation, np.float32)
      next_actions = np.stack([policies_lib.policy_actions(p, next_obs)
                               for p in self._policies])
      self._sampler = sampler_lib.InGraphSampler(
          transitions, next_actions, config.batch_size, config.seed)
      self.member_statistics = member_statistics.MemberStatistics(
          self.critic, self._policies, dataset, next_actions, config.discount)
      self._run = tf.function(self._run_sampled,
                              jit_compile=config.jit_compile)
    else:
      self.member_statistics = None  # Statistics per member (q_fn) instead.
      self._next_actions = tf.function(self._iterator_next_actions)
      self._run = tf.function(self._run_batch, jit_compile=config.jit_compile)
    self._q_mean = tf.function(
        self.critic.member_mean,
        input_signature=[tf.TensorSpec([], tf.int32),
                         tf.TensorSpec([None, self.observation_size],
                                       tf.float32),
                         tf.TensorSpec([None, self.action_size], tf.float32)])
    self._timestamp = None

  @property
  def num_steps(self) -> int:
    return int(self._update.num_steps.numpy())

  def _one_update(self, batch, next_actions):
    fetches = self._update(batch, next_actions)
    bad = ~tf.math.is_finite(fetches['critic_loss'])
    first = tf.logical_and(bad, tf.equal(self._diverged_at, 0))
    self._diverged_at.assign(
        tf.where(first, self._update.num_steps, self._diverged_at))
    return fetches

  def _run_sampled(self, num_updates: tf.Tensor) -> Dict[str, tf.Tensor]:
    """`num_updates` updates on in-graph batches; mean fetches [K]."""
    num_members = self.critic.num_members
    fetches = {'critic_loss': tf.zeros([num_members]),
               'q_mean': tf.zeros([num_members])}
    for _ in tf.range(num_updates):
      step_fetches = self._one_update(
          *self._sampler.sample(self._update.num_steps))
      fetches = {k: fetches[k] + step_fetches[k] for k in fetches}
    count = tf.cast(num_updates, tf.float32)
    return {k: v / count for k, v in fetches.items()}

  def _iterator_next_actions(self, next_observation):
    return tf.concat([tf.cast(p.tf_fn(next_observation), tf.float32)
                      for p in self._policies], 0)

  def _run_batch(self, batch, next_actions):
    return self._one_update(sampler_lib.tile_members(batch, len(self._policies)),
                            next_actions)

  def step(self, num_updates: Optional[int] = None) -> Dict[str, Any]:
    """Runs `num_updates` (default `steps_per_call`) FQE updates.

    Returns:
      The logged fetches: per-policy mean `critic_loss` and `q_mean` lists
      plus the counts.
    """
    num_updates = int(num_updates or self._config.steps_per_call)
    if self._iterator is None:
      fetches = self._run(tf.constant(num_updates))
    else:
      total = None
      for _ in range(num_updates):
        batch = agents_learning.as_transition(next(self._iterator))
        step_fetches = self._run(batch, self._next_actions(
            tf.cast(batch.next_observation, tf.float32)))
        total = step_fetches if total is None else {
            k: total[k] + step_fetches[k] for k in total}
      fetches = {k: v / num_updates for k, v in total.items()}
    timestamp = time.time()
    elapsed = timestamp - self._timestamp if self._timestamp else 0
    self._timestamp = timestamp
    result = {k: v.numpy().tolist() for k, v in fetches.items()}
    result.update(self._counter.increment(fqe_steps=num_updates,
                                          walltime=elapsed))
    self._logger.write(result)
    return result

  def diverged_at(self) -> np.ndarray:
    """Per policy, the first FQE step with a non-finite loss (0: none)."""
    return self._diverged_at.numpy()

  def q_fn(self, member: int) -> Callable[[np.ndarray, np.ndarray],
                                          np.ndarray]:
    """Numpy Q(s, a) [B] of one policy's critic, for the statistics."""
    index = tf.constant(member, tf.int32)

    def q(observation, action):
      return self._q_mean(index, tf.constant(observation, tf.float32),
                          tf.constant(action, tf.float32)).numpy()
    return q

  def get_variables(self, names: Sequence[str]) -> List[List[np.ndarray]]:
    """acme.VariableSource: the stacked critic's weights for every name."""
    return [[v.numpy() for v in self.critic.variables] for _ in names]
