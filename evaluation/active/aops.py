"""Active offline policy selection: spend a few online episodes where they tell most.

A-OPS (Konyushkova, Chen, Paine et al., NeurIPS 2021) starts from the OPE
estimates, models the policies' values with a Gaussian process whose kernel
says how alike two policies act (evaluation/policy_kernel.py), spends each
online episode on the policy a UCB rule picks, and at the end picks the policy
of highest posterior mean. This module is that model and its baselines as
small pure functions on arrays; replay (evaluation/active/replay.py) and the
live selector node (launch/select_program.py) drive the same `Strategy`
objects, so both make the same choices from the same returns.

The model, in units standardised by the OPE estimates (z = (x - mean(ope)) /
std(ope), so OPE estimates of any scale work):

  value  f ~ N(m, K),  m = standardised OPE estimates,
  K = amplitude * exp(-d / lengthscale) + bias   (the policy kernel),
  K = amplitude * I                              (no kernel: independent),
  return y of one episode of policy i ~ N(f_i, noise).

K is multiplied by the likeliest of `prior_scales` (1, 4, 16) given the
returns seen so far (type-II maximum likelihood), so estimates that compress
the values do not leave the prior too sure of their order.
`bias` is the prior variance of one offset shared by all policies: OPE
estimates that are all too high by the same amount (FQE over-estimates, paper
Fig. 5) are corrected by any policy's episodes. `noise`, the variance of one
episode's return, is the pooled within-policy variance of the returns seen so
far, shrunk to a prior guess with `noise_prior_dof` pseudo-observations (a
conjugate inverse-gamma-like estimate, which A-OPS learns by gradient steps).
The posterior needs only each policy's count and mean of returns
(`gp_posterior`).

Strategies (`make_strategies`), each deciding after b episodes which policy
it would pick and which it runs next:
  a_ops         the GP with the policy kernel, UCB (mean + beta * std).
  gp_no_kernel  the GP without the kernel (independent policies, no shared
                offset), UCB.
  gp_uniform    the GP with the policy kernel, episodes round-robin.
  uniform       plain online evaluation: episodes round-robin over the
                policies in descending OPE order, pick the best empirical
                mean among the policies run so far (before any episode, the
                OPE pick; OPE only orders the visits).
  ope           the OPE argmax, whatever the budget.
Round-robin and ties follow the OPE order (the lower index among equal OPE).
"""

import dataclasses
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
from scipy import linalg

from evaluation import policy_kernel

A_OPS, GP_NO_KERNEL, GP_UNIFORM, UNIFORM, OPE_ARGMAX = (
    'a_ops', 'gp_no_kernel', 'gp_uniform', 'uniform', 'ope')
STRATEGIES = (A_OPS, GP_NO_KERNEL, GP_UNIFORM, UNIFORM, OPE_ARGMAX)


class SelectionError(ValueError):
  """Bad input to a selector, named in one sentence."""


@dataclasses.dataclass(frozen=True)
class GPConfig:
  """The GP's hyperparameters, in OPE-standardised units.

  Attributes:
    amplitude: prior variance of a policy's value around its OPE estimate
      (1: the OPE error is as large as the spread of the estimates).
    bias: prior variance of an offset shared by every policy's OPE estimate.
    lengthscale: of the Matern-1/2 kernel; None for the median distance.
    noise_prior: prior guess of one return's variance.
    noise_prior_dof: how many returns' worth of weight that guess has.
    ucb_beta: exploration weight of UCB: mean + ucb_beta * std.
    prior_scales: multipliers of the prior covariance (amplitude and bias
      together) to choose from; after each episode the GP takes the one under
      which the returns seen are most likely (type-II maximum likelihood, as
      A-OPS fits its hyperparameters; `likeliest_prior_scale`). The
      standardisation sets the prior's width by the spread of the estimates,
      too narrow when they compress the values: on walker_walk's `long` grid
      the model's V(s0) spread 4 for values spread 15, and with the prior
      fixed every episode went to the pick (docs/active_selection.md).
      (1.0,) keeps the prior as configured.
  """
  amplitude: float = 1.0
  bias: float = 1.0
  lengthscale: Optional[float] = None
  noise_prior: float = 1.0
  noise_prior_dof: float = 2.0
  ucb_beta: float = 2.0
  prior_scales: Tuple[float, ...] = (1.0, 4.0, 16.0)

  def __post_init__(self):
    scales = tuple(float(c) for c in self.prior_scales)
    if not scales or not all(c > 0 for c in scales):
      raise SelectionError(f'prior_scales must be positive numbers; got '
                           f'{self.prior_scales!r}.')
    object.__setattr__(self, 'prior_scales', scales)


