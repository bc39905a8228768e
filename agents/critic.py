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
`trfl.update_target_variables`, on calls 0, P, 2P, ... for period P: the
paper's 100, 10 in the CPU grid and FQE's CPU default), then takes one
optimiser step on the cross-entropy between Q(s, a) and the projected target
r + gamma * d * E_{a'} Q'(s', a') (`acme.tf.losses.categorical`'s loss, with
the projection computed in O(B * atoms), `project_categorical`), where d is
the data's discount (0 at true terminals, 1 otherwise). `next_actions` is
[B, A] (one action per next state: D4PG, FQE's pi_e) or [N, B, A] (N samples
from a stochastic pi: the target is then the mixture of the N distributions).
With a non-distributional critic (`networks.Critic(distributional=False)`,
Appendix C) the same call minimises the squared TD error instead.

The update holds all its state in variables (`num_steps`, the optimiser's
slots, created eagerly in the constructor), so it is checkpointable and
several updates can run in one graph, also one traced with autograph=False
inside a tf.while_loop (how `agents.compiled_learner` runs
`steps_per_call` updates per call).
"""

import copy
from typing import Dict, Optional, Sequence, Tuple

from acme import types
from acme.tf.networks import distributions as acme_distributions
import numpy as np
import sonnet as snt
import tensorflow as tf
import trfl

from agents import encoders
from agents import networks

DEFAULT_TARGET_UPDATE_PERIOD = 100
DEFAULT_CLIP_NORM = 40.0


def target_output(target_critic: networks.Critic, next_observation: tf.Tensor,
                  next_actions: tf.Tensor):
  """Q'(s', a') for one action per state, or the mixture over N samples.

  Args:
    target_critic: the target critic network.
    next_observation: s', [B, obs] (or a nest of [B, ...]).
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
  flat_act = tf.reshape(next_actions, [num_samples * batch_size, -1])
  if hasattr(target_critic, 'from_features'):
    # Encode the B states once (the images' convolutions are most of a
    # pixel critic), then evaluate the N actions on the repeated features.
    features = encoders.repeat(target_critic.encoder(next_observation),
                               num_samples)
    output = target_critic.from_features(features, flat_act)
  else:
    output = target_critic(encoders.repeat(next_observation, num_samples),
                           flat_act)
  if isinstance(output, acme_distributions.DiscreteValuedDistribution):
    logits = tf.reshape(output.logits, [num_samples, batch_size, -1])
    # Mixture: p = mean_n softmax(logits_n); logits of the mixture = log p.
    mixture_logits = (tf.reduce_logsumexp(tf.nn.log_softmax(logits), axis=0) -
                      tf.math.log(tf.cast(num_samples, logits.dtype)))
    return acme_distributions.DiscreteValuedDistribution(
        values=output.values, logits=mixture_logits)
  return tf.reduce_mean(tf.reshape(output, [num_samples, batch_size]), 0)


def project_categorical(reward: tf.Tensor, discount: tf.Tensor,
                        probs: tf.Tensor, values: tf.Tensor) -> tf.Tensor:
  """L2 projection of the atoms r + d * values (probabilities probs) on values.

  The projection of Acme's `l2_project` (each atom's mass split between its
  two neighbouring support points in proportion to proximity, atoms outside
  the support clipped to its ends) for a uniform support (`networks.Critic`'s
  is a linspace) and d >= 0, in O(B * atoms) instead of O(B * atoms^2): on
  this CPU Acme's projection is a large part of a small critic's step.
  With d >= 0 the atom positions x_j = clip((r + d v_j - vmin) / delta) rise
  with j, so the atoms falling in support cell [c, c + 1) are a contiguous run
  j < e_c, counted in closed form; the cell sums of p and p * x are then
  differences of cumulative sums, and the cell [c, c + 1) gives p (c + 1 - x)
  to point c and p (x - c) to c + 1.

  Args:
    reward: r, [B].
    discount: d >= 0 (gamma times the data's discount), [B].
    probs: probabilities of the target atoms, [B, n].
    values: the uniform support (a linspace), [n].

  Returns:
    The projected probabilities [B, n].
  """
  values = tf.reshape(values, [-1])
  n = values.shape[0]
  dtype = probs.dtype
  vmin, vmax = values[0], values[-1]
  delta = (vmax - vmin) / (n - 1)
  reward = tf.reshape(tf.cast(reward, dtype), [-1, 1])
  discount = tf.reshape(tf.cast(discount, dtype), [-1, 1])
  first = (reward + discount * vmin - vmin) / delta  # x_0 before clipping.
  atoms = tf.range(n, dtype=dtype)[None]
  position = tf.clip_by_value(first + discount * atoms, 0., n - 1.)
  # e_c = #{j : x_j < c} for the inner cell edges c = 1 .. n - 2.
  edges = tf.range(1, n - 1, dtype=dtype)[None]
  safe_discount = tf.where(discount > 0, discount, tf.ones_like(discount))
  below = tf.where(discount > 0,
                   tf.math.ceil((edges - first) / safe_discount),
                   tf.where(first < edges, float(n), 0.))
  below = tf.cast(tf.clip_by_value(below, 0., float(n)), tf.int32)
  batch_size = tf.shape(probs)[0]
  ends = tf.ones([batch_size, 1], tf.int32)
  below = tf.concat([0 * ends, below, n * ends], 1)  # [B, n] edges 0 .. n-1.
  # Cumulative sums over j < e, e = 0 .. n, as one matmul with a triangular
  # matrix (XLA's CPU cumsum is a quadratic reduce-window, slower here).
  upto = tf.constant(np.triu(np.ones([n, n + 1]), k=1), dtype)
  cumulative = tf.matmul(tf.concat([probs, probs * position], 0), upto)
  cum_p, cum_px = cumulative[:batch_size], cumulative[batch_size:]
  zero = tf.zeros([batch_size, 1], dtype)
  at_p = tf.gather(cum_p, below, batch_dims=1)
  at_px = tf.gather(cum_px, below, batch_dims=1)
  cell_p = at_p[:, 1:] - at_p[:, :-1]  # [B, n - 1], cells 0 .. n - 2.
  cell_px = at_px[:, 1:] - at_px[:, :-1]
  cell = tf.range(n - 1, dtype=dtype)[None]
  to_lower = (cell + 1.) * cell_p - cell_px
  to_upper = cell_px - cell * cell_p
  projected = (tf.concat([to_lower, zero], 1) +
               tf.concat([zero, to_upper], 1))
  return tf.maximum(projected, 0.)


def td_loss(q_tm1, reward: tf.Tensor, discount_t: tf.Tensor,
            q_t) -> tf.Tensor:
  """Per-transition loss d(Q(s, a), r + discount_t * Q'(s', a')), [B].

  Distributional outputs: cross-entropy to the target projected on the
  support (`acme.tf.losses.categorical`'s loss; `project_categorical`).
  Scalar outputs: half the squared TD error. The target never carries
  gradients.

  Args:
    q_tm1: online critic output at (s, a).
    reward: r, [B].
    discount_t: gamma times the data's discount, [B].
    q_t: target critic output at (s', a').

  Returns:
    The loss per transition, [B].
  """
  if isinstance(q_tm1, acme_distributions.DiscreteValuedDistribution):
    target = project_categorical(reward, discount_t,
                                 tf.nn.softmax(q_t.logits), q_t.values)
    return tf.nn.softmax_cross_entropy_with_logits(
        logits=q_tm1.logits, labels=tf.stop_gradient(target))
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


def clip_by_global_norm(gradients: Sequence[tf.Tensor],
                        clip_norm: Optional[float]) -> Sequence[tf.Tensor]:
  """Gradients scaled to global norm at most `clip_norm` (None: unchanged)."""
  if clip_norm is None:
    return gradients
  clipped, _ = tf.clip_by_global_norm(gradients, clip_norm)
  return clipped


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
    """The hard copy online -> target when num_steps is a multiple of the
    target update period."""
    periodic_hard_copy(self.num_steps, self._target_update_period,
                       self._target_pairs)

  def transition_losses(self, transitions: types.Transition,
                        next_actions: tf.Tensor) -> Tuple[tf.Tensor, tf.Tensor]:
    """The loss and Q(s, a) of every transition, [B] each (see `loss`)."""
    next_actions = tf.stop_gradient(next_actions)
    q_t = target_output(self.target_critic_network,
                        transitions.next_observation, next_actions)
    q_tm1 = self.critic_network(transitions.observation, transitions.action)
    discount_t = self._discount * tf.cast(transitions.discount, tf.float32)
    loss = td_loss(q_tm1, tf.cast(transitions.reward, tf.float32), discount_t,
                   q_t)
    return loss, networks.output_mean(q_tm1)

  def loss(self, transitions: types.Transition,
           next_actions: tf.Tensor) -> Tuple[tf.Tensor, tf.Tensor]:
    """Mean critic loss over the batch and the mean Q(s, a), both scalars.

    Call it under a GradientTape to get the critic's gradient yourself.

    Args:
      transitions: batch with observation, action, reward, discount,
        next_observation.
      next_actions: a' for s', [B, A] or [N, B, A] (see `target_output`).
    """
    loss, q_mean = self.transition_losses(transitions, next_actions)
    return tf.reduce_mean(loss), tf.reduce_mean(q_mean)

  def objective(self, transitions: types.Transition, next_actions: tf.Tensor
                ) -> Tuple[tf.Tensor, Dict[str, tf.Tensor]]:
    """(scalar to minimise, fetches); subclasses with several critics
    (agents.fqe.stacked) sum their members' losses here."""
    loss, q_mean = self.loss(transitions, next_actions)
    return loss, {'critic_loss': loss, 'q_mean': q_mean}

  def clip_gradients(self, gradients: Sequence[tf.Tensor]
                     ) -> Sequence[tf.Tensor]:
    """Global-norm clipping to `clip_norm` (no-op when it is None)."""
    return clip_by_global_norm(gradients, self._clip_norm)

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
      objective, fetches = self.objective(transitions, next_actions)
    gradients = self.clip_gradients(tape.gradient(objective, variables))
    self.optimizer.apply(gradients, variables)
    self.num_steps.assign_add(1)
    return fetches


def make_target(network: snt.Module) -> snt.Module:
  """A target copy of a built policy or critic: new variables, equal values."""
  target = copy.deepcopy(network)
  for dest, src in zip(target.variables, network.variables):
    dest.assign(src)
  return target
