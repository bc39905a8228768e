"""K critics in stacked weights, and the shared critic update applied to all K.

Vectorised FQE fits one critic per evaluated policy on the same sampled
batches. Instead of K small graphs it keeps the K critics' weights stacked on
a leading axis ([K, in, out]) and runs every layer as one batched matmul, so
the per-op overhead that dominates small networks is paid once, not K times.

- `StackedCritic.from_critics(critics)` stacks K built `networks.Critic`s
  (same architecture); `member(k)` copies member k back into a plain
  `networks.Critic`, the network a snapshot's `fqe_critic/` holds.
- Called on `[K * B, ...]` rows (member k owns rows k*B .. k*B+B-1) it returns
  the same output type as `networks.Critic`, so `critic.CriticUpdate`'s loss,
  target mixture and hard target copy apply unchanged.
- `StackedCriticUpdate` is `critic.CriticUpdate` with two changes needed when
  the rows belong to K independent critics: the loss is the sum of the K
  members' batch means (each member gets exactly its single-critic gradient)
  and gradients are clipped per member (a member's clipping never depends on
  another's gradients). With K = 1 it takes the same step as
  `critic.CriticUpdate` (tests/test_fqe_stacked.py checks this).
- `categorical_loss` is `acme.tf.losses.categorical` for a uniform support,
  computed in O(B * atoms) with cumulative sums instead of Acme's
  O(B * atoms^2) projection; the two agree to float precision (tested). On
  this CPU Acme's projection is most of a small critic's step and grows
  faster than linearly with the rows, which would cancel vectorisation.
"""

from typing import Dict, List, Sequence, Tuple

from acme import types
from acme.tf.networks import distributions as acme_distributions
import numpy as np
import sonnet as snt
import tensorflow as tf

from agents import critic as critic_lib
from agents import networks

_LAYER_NORM_EPS = 1e-5  # snt.LayerNorm's default, used by Acme's torso.


def project_categorical(reward: tf.Tensor, discount: tf.Tensor,
                        probs: tf.Tensor, values: tf.Tensor) -> tf.Tensor:
  """L2 projection of the atoms r + d * values (probabilities probs) on values.

  The same projection as Acme's `l2_project` (each atom's mass split between
  its two neighbouring support points in proportion to proximity, atoms
  outside the support clipped to its ends) for a uniform support and d >= 0,
  in O(B * atoms) instead of O(B * atoms^2). With d >= 0 the atom positions
  x_j = clip((r + d v_j - vmin) / delta) rise with j, so the atoms falling in
  support cell [c, c + 1) are a contiguous run j < e_c, counted in closed form;
  the cell sums of p and p * x are then differences of cumulative sums, and
  the cell [c, c + 1) gives p (c + 1 - x) to point c and p (x - c) to c + 1.

  Args:
    reward: r, [B].
    discount: d >= 0 (gamma times the data's discount), [B].
    probs: probabilities of the target atoms, [B, n].
    values: the uniform support (a linspace), [n].

  Returns:
    The projected probabilities [B, n].
  """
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
  # matrix (XLA's CPU cumsum is a quadratic reduce-window, 4x slower here).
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


def categorical_loss(q_tm1: acme_distributions.DiscreteValuedDistribution,
                     r_t: tf.Tensor, d_t: tf.Tensor,
                     q_t: acme_distributions.DiscreteValuedDistribution
                     ) -> tf.Tensor:
  """`acme.tf.losses.categorical` for a uniform support, in O(B * atoms)."""
  target = project_categorical(r_t, d_t, tf.nn.softmax(q_t.logits),
                               q_t.values)
  return tf.nn.softmax_cross_entropy_with_logits(
      logits=q_tm1.logits, labels=tf.stop_gradient(target))


def td_loss(q_tm1, reward: tf.Tensor, discount_t: tf.Tensor,
            q_t) -> tf.Tensor:
  """`critic.td_loss` with the O(B * atoms) projection, [B]."""
  if isinstance(q_tm1, acme_distributions.DiscreteValuedDistribution):
    return categorical_loss(q_tm1, reward, discount_t, q_t)
  return critic_lib.td_loss(q_tm1, reward, discount_t, q_t)


