"""An ensemble of autoregressive dynamics models in stacked weights.

Each member predicts, from a state s and action a, the D = O + 1 numbers
y = (s' - s, r), normalised, one dimension at a time: y_d is a Gaussian whose
mean and log standard deviation a small head computes from the trunk's
features of (s, a) and from y_1 .. y_{d-1} (Zhang, Paine et al., ICLR 2021).
Training feeds the true y to every head at once (one pass); sampling runs the
D heads in order. A terminal probability comes from the trunk too, used only
when the data has terminal transitions (dm_control's tasks end by time limit
alone, so there the model never ends an episode).

Every weight has a leading member axis [E, ...], so the E members train and
roll out in one graph, as FQE stacks its critics (agents/fqe/stacked.py).
"""

import dataclasses
from typing import List, Tuple

import numpy as np
import tensorflow as tf

# Soft bounds of each dimension's log standard deviation (normalised units).
_MIN_LOG_STD = -6.0
_MAX_LOG_STD = 1.0
_LOG_2PI = float(np.log(2 * np.pi))


@dataclasses.dataclass(frozen=True)
class Normaliser:
  """The data's scales, fixed from the training episodes.

  Attributes (float32 numpy):
    observation_mean, observation_std: [O] of the states.
    target_mean, target_std: [D] of y = (s' - s, r).
    observation_low, observation_high: [O] the states' range, widened.
    reward_low, reward_high: the rewards' range, widened.
  """
  observation_mean: np.ndarray
  observation_std: np.ndarray
  target_mean: np.ndarray
  target_std: np.ndarray
  observation_low: np.ndarray
  observation_high: np.ndarray
  reward_low: float
  reward_high: float

  @classmethod
  def of(cls, observation: np.ndarray, next_observation: np.ndarray,
         reward: np.ndarray, margin: float) -> 'Normaliser':
    observation = np.asarray(observation, np.float64)
    target = targets(observation, next_observation, reward)
    states = np.concatenate([observation, next_observation])
    low, high = states.min(0), states.max(0)
    span = high - low
    r_low, r_high = float(np.min(reward)), float(np.max(reward))
    r_span = r_high - r_low
    std = lambda x: np.maximum(x.std(0), 1e-3).astype(np.float32)
    return cls(
        observation_mean=observation.mean(0).astype(np.float32),
        observation_std=std(observation),
        target_mean=target.mean(0).astype(np.float32),
        target_std=std(target),
        observation_low=(low - margin * span).astype(np.float32),
        observation_high=(high + margin * span).astype(np.float32),
        reward_low=r_low - margin * r_span,
        reward_high=r_high + margin * r_span)


def targets(observation, next_observation, reward) -> np.ndarray:
  """[N, O + 1] y = (s' - s, r) of each transition."""
  observation = np.asarray(observation, np.float64)
  delta = np.asarray(next_observation, np.float64) - observation
  return np.concatenate([delta, np.asarray(reward, np.float64)[:, None]], 1)


def _glorot(seed: Tuple[int, int], shape, fan_in: int, fan_out: int):
  limit = np.sqrt(6.0 / (fan_in + fan_out))
  return tf.random.stateless_uniform(shape, seed, -limit, limit)


