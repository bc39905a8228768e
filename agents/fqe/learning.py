"""The FQE learner: the shared critic update with pi_e frozen, for K policies.

Fitted Q Evaluation (Le et al., 2019; paper Algorithm 1 and Appendix E) is
Eq. 1 with the policy fixed: a' = pi_e(s') of the evaluated policy in the
target r + gamma d Q'(s', a'), a hard target copy every
`target_update_period` updates (the paper's 100; 10 in the CPU default). The
`FQELearner` fits one critic per evaluated policy, all K in one
`stacked.StackedCritic`, on the same batches:

- From an in-memory dataset (the default), pi_e(s') is computed once for
  every transition (pi_e is frozen and deterministic), the dataset lives in
  variables, and batches are sampled inside the compiled graph, so
  `steps_per_call` updates are one XLA call with no Python in between.
- From an `iterator` of `Transition` batches (for example Reverb), each
  policy's pi_e(s') is computed on every batch.

`fitted_q_evaluation` runs it for one policy (K = 1);
`vectorized.vectorized_fitted_q_evaluation` for many.
"""

import dataclasses
import hashlib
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
from agents import networks
from agents.fqe import config as config_lib
from agents.fqe import member_statistics
from agents.fqe import stacked
from agents import statistics as statistics_lib
from offline import specs

# Rows per policy call when precomputing pi_e(s').
_POLICY_CHUNK = 4096


class FQEDivergedError(ValueError):
  """The FQE loss of a policy became NaN or infinite.

  Attributes:
    step: the first FQE step (1-based update count) whose loss was not finite.
    policy_index: the policy's position in the evaluated list.
  """

  def __init__(self, step: int, policy_index: int = 0,
               policy_name: Optional[str] = None):
    self.step = int(step)
    self.policy_index = int(policy_index)
    name = policy_name or f'policy {policy_index}'
    super().__init__(
        f'The FQE loss of {name} became NaN or infinite at FQE step '
        f'{self.step}; lower FQEConfig.learning_rate or check the dataset '
        'rewards.')


class PolicySpecError(ValueError):
  """A policy whose observation or action size does not fit the dataset."""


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
  error: Optional[FQEDivergedError] = None
  policy_name: Optional[str] = None
  observation_size: int = 0
  action_size: int = 0

  @property
  def v_s0(self) -> float:
    if self.statistics is None:
      raise self.error
    return self.statistics['v_s0']


@dataclasses.dataclass
class EvaluatedPolicy:
  """A policy in the forms FQE needs.

  Attributes:
    tf_fn: pi_e as a TF callable on [B, O] float32 tensors, compiled once per
      policy (a snapshot's restored function, or a live policy's pi_e in one
      `tf.function`); usable inside other graphs.
    numpy_fn: pi_e on numpy arrays, memoised per array (statistics evaluate
      the same dataset chunks at every curve point).
    name: for messages (the snapshot path when there is one).
    meta: the snapshot's snapshot.json ({} for a live policy).
  """
  tf_fn: Callable[[tf.Tensor], tf.Tensor]
  numpy_fn: Callable[[np.ndarray], np.ndarray]
  name: str
  meta: Dict[str, Any]


class _MemoisedPolicy:
  """pi_e on numpy arrays, remembering the answer for each distinct array."""

  def __init__(self, tf_fn):
    self._tf_fn = tf_fn
    self._cache = {}

  def __call__(self, observation: np.ndarray) -> np.ndarray:
    observation = np.ascontiguousarray(observation, np.float32)
    key = (observation.shape, hashlib.sha1(observation.data).digest())
    if key not in self._cache:
      self._cache[key] = np.asarray(self._tf_fn(tf.constant(observation)),
                                    np.float32)
    return self._cache[key]


def as_evaluated_policy(policy, index: int = 0) -> EvaluatedPolicy:
  """A Snapshot, a policy module with `pi_e`, or a TF callable, for FQE."""
  meta = dict(getattr(policy, 'meta', None) or {})
  if hasattr(policy, 'policy_tf'):  # agents.snapshots.Snapshot
    tf_fn = policy.policy_tf
  elif hasattr(policy, 'pi_e'):  # a live networks policy
    tf_fn = tf.function(policy.pi_e)
  elif callable(policy):
    tf_fn = policy
  else:
    raise PolicySpecError(
        f'Policy {index} is a {type(policy).__name__}; give a snapshot from '
        'agents.snapshots.load_snapshot, a policy module with pi_e or a TF '
        'callable from observations to actions.')
  name = meta.get('path') or getattr(policy, 'path', None) or f'policy {index}'
  return EvaluatedPolicy(tf_fn=tf_fn, numpy_fn=_MemoisedPolicy(tf_fn),
                         name=str(name), meta=meta)


def check_policy_fits(policy: EvaluatedPolicy, observation_size: int,
                      action_size: int) -> None:
  """Raises PolicySpecError unless pi_e maps [B, O] to [B, A] of this data."""
  meta = policy.meta
  for key, want in (('observation_size', observation_size),
                    ('action_size', action_size)):
    if key in meta and int(meta[key]) != want:
      raise PolicySpecError(
          f'{policy.name} has {key.replace("_", " ")} {meta[key]} but the '
          f'dataset has {want}; evaluate it on a dataset of its own task.')
  probe = np.zeros([1, observation_size], np.float32)
  try:
    action = np.asarray(policy.tf_fn(tf.constant(probe)))
  except (tf.errors.InvalidArgumentError, ValueError, TypeError) as e:
    raise PolicySpecError(
        f'{policy.name} cannot take the dataset\'s observations of size '
        f'{observation_size} ({type(e).__name__}); evaluate it on a dataset '
        'of its own task.') from e
  if action.shape != (1, action_size):
    raise PolicySpecError(
        f'{policy.name} returns actions of shape {list(action.shape[1:])} but '
        f'the dataset has actions of size {action_size}; evaluate it on a '
        'dataset of its own task.')


