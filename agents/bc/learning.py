"""Behaviour cloning: maximise log pi(a|s); its critic trains alongside."""

import dataclasses
from typing import Dict

from acme import types
import tensorflow as tf

from agents import learning


@dataclasses.dataclass(frozen=True)
class BCConfig(learning.LearnerConfig):
  """BC has only the shared settings."""


class BCLearner(learning.OfflineLearner):
  """BC (Table 2): policy step -grad log pi(a_t|s_t) on dataset actions.

  The critic is trained by the shared update on the BC policy's actions and
  never touches the policy.
  """

  _checkpoint_name = 'bc_learner'

  def _policy_update(self, transitions: types.Transition
                     ) -> Dict[str, tf.Tensor]:
    with tf.GradientTape() as tape:
      log_prob = self._policy_network(transitions.observation).log_prob(
          transitions.action)
      policy_loss = -tf.reduce_mean(log_prob)
    self._apply_policy_gradient(tape, policy_loss)
    return {'policy_loss': policy_loss}
