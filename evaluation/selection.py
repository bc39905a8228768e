"""Selection strategies: which policy to deploy, from per-policy OPE estimates.

The paper picks the policy of highest mean OPE V(s0). That pick is only as
good as the estimate of the one policy it lands on, and the argmax favours the
policy FQE over-estimates most: with many policies, the largest estimate is
often the largest error. FQE now fits B bootstrap replicates per policy (one
per episode resample), so each estimate comes with its spread, and a strategy
can prefer a policy that is good *and* surely good.

Each strategy is a pure function `strategy(estimates, ...) -> scores [N]`
over `Estimates` (numpy arrays, one entry per policy): the pick is the argmax
of the score, ties to the policy given first, NaN scores last
(`evaluation.metrics.selection_order`, the same rule as every other pick of
the report). A policy without an OPE mean (FQE not finished) scores NaN under
every strategy. When no policy has a bootstrap spread (B == 1, or an old
run) the strategies that need one fall back to the mean, so old results
still rank (as the paper's argmax would). When only some have one (the
sweep's two stages: every policy screened by FQE, the best
`bootstrap_candidates` fitted again as bootstrap replicates), those
strategies rank the candidates only: the others score NaN.

`STRATEGIES` is the one registry: name -> (function, one-line description);
the report compares all of them and recommends by `DEFAULT_STRATEGY`.
"""

import dataclasses
from typing import Callable, Dict, Optional, Tuple

import numpy as np
from scipy import stats as scipy_stats

from evaluation import metrics

# z of a one-sided 95% normal bound: P(Z > 1.645) = 0.05.
Z_ONE_SIDED_95 = 1.645
# The replicate quantile matching it without the normal assumption.
PESSIMISTIC_QUANTILE = 0.05


@dataclasses.dataclass(frozen=True)
class Estimates:
  """What the strategies see of N policies, one row each.

  Attributes:
    mean: [N] OPE V(s0), the mean over the bootstrap replicates; NaN where FQE
      has not finished.
    std: [N] bootstrap standard deviation of V(s0); NaN where there is none.
    replicates: [N, B] V(s0) of each bootstrap replicate, NaN-padded where a
      policy has fewer (B may be 0).
    orl: [N] ORL V(s0), the learner's own critic; NaN where missing.
    data_distance: [N] how far each policy acts from the data
      (`evaluation.policy_kernel.data_distances`); NaN where unknown.
    model: [N] the model-based V(s0) (agents/dynamics), the second
      estimator; NaN where there is none (pixel tasks, --nomodel_ope).
    model_std: [N] the spread of its ensemble members' V(s0).
    model_members: [N, E] each member's V(s0), NaN-padded (E may be 0: not
      recorded).
  """
  mean: np.ndarray
  std: np.ndarray
  replicates: np.ndarray
  orl: np.ndarray
  data_distance: np.ndarray
  model: np.ndarray = None
  model_std: np.ndarray = None
  model_members: np.ndarray = None

  def __post_init__(self):
    nan = np.full(self.mean.shape, np.nan)
    for name in ('model', 'model_std'):
      if getattr(self, name) is None:
        object.__setattr__(self, name, nan)
    if self.model_members is None:
      object.__setattr__(self, 'model_members', np.zeros([self.mean.size, 0]))

  @classmethod
  def of(cls, mean, std=None, replicates=None, orl=None,
         data_distance=None, model=None, model_std=None,
         model_members=None) -> 'Estimates':
    """Estimates from sequences; a missing field is all NaN (or [N, 0])."""
    mean = np.asarray(mean, dtype=np.float64).reshape(-1)
    nan = np.full(mean.shape, np.nan)
    as_array = lambda x: (nan if x is None else np.asarray(
        [np.nan if v is None else v for v in x], np.float64))
    as_rows = lambda x: (np.zeros([mean.size, 0]) if x is None or not
                         mean.size else np.asarray(x, dtype=np.float64)
                         .reshape(mean.size, -1))
    return cls(mean=mean,
               std=nan if std is None else np.asarray(std, np.float64),
               replicates=as_rows(replicates),
               orl=nan if orl is None else np.asarray(orl, np.float64),
               data_distance=as_array(data_distance),
               model=as_array(model), model_std=as_array(model_std),
               model_members=as_rows(model_members))


def argmax_mean(estimates: Estimates) -> np.ndarray:
  """The paper's strategy: the mean OPE V(s0) itself."""
  return estimates.mean.copy()