class Observations:
  """Sufficient statistics of the returns seen: count, sum, sum of squares."""

  def __init__(self, num_policies: int):
    self.counts = np.zeros(num_policies, np.int64)
    self.sums = np.zeros(num_policies)
    self.sums_sq = np.zeros(num_policies)

  def add(self, policy: int, discounted_return: float) -> None:
    self.counts[policy] += 1
    self.sums[policy] += discounted_return
    self.sums_sq[policy] += discounted_return ** 2

  @property
  def total(self) -> int:
    return int(self.counts.sum())

  def means(self) -> np.ndarray:
    """Empirical mean return per policy, NaN where none was seen."""
    with np.errstate(invalid='ignore', divide='ignore'):
      return np.where(self.counts > 0, self.sums / np.maximum(self.counts, 1),
                      np.nan)


@dataclasses.dataclass(frozen=True)
class Decision:
  """After some episodes: the policy picked now, and the one to run next."""
  pick: int
  next: int


def standardisation(ope: np.ndarray) -> Tuple[float, float]:
  """(center, scale) with z = (x - center) / scale; the OPE mean and std.

  A constant OPE (or a single policy) has no spread: the scale is then
  max(|center|, 1) so returns are still of order one.
  """
  ope = np.asarray(ope, np.float64)
  center = float(ope.mean())
  scale = float(ope.std())
  if not scale > 0:
    scale = max(abs(center), 1.0)
  return center, scale


def gp_posterior(prior_mean: np.ndarray, prior_cov: np.ndarray,
                 counts: np.ndarray, means: np.ndarray,
                 noise_variance: float) -> Tuple[np.ndarray, np.ndarray]:
  """Posterior mean and variance of every policy's value.

  n_i returns of policy i with mean ybar_i are, for f, the same evidence as
  one observation ybar_i with noise noise_variance / n_i; with V the
  policies seen and C = K_VV + diag(noise / n_V):

    mean = m + K_:V C^-1 (ybar_V - m_V),
    var  = diag(K) - diag(K_:V C^-1 K_V:).

  Args:
    prior_mean: [P] m.
    prior_cov: [P, P] K, positive semi-definite.
    counts: [P] n_i, returns seen per policy.
    means: [P] ybar_i (ignored where n_i = 0).
    noise_variance: variance of one return, > 0.

  Returns:
    ([P] posterior mean, [P] posterior variance).
  """
  prior_mean = np.asarray(prior_mean, np.float64)
  prior_cov = np.asarray(prior_cov, np.float64)
  seen = np.flatnonzero(np.asarray(counts) > 0)
  if seen.size == 0:
    return prior_mean.copy(), np.diag(prior_cov).copy()
  cross = prior_cov[:, seen]
  c = prior_cov[np.ix_(seen, seen)] + np.diag(
      noise_variance / np.asarray(counts, np.float64)[seen])
  factor = linalg.cho_factor(c, lower=True)
  residual = np.asarray(means, np.float64)[seen] - prior_mean[seen]
  mean = prior_mean + cross @ linalg.cho_solve(factor, residual)
  reduction = np.einsum('pv,vp->p', cross, linalg.cho_solve(factor, cross.T))
  return mean, np.maximum(np.diag(prior_cov) - reduction, 0.0)


