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
- The loss is `critic.td_loss`, whose O(B * atoms) projection
  (`critic.project_categorical`) keeps the cost linear in the K * B rows.
- Pixel critics (`encoders.ImageEncoder`) keep one image encoder per member:
  `StackedImageEncoder` holds the K members' `ConvTorso` weights stacked
  ([K, 3, 3, in, out] ...) and applies member k's with the same function
  (`encoders.conv_torso`) to member k's rows, inside the same graph and
  gradient as the stacked torso and head. A stateless encoder
  (`FlatEncoder`) is shared as before.
"""

import copy
from typing import Dict, List, Sequence, Tuple

from acme import types
from acme.tf.networks import distributions as acme_distributions
import sonnet as snt
import tensorflow as tf

from agents import critic as critic_lib
from agents import encoders
from agents import networks
from offline import observations

_LAYER_NORM_EPS = 1e-5  # snt.LayerNorm's default, used by Acme's torso.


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


class StackedImageEncoder(snt.Module):
  """K members' `encoders.ImageEncoder`s, weights stacked on a leading K axis.

  Member k applies `encoders.conv_torso` with slice k of every stacked
  weight, so its features are exactly those of the plain encoder it was
  stacked from.
  """

  def __init__(self, image_encoders: Sequence[encoders.ImageEncoder],
               name: str = 'stacked_image_encoder'):
    super().__init__(name=name)
    first = image_encoders[0]
    self.image_keys = first.image_keys
    self.has_state = first.has_state
    self.num_members = len(image_encoders)
    self.image_shapes = {k: t.image_shape
                         for k, t in zip(first.image_keys, first.torsos)}
    self.channels = tuple(int(w.shape[-1]) for w in
                          first.torsos[0].weights_list()[
                              0:2 * first.torsos[0].num_convs:2])
    self.feature_size = first.torsos[0].feature_size
    self._num_convs = [t.num_convs for t in first.torsos]
    with self.name_scope:
      self._weights = [
          [tf.Variable(tf.stack([e.torsos[i].weights_list()[j]
                                 for e in image_encoders]),
                       name=f'{key.replace("/", "_")}_{j}')
           for j in range(len(first.torsos[i].weights_list()))]
          for i, key in enumerate(self.image_keys)]

  def member_weights(self, member) -> List[List[tf.Tensor]]:
    """Member `member`'s torso weights (an int or a scalar int tensor)."""
    return [[tf.gather(w, member) for w in torso] for torso in self._weights]

  def encode(self, observation, weights) -> tf.Tensor:
    """[B, D] features of observations [B, ...] with one member's weights."""
    parts = [encoders.conv_torso(w, encoders.check_image(observation[k], k),
                                 n)
             for k, w, n in zip(self.image_keys, weights, self._num_convs)]
    if self.has_state:
      state = tf.cast(observation[observations.STATE_KEY], tf.float32)
      parts.append(tf.reshape(state, [tf.shape(state)[0], -1]))
    return parts[0] if len(parts) == 1 else tf.concat(parts, -1)

  def members(self, observation) -> tf.Tensor:
    """[K, B, D]: member k's features of rows k*B .. k*B+B-1 of [K * B]."""
    def split(x):
      x = tf.convert_to_tensor(x)
      return tf.reshape(x, tf.concat([[self.num_members, -1],
                                      tf.shape(x)[1:]], 0))
    split_obs = {k: split(v) for k, v in observation.items()}
    return tf.stack([
        self.encode({k: v[m] for k, v in split_obs.items()},
                    [[w[m] for w in torso] for torso in self._weights])
        for m in range(self.num_members)])

  def shared(self, observation) -> tf.Tensor:
    """[K, B, D]: every member's features of the same observations [B]."""
    return tf.stack([
        self.encode(observation, [[w[m] for w in torso]
                                  for torso in self._weights])
        for m in range(self.num_members)])

  def member_encoder(self, member: int) -> encoders.ImageEncoder:
    """A plain `ImageEncoder` holding a copy of member `member`'s weights."""
    encoder = encoders.ImageEncoder(self.image_shapes, self.has_state,
                                    self.channels, self.feature_size)
    for torso, stacked_weights in zip(encoder.torsos, self._weights):
      for dest, src in zip(torso.weights_list(), stacked_weights):
        dest.assign(src[member])
    return encoder