class AutoregressiveEnsemble(tf.Module):
  """E autoregressive models of (s' - s, r) and termination given (s, a)."""

  def __init__(self, observation_size: int, action_size: int,
               num_members: int, trunk_sizes, head_size: int, seed: int,
               normaliser: Normaliser, has_terminals: bool):
    super().__init__(name='autoregressive_ensemble')
    self.observation_size = int(observation_size)
    self.action_size = int(action_size)
    self.num_members = int(num_members)
    self.num_targets = self.observation_size + 1
    self.has_terminals = bool(has_terminals)
    e, d, k = self.num_members, self.num_targets, int(head_size)
    self.head_size = k
    counter = [0]

    def weight(shape, fan_in, fan_out, name):
      counter[0] += 1
      # Member m's weights from its own stream: (seed, layer) then member.
      value = tf.stack([_glorot((seed * 1000 + m, counter[0]), shape, fan_in,
                                fan_out) for m in range(e)])
      return tf.Variable(value, name=name)

    def zeros(shape, name):
      return tf.Variable(tf.zeros([e] + list(shape)), name=name)

    self._trunk = []
    width = self.observation_size + self.action_size
    for i, size in enumerate(trunk_sizes):
      self._trunk.append((weight([width, size], width, size, f'trunk_w{i}'),
                          zeros([1, size], f'trunk_b{i}')))
      width = size
    self._head_w = weight([width, d * k], width, k, 'head_w')
    self._head_b = zeros([1, d * k], 'head_b')
    # y_j's weight into head d, used only for j < d (the autoregressive mask).
    self._head_y = weight([d, d * k], d, k, 'head_y')
    self._mask = tf.constant(np.repeat(np.triu(np.ones([d, d], np.float32), 1),
                                       k, axis=1))
    self._out_w = weight([d, k, 2], k, 2, 'out_w')
    self._out_b = zeros([d, 2], 'out_b')
    self._terminal_w = weight([width, 1], width, 1, 'terminal_w')
    self._terminal_b = zeros([1, 1], 'terminal_b')

    def constant(x, name):
      return tf.Variable(np.asarray(x, np.float32), trainable=False, name=name)
    self.observation_mean = constant(normaliser.observation_mean, 'obs_mean')
    self.observation_std = constant(normaliser.observation_std, 'obs_std')
    self.target_mean = constant(normaliser.target_mean, 'target_mean')
    self.target_std = constant(normaliser.target_std, 'target_std')
    self.observation_low = constant(normaliser.observation_low, 'obs_low')
    self.observation_high = constant(normaliser.observation_high, 'obs_high')
    self.reward_low = constant(normaliser.reward_low, 'reward_low')
    self.reward_high = constant(normaliser.reward_high, 'reward_high')

  @property
  def weights(self) -> List[tf.Variable]:
    """The trainable weights, each [E, ...]."""
    out = [v for pair in self._trunk for v in pair]
    out += [self._head_w, self._head_b, self._head_y, self._out_w, self._out_b]
    if self.has_terminals:
      out += [self._terminal_w, self._terminal_b]
    return out

  def features(self, observation: tf.Tensor, action: tf.Tensor) -> tf.Tensor:
    """Trunk features [E, B, H] of states [E, B, O] and actions [E, B, A]."""
    x = tf.concat([(observation - self.observation_mean) /
                   self.observation_std, action], -1)
    for w, b in self._trunk:
      x = tf.nn.relu(tf.matmul(x, w) + b)
    return x

  def _head_inputs(self, features: tf.Tensor) -> tf.Tensor:
    """Every head's pre-activation from the features alone, [E, B, D * k]."""
    return tf.matmul(features, self._head_w) + self._head_b

  def _head_output(self, hidden: tf.Tensor, d) -> Tuple[tf.Tensor, tf.Tensor]:
    """(mean, log_std) of dimension d from its head's hidden units [E, B, k]."""
    out = tf.matmul(hidden, self._out_w[:, d]) + self._out_b[:, d][:, None]
    return out[..., 0], _bounded_log_std(out[..., 1])

  def log_prob(self, observation: tf.Tensor, action: tf.Tensor,
               target: tf.Tensor) -> tf.Tensor:
    """log p(y | s, a) [E, B] of normalised targets y [E, B, D], every head
    fed the true earlier dimensions (teacher forcing)."""
    e, b = tf.shape(target)[0], tf.shape(target)[1]
    d, k = self.num_targets, self.head_size
    pre = self._head_inputs(self.features(observation, action))
    pre += tf.matmul(target, self._head_y * self._mask)
    hidden = tf.nn.relu(tf.reshape(pre, [e, b, d, k]))
    out = tf.einsum('ebdk,edkc->ebdc', hidden, self._out_w) + self._out_b[
        :, None]
    mean, log_std = out[..., 0], _bounded_log_std(out[..., 1])
    z = (target - mean) * tf.exp(-log_std)
    return tf.reduce_sum(-0.5 * tf.square(z) - log_std - 0.5 * _LOG_2PI, -1)

  def terminal_logit(self, features: tf.Tensor) -> tf.Tensor:
    """[E, B] the logit of the transition being terminal."""
    return (tf.matmul(features, self._terminal_w) + self._terminal_b)[..., 0]

  def normalised_targets(self, observation, next_observation, reward):
    """y of transitions, normalised as the heads predict it ([..., D])."""
    y = tf.concat([next_observation - observation, reward[..., None]], -1)
    return (y - self.target_mean) / self.target_std

  def step(self, observation: tf.Tensor, action: tf.Tensor,
           noise: tf.Tensor) -> Tuple[tf.Tensor, tf.Tensor, tf.Tensor]:
    """One sampled transition of every member.

    Args:
      observation: [E, B, O].
      action: [E, B, A].
      noise: [E, B, D] standard normal draws, one per predicted dimension.

    Returns:
      (next observation [E, B, O] within the data's widened range, reward
      [E, B] likewise, continuation probability [E, B]: 1 without terminals
      in the data).
    """
    features = self.features(observation, action)
    pre = self._head_inputs(features)
    k = self.head_size
    ys = []
    for d in range(self.num_targets):  # each head sees the ones before it
      pre_d = pre[..., d * k:(d + 1) * k]
      if ys:
        pre_d += tf.matmul(tf.stack(ys, -1),
                           self._head_y[:, :d, d * k:(d + 1) * k])
      mean, log_std = self._head_output(tf.nn.relu(pre_d), d)
      ys.append(mean + tf.exp(log_std) * noise[..., d])
    y = tf.stack(ys, -1) * self.target_std + self.target_mean
    next_observation = tf.clip_by_value(
        observation + y[..., :-1], self.observation_low, self.observation_high)
    reward = tf.clip_by_value(y[..., -1], self.reward_low, self.reward_high)
    if self.has_terminals:
      continues = tf.sigmoid(-self.terminal_logit(features))
    else:
      continues = tf.ones_like(reward)
    return next_observation, reward, continues


def _bounded_log_std(raw: tf.Tensor) -> tf.Tensor:
  """raw squashed smoothly into [_MIN_LOG_STD, _MAX_LOG_STD]."""
  x = _MAX_LOG_STD - tf.nn.softplus(_MAX_LOG_STD - raw)
  return _MIN_LOG_STD + tf.nn.softplus(x - _MIN_LOG_STD)