def likeliest_prior_scale(prior_mean: np.ndarray, prior_cov: np.ndarray,
                          counts: np.ndarray, means: np.ndarray,
                          noise_variance: float,
                          scales: Sequence[float]) -> float:
  """The scale c of `scales` under which the returns seen are likeliest.

  The seen policies' mean returns ybar_V are, under the prior scaled by c,
  N(m_V, c K_VV + diag(noise / n_V)); this returns the c of highest
  log-likelihood (the first among ties; the first scale when nothing was
  seen).
  """
  seen = np.flatnonzero(np.asarray(counts) > 0)
  if seen.size == 0 or len(scales) == 1:
    return float(scales[0])
  residual = (np.asarray(means, np.float64)[seen] -
              np.asarray(prior_mean, np.float64)[seen])
  block = np.asarray(prior_cov, np.float64)[np.ix_(seen, seen)]
  noise = np.diag(noise_variance / np.asarray(counts, np.float64)[seen])
  best, best_ll = float(scales[0]), -np.inf
  for c in scales:
    factor = linalg.cho_factor(c * block + noise, lower=True)
    ll = (-0.5 * residual @ linalg.cho_solve(factor, residual) -
          np.log(np.diag(factor[0])).sum())
    if ll > best_ll:
      best, best_ll = float(c), ll
  return best


def pooled_noise_variance(observations: Observations, prior: float,
                          prior_dof: float) -> float:
  """Within-policy variance of the returns, shrunk towards `prior`.

  (prior_dof * prior + sum_i sum_j (y_ij - ybar_i)^2) /
  (prior_dof + sum_i (n_i - 1)), over the policies seen.
  """
  counts = observations.counts
  seen = counts > 0
  squares = (observations.sums_sq[seen] -
             observations.sums[seen] ** 2 / counts[seen]).sum()
  dof = float((counts[seen] - 1).sum())
  return float((prior_dof * prior + max(squares, 0.0)) / (prior_dof + dof))


def ucb_choice(mean: np.ndarray, variance: np.ndarray, beta: float) -> int:
  """argmax of mean + beta * std (the lowest index among ties)."""
  return int(np.argmax(np.asarray(mean) + beta * np.sqrt(variance)))


class Strategy:
  """Decides, from the returns seen, the policy to pick and to run next."""

  name = 'strategy'

  def __init__(self, ope: np.ndarray):
    self._ope = np.asarray(ope, np.float64)
    # Descending OPE, stable: round-robin order and tie-breaks.
    self._order = np.argsort(-self._ope, kind='stable')

  @property
  def num_policies(self) -> int:
    return int(self._ope.shape[0])

  def decide(self, observations: Observations) -> Decision:
    raise NotImplementedError

  def _round_robin(self, observations: Observations) -> int:
    return int(self._order[observations.total % self.num_policies])

  def _ope_pick(self) -> int:
    return int(self._order[0])


class OPEStrategy(Strategy):
  """The OPE argmax at every budget (it runs round-robin, unused)."""

  name = OPE_ARGMAX

  def decide(self, observations):
    return Decision(self._ope_pick(), self._round_robin(observations))


class UniformStrategy(Strategy):
  """Round-robin online evaluation; the best empirical mean is the pick."""

  name = UNIFORM

  def decide(self, observations):
    if observations.total == 0:
      return Decision(self._ope_pick(), self._round_robin(observations))
    means = observations.means()[self._order]  # NaN (unseen) never wins.
    pick = int(self._order[np.nanargmax(means)])
    return Decision(pick, self._round_robin(observations))