class StackedCritic(snt.Module):
  """K critics of one architecture, weights stacked on a leading K axis.

  Attributes:
    num_members: K.
    distributional: whether each member has the distributional head.
    support: the members' value support.
    encoder: the members' observation encoder (one, without variables).
  """

  def __init__(self, hidden_size: int, num_blocks: int,
               support: networks.ValueSupport, distributional: bool,
               values: Sequence[tf.Tensor],
               encoder: encoders.ObservationEncoder,
               name: str = 'stacked_critic'):
    """Builds the stacked variables from their initial values.

    Use `from_critics` rather than this constructor.

    Args:
      hidden_size: the members' width.
      num_blocks: the members' residual blocks.
      support: the members' value support.
      distributional: whether the members are distributional.
      values: initial values [K, ...] in `_critic_variables` order.
      encoder: the members' observation encoder; it must have no variables
        (only the torso and head are stacked).
      name: module name.
    """
    super().__init__(name=name)
    self.image_encoder = None
    if isinstance(encoder, StackedImageEncoder):
      self.image_encoder = encoder  # One image encoder per member.
      encoder = encoders.FlatEncoder()  # Unused for images.
    elif encoder.variables:
      raise ValueError(
          f'StackedCritic stacks the torso and head (and image encoders); '
          f'the observation encoder {encoder.name!r} has variables.')
    self.encoder = encoder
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
    if isinstance(critics[0].encoder, encoders.ImageEncoder):
      encoder = StackedImageEncoder([c.encoder for c in critics])
    else:
      encoder = copy.deepcopy(critics[0].encoder)
    stack = cls(hidden_size, num_blocks, critics[0].support,
                critics[0].distributional, values, encoder)
    stack.observation_spec = getattr(critics[0], 'observation_spec', None)
    return stack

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
    if self.image_encoder is not None:
      features = self.image_encoder.members(observation)  # [K, B, D]
      action = tf.cast(action, tf.float32)
      inputs = tf.concat([features, tf.reshape(
          action, [self.num_members, -1, action.shape[-1]])], -1)
    else:
      inputs = networks.critic_inputs(self.encoder, observation, action)
      inputs = tf.reshape(inputs, [self.num_members, -1, inputs.shape[-1]])
    output = self.stacked_logits(inputs)
    if self.distributional:
      logits = tf.reshape(output, [-1, self.support.num_atoms])
      return acme_distributions.DiscreteValuedDistribution(
          values=self._values, logits=logits)
    return tf.reshape(output, [-1])

  def stacked_mean(self, inputs: tf.Tensor, weights=None) -> tf.Tensor:
    """Mean Q [K, B] for member inputs [K, B, obs + act]."""
    output = self.stacked_logits(inputs, weights)
    if self.distributional:
      return tf.reduce_sum(tf.nn.softmax(output) * self._values, -1)
    return output[..., 0]

  def members_mean(self, observation: tf.Tensor,
                   actions: tf.Tensor) -> tf.Tensor:
    """Mean Q_k(s, a_k) [K, B] for states [B, ...] and actions [K, B, A]."""
    if self.image_encoder is not None:
      tiled = self.image_encoder.shared(observation)
    else:
      encoded = self.encoder(observation)
      tiled = tf.tile(encoded[None], [self.num_members, 1, 1])
    return self.stacked_mean(
        tf.concat([tiled, tf.cast(actions, tf.float32)], -1))

  def member_mean(self, member: tf.Tensor, observation: tf.Tensor,
                  action: tf.Tensor) -> tf.Tensor:
    """Mean Q(s, a) [B] of one member (a scalar int tensor) on [B] rows."""
    weights = [tf.gather(w, member)[None] for w in self._weights]
    if self.image_encoder is not None:
      inputs = tf.concat([
          self.image_encoder.encode(
              observation, self.image_encoder.member_weights(member)),
          tf.cast(action, tf.float32)], -1)
    else:
      inputs = networks.critic_inputs(self.encoder, observation, action)
    return self.stacked_mean(inputs[None], weights)[0]

  def member(self, k: int) -> networks.Critic:
    """A plain `networks.Critic` holding a copy of member k's weights."""
    if self.image_encoder is not None:
      critic = networks.Critic(self.hidden_size, self.num_blocks,
                               self.support, self.distributional,
                               encoder=self.image_encoder.member_encoder(k))
      action_size = int(self._weights[0].shape[1]) - (
          critic.encoder(encoders.example_observation(
              self.observation_spec)).shape[-1])
      networks.create_variables(None, critic, self.observation_spec,
                                action_size)
    else:
      critic = networks.Critic(self.hidden_size, self.num_blocks,
                               self.support, self.distributional,
                               encoder=copy.deepcopy(self.encoder))
      # Builds the variables from one input row of the stacked input width
      # (the encoder keeps flat observations as they are).
      input_size = int(self._weights[0].shape[1])
      critic(tf.zeros([1, input_size - 1]), tf.zeros([1, 1]))
    for dest, src in zip(_critic_variables(critic), self._weights):
      dest.assign(src[k])
    return critic


def make_stacked_critic(templates: Sequence[networks.Critic],
                        num_members: int, hidden_size: int,
                        num_blocks: int) -> StackedCritic:
  """K members, member k starting from templates[k % R]'s weights.

  R templates (one per bootstrap replicate) for K = P * R members: member
  p * R + r, replicate r of policy p, starts from template r.
  """
  templates = list(templates)
  return StackedCritic.from_critics(
      [templates[k % len(templates)] for k in range(num_members)],
      hidden_size, num_blocks)


def member_weights(transitions: types.Transition):
  """The per-row loss weights [K * B] in `transitions.extras`, or None."""
  extras = transitions.extras
  return extras.get('weight') if isinstance(extras, dict) else None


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

  def objective(self, transitions: types.Transition, next_actions: tf.Tensor
                ) -> Tuple[tf.Tensor, Dict[str, tf.Tensor]]:
    """The sum of the members' mean losses; fetches per member, [K].

    Each member's gradient is then exactly its single-critic gradient.
    """
    num_members = self.critic_network.num_members
    loss, q_mean = self.transition_losses(transitions, next_actions)
    weights = member_weights(transitions)
    if weights is not None:  # bootstrap replicates (agents.fqe.bootstrap)
      loss = loss * weights
    losses = tf.reduce_mean(tf.reshape(loss, [num_members, -1]), 1)
    q_means = tf.reduce_mean(tf.reshape(q_mean, [num_members, -1]), 1)
    return tf.reduce_sum(losses), {'critic_loss': losses, 'q_mean': q_means}

  def clip_gradients(self, gradients: Sequence[tf.Tensor]
                     ) -> Sequence[tf.Tensor]:
    """Per-member global-norm clipping (no member depends on another)."""
    if self._clip_norm is None:
      return gradients
    return _per_member_clip(gradients, self._clip_norm)