def lower_confidence_bound(estimates: Estimates,
                           z: float = Z_ONE_SIDED_95) -> np.ndarray:
  """mean - z * std, a pessimistic V(s0) (see the module doc for no std).

  With z = 1.645 and a normal bootstrap distribution the policy's value is
  above its score with 95% probability, so a policy ranks high only when its
  mean is high and its replicates agree.

  Args:
    estimates: the policies' estimates.
    z: how many bootstrap standard deviations to subtract.

  Returns:
    [N] scores.
  """
  has_std = np.isfinite(estimates.std)
  if not has_std.any():
    return estimates.mean.copy()
  return np.where(has_std, estimates.mean - z * estimates.std, np.nan)


def replicate_quantile(estimates: Estimates,
                       q: float = PESSIMISTIC_QUANTILE) -> np.ndarray:
  """The q-quantile of each policy's replicates (module doc: no replicates).

  The lower confidence bound without its normal assumption: one replicate
  that over-estimates far (a resample that FQE extrapolates from) does not
  lift the score, and a skewed spread counts as it is. Quantiles interpolate
  linearly between replicates (numpy's default), so with B = 10 and q = 0.05
  the score lies between the lowest two replicates.

  Args:
    estimates: the policies' estimates.
    q: the quantile, in [0, 1]; lower is more pessimistic.

  Returns:
    [N] scores.
  """
  if not 0.0 <= q <= 1.0:
    raise ValueError(f'q must be a quantile in [0, 1], got {q}.')
  out = estimates.mean.copy()
  has_replicates = np.isfinite(estimates.replicates).any(1)
  if not has_replicates.any():
    return out
  for i, row in enumerate(estimates.replicates):
    row = row[np.isfinite(row)]
    out[i] = np.quantile(row, q) if row.size and np.isfinite(out[i]) else (
        np.nan)
  return out


def rank_consensus(estimates: Estimates) -> np.ndarray:
  """Minus the mean of each policy's OPE and ORL V(s0) ranks (1 is best).

  Two critics fitted differently (FQE on pi_e, the learner's own critic
  during training) rarely over-estimate the same policy most, so a policy
  both rank high is less likely to be one critic's error. Ranks are over the
  policies with an OPE mean, average ranks for ties; a policy without ORL
  V(s0) is scored by its OPE rank alone. Policies trained elsewhere have no
  critic of their own, so a sweep of them only has no ORL V(s0) at all: the
  scores are then minus the OPE ranks, the same pick as `argmax_mean`. Scores
  are ranks over the whole set, so a subset (one algorithm) ranks by the
  same scores.

  Args:
    estimates: the policies' estimates.

  Returns:
    [N] scores, NaN where the OPE mean is missing.
  """
  out = np.full(estimates.mean.shape, np.nan)
  known = np.isfinite(estimates.mean)
  if not known.any():
    return out
  ope_rank = scipy_stats.rankdata(-estimates.mean[known])
  orl = estimates.orl[known]
  orl_rank = np.full(orl.shape, np.nan)
  has_orl = np.isfinite(orl)
  orl_rank[has_orl] = scipy_stats.rankdata(-orl[has_orl])
  both = np.where(has_orl, (ope_rank + orl_rank) / 2.0, ope_rank)
  out[known] = -both
  return out


def near_data(estimates: Estimates) -> np.ndarray:
  """[N] bool: the policies at most the median distance from the data.

  The median is over the policies with an OPE mean and a known distance, so
  half of the ranked grid (ties included) is near; with no distance known,
  every policy is.
  """
  known = np.isfinite(estimates.mean) & np.isfinite(estimates.data_distance)
  if not known.any():
    return np.ones(estimates.mean.shape, bool)
  median = np.median(estimates.data_distance[known])
  return known & (estimates.data_distance <= median)


def near_data_lcb(estimates: Estimates,
                  z: float = Z_ONE_SIDED_95) -> np.ndarray:
  """The lower confidence bound, among the policies near the data only.

  FQE's target queries Q(s', pi_e(s')), and where pi_e acts far from the
  logged actions the data does not pin that value down: every paper-size
  report's pick was a policy FQE over-estimated, acting far from the data,
  beyond what the bootstrap's spread saw (RESULTS.md). The rule, fixed
  before it was scored: trust FQE only on the half of the grid nearest the
  data (`near_data`); among those, rank by `lower_confidence_bound` where a
  bootstrap spread exists, else (no near policy among the bootstrap
  candidates) by the mean. Without any distance (an older run) it is
  `lower_confidence_bound`.

  Args:
    estimates: the policies' estimates.
    z: as in `lower_confidence_bound`.

  Returns:
    [N] scores, NaN outside the near half.
  """
  near = near_data(estimates)  # every policy when no distance is known
  if (near & np.isfinite(estimates.std)).any():
    return np.where(near, lower_confidence_bound(estimates, z), np.nan)
  return np.where(near, estimates.mean, np.nan)


