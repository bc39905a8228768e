"""Worked example: a TD3+BC-style policy loss as a new registered algorithm.

Fujimoto and Gu (2021) regularise a deterministic policy gradient with
behaviour cloning:

  loss = -lambda * Q(s, pi(s)) + (pi(s) - a)^2,  lambda = alpha / mean|Q|.

The critic is the shared one (Eq. 1), trained by the base learner. Import
this module (or set OHS_ALGORITHMS=agents.examples.td3_bc) to register
'td3_bc'; docs/extending.md walks through it.
"""

import dataclasses
from typing import Dict

from acme import types
import tensorflow as tf

from agents import learning
from agents import networks
from agents import registry


@dataclasses.dataclass(frozen=True)
class TD3BCConfig(learning.LearnerConfig):
  """Attributes: alpha, the weight of the Q term relative to BC."""
  alpha: float = 2.5


class TD3BCLearner(learning.OfflineLearner):
  """Deterministic policy: -lambda * Q(s, pi(s)) + (pi(s) - a)^2."""

  _checkpoint_name = 'td3_bc_learner'

  def _policy_update(self, transitions: types.Transition
                     ) -> Dict[str, tf.Tensor]:
    with tf.GradientTape() as tape:
      action = self._policy_network(transitions.observation)
      q_value = self._critic_network.mean(transitions.observation, action)
      lmbda = tf.stop_gradient(
          self._config.alpha / (tf.reduce_mean(tf.abs(q_value)) + 1e-6))
      bc_loss = tf.reduce_mean(
          tf.reduce_sum(tf.square(action - transitions.action), -1))
      policy_loss = -lmbda * tf.reduce_mean(q_value) + bc_loss
    self._apply_policy_gradient(tape, policy_loss)
    return {'policy_loss': policy_loss, 'bc_loss': bc_loss}


def build_td3_bc(task_spec, hparams, iterator, discount, counter, logger,
                 checkpoint_dir):
  """The registry builder: networks from the task, config from hparams."""
  support = networks.value_support(task_spec.reward_range, discount)
  policy, critic_network = networks.make_task_networks(
      'deterministic', task_spec, int(hparams['hidden_size']),
      int(hparams['num_blocks']), support)
  config = TD3BCConfig(alpha=float(hparams['alpha']),
                       learning_rate=float(hparams['learning_rate']),
                       discount=float(discount),
                       steps_per_call=int(hparams['steps_per_call']),
                       jit_compile=registry.resolve_jit(
                           hparams['jit_compile'],
                           has_images=task_spec.has_images))
  return TD3BCLearner(policy, critic_network, iterator, config,
                      counter=counter, logger=logger,
                      checkpoint_dir=checkpoint_dir)


registry.register('td3_bc', build_td3_bc,
                  axes=dict(registry.COMMON_AXES, alpha=(1.0, 2.5)),
                  defaults={'alpha': 2.5}, replace=True)
