"""The offline learner all algorithms share: critic update, targets, policy step.

An algorithm is a subclass that writes one `_policy_update(transitions)`,
its policy loss under a tape ending in `_apply_policy_gradient(tape, loss)`;
everything else lives here once:

- the critic is trained by `critic.CriticUpdate` (Eq. 1), with a target policy
  and target critic copied every `target_update_period` updates;
- `step()` (`compiled_learner.CompiledLearner`, the shape FQE's learner
  shares) pulls `steps_per_call` batches, runs that many updates inside ONE
  `tf.function` (XLA-compiled when `jit_compile`), counts them with the Acme
  counter, logs the mean fetches through the Acme logger and checkpoints with
  `acme.tf.savers.Checkpointer` in the cell's own directory;
- the policy step: `_apply_policy_gradient` clips the policy gradient to
  `clip_norm` and applies it with the policy's Adam;
- `get_variables(['policy', 'critic'])` makes it an `acme.VariableSource`.

See agents/bc/learning.py for the smallest complete algorithm.
"""

import dataclasses
from typing import Dict, Iterator, List, Optional

from acme import types
from acme.tf import savers as tf2_savers
from acme.tf import utils as tf2_utils
from acme.utils import counting
from acme.utils import loggers
import numpy as np
import sonnet as snt
import tensorflow as tf

from agents import compiled_learner
from agents import critic
from agents import networks


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
  """Settings every learner shares.

  Attributes:
    learning_rate: Adam learning rate of the policy and the critic.
    discount: gamma (the data's per-transition discount multiplies it).
    target_update_period: hard target copy every this many updates.
    clip_norm: global-norm gradient clipping (None: none).
    steps_per_call: updates run inside one tf.function call by `step()`.
    jit_compile: compile the updates with XLA.
    num_td_samples: actions sampled from a stochastic target policy for the
      expectation E_{a'~pi(s')} Q'(s', a') of the critic target.
    checkpoint_minutes: `step()` checkpoints at most this often (train_cell
      also forces a checkpoint at every snapshot).
  """
  learning_rate: float = 1e-4
  discount: float = 0.99
  target_update_period: int = critic.DEFAULT_TARGET_UPDATE_PERIOD
  clip_norm: Optional[float] = critic.DEFAULT_CLIP_NORM
  steps_per_call: int = 50
  jit_compile: bool = True
  num_td_samples: int = 1
  checkpoint_minutes: float = 5.0