def _critic_layers(critic: networks.Critic):
  """The Linear and LayerNorm modules of a `networks.Critic`, in call order.

  Returns:
    (input Linear, [(Linear, Linear, LayerNorm) per residual block], head
    Linear) following Acme's `LayerNormAndResidualMLP` and the critic's head.
  """
  # pylint: disable=protected-access
  layers = critic._torso._module._layers
  first = layers[0]._layers[0]
  blocks = [(b._layer._layers[0], b._layer._layers[1], b._layer_norm)
            for b in layers[1:]]
  head = critic._head
  if critic.distributional:
    head = head._distributional_layer
  # pylint: enable=protected-access
  return first, blocks, head


def _critic_variables(critic: networks.Critic) -> List[tf.Variable]:
  """The critic's variables in a fixed order (the stacking order)."""
  first, blocks, head = _critic_layers(critic)
  out = [first.w, first.b]
  for linear_1, linear_2, norm in blocks:
    out += [linear_1.w, linear_1.b, linear_2.w, linear_2.b, norm.scale,
            norm.offset]
  return out + [head.w, head.b]


def _batched_linear(x: tf.Tensor, w: tf.Tensor, b: tf.Tensor) -> tf.Tensor:
  """x [K, B, i] times w [K, i, o] plus b [K, o], one batched dot."""
  return tf.einsum('kbi,kio->kbo', x, w) + b[:, None]


class StackedCritic(snt.Module):
  """K critics of one architecture, weights stacked on a leading K axis.

  Attributes:
    num_members: K.
    distributional: whether each member has the distributional head.
    support: the members' value support.
  """

  def __init__(self, hidden_size: int, num_blocks: int,
               support: networks.ValueSupport, distributional: bool,
               values: Sequence[tf.Tensor], name: str = 'stacked_critic'):
    """Builds the stacked variables from their initial values.

    Use `from_critics` rather than this constructor.

    Args:
      hidden_size: the members' width.
      num_blocks: the members' residual blocks.
      support: the members' value support.
      distributional: whether the members are distributional.
      values: initial values [K, ...] in `_critic_variables` order.
      name: module name.
    """
    super().__init__(name=name)
    self.hidden_size = hidden_size
    self.num_blocks = num_blocks
    self.support = support
    self.distributional = distributional
    self.num_members = int(values[0].shape[0])
    self._weights = [tf.Variable(v, name=f'w{i}')
                     for i, v in enumerate(values)]
    if distributional:
      self._values = tf.linspace(support.vmin, support.vmax,
                                 support.num_atoms)

  @classmethod
  def from_critics(cls, critics: Sequence[networks.Critic],
                   hidden_size: int, num_blocks: int) -> 'StackedCritic':
    """Stacks built critics (identical architectures) into one module."""
    per_member = [_critic_variables(c) for c in critics]
    values = [tf.stack(vs) for vs in zip(*per_member)]
    return cls(hidden_size, num_blocks, critics[0].support,
               critics[0].distributional, values)

  def _layers(self, weights):
    """Groups flat weights into (first, blocks, head) like `_critic_layers`."""
    first = weights[0:2]
    blocks = [weights[2 + 6 * i:8 + 6 * i] for i in range(self.num_blocks)]
    head = weights[2 + 6 * self.num_blocks:]
    return first, blocks, head

  def stacked_logits(self, inputs: tf.Tensor, weights=None) -> tf.Tensor:
    """The raw head output [K, B, out] for member inputs [K, B, obs + act]."""
    weights = self._weights if weights is None else weights
    (w0, b0), blocks, (wh, bh) = self._layers(weights)
    h = _batched_linear(inputs, w0, b0)
    for w1, b1, w2, b2, scale, offset in blocks:
      y = tf.nn.relu(_batched_linear(h, w1, b1))
      y = _batched_linear(y, w2, b2) + h
      mean, variance = tf.nn.moments(y, [-1], keepdims=True)
      h = tf.nn.batch_normalization(y, mean, variance, offset[:, None],
                                    scale[:, None], _LAYER_NORM_EPS)
    return _batched_linear(h, wh, bh)

  def __call__(self, observation: tf.Tensor, action: tf.Tensor):
    """Member k's output on rows k*B .. k*B+B-1 of [K * B, ...] inputs.

    Returns:
      A `DiscreteValuedDistribution` with logits [K * B, atoms] when
      distributional, else values [K * B], like `networks.Critic`.
    """
    inputs = tf.concat([observation, tf.cast(action, observation.dtype)], -1)
    inputs = tf.reshape(inputs, [self.num_members, -1, inputs.shape[-1]])
    output = self.stacked_logits(inputs)
    if self.distributional:
      logits = tf.reshape(output, [-1, self.support.num_atoms])
      return acme_distributions.DiscreteValuedDistribution(
          values=self._values, logits=logits)
    return tf.reshape(output, [-1])

  def member_mean(self, member: tf.Tensor, observation: tf.Tensor,
                  action: tf.Tensor) -> tf.Tensor:
    """Mean Q(s, a) [B] of one member (a scalar int tensor) on [B] rows."""
    weights = [tf.gather(w, member)[None] for w in self._weights]
    inputs = tf.concat([observation, tf.cast(action, observation.dtype)], -1)
    output = self.stacked_logits(inputs[None], weights)[0]
    if self.distributional:
      return tf.reduce_sum(tf.nn.softmax(output) * self._values, -1)
    return output[:, 0]

  def member(self, k: int) -> networks.Critic:
    """A plain `networks.Critic` holding a copy of member k's weights."""
    critic = networks.Critic(self.hidden_size, self.num_blocks, self.support,
                             self.distributional)
    input_size = int(self._weights[0].shape[1])
    critic(tf.zeros([1, input_size - 1]), tf.zeros([1, 1]))
    for dest, src in zip(_critic_variables(critic), self._weights):
      dest.assign(src[k])
    return critic


