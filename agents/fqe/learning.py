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

With `config.num_replicates` R > 1 every policy gets R critics, each fitted
to its own bootstrap resample of the episodes (`bootstrap.py`): member
p * R + r of the stacked critic is replicate r of policy p. `check()` gives
the cheap per-policy values the convergence rule needs (`convergence.py`)
and `freeze()` stops the updates of converged policies' critics.

`run.run_fqe` drives it along the curve points.
"""

from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence
from typing import Tuple

from acme import types
from acme.utils import counting
from acme.utils import loggers
import numpy as np
import tensorflow as tf

from agents import compiled_learner
from agents import critic as critic_lib
from agents import encoders
from agents import statistics as statistics_lib
from agents.fqe import bootstrap
from agents.fqe import config as config_lib
from agents.fqe import initial_critic
from agents.fqe import member_statistics
from agents.fqe import policies as policies_lib
from agents.fqe import sampler as sampler_lib
from agents.fqe import stacked

# Transitions on which the convergence rule measures the Bellman residual
# (fewer for pixel data: every check encodes them with every member's torso).
RESIDUAL_SAMPLE_SIZE = 4096
PIXEL_RESIDUAL_SAMPLE_SIZE = 512


def _observation_specs(observation) -> Tuple[int, Any]:
  """(observation_size, observation_spec) of the dataset's observations.

  Flat float32 [N, O]: (O, a [None, O] float32 spec). A pixel task's nest:
  (0, its spec with uint8 images kept and every other leaf float32).
  """
  if isinstance(observation, np.ndarray):
    size = int(observation.shape[1])
    return size, tf.TensorSpec([None, size], tf.float32)
  return 0, tf.nest.map_structure(
      lambda x: x if x.dtype == tf.uint8 else tf.TensorSpec(
          x.shape, tf.float32),
      encoders.observation_tensor_spec(observation))


class FQELearner(compiled_learner.CompiledLearner):
  """Fits K critics, one per frozen evaluation policy, with Eq. 1.

  `step()` (`compiled_learner.CompiledLearner`, the shape the offline
  learners share) runs up to `config.steps_per_call` updates in one compiled
  call and returns the per-policy mean fetches; a policy whose loss becomes
  NaN does not stop the others: `diverged_at()` gives, per policy, the first
  FQE step whose loss was not finite (0: none).
  """

  _counter_key = 'fqe_steps'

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
    transitions = dataset.transitions
    self.flat = isinstance(transitions.observation, np.ndarray)
    # Pixel data runs TF's own kernels: XLA's CPU convolutions are slower
    # (agents.registry.resolve_jit); the graph is the same either way.
    jit_compile = bool(config.jit_compile) and self.flat
    self.jit_compile = jit_compile
    super().__init__(iterator, config.steps_per_call, jit_compile,
                     counter=counter, logger=logger)
    self._config = config
    self._policies = list(policies)
    self.num_replicates = config.num_replicates
    self._check_inputs(transitions, iterator)
    self._make_critics(dataset, config)
    self._batch_groups = 1  # batches per update (`_update`)
    if iterator is None:
      next_actions = self._make_sampler(dataset, config, jit_compile)
    else:
      next_actions = None  # pi_p(s') is computed on each batch instead.
      self.member_statistics = None  # Statistics per member (q_fn) instead.
      self._next_actions = tf.function(self._iterator_next_actions)
    self._make_check(dataset, config, next_actions)
    self._q_mean = tf.function(
        self.critic.member_mean,
        input_signature=[tf.TensorSpec([], tf.int32), self.observation_spec,
                         tf.TensorSpec([None, self.action_size], tf.float32)])

  def _check_inputs(self, transitions, iterator) -> None:
    """The data's sizes, and every policy fits them; replicates need no
    iterator (their episode counts weigh the in-memory transitions)."""
    self.observation_size, self.observation_spec = _observation_specs(
        transitions.observation)
    self.action_size = int(transitions.action.shape[1])
    for policy in self._policies:
      policies_lib.check_policy_fits(policy, self._fits, self.action_size)
    if iterator is not None and self.num_replicates > 1:
      raise ValueError(
          'Bootstrap replicates need the episodes of every transition; fit '
          'them from the in-memory dataset (no iterator) or set '
          'num_replicates=1.')

  @property
  def _fits(self):
    """What a policy's input must match: the flat size, or the spec."""
    return self.observation_size if self.flat else self.observation_spec

  def _make_critics(self, dataset, config) -> None:
    """The K = P * R stacked critics, their target, update and flags."""
    num_members = len(self._policies) * self.num_replicates
    self.counts = bootstrap.episode_counts(
        statistics_lib.num_rows(dataset.episodes.initial_observations),
        self.num_replicates, config.seed)
    support = initial_critic.critic_support(dataset, config.discount)
    self.value_floor = 0.01 * float(support.vmax - support.vmin)
    templates = initial_critic.make_initial_critics(
        config, support, self._fits, self.action_size,
        initial_critic.dataset_task_spec(dataset))
    self.critic = stacked.make_stacked_critic(
        templates, num_members, config.hidden_size, config.num_blocks)
    self._target_critic = critic_lib.make_target(self.critic)
    self._update_critics = stacked.StackedCriticUpdate(
        self.critic, self._target_critic,
        learning_rate=config.learning_rate, discount=config.discount,
        target_update_period=config.target_update_period,
        clip_norm=config.clip_norm)  # Creates Adam's slots now.
    self._diverged_at = tf.Variable(tf.zeros([num_members], tf.int64),
                                    trainable=False)
    self._active = tf.Variable(tf.ones([num_members], tf.bool),
                               trainable=False)

  def _make_sampler(self, dataset, config, jit_compile) -> np.ndarray:
    """The in-graph sampler and the statistics reading from it; [K, N, A]
    every policy's pi_k(s'), as numpy (the caller's copy goes when __init__
    ends: 768 MB for 16 policies at 2M transitions; BENCHMARKS.md, dataset
    scale)."""
    transitions = dataset.transitions
    next_obs = transitions.next_observation
    if self.flat:
      next_obs = np.asarray(next_obs, np.float32)
    # In chunks: a pixel dataset's frames are gathered a chunk at a time.
    next_actions = np.stack([policies_lib.policy_actions(p, next_obs)
                             for p in self._policies])
    self._sampler = sampler_lib.InGraphSampler(
        transitions, next_actions, config.batch_size, config.seed,
        self.counts, dataset.episodes.transition_episode,
        own_batches=config.diverse_replicates)
    self._batch_groups = self._sampler.batch_groups
    # The statistics read pi_p(s') from the sampler's variable.
    self.member_statistics = member_statistics.MemberStatistics(
        self.critic, self._policies, dataset, self._sampler.next_actions,
        config.discount, self.num_replicates,
        jit_compile=jit_compile or self.flat)
    return next_actions

  @property
  def num_steps(self) -> int:
    return int(self._update_critics.num_steps.numpy())

  @property
  def num_members(self) -> int:
    return self.critic.num_members

  def _update(self, inputs) -> Dict[str, tf.Tensor]:
    """One update of the K critics; records a member's first non-finite loss.

    Frozen members (`freeze`) keep their weights.

    Args:
      inputs: (batch [G * B, ...], next_actions [K * B, A], weights [K * B]):
        one batch per group of members (G = 1, or each of the G replicates'
        own, `InGraphSampler`), every member's pi_k(s') on its rows and their
        bootstrap weights.

    Returns:
      {'critic_loss': [K], 'q_mean': [K]}.
    """
    batch, next_actions, weights = inputs
    tiled = sampler_lib.tile_members(batch,
                                     self.num_members // self._batch_groups)
    variables = self.critic.trainable_variables
    if self._config.converges:
      before = [tf.identity(v) for v in variables]
    fetches = self._update_critics(tiled._replace(extras={'weight': weights}),
                                   next_actions)
    if self._config.converges:
      for variable, old in zip(variables, before):
        mask = tf.reshape(self._active, [-1] + [1] * (old.shape.rank - 1))
        variable.assign(tf.where(mask, variable, old))
    bad = ~tf.math.is_finite(fetches['critic_loss'])
    first = tf.logical_and(bad, tf.equal(self._diverged_at, 0))
    self._diverged_at.assign(
        tf.where(first, self._update_critics.num_steps, self._diverged_at))
    return fetches

  def _sample_in_graph(self):
    """The next update's batch and pi_k(s'), drawn from (seed, step)."""
    return self._sampler.sample(self._update_critics.num_steps)

  def _prepare(self, sample):
    """An iterator's batch, every member's pi_k(s') on it, unit weights."""
    batch = compiled_learner.as_transition(sample)
    weights = tf.ones([self.num_members * tf.shape(batch.reward)[0]])
    return batch, self._next_actions(batch.next_observation), weights

  def _fetch_structure(self, element_spec) -> Dict[str, tf.TensorSpec]:
    """The fetches of `_update`, one value per member (known, not traced)."""
    del element_spec  # The same for every batch source.
    spec = tf.TensorSpec([self.num_members], tf.float32)
    return {'critic_loss': spec, 'q_mean': spec}

  def _check_divergence(self, result: Dict[str, Any]) -> None:
    """Nothing to raise: members diverge alone, recorded in `diverged_at`."""

  def _iterator_next_actions(self, next_observation):
    return tf.concat([tf.cast(p.tf_fn(next_observation), tf.float32)
                      for p in self._policies], 0)

  def diverged_at(self) -> np.ndarray:
    """Per policy, the first FQE step with a non-finite loss (0: none)."""
    at = self._diverged_at.numpy().reshape([-1, self.num_replicates])
    at = np.where(at > 0, at, np.iinfo(np.int64).max).min(1)
    return np.where(at == np.iinfo(np.int64).max, 0, at)

  def members_of(self, policy: int) -> List[int]:
    """The stacked members (replicates) of one policy."""
    start = policy * self.num_replicates
    return list(range(start, start + self.num_replicates))

  def freeze(self, policies: Sequence[int]) -> None:
    """Stops updating the critics of `policies` (their fits converged)."""
    active = self._active.numpy()
    for policy in policies:
      active[self.members_of(policy)] = False
    self._active.assign(active)

  def _make_check(self, dataset, config: config_lib.FQEConfig,
                  next_actions: Optional[np.ndarray]) -> None:
    """Prepares `check()`: pi_p at the initial states and a residual sample.

    Args:
      dataset: the `OfflineDataset`.
      config: the FQE settings.
      next_actions: pi_p(s') of every transition, [P, N, A], when already
        computed (in-memory runs); else pi_p is evaluated on the sample.
    """
    transitions = dataset.transitions
    initial = dataset.episodes.initial_observations
    if self.flat:
      initial = np.asarray(initial, np.float32)
    else:
      initial = statistics_lib.take(initial, slice(None))
    size = int(transitions.reward.shape[0])
    sample_size = RESIDUAL_SAMPLE_SIZE if self.flat else (
        PIXEL_RESIDUAL_SAMPLE_SIZE)
    rows = np.random.default_rng(config.seed).choice(
        size, min(size, sample_size), replace=False)
    rows.sort()
    sample = {f: statistics_lib.take(getattr(transitions, f), rows)
              for f in ('observation', 'action', 'reward', 'discount',
                        'next_observation')}
    repeat = lambda x: np.repeat(x, self.num_replicates, axis=0)
    initial_actions = repeat(np.stack(
        [policies_lib.policy_actions(p, initial) for p in self._policies]))
    if next_actions is not None:
      sample_next_actions = next_actions[:, rows]
    else:
      sample_next_actions = np.stack(
          [policies_lib.policy_actions(p, sample['next_observation'])
           for p in self._policies])
    sample_next_actions = repeat(sample_next_actions)
    discount = config.discount

    constant = lambda x: tf.nest.map_structure(tf.constant, x)

    def check():
      v_s0 = self.critic.members_mean(constant(initial),
                                      tf.constant(initial_actions))
      q_sa = self.critic.members_mean(
          constant(sample['observation']),
          tf.tile(tf.constant(sample['action'])[None],
                  [self.num_members, 1, 1]))
      q_next = self.critic.members_mean(constant(sample['next_observation']),
                                        tf.constant(sample_next_actions))
      target = (sample['reward'] + discount * sample['discount'] * q_next)
      residual = tf.reduce_mean(tf.square(target - q_sa), 1)
      return v_s0, residual

    self._check = tf.function(check, jit_compile=self.jit_compile,
                              autograph=False)

  def replicate_v_s0(self, q_s0: np.ndarray) -> np.ndarray:
    """Each member's V(s0) over its resample.

    Args:
      q_s0: [M, E] Q(s0, pi(s0)) of the members of whole policies, in
        member order (M a multiple of the replicates).
    """
    policies = q_s0.shape[0] // self.num_replicates
    return bootstrap.replicate_v_s0(q_s0, np.tile(self.counts, [policies, 1]))

  def check(self):
    """What the convergence rule reads, now.

    Returns:
      (replicate_v_s0 [P, R]: each replicate's V(s0) over its resample,
       residual [P]: the Bellman residual on a fixed sample of transitions,
       mean over the policy's replicates).
    """
    q_s0, residual = self._check()
    v_s0 = self.replicate_v_s0(q_s0.numpy().astype(np.float64))
    residual = residual.numpy().astype(np.float64)
    return (v_s0.reshape([-1, self.num_replicates]),
            residual.reshape([-1, self.num_replicates]).mean(1))

  def q_fn(self, member: int) -> Callable[[np.ndarray, np.ndarray],
                                          np.ndarray]:
    """Numpy Q(s, a) [B] of one policy's critic, for the statistics."""
    index = tf.constant(member, tf.int32)

    spec = self.observation_spec

    def q(observation, action):
      observation = tf.nest.map_structure(
          lambda x, s: tf.constant(np.asarray(x), s.dtype), observation, spec)
      return self._q_mean(index, observation,
                          tf.constant(action, tf.float32)).numpy()
    return q

  def get_variables(self, names: Sequence[str]) -> List[List[np.ndarray]]:
    """acme.VariableSource: the stacked critic's weights for every name."""
    return [[v.numpy() for v in self.critic.variables] for _ in names]
