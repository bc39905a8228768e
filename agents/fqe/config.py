"""FQEConfig: every hyperparameter of Fitted Q Evaluation, with defaults."""

import dataclasses
from typing import Optional, Tuple

# Curve points recorded by default: statistics at 1/4, 2/4, 3/4 and all steps.
DEFAULT_NUM_EVALUATIONS = 4
# Updates between convergence checks (and curve points) when fits converge.
DEFAULT_CHECK_EVERY = 500


class FQEConfigError(ValueError):
  """An FQE setting outside its valid range."""


@dataclasses.dataclass(frozen=True)
class FQEConfig:
  """Settings of Fitted Q Evaluation (paper Algorithm 1, Appendix E).

  The defaults are the CPU ones: a small critic that still converges. With a
  hard target copy every `target_update_period` updates, `num_steps` updates
  give num_steps / period Bellman backups, and the error of V(s0) shrinks
  like gamma ** backups at best (0.99 ** 300 = 5%). The paper's period of 100
  would need 30k+ updates for that (minutes per critic on a CPU), so the CPU
  default copies every 10 updates: 4000 updates give 400 backups and reach
  the closed-form fixed points within 2% (tests/test_fqe_closed_form.py;
  benchmarks/fqe_vectorized.py records V(s0) against the period).
  `FQEConfig.paper()` has the paper's settings, period 100.

  Attributes:
    hidden_size: width of the critic's layers.
    num_blocks: residual blocks of the critic torso.
    learning_rate: Adam learning rate.
    num_steps: FQE updates (learner steps).
    batch_size: transitions per update.
    target_update_period: hard copy of the critic into its target every this
      many updates.
    distributional: distributional critic (the paper's); False gives the MSE
      critic of Appendix C.
    discount: gamma; the data's per-transition discount multiplies it.
    eval_every: statistics are recorded (and convergence checked) every this
      many updates, and always at `num_steps` (None: every
      DEFAULT_CHECK_EVERY when fits converge, else num_steps / 4).
    seed: seeds the critic's initial weights and the batch sampling. Every
      evaluated policy's critic starts from the same weights and sees the
      same batches, vectorised or not.
    clip_norm: per-critic global-norm gradient clipping (None: none).
    steps_per_call: most updates run inside one compiled call.
    jit_compile: compile the updates with XLA (flat observations only:
      pixel datasets always run TensorFlow's own kernels, XLA's CPU
      convolutions being slower, `agents.registry.resolve_jit`).
    num_replicates: bootstrap replicates per policy (`bootstrap.py`): each
      is one critic fitted to its own resample of the dataset's episodes, all
      replicates of all policies in one stacked run; 1 fits the dataset
      itself (no interval).
    diverse_replicates: with num_replicates > 1, replicate r > 0 also starts
      from its own initial weights and draws its own batches (replicate 0
      keeps the seed's, the screen's), so the interval carries the critic's
      epistemic spread on top of the episodes' sampling spread: where pi_e
      leaves the data, FQE's Q(s', pi_e(s')) is an extrapolation, and
      differently initialised critics fed differently ordered batches
      extrapolate differently, while replicates sharing both agree however
      far the policy is. Every policy still sees the same batches and
      initial weights as every other, replicate by replicate. False: the
      episode bootstrap alone (every replicate shares the seed's weights
      and batches).
    confidence: coverage of the reported V(s0) interval.
    convergence_tolerance: stop a policy's fit once the mean of its V(s0)
      (mean over replicates) over the last `convergence_window` checks has
      drifted from the window before by at most this fraction of its value
      or by its noise, and its Bellman residual likewise by at most
      `residual_tolerance` (`convergence.py`); V(s0) is then that window
      mean and `num_steps` the cap. None: always run `num_steps`.
    residual_tolerance: relative drift of the Bellman residual allowed
      between windows.
    convergence_window: checks per window.
    min_steps: no policy stops before this many updates.
  """
  hidden_size: int = 64
  num_blocks: int = 1
  learning_rate: float = 3e-4
  num_steps: int = 4_000
  batch_size: int = 256
  target_update_period: int = 10
  distributional: bool = True
  discount: float = 0.99
  eval_every: Optional[int] = None
  seed: int = 0
  clip_norm: Optional[float] = 40.0
  steps_per_call: int = 500
  jit_compile: bool = True
  num_replicates: int = 1
  diverse_replicates: bool = True
  confidence: float = 0.9
  convergence_tolerance: Optional[float] = None
  residual_tolerance: float = 0.5
  convergence_window: int = 4
  min_steps: int = 2_000

  def __post_init__(self):
    positive = ('hidden_size', 'num_blocks', 'num_steps', 'batch_size',
                'target_update_period', 'steps_per_call', 'num_replicates',
                'convergence_window', 'min_steps')
    for name in positive:
      value = getattr(self, name)
      if not isinstance(value, int) or value < 1:
        raise FQEConfigError(
            f'FQEConfig.{name} must be a positive integer, got {value!r}.')
    if not self.learning_rate > 0:
      raise FQEConfigError('FQEConfig.learning_rate must be positive, got '
                           f'{self.learning_rate!r}.')
    if not 0.0 <= self.discount < 1.0:
      raise FQEConfigError(
          f'FQEConfig.discount must lie in [0, 1), got {self.discount!r}.')
    if not 0.0 < self.confidence < 1.0:
      raise FQEConfigError(
          f'FQEConfig.confidence must lie in (0, 1), got {self.confidence!r}.')
    for name in ('convergence_tolerance', 'residual_tolerance'):
      value = getattr(self, name)
      if value is not None and not value > 0:
        raise FQEConfigError(f'FQEConfig.{name} must be positive, got '
                             f'{value!r}.')
    if self.eval_every is not None and (not isinstance(self.eval_every, int)
                                        or self.eval_every < 1):
      raise FQEConfigError('FQEConfig.eval_every must be a positive integer '
                           f'or None, got {self.eval_every!r}.')

  @classmethod
  def paper(cls, **overrides) -> 'FQEConfig':
    """The paper's FQE: hidden 1024, 4 blocks, lr 1e-4, 250k steps."""
    settings = dict(hidden_size=1024, num_blocks=4, learning_rate=1e-4,
                    num_steps=250_000, target_update_period=100,
                    steps_per_call=100)
    settings.update(overrides)
    return cls(**settings)

  def replace(self, **changes) -> 'FQEConfig':
    return dataclasses.replace(self, **changes)

  @property
  def converges(self) -> bool:
    """Whether fits stop by the convergence rule (else at num_steps)."""
    return self.convergence_tolerance is not None

  @property
  def eval_steps(self) -> Tuple[int, ...]:
    """The FQE step counts at which statistics are recorded (ascending)."""
    if self.eval_every:
      every = self.eval_every
    elif self.converges:
      every = DEFAULT_CHECK_EVERY
    else:
      every = max(1, self.num_steps // DEFAULT_NUM_EVALUATIONS)
    steps = list(range(every, self.num_steps, every))
    return tuple(steps + [self.num_steps])


# Most critics fitted in one graph: that many policies, or with R bootstrap
# replicates each `policies_per_graph(R)` policies (memory grows with the
# critics); `vectorized_fitted_q_evaluation` runs longer lists in groups.
DEFAULT_MAX_POLICIES = 16


def policies_per_graph(num_replicates: int,
                       max_policies: int = DEFAULT_MAX_POLICIES) -> int:
  """Policies one FQE graph fits, each with `num_replicates` critics."""
  return max(1, int(max_policies) // max(1, int(num_replicates)))
