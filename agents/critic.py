"""The one critic update of the paper (Eq. 1), used by BC, CRR, D4PG and FQE.

What to call (FQE included):

  update = critic.CriticUpdate(critic_network, target_critic_network,
                               optimizer=snt.optimizers.Adam(1e-4),
                               discount=0.99, target_update_period=100)
  # Inside any tf.function (jit_compile=True works), as many times per call
  # as you like:
  next_actions = policy_tf(transitions.next_observation)  # frozen pi_e
  fetches = update(transitions, next_actions)  # {'critic_loss', 'q_mean'}

`update(transitions, next_actions)` first copies the online critic into the
target every `target_update_period` calls (a hard copy, with
`trfl.update_target_variables`, on calls 0, 100, 200, ...), then takes one
optimiser step on the cross-entropy between Q(s, a) and the projected target
r + gamma * d * E_{a'} Q'(s', a') (`acme.tf.losses.categorical`), where d is
the data's discount (0 at true terminals, 1 otherwise). `next_actions` is
[B, A] (one action per next state: D4PG, FQE's pi_e) or [N, B, A] (N samples
from a stochastic pi: the target is then the mixture of the N distributions).
With a non-distributional critic (`networks.Critic(distributional=False)`,
Appendix C) the same call minimises the squared TD error instead.

The update holds all its state in variables (`num_steps`, the optimiser's
slots, created eagerly in the constructor), so it is checkpointable and
several updates can run in one graph, also one traced with autograph=False
inside a tf.while_loop (how `agents.learning` runs 50 updates per call).
"""

import copy
from typing import Dict, Optional, Sequence, Tuple

from acme import types
from acme.tf import losses as acme_losses
from acme.tf.networks import distributions as acme_distributions
import sonnet as snt
import tensorflow as tf
import trfl

from agents import networks

DEFAULT_TARGET_UPDATE_PERIOD = 100
DEFAULT_CLIP_NORM = 40.0


def target_output(target_critic: networks.Critic, next_observation: tf.Tensor,
                  next_actions: tf.Tensor):
  """Q'(s', a') for one action per state, or the mixture over N samples.

  Args:
    target_critic: the target critic network.
    next_observation: s', [B, obs].
    next_actions: a' ~ pi(s'), [B, A] or [N, B, A].

  Returns:
    The target critic's output: a `DiscreteValuedDistribution` (for [N, B, A]
    actions, the equal-weight mixture of the N distributions) or values [B]
    (for N samples, their mean).
  """
  if next_actions.shape.rank == 2:
    return target_critic(next_observation, next_actions)
  num_samples = tf.shape(next_actions)[0]
  batch_size = tf.shape(next_actions)[1]
  tiled_obs = tf.tile(next_observation[None], [num_samples, 1, 1])
  flat_obs = tf.reshape(tiled_obs, [num_samples * batch_size, -1])
  flat_act = tf.reshape(next_actions, [num_samples * batch_size, -1])
  output = target_critic(flat_obs, flat_act)
  if isinstance(output, acme_distributions.DiscreteValuedDistribution):
    logits = tf.reshape(output.logits, [num_samples, batch_size, -1])
    # Mixture: p = mean_n softmax(logits_n); logits of the mixture = log p.
    mixture_logits = (tf.reduce_logsumexp(tf.nn.log_softmax(logits), axis=0) -
                      tf.math.log(tf.cast(num_samples, logits.dtype)))
    return acme_distributions.DiscreteValuedDistribution(
        values=output.values, logits=mixture_logits)
  return tf.reduce_mean(tf.reshape(output, [num_samples, batch_size]), 0)


def td_loss(q_tm1, reward: tf.Tensor, discount_t: tf.Tensor,
            q_t) -> tf.Tensor:
  """Per-transition loss d(Q(s, a), r + discount_t * Q'(s', a')), [B].

  Distributional outputs: cross-entropy to the target projected on the
  support (`acme.tf.losses.categorical`). Scalar outputs: half the squared TD
  error. The target never carries gradients.

  Args:
    q_tm1: online critic output at (s, a).
    reward: r, [B].
    discount_t: gamma times the data's discount, [B].
    q_t: target critic output at (s', a').

  Returns:
    The loss per transition, [B].
  """
  if isinstance(q_tm1, acme_distributions.DiscreteValuedDistribution):
    return acme_losses.categorical(q_tm1, reward, discount_t, q_t)
  target = tf.stop_gradient(reward + discount_t * q_t)
  return 0.5 * tf.square(q_tm1 - target)


def periodic_hard_copy(num_steps: tf.Variable, period: int,
                       pairs: Sequence[Tuple[snt.Module, snt.Module]]) -> None:
  """Copies every online module into its target when num_steps % period == 0.

  Args:
    num_steps: the update counter (read, not incremented).
    period: copy period in updates.
    pairs: (online, target) module pairs with identically built variables.
  """
  if not pairs:
    return
  source = networks.variables_of([online for online, _ in pairs])
  target = networks.variables_of([tgt for _, tgt in pairs])

  def hard_copy():
    with tf.control_dependencies([trfl.update_target_variables(target,
                                                               source)]):
      return tf.constant(True)

  # An explicit cond (not autograph) so callers may trace with autograph off.
  tf.cond(tf.math.equal(tf.math.floormod(num_steps, period), 0), hard_copy,
          lambda: tf.constant(False))