# Below this mean pairwise Spearman correlation of the ensemble members'
# V(s0) over the policies, the members do not agree on the order and
# `model_mean`, the model alone, falls back (`model_usable`; README, "The
# recommendation").
MODEL_AGREEMENT_THRESHOLD = 0.5


def model_agreement(estimates: Estimates) -> Optional[float]:
  """How alike the dynamics ensemble's members order the policies.

  The mean over pairs of members of the Spearman correlation between their
  V(s0) of the policies with an OPE mean and every member's value. Members
  differ only in initial weights and batches: where the data pins the
  dynamics down they order policies alike, and where they do not, the
  mean's order is one draw of theirs. None with fewer than two members or
  three such policies (an older run records no members' values).
  """
  members = estimates.model_members
  rows = np.isfinite(estimates.mean) & np.all(np.isfinite(members), axis=1)
  if members.shape[1] < 2 or rows.sum() < 3:
    return None
  ranks = scipy_stats.rankdata(members[rows], axis=0)
  correlation = np.corrcoef(ranks, rowvar=False)
  pairs = correlation[np.triu_indices(members.shape[1], 1)]
  pairs = pairs[np.isfinite(pairs)]  # a member constant over the policies
  return float(pairs.mean()) if pairs.size else 0.0


def model_usable(estimates: Estimates) -> bool:
  """Whether the strategies that fall back may rank by the model.

  Some policy has a model-based V(s0), and the members agree on the order
  (`model_agreement` at least MODEL_AGREEMENT_THRESHOLD, or not known).
  """
  if not np.isfinite(estimates.model).any():
    return False
  agreement = model_agreement(estimates)
  return agreement is None or agreement >= MODEL_AGREEMENT_THRESHOLD


def model_ranks(name: str, estimates: Estimates) -> bool:
  """Whether strategy `name` (of FALLS_BACK_TO_NEAR_DATA) ranks by the model
  here rather than by `near_data_lcb`.

  `pessimistic_min` does wherever some policy has a model-based V(s0): the
  minimum needs no further guard, since FQE caps a model that over-estimates
  and a model that under-estimates only passes a policy over. `model_mean`,
  the model alone, also needs its members to agree (`model_usable`).
  """
  if name == 'model_mean':
    return model_usable(estimates)
  return bool(np.isfinite(estimates.model).any())


def model_mean(estimates: Estimates) -> np.ndarray:
  """The model-based V(s0), the default (see `DEFAULT_STRATEGY`).

  NaN where FQE has not finished, so that every strategy ranks the same
  policies. Where the model cannot rank (`model_usable`: no policy has a
  model-based V(s0), as on pixel tasks or with --nomodel_ope, or its
  members disagree on the order) it is `near_data_lcb`, FQE's safeguard on
  its own; a policy that lacks only its own model estimate scores NaN.
  """
  if not model_usable(estimates):
    return near_data_lcb(estimates)
  return _model_where_ope(estimates)


def _model_where_ope(estimates: Estimates) -> np.ndarray:
  """The model-based V(s0) of the policies with an OPE mean, else NaN."""
  return np.where(np.isfinite(estimates.mean), estimates.model, np.nan)


def model_lcb(estimates: Estimates, z: float = Z_ONE_SIDED_95) -> np.ndarray:
  """The model-based V(s0) minus z times its members' spread.

  Members that differ in initial weights and batches agree where the data
  pins the dynamics down and drift apart where the policy leads them away
  from it, so the spread is the model's own epistemic uncertainty.
  """
  return _model_where_ope(estimates) - z * estimates.model_std