class GPStrategy(Strategy):
  """The GP over policy values; UCB or round-robin episodes."""

  def __init__(self, ope: np.ndarray, correlation: Optional[np.ndarray],
               config: GPConfig = GPConfig(), acquisition: str = 'ucb',
               name: str = A_OPS):
    """Builds the prior.

    Args:
      ope: [P] OPE estimates, the prior mean (standardised here).
      correlation: [P, P] the policy kernel's correlations
        (`policy_kernel.matern12`), or None for independent policies (then
        no shared offset either).
      config: the hyperparameters.
      acquisition: 'ucb' or 'uniform' (round-robin in OPE order).
      name: the strategy's name in results.
    """
    super().__init__(ope)
    if acquisition not in ('ucb', 'uniform'):
      raise SelectionError(f'acquisition {acquisition!r} is neither ucb nor '
                           'uniform.')
    self.name = name
    self._config = config
    self._acquisition = acquisition
    self._center, self._scale = standardisation(self._ope)
    self._prior_mean = (self._ope - self._center) / self._scale
    p = self.num_policies
    if correlation is None:
      self._prior_cov = config.amplitude * np.eye(p)
    else:
      self._prior_cov = (config.amplitude * np.asarray(correlation) +
                         config.bias * np.ones((p, p)))

  def posterior(self, observations: Observations
                ) -> Tuple[np.ndarray, np.ndarray]:
    """Posterior mean and variance of the values, in the returns' units."""
    mean, variance = self._standardised_posterior(observations)
    return (self._center + self._scale * mean, self._scale ** 2 * variance)

  def _standardised_posterior(self, observations):
    z = Observations(self.num_policies)
    z.counts = observations.counts
    z.sums = (observations.sums - observations.counts * self._center) / (
        self._scale)
    z.sums_sq = (observations.sums_sq - 2 * self._center * observations.sums +
                 observations.counts * self._center ** 2) / self._scale ** 2
    noise = pooled_noise_variance(z, self._config.noise_prior,
                                  self._config.noise_prior_dof)
    means = z.means()
    scale = likeliest_prior_scale(self._prior_mean, self._prior_cov,
                                  z.counts, means, noise,
                                  self._config.prior_scales)
    return gp_posterior(self._prior_mean, scale * self._prior_cov, z.counts,
                        means, noise)

  def decide(self, observations):
    mean, variance = self._standardised_posterior(observations)
    # Ties go to the higher OPE estimate: argmax over the OPE order.
    pick = int(self._order[np.argmax(mean[self._order])])
    if self._acquisition == 'uniform':
      return Decision(pick, self._round_robin(observations))
    ordered = ucb_choice(mean[self._order], variance[self._order],
                         self._config.ucb_beta)
    return Decision(pick, int(self._order[ordered]))


def make_strategies(ope: np.ndarray, distances: Optional[np.ndarray],
                    config: GPConfig = GPConfig(),
                    names: Sequence[str] = STRATEGIES
                    ) -> Dict[str, Strategy]:
  """The named strategies for one policy set.

  Args:
    ope: [P] OPE estimates.
    distances: [P, P] action distances (`policy_kernel.action_distances`);
      needed by a_ops and gp_uniform.
    config: the GP's hyperparameters.
    names: which of `STRATEGIES`, in this order.

  Returns:
    {name: Strategy}.

  Raises:
    SelectionError: an unknown name, or a kernel strategy without distances.
  """
  unknown = [n for n in names if n not in STRATEGIES]
  if unknown:
    raise SelectionError(f'unknown strategies {", ".join(unknown)}; choose '
                         f'from {", ".join(STRATEGIES)}.')
  correlation = None
  if distances is not None:
    correlation = policy_kernel.matern12(distances, config.lengthscale)
  elif {A_OPS, GP_UNIFORM} & set(names):
    raise SelectionError('a_ops and gp_uniform need the policies\' actions '
                         'for their kernel; give actions or leave them out.')
  builders = {
      A_OPS: lambda: GPStrategy(ope, correlation, config, 'ucb', A_OPS),
      GP_NO_KERNEL: lambda: GPStrategy(ope, None, config, 'ucb',
                                       GP_NO_KERNEL),
      GP_UNIFORM: lambda: GPStrategy(ope, correlation, config, 'uniform',
                                     GP_UNIFORM),
      UNIFORM: lambda: UniformStrategy(ope),
      OPE_ARGMAX: lambda: OPEStrategy(ope),
  }
  return {name: builders[name]() for name in names}
