"""Critic Regularized Regression: log pi(a|s) weighted by f(advantage)."""

import dataclasses
from typing import Dict

from acme import types
import tensorflow as tf

from agents import encoders
from agents import learning
from agents import networks

CRR_MODES = ('exp', 'binary')


@dataclasses.dataclass(frozen=True)
class CRRConfig(learning.LearnerConfig):
  """CRR settings (Wang et al., 2020).

  Attributes:
    beta: temperature of the exp weight min(exp(A / beta), ratio_upper_bound).
    crr_mode: 'exp' or 'binary' (weight 1[A > 0]).
    num_advantage_samples: actions sampled from pi(s) to estimate V(s) in
      A(s, a) = Q(s, a) - mean_j Q(s, a_j).
    ratio_upper_bound: cap of the exp weight.
  """
  beta: float = 1.0
  crr_mode: str = 'exp'
  num_advantage_samples: int = 4
  ratio_upper_bound: float = 20.0

  def __post_init__(self):
    if self.crr_mode not in CRR_MODES:
      raise ValueError(f'Unknown crr_mode {self.crr_mode!r}; use one of '
                       f'{", ".join(CRR_MODES)}.')
    if self.beta <= 0:
      raise ValueError(f'CRR beta must be positive, got {self.beta}.')


def crr_weight(advantage: tf.Tensor, mode: str, beta: float,
               ratio_upper_bound: float) -> tf.Tensor:
  """The CRR weight f(A): min(exp(A / beta), bound) or 1[A > 0]."""
  if mode == 'exp':
    return tf.minimum(tf.exp(advantage / beta), ratio_upper_bound)
  if mode == 'binary':
    return tf.cast(advantage > 0, advantage.dtype)
  raise ValueError(f'Unknown crr_mode {mode!r}; use one of '
                   f'{", ".join(CRR_MODES)}.')


class CRRLearner(learning.OfflineLearner):
  """CRR (Table 2): policy step -grad log pi(a_t|s_t) * f(A(s_t, a_t))."""

  _checkpoint_name = 'crr_learner'

  def advantage(self, observation: tf.Tensor, action: tf.Tensor) -> tf.Tensor:
    """A(s, a) = Q(s, a) - mean over a_j ~ pi(s) of Q(s, a_j), [B]."""
    num_samples = self._config.num_advantage_samples
    sampled = self._policy_network.sample(observation, num_samples,
                                          seed=self.sample_seed(1))
    batch_size = encoders.batch_size(observation)
    critic = self._critic_network
    # The states are encoded once, for Q(s, a) and the N sampled actions.
    features = critic.encoder(observation)
    tiled = encoders.repeat(features, num_samples)
    flat_actions = tf.reshape(sampled, [num_samples * batch_size, -1])
    value = tf.reduce_mean(
        tf.reshape(networks.output_mean(critic.from_features(tiled,
                                                             flat_actions)),
                   [num_samples, batch_size]), 0)
    return networks.output_mean(critic.from_features(features, action)) - value

  def _policy_update(self, transitions: types.Transition
                     ) -> Dict[str, tf.Tensor]:
    config = self._config
    advantage = tf.stop_gradient(
        self.advantage(transitions.observation, transitions.action))
    weight = crr_weight(advantage, config.crr_mode, config.beta,
                        config.ratio_upper_bound)
    with tf.GradientTape() as tape:
      log_prob = self._policy_network(transitions.observation).log_prob(
          transitions.action)
      policy_loss = -tf.reduce_mean(weight * log_prob)
    self._apply_policy_gradient(tape, policy_loss)
    return {'policy_loss': policy_loss, 'crr_weight': tf.reduce_mean(weight)}