def policy_actions(policy: EvaluatedPolicy,
                   observations: np.ndarray) -> np.ndarray:
  """pi_e(s) [N, A] for every row, computed in chunks."""
  chunks = [np.asarray(
      policy.tf_fn(tf.constant(observations[i:i + _POLICY_CHUNK])), np.float32)
            for i in range(0, observations.shape[0], _POLICY_CHUNK)]
  return np.concatenate(chunks)


def critic_support(dataset, discount: float) -> networks.ValueSupport:
  """The value support: the task's reward range, widened to the data's."""
  reward = np.asarray(dataset.transitions.reward)
  low, high = float(reward.min()), float(reward.max())
  try:
    task_low, task_high = specs.task_spec(dataset.task).reward_range
    low, high = min(low, task_low), max(high, task_high)
  except specs.UnknownTaskError:
    low = min(low, 0.0)
  return networks.value_support((low, high), discount)


def make_initial_critic(config: config_lib.FQEConfig,
                        support: networks.ValueSupport,
                        observation_size: int,
                        action_size: int) -> networks.Critic:
  """The critic every policy's FQE starts from (seeded by config.seed)."""
  tf.random.set_seed(config.seed)
  critic = networks.Critic(config.hidden_size, config.num_blocks, support,
                           config.distributional)
  networks.create_variables(None, critic, observation_size, action_size)
  return critic


class _InGraphSampler:
  """Uniform batches of an in-memory dataset, sampled inside the graph."""

  def __init__(self, transitions: types.Transition, next_actions: np.ndarray,
               batch_size: int, seed: int):
    """Holds the data in variables.

    Args:
      transitions: the dataset's transitions (numpy, [N, ...]).
      next_actions: pi_e(s') of each member, [K, N, A].
      batch_size: transitions per batch (shared by the members).
      seed: sampling seed; the batch of update t depends on (seed, t) only.
    """
    def variable(x):
      return tf.Variable(np.asarray(x, np.float32), trainable=False)
    self._fields = [variable(getattr(transitions, f))
                    for f in specs.TRANSITION_FIELDS]
    self._next_actions = variable(next_actions)
    self._size = int(self._fields[2].shape[0])
    self._num_members = int(next_actions.shape[0])
    self._batch_size = batch_size
    self._seed = seed

  def sample(self, step: tf.Tensor):
    """(transitions [K * B, ...], next_actions [K * B, A]) for update `step`."""
    seed = tf.stack([tf.constant(self._seed, tf.int64),
                     tf.cast(step, tf.int64)])
    index = tf.random.stateless_uniform([self._batch_size], seed, 0,
                                        self._size, dtype=tf.int64)
    obs, act, rew, disc, next_obs = [tf.gather(f, index) for f in self._fields]
    batch = tile_members(
        types.Transition(obs, act, rew, disc, next_obs, ()), self._num_members)
    next_actions = tf.gather(self._next_actions, index, axis=1)
    return batch, tf.reshape(next_actions, [-1, next_actions.shape[-1]])


def tile_members(batch: types.Transition,
                 num_members: int) -> types.Transition:
  """The same batch for each of K members, as K * B rows."""
  def tile(x):
    return tf.tile(x, [num_members] + [1] * (x.shape.rank - 1))
  return types.Transition(*[tile(tf.cast(getattr(batch, f), tf.float32))
                            for f in specs.TRANSITION_FIELDS],
                          extras=())


class FQELearner(acme.Learner):
  """Fits K critics, one per frozen evaluation policy, with Eq. 1.

  `step()` runs up to `config.steps_per_call` updates in one compiled call
  and returns the fetches; `diverged_at()` gives, per policy, the first FQE
  step whose loss was not finite (0: none).
  """

  def __init__(self,
               policies: Sequence[EvaluatedPolicy],
               dataset,
               config: config_lib.FQEConfig,
               iterator: Optional[Iterator[types.Transition]] = None,
               counter: Optional[counting.Counter] = None,
               logger: Optional[loggers.Logger] = None):
    """Builds the critics and the update.

    Args:
      policies: the evaluation policies (see `as_evaluated_policy`).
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
      check_policy_fits(policy, self.observation_size, self.action_size)
    num_members = len(self._policies)
    support = critic_support(dataset, config.discount)
    template = make_initial_critic(config, support, self.observation_size,
                                   self.action_size)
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
      next_actions = np.stack([policy_actions(p, next_obs)
                               for p in self._policies])
      self._sampler = _InGraphSampler(transitions, next_actions,
                                      config.batch_size, config.seed)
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
    return self._one_update(tile_members(batch, len(self._policies)),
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
  evaluated = [as_evaluated_policy(p, first_index + i)
               for i, p in enumerate(policies)]
  learner = FQELearner(evaluated, dataset, config, iterator=iterator,
                       logger=logger)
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
      error = FQEDivergedError(diverged[k], first_index + k, policy.name)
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