def make_stacked_critic(template: networks.Critic, num_members: int,
                        hidden_size: int, num_blocks: int) -> StackedCritic:
  """K members that all start from the template critic's weights."""
  return StackedCritic.from_critics([template] * num_members, hidden_size,
                                    num_blocks)


def _per_member_clip(gradients: Sequence[tf.Tensor],
                     clip_norm: float) -> List[tf.Tensor]:
  """`tf.clip_by_global_norm` applied to each member's slice separately."""
  squares = [tf.reduce_sum(tf.reshape(tf.square(g), [g.shape[0], -1]), 1)
             for g in gradients]
  norms = tf.sqrt(tf.add_n(squares))
  scale = clip_norm * tf.minimum(1.0 / norms, 1.0 / clip_norm)
  return [g * tf.reshape(scale, [-1] + [1] * (g.shape.rank - 1))
          for g in gradients]


class StackedCriticUpdate(critic_lib.CriticUpdate):
  """`critic.CriticUpdate` (Eq. 1) for the K members of a `StackedCritic`.

  Transitions hold K * B rows (member k's batch in rows k*B .. k*B+B-1);
  fetches are per member, [K].
  """

  def member_losses(self, transitions: types.Transition,
                    next_actions: tf.Tensor) -> Tuple[tf.Tensor, tf.Tensor]:
    """Each member's mean loss and mean Q(s, a) over its batch, [K] each."""
    num_members = self.critic_network.num_members
    next_actions = tf.stop_gradient(next_actions)
    q_t = critic_lib.target_output(self.target_critic_network,
                                   transitions.next_observation, next_actions)
    q_tm1 = self.critic_network(transitions.observation, transitions.action)
    discount_t = self._discount * tf.cast(transitions.discount, tf.float32)
    loss = td_loss(q_tm1, tf.cast(transitions.reward, tf.float32), discount_t,
                   q_t)
    q_mean = networks.output_mean(q_tm1)
    return (tf.reduce_mean(tf.reshape(loss, [num_members, -1]), 1),
            tf.reduce_mean(tf.reshape(q_mean, [num_members, -1]), 1))

  def __call__(self, transitions: types.Transition,
               next_actions: tf.Tensor) -> Dict[str, tf.Tensor]:
    """Copies targets if due, takes one optimiser step for every member.

    Returns:
      {'critic_loss': [K], 'q_mean': [K]} before the step.
    """
    self.update_targets()
    variables = self.critic_network.trainable_variables
    with tf.GradientTape() as tape:
      losses, q_mean = self.member_losses(transitions, next_actions)
      total = tf.reduce_sum(losses)
    gradients = tape.gradient(total, variables)
    if self._clip_norm is not None:
      gradients = _per_member_clip(gradients, self._clip_norm)
    self.optimizer.apply(gradients, variables)
    self.num_steps.assign_add(1)
    return {'critic_loss': losses, 'q_mean': q_mean}
