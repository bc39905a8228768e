"""When a policy's FQE fit has converged, and what its estimate then is.

FQE has no natural end: run too short and V(s0) is still moving (the paper's
Fig. 8 curve was still rising at its last point on the CPU defaults), run a
fixed long time and most policies pay for updates that change nothing. And
on real data the fit never settles to a point: with a hard target copy every
10 updates, V(s0) keeps moving by 5-15% from one check to the next around its
fixed point (SGD noise the target copies pass on; RESULTS.md, cartpole). So
the rule compares windows, not checks. At each check (every
`FQEConfig.eval_every` updates) it has the policy's V(s0) (the mean over its
bootstrap replicates) and its Bellman residual (mean squared TD error of the
critic against itself on a fixed sample of transitions); with W =
`window` checks per window, it compares the means of the last W checks and of
the W before, and declares the fit converged once, after `min_steps`,

  |m_V - m'_V| / (1 - c^W) <= tolerance * S + z * se_V               and
  |m_R - m'_R|             <= residual_tolerance * max(m_R, F) + z * se_R,

where m, m' are the two windows' means, se the standard error of their
difference (the checks' noise from their successive differences), z = 2, S = max(|m_V|,
value_floor), F = ((1 - gamma) * tolerance * S)^2 (a residual at numerical
noise, on deterministic data), and c = gamma^(eval_every / target period)
the factor by which FQE's error can shrink between checks (each hard target
copy is one Bellman backup, a gamma-contraction): the change over a window
divided by (1 - c^W) is the distance still to go if the error shrinks
geometrically. In words: the estimate has stopped drifting, by more than the
tolerance or than its own noise. The estimate is then the window mean
(`window_mean`): averaging the last W checks divides the noise by about
sqrt(W). A converged policy's critics are frozen (`learning.FQELearner.freeze`)
and the run ends when every policy has converged or at the cap,
`FQEConfig.num_steps`. tests/test_fqe_convergence.py checks the rule by hand
and that it stops on closed-form tasks at the closed-form value.
"""

from typing import List

import numpy as np

# Standard errors of drift a converged fit may still show.
DRIFT_Z = 2.0


def window_mean(history: np.ndarray, window: int) -> np.ndarray:
  """The mean of the last `window` rows of [checks, ...] (fewer at first)."""
  history = np.asarray(history, np.float64)
  return history[-window:].mean(0)


def _drift(history: List[np.ndarray], window: int):
  """(|new mean - old mean|, se of that difference, new mean) per policy.

  The noise comes from the successive differences of the last 2W checks
  (var(x_t - x_{t-1}) = 2 sigma^2 for noise around a level; a steady trend
  only shifts the differences' mean, so it does not pass for noise).
  """
  recent = np.asarray(history[-2 * window:], np.float64)
  old, new = recent[:window].mean(0), recent[window:].mean(0)
  steps = np.diff(recent, axis=0)
  sigma2 = (steps.var(0, ddof=1) / 2.0 if steps.shape[0] > 1 else
            np.zeros_like(new))
  se = np.sqrt(2.0 * sigma2 / window)
  return np.abs(new - old), se, new


class ConvergenceRule:
  """Tracks the checks of P policies and says which have converged."""

  def __init__(self, num_policies: int, tolerance: float,
               residual_tolerance: float, window: int, min_steps: int,
               value_floor: float, discount: float,
               contraction: float = 0.0):
    """Starts with no checks.

    Args:
      num_policies: P.
      tolerance: drift of V(s0) allowed between windows, relative.
      residual_tolerance: drift of the Bellman residual allowed, relative.
      window: W, checks per window.
      min_steps: no policy converges before this many updates.
      value_floor: the scale below which V(s0) drifts count absolutely
        (values near 0 would otherwise never be stable in relative terms).
      discount: gamma, which sets the residual's floor.
      contraction: c, the error's shrink factor between checks (0: take
        the drift itself as the distance to go).
    """
    self._tolerance = tolerance
    self._residual_tolerance = residual_tolerance
    self._window = window
    self._min_steps = min_steps
    self._value_floor = value_floor
    self._discount = discount
    self._contraction = contraction
    self._values: List[np.ndarray] = []
    self._residuals: List[np.ndarray] = []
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
    self._values.append(np.asarray(values, np.float64))
    self._residuals.append(np.asarray(residuals, np.float64))
    within = np.zeros_like(self.converged)
    if len(self._values) >= 2 * self._window:
      drift, se, mean = _drift(self._values, self._window)
      distance = drift / (1.0 - self._contraction ** self._window)
      scale = np.maximum(np.abs(mean), self._value_floor)
      r_drift, r_se, r_mean = _drift(self._residuals, self._window)
      floor = np.square((1.0 - self._discount) * self._tolerance * scale)
      within = ((distance <= self._tolerance * scale + DRIFT_Z * se) &
                (r_drift <= self._residual_tolerance *
                 np.maximum(np.abs(r_mean), floor) + DRIFT_Z * r_se))
    new = within & ~self.converged & (step >= self._min_steps)
    self.converged |= new
    self.converged_at[new] = step
    return new

  @property
  def all_converged(self) -> bool:
    return bool(np.all(self.converged))
