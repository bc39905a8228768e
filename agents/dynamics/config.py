"""DynamicsConfig: every setting of the model-based estimator, with defaults."""

import dataclasses
from typing import Optional, Tuple


class DynamicsConfigError(ValueError):
  """A model-based OPE setting outside its valid range."""


# What rollouts sampled before `DynamicsConfig.rollout_noise` existed: the
# members' whole predicted spread.
LEGACY_ROLLOUT_NOISE = 1.0


@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
  """Settings of the autoregressive dynamics ensemble and its rollouts.

  The model follows Zhang, Paine et al. (ICLR 2021, "Autoregressive dynamics
  models for offline policy evaluation and optimization"): the next state's
  change and the reward, D = O + 1 numbers, are predicted one dimension at a
  time, each a Gaussian given (s, a) and the dimensions before it. The
  defaults are sized for this 2-core CPU: a 128-unit trunk shared by the D
  one-layer heads of 32 units, five members.

  Attributes:
    num_members: ensemble members E; they differ in initial weights and in
      the batches they see, so where a policy leaves the data they disagree.
    trunk_sizes: hidden layers of the trunk on (s, a) shared by the heads.
    head_size: hidden units of each dimension's head.
    learning_rate: Adam's initial learning rate; it decays along a cosine
      to `final_learning_rate_fraction` of itself at `max_steps`.
    final_learning_rate_fraction: where the decay ends.
    batch_size: transitions per member per update.
    max_steps: most updates (every member).
    eval_every: updates between validation log-likelihood checks.
    patience: stop once no member's validation log-likelihood improved for
      this many checks; each member keeps its best weights.
    validation_fraction: share of the dataset's episodes held out for early
      stopping (at least one, never all).
    seed: seeds the weights, the batches, the held-out episodes and the
      rollouts' noise.
    num_starts: initial states of the dataset's episodes each policy is
      rolled out from (evenly spaced over the episodes; None: all).
    horizon: rollout length in steps (None: the task's episode length).
    discount: gamma of the rollouts' discounted return (the sweep's).
    rollout_noise: how much of each member's predicted standard deviation
      its rollouts sample (0: every step goes to the member's mean
      prediction). dm_control's physics is deterministic given (s, a), so
      the predicted spread is the member's fitting error, not the world's
      noise; sampled anew at every step it compounds into drift. On
      cheetah_run the sampled rollouts' reward per step fell to about 0.1
      after 20 steps whatever the policy (the real 0.2-0.4), and every
      policy's V(s0) to about 10 (docs/results/model_ope.md, "Mean
      rollouts"). The ensemble's epistemic spread is kept: members differ.
    state_margin: rolled-out states are kept within the data's range of each
      dimension widened by this fraction of its span, rewards likewise, so a
      member that extrapolates wildly cannot blow its rollout up.
    steps_per_call: updates inside one compiled call.
  """
  num_members: int = 5
  trunk_sizes: Tuple[int, ...] = (128, 128)
  head_size: int = 32
  learning_rate: float = 3e-3
  final_learning_rate_fraction: float = 0.1
  batch_size: int = 256
  max_steps: int = 15000
  eval_every: int = 250
  patience: int = 4
  validation_fraction: float = 0.1
  seed: int = 0
  num_starts: Optional[int] = 50
  horizon: Optional[int] = None
  discount: float = 0.99
  rollout_noise: float = 0.0
  state_margin: float = 0.1
  steps_per_call: int = 50

  def __post_init__(self):
    object.__setattr__(self, 'trunk_sizes', tuple(int(s) for s in
                                                  self.trunk_sizes))
    checks = [
        (self.num_members >= 1, 'num_members must be at least 1'),
        (all(s >= 1 for s in self.trunk_sizes) and self.trunk_sizes,
         'trunk_sizes must be one or more positive widths'),
        (self.head_size >= 1, 'head_size must be positive'),
        (self.learning_rate > 0, 'learning_rate must be positive'),
        (0 < self.final_learning_rate_fraction <= 1,
         'final_learning_rate_fraction must lie in (0, 1]'),
        (self.batch_size >= 1, 'batch_size must be positive'),
        (self.max_steps >= 1, 'max_steps must be positive'),
        (self.eval_every >= 1, 'eval_every must be positive'),
        (self.patience >= 1, 'patience must be positive'),
        (0 < self.validation_fraction < 1,
         'validation_fraction must lie in (0, 1)'),
        (self.num_starts is None or self.num_starts >= 1,
         'num_starts must be positive (or None for all)'),
        (self.horizon is None or self.horizon >= 1,
         'horizon must be positive (or None for the task\'s)'),
        (0 <= self.discount <= 1, 'discount must lie in [0, 1]'),
        (self.rollout_noise >= 0, 'rollout_noise must be non-negative'),
        (self.state_margin >= 0, 'state_margin must be non-negative'),
        (self.steps_per_call >= 1, 'steps_per_call must be positive'),
    ]
    for ok, message in checks:
      if not ok:
        raise DynamicsConfigError(f'{message}; got {self!r}.')

  def to_json(self):
    return dataclasses.asdict(self)

  @classmethod
  def from_json(cls, value) -> 'DynamicsConfig':
    """The config `to_json` wrote; one saved before `rollout_noise` existed
    gets the setting its rollouts had, LEGACY_ROLLOUT_NOISE."""
    known = {f.name for f in dataclasses.fields(cls)}
    value = {'rollout_noise': LEGACY_ROLLOUT_NOISE, **dict(value)}
    return cls(**{k: v for k, v in value.items() if k in known})

  # The settings that change the trained model (not the rollouts).
  TRAINING_FIELDS = ('num_members', 'trunk_sizes', 'head_size',
                     'learning_rate', 'final_learning_rate_fraction',
                     'batch_size', 'max_steps', 'eval_every',
                     'patience', 'validation_fraction', 'seed')

  def training_json(self):
    return {k: getattr(self, k) for k in self.TRAINING_FIELDS}

  def rollout_json(self):
    """The settings that change the rollouts only."""
    return {k: v for k, v in self.to_json().items()
            if k not in self.TRAINING_FIELDS}

  def with_rollouts_of(self, other: 'DynamicsConfig') -> 'DynamicsConfig':
    """This config's training settings with `other`'s rollout settings."""
    return dataclasses.replace(self, **other.rollout_json())