def create_optimizer_state(optimizer: snt.Optimizer,
                           variables: Sequence[tf.Variable]) -> None:
  """Creates a Sonnet optimiser's slots now, not inside the first graph.

  Slots created while tracing make `tf.function` trace twice (seconds for
  these graphs) and cannot be created inside a while_loop; creating them
  eagerly up front avoids both. No-op for optimisers without slots.
  """
  initialize = getattr(optimizer, '_initialize', None)
  if initialize is not None:
    initialize(variables)  # Sonnet 2 optimisers: creates m, v, etc. once.


class CriticUpdate(snt.Module):
  """Eq. 1: one optimiser step on the critic plus the periodic target copy.

  Attributes:
    critic_network: the online critic Q.
    target_critic_network: the target critic Q'.
    optimizer: the critic's optimiser.
    num_steps: updates taken so far (int64 variable, checkpointed).
  """

  def __init__(self,
               critic_network: networks.Critic,
               target_critic_network: networks.Critic,
               optimizer: Optional[snt.Optimizer] = None,
               learning_rate: float = 1e-4,
               discount: float = 0.99,
               target_update_period: int = DEFAULT_TARGET_UPDATE_PERIOD,
               clip_norm: Optional[float] = DEFAULT_CLIP_NORM,
               extra_target_pairs: Sequence[Tuple[snt.Module,
                                                  snt.Module]] = (),
               name: str = 'critic_update'):
    """Initializes the update.

    Args:
      critic_network: the online critic (variables already created).
      target_critic_network: a second critic built the same way.
      optimizer: optimiser for the critic; Adam(learning_rate) when None.
      learning_rate: used only when `optimizer` is None.
      discount: gamma; the data's per-transition discount multiplies it.
      target_update_period: hard target copy every this many updates.
      clip_norm: clip the critic gradient to this global norm (None: no clip).
      extra_target_pairs: other (online, target) modules copied on the same
        schedule, for example D4PG's (policy, target_policy).
      name: module name.
    """
    super().__init__(name=name)
    self.critic_network = critic_network
    self.target_critic_network = target_critic_network
    self.optimizer = optimizer or snt.optimizers.Adam(learning_rate)
    create_optimizer_state(self.optimizer, critic_network.trainable_variables)
    self.num_steps = tf.Variable(0, dtype=tf.int64, trainable=False,
                                 name='num_steps')
    self._discount = float(discount)
    self._target_update_period = int(target_update_period)
    self._clip_norm = clip_norm
    self._target_pairs = ((critic_network, target_critic_network),
                          *extra_target_pairs)

  def update_targets(self) -> None:
    """The hard copy online -> target when num_steps is a multiple of 100."""
    periodic_hard_copy(self.num_steps, self._target_update_period,
                       self._target_pairs)

  def loss(self, transitions: types.Transition,
           next_actions: tf.Tensor) -> Tuple[tf.Tensor, tf.Tensor]:
    """Mean critic loss over the batch and the mean Q(s, a), both scalars.

    Call it under a GradientTape to get the critic's gradient yourself.

    Args:
      transitions: batch with observation, action, reward, discount,
        next_observation.
      next_actions: a' for s', [B, A] or [N, B, A] (see `target_output`).
    """
    next_actions = tf.stop_gradient(next_actions)
    q_t = target_output(self.target_critic_network,
                        transitions.next_observation, next_actions)
    q_tm1 = self.critic_network(transitions.observation, transitions.action)
    discount_t = self._discount * tf.cast(transitions.discount, tf.float32)
    loss = td_loss(q_tm1, tf.cast(transitions.reward, tf.float32), discount_t,
                   q_t)
    return tf.reduce_mean(loss), tf.reduce_mean(networks.output_mean(q_tm1))

  def __call__(self, transitions: types.Transition,
               next_actions: tf.Tensor) -> Dict[str, tf.Tensor]:
    """Copies targets if due, takes one optimiser step, counts it.

    Args:
      transitions: batch with observation, action, reward, discount,
        next_observation.
      next_actions: a' for s', [B, A] or [N, B, A] (see `target_output`).

    Returns:
      {'critic_loss': scalar, 'q_mean': scalar} before the step.
    """
    self.update_targets()
    variables = self.critic_network.trainable_variables
    with tf.GradientTape() as tape:
      loss, q_mean = self.loss(transitions, next_actions)
    gradients = tape.gradient(loss, variables)
    if self._clip_norm is not None:
      gradients, _ = tf.clip_by_global_norm(gradients, self._clip_norm)
    self.optimizer.apply(gradients, variables)
    self.num_steps.assign_add(1)
    return {'critic_loss': loss, 'q_mean': q_mean}


def make_target(network: snt.Module) -> snt.Module:
  """A target copy of a built policy or critic: new variables, equal values."""
  target = copy.deepcopy(network)
  for dest, src in zip(target.variables, network.variables):
    dest.assign(src)
  return target
