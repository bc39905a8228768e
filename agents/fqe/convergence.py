"""When a policy's FQE fit has converged: its estimate and residual are stable.

FQE has no natural end: run too short and V(s0) is still moving (the paper's
Fig. 8 curve was still rising at its last point on the CPU defaults), run a
fixed long time and most policies pay for updates that change nothing. The
rule here stops each policy on its own: at each check (every
`FQEConfig.eval_every` updates) it compares the policy's V(s0) (the mean over
its bootstrap replicates) and its Bellman residual (mean squared TD error of
the critic against itself on a fixed sample of transitions) with the previous
check, and declares the fit converged once, for `window` consecutive checks,

  |V_j - V_{j-1}| / (1 - c) <= tolerance * S_j               and
  |R_j - R_{j-1}| <= residual_tolerance * max(R_j, F_j),

where c = gamma ** (checks' spacing / target update period) is the factor by
which FQE's error can shrink between checks (each hard target copy is one
Bellman backup, a gamma-contraction), so |V_j - V_{j-1}| / (1 - c) bounds
the distance still to go if the error shrinks geometrically; a per-check
change alone would stop a slow, steady climb early,

with S_j = max(|V_j|, value_floor) and F_j = ((1 - gamma) tolerance S_j)^2:
a value error of tolerance * S_j moves the TD errors by about (1 - gamma)
times that, so a residual below F_j (numerical noise, on deterministic
data) is stable whatever its relative change,

after at least `min_steps` updates. A converged policy's critics are frozen
(`learning.FQELearner.freeze`): its estimate is the one the rule accepted,
and the run ends when every policy has converged or at the cap,
`FQEConfig.num_steps`. tests/test_fqe_convergence.py checks that the rule
stops on closed-form tasks at the closed-form value.
"""

from typing import List

import numpy as np


class ConvergenceRule:
  """Tracks the checks of P policies and says which have converged."""

  def __init__(self, num_policies: int, tolerance: float,
               residual_tolerance: float, window: int, min_steps: int,
               value_floor: float, discount: float,
               contraction: float = 0.0):
    """Starts with no checks.

    Args:
      num_policies: P.
      tolerance: relative change of V(s0) allowed between checks.
      residual_tolerance: relative change of the Bellman residual allowed.
      window: consecutive checks within tolerance needed.
      min_steps: no policy converges before this many updates.
      value_floor: the scale below which V(s0) changes count absolutely
        (values near 0 would otherwise never be stable in relative terms).
      discount: gamma, which sets the residual's floor.
      contraction: c, the error's shrink factor between checks (0: take
        the change itself as the distance to go).
    """
    self._contraction = contraction
    self._discount = discount
    self._tolerance = tolerance
    self._residual_tolerance = residual_tolerance
    self._window = window
    self._min_steps = min_steps
    self._value_floor = value_floor
    self._values: List[np.ndarray] = []
    self._residuals: List[np.ndarray] = []
    self._stable = np.zeros(num_policies, np.int64)
    self.converged = np.zeros(num_policies, bool)
    self.converged_at = np.zeros(num_policies, np.int64)

  def check(self, step: int, values: np.ndarray,
            residuals: np.ndarray) -> np.ndarray:
    """Records one check; returns the policies that converged at it.

    Args:
      step: updates taken.
      values: [P] V(s0) of each policy now.
      residuals: [P] Bellman residual of each policy now.

    Returns:
      [P] bool, True for the policies that converged at this check.
    """
    values = np.asarray(values, np.float64)
    residuals = np.asarray(residuals, np.float64)
    if self._values:
      value_change = (np.abs(values - self._values[-1]) /
                      (1.0 - self._contraction))
      value_scale = np.maximum(np.abs(values), self._value_floor)
      residual_change = np.abs(residuals - self._residuals[-1])
      residual_floor = np.square(
          (1.0 - self._discount) * self._tolerance * value_scale)
      within = ((value_change <= self._tolerance * value_scale) &
                (residual_change <= self._residual_tolerance *
                 np.maximum(np.abs(residuals), residual_floor)))
      self._stable = np.where(within, self._stable + 1, 0)
    self._values.append(values)
    self._residuals.append(residuals)
    new = ((self._stable >= self._window) & ~self.converged &
           (step >= self._min_steps))
    self.converged |= new
    self.converged_at[new] = step
    return new

  @property
  def all_converged(self) -> bool:
    return bool(np.all(self.converged))
