"""D4PG, offline: a deterministic policy climbing grad_a Q(s, pi(s))."""

import dataclasses
from typing import Dict, Optional

from acme import types
from acme.tf import losses as acme_losses
import tensorflow as tf

from agents import learning


@dataclasses.dataclass(frozen=True)
class D4PGConfig(learning.LearnerConfig):
  """D4PG settings.

  Attributes:
    dqda_clipping: clip the norm of dQ/da to this (None: no clipping), as
      Acme's D4PG learner does with 1.0.
  """
  dqda_clipping: Optional[float] = 1.0


class D4PGLearner(learning.OfflineLearner):
  """D4PG (Table 2): policy step grad_phi Q(s_t, pi_phi(s_t)) (DPG).

  The critic target uses the target policy's action at s'.
  """

  _checkpoint_name = 'd4pg_learner'

  def _policy_update(self, transitions: types.Transition
                     ) -> Dict[str, tf.Tensor]:
    config = self._config
    with tf.GradientTape(persistent=True) as tape:
      action = self._policy_network(transitions.observation)
      tape.watch(action)
      q_value = self._critic_network.mean(transitions.observation, action)
      policy_loss = tf.reduce_mean(acme_losses.dpg(
          q_value, action, tape=tape,
          dqda_clipping=config.dqda_clipping,
          clip_norm=config.dqda_clipping is not None))
    self._apply_policy_gradient(tape, policy_loss)
    return {'policy_loss': policy_loss, 'policy_q': tf.reduce_mean(q_value)}