def pessimistic_min(estimates: Estimates) -> np.ndarray:
  """The lower of the two estimators: min(OPE V(s0), model V(s0)).

  FQE and the dynamics model fail differently: FQE over-estimates the
  policies whose actions leave the data (its target extrapolates Q there),
  while the model's rollouts stay within the data's range and shrink toward
  its values (with sampled rollouts; mean rollouts over-estimate poor
  policies near the data instead). A policy ranks high only if neither
  estimator doubts it. Without any model-based estimate (pixel tasks,
  --nomodel_ope) it is `near_data_lcb`, FQE's safeguard on its own; a policy
  that lacks only its own model estimate scores NaN.
  """
  if not model_ranks('pessimistic_min', estimates):
    return near_data_lcb(estimates)
  has_model = np.isfinite(estimates.model)
  return np.where(has_model & np.isfinite(estimates.mean),
                  np.minimum(estimates.mean, estimates.model), np.nan)


Strategy = Callable[[Estimates], np.ndarray]

STRATEGIES: Dict[str, Tuple[Strategy, str]] = {
    'argmax_mean': (
        argmax_mean, 'the highest mean OPE V(s0) (the paper\'s strategy)'),
    'lower_confidence_bound': (
        lower_confidence_bound,
        f'the highest OPE V(s0) minus {Z_ONE_SIDED_95} bootstrap standard '
        'deviations (a one-sided 95% lower bound)'),
    'replicate_quantile': (
        replicate_quantile,
        f'the highest {PESSIMISTIC_QUANTILE:g} quantile of the bootstrap '
        'replicates\' V(s0)'),
    'rank_consensus': (
        rank_consensus,
        'the best mean of the OPE and ORL V(s0) ranks'),
    'near_data_lcb': (
        near_data_lcb,
        f'the highest OPE V(s0) minus {Z_ONE_SIDED_95} bootstrap standard '
        'deviations among the half of the policies that act nearest the '
        'data'),
    'model_mean': (
        model_mean, 'the highest model-based V(s0) (the mean over the '
        'dynamics ensemble\'s members of the rollouts\' discounted return)'),
    'model_lcb': (
        model_lcb, f'the highest model-based V(s0) minus {Z_ONE_SIDED_95} '
        'standard deviations of its ensemble members\' values'),
    'pessimistic_min': (
        pessimistic_min, 'the highest of each policy\'s lower estimate, '
        'min(OPE V(s0), model-based V(s0))'),
}

# The strategy the report recommends by. Chosen by a rule written down before
# it was scored on the report it is judged by next (README, "The
# recommendation"). Third rule (2026-12-24, with the model's mean rollouts,
# `agents.dynamics.DynamicsConfig.rollout_noise`): the lower of the two
# estimators. Mean rollouts rank better than sampled ones on all four
# reports kept on disk (V(s0) Spearman 0.74-0.94 against 0.21-0.84), but
# over-estimate the poor policies that act like the data (cheetah_run `cpu`:
# a BC policy worth 8.2 at 31.0), which FQE does not; FQE over-estimates the
# policies far from the data, which the model does not. The rules before:
# the model alone (`model_mean`), then the model alone only when its
# members agree. FQE still gives each policy's interval (`value_interval`
# holds both) and, without any model-based estimate, the pick
# (near_data_lcb: FQE trusted only on the half of the grid nearest the data).
DEFAULT_STRATEGY = 'pessimistic_min'


# Strategies that rank by the model-based estimate alone: left out of a
# report without it (pixel tasks, --nomodel_ope), where they rank nothing.
MODEL_STRATEGIES = ('model_lcb',)
# Strategies that use the model-based estimate where it can rank and are
# near_data_lcb where it cannot (`model_ranks`; the default among them).
FALLS_BACK_TO_NEAR_DATA = ('model_mean', 'pessimistic_min')


def available(name: str, estimates: Estimates) -> bool:
  """Whether strategy `name` can rank these policies at all."""
  return name not in MODEL_STRATEGIES or bool(
      np.isfinite(estimates.model).any())


def check_strategy(name: str) -> str:
  """`name` if it is a strategy, else ValueError naming the known ones."""
  if name not in STRATEGIES:
    raise ValueError(f'strategy {name!r} is unknown; choose one of '
                     f'{", ".join(STRATEGIES)}.')
  return name


def scores(name: str, estimates: Estimates) -> np.ndarray:
  """The scores of strategy `name` (ValueError if it is unknown)."""
  check_strategy(name)
  return np.asarray(STRATEGIES[name][0](estimates), dtype=np.float64)


def pick(score) -> Optional[int]:
  """Index of the highest finite score (the first of ties), None if none."""
  score = np.asarray(score, dtype=np.float64).reshape(-1)
  if not np.isfinite(score).any():
    return None
  return int(metrics.selection_order(score)[0])