class OfflineLearner(compiled_learner.CompiledLearner):
  """Base learner: subclasses define `_policy_update(transitions)`."""

  # Name of the subdirectory of the cell's checkpoints; subclasses override.
  _checkpoint_name = 'learner'

  def __init__(self,
               policy_network: snt.Module,
               critic_network: networks.Critic,
               iterator: Iterator[types.Transition],
               config: LearnerConfig,
               counter: Optional[counting.Counter] = None,
               logger: Optional[loggers.Logger] = None,
               checkpoint_dir: Optional[str] = None):
    """Initializes the learner.

    Args:
      policy_network: the policy, variables created (see
        `networks.create_variables`).
      critic_network: the critic, variables created.
      iterator: yields `Transition` batches (or Reverb samples of them).
      config: the algorithm's config dataclass (a `LearnerConfig`).
      counter: counts learner steps ('steps'); a fresh one if None.
      logger: Acme logger for the fetches; a no-op logger if None.
      checkpoint_dir: the cell's directory; checkpoints go to
        checkpoint_dir/checkpoints/<name> and are restored from there. None
        disables checkpointing.
    """
    super().__init__(iterator, config.steps_per_call, config.jit_compile,
                     counter=counter, logger=logger)
    self._config = config
    self._policy_network = policy_network
    self._critic_network = critic_network
    self._target_policy_network = critic.make_target(policy_network)
    self._target_critic_network = critic.make_target(critic_network)
    self._policy_optimizer = snt.optimizers.Adam(config.learning_rate)
    critic.create_optimizer_state(self._policy_optimizer,
                                  policy_network.trainable_variables)
    self._critic_update = critic.CriticUpdate(
        critic_network, self._target_critic_network,
        optimizer=snt.optimizers.Adam(config.learning_rate),
        discount=config.discount,
        target_update_period=config.target_update_period,
        clip_norm=config.clip_norm,
        extra_target_pairs=[(policy_network, self._target_policy_network)])

    # The seed of every sampled action: (this draw, the update number), so
    # the samples depend on the cell's seed (train_cell sets TF's) and the
    # step only, and a cell resumed from a checkpoint continues them.
    self._sampling_seed = int(tf.random.uniform(
        (), maxval=2**31 - 1, dtype=tf.int32))

    if checkpoint_dir is not None:
      self._checkpointer = tf2_savers.Checkpointer(
          objects_to_save=self.checkpoint_objects(),
          directory=checkpoint_dir,
          subdirectory=self._checkpoint_name,
          time_delta_minutes=config.checkpoint_minutes,
          add_uid=False)

  # --- What a subclass writes. -------------------------------------------

  def _policy_update(self, transitions: types.Transition
                     ) -> Dict[str, tf.Tensor]:
    """One policy step on a batch; returns scalar fetches (e.g. policy_loss).

    Compute the loss under a `tf.GradientTape` and finish with
    `self._apply_policy_gradient(tape, policy_loss)`.
    """
    raise NotImplementedError

  def _apply_policy_gradient(self, tape: tf.GradientTape,
                             policy_loss: tf.Tensor) -> None:
    """One optimiser step on the policy down the gradient of `policy_loss`.

    The gradient is clipped to global norm `config.clip_norm` (None: not
    clipped) and applied by the policy's Adam.

    Args:
      tape: the tape that recorded `policy_loss` (it may be persistent).
      policy_loss: the scalar the policy minimises.
    """
    variables = self._policy_network.trainable_variables
    gradients = critic.clip_by_global_norm(
        tape.gradient(policy_loss, variables), self._config.clip_norm)
    self._policy_optimizer.apply(gradients, variables)

  # --- Shared machinery. --------------------------------------------------

  def checkpoint_objects(self) -> Dict[str, object]:
    """Everything a resumed cell needs, for `tf.train.Checkpoint`."""
    return {
        'counter': self._counter,
        'policy': self._policy_network,
        'critic': self._critic_network,
        'target_policy': self._target_policy_network,
        'target_critic': self._target_critic_network,
        'policy_optimizer': self._policy_optimizer,
        'critic_update': self._critic_update,
    }

  def sample_seed(self, use: int) -> tf.Tensor:
    """A stateless seed for the update about to run: [2] int32 (TFP's
    seed type) of the learner's seed and (update number, `use`), `use` in
    0..3 telling apart the draws of one update (0: the critic target's a')."""
    return tf.stack([tf.constant(self._sampling_seed, tf.int32),
                     tf.cast(self._critic_update.num_steps * 4 + use,
                             tf.int32)])

  def _next_actions(self, next_observation: tf.Tensor) -> tf.Tensor:
    """a' ~ target pi(s'): [N, B, A] for stochastic, [B, A] deterministic."""
    policy = self._target_policy_network
    if hasattr(policy, 'sample'):
      return policy.sample(next_observation, self._config.num_td_samples,
                           seed=self.sample_seed(0))
    return policy(next_observation)

  def _update(self, transitions: types.Transition) -> Dict[str, tf.Tensor]:
    """One learner step: the shared critic update, then the policy update."""
    next_actions = self._next_actions(transitions.next_observation)
    fetches = self._critic_update(transitions, next_actions)
    fetches.update(self._policy_update(transitions))
    return fetches

  def save_checkpoint(self) -> None:
    """Checkpoints now (no-op without a checkpoint_dir)."""
    if self._checkpointer is not None:
      self._checkpointer.save(force=True)

  @property
  def num_steps(self) -> int:
    """Learner steps (updates) taken, restored with the checkpoint."""
    return int(self._critic_update.num_steps.numpy())

  @property
  def policy_network(self) -> snt.Module:
    return self._policy_network

  @property
  def critic_network(self) -> networks.Critic:
    return self._critic_network

  def get_variables(self, names: List[str]) -> List[List[np.ndarray]]:
    variables = {'policy': self._policy_network.variables,
                 'critic': self._critic_network.variables}
    return [tf2_utils.to_numpy(variables[name]) for name in names]
