"""Ranking metrics of a statistic against actual values (paper 2.2, Fig. 7).

Pure functions on arrays, one value per policy, in the style of scikit-learn:
`statistic[i]` is policy i's offline statistic and `actual[i]` its actual value
(ground-truth discounted return). `higher_is_better=False` ranks ascending (for
`td_err`).

Ties and missing values, decided once here so that every number is
deterministic:

- Spearman uses average ranks for ties (`scipy.stats.spearmanr`) and is NaN
  when fewer than two policies are given or either side is constant.
- Top-k, regret@k and selection order policies by the statistic with a
  stable sort: among policies tied on the statistic, the one given first wins.
  A NaN statistic ranks last. `actual` must be finite.
- regret@k = max(actual) - max(actual over the top k); k larger than the set
  means the whole set (regret 0). Normalised regret divides by |max(actual)|
  (the paper normalises by the best policy's value), NaN when that is 0.
- The median-policy regret, the paper's baseline line, is max(actual) -
  median(actual) (numpy's median: the mean of the middle two for even sizes).
- Bootstrap intervals resample the policy set with replacement (1000 times by
  default, as the DOPE benchmark does), recompute the metric on each resample
  and take the percentile interval; resamples where the metric is undefined
  (a constant resample for Spearman) are dropped.
"""

from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from scipy import stats as scipy_stats

DEFAULT_K = (1, 3, 5)
BOOTSTRAP_RESAMPLES = 1000
CONFIDENCE = 0.95


def _as_arrays(statistic, actual) -> Tuple[np.ndarray, np.ndarray]:
  statistic = np.asarray(statistic, dtype=np.float64).reshape(-1)
  actual = np.asarray(actual, dtype=np.float64).reshape(-1)
  if statistic.shape != actual.shape:
    raise ValueError(
        f'statistic has {statistic.size} values and actual {actual.size}; '
        'pass one of each per policy.')
  if not np.all(np.isfinite(actual)):
    raise ValueError('actual has NaN or infinite values; drop the policies '
                     'without ground truth first.')
  return statistic, actual


def selection_order(statistic, higher_is_better: bool = True) -> np.ndarray:
  """Policy indices, the one the statistic prefers first (ties: input order)."""
  statistic = np.asarray(statistic, dtype=np.float64).reshape(-1)
  key = -statistic if higher_is_better else statistic
  key = np.where(np.isnan(key), np.inf, key)
  return np.argsort(key, kind='stable')


def top_k(statistic, k: int, higher_is_better: bool = True) -> np.ndarray:
  """Indices of the k policies the statistic ranks highest, best first.

  A policy whose statistic is NaN is not ranked (a strategy that ranks only
  some policies), so fewer than k come back when fewer than k are finite.
  """
  if k < 1:
    raise ValueError(f'k must be at least 1, got {k}.')
  order = selection_order(statistic, higher_is_better)
  ranked = order[~np.isnan(np.asarray(statistic, np.float64).reshape(-1)[
      order])]
  return ranked[:k]


def spearman(statistic, actual, higher_is_better: bool = True) -> float:
  """Spearman rank correlation between the statistic and actual values."""
  statistic, actual = _as_arrays(statistic, actual)
  if statistic.size < 2 or np.ptp(statistic) == 0 or np.ptp(actual) == 0:
    return float('nan')
  sign = 1.0 if higher_is_better else -1.0
  return float(scipy_stats.spearmanr(sign * statistic, actual).correlation)


def regret_at_k(statistic, actual, k: int,
                higher_is_better: bool = True) -> float:
  """Best actual value minus the best actual value among the top k."""
  statistic, actual = _as_arrays(statistic, actual)
  if not actual.size:
    return float('nan')
  picked = top_k(statistic, k, higher_is_better)
  if not picked.size:
    return float('nan')
  return float(actual.max() - actual[picked].max())


def worst_at_k(statistic, actual, k: int,
               higher_is_better: bool = True) -> float:
  """The lowest actual value among the top k (SCOPE-RL's worst@k)."""
  statistic, actual = _as_arrays(statistic, actual)
  picked = top_k(statistic, k, higher_is_better) if actual.size else []
  return float(actual[picked].min()) if len(picked) else float('nan')


def sharpe_ratio_at_k(statistic, actual, k: int, behaviour_value: float,
                      higher_is_better: bool = True) -> float:
  """(best@k - J(pi_b)) / std@k over the top k (SCOPE-RL's SharpeRatio@k).

  best@k and std@k are the highest actual value among the top k and the
  standard deviation of their actual values (numpy's, ddof 0): how much a
  shortlist of k gains over the behaviour policy per unit of the risk of
  deploying a wrong one of them. NaN when fewer than two are ranked or the
  k values are equal.
  """
  statistic, actual = _as_arrays(statistic, actual)
  picked = top_k(statistic, k, higher_is_better) if actual.size else []
  if len(picked) < 2 or not np.isfinite(behaviour_value):
    return float('nan')
  spread = float(np.std(actual[picked]))
  if spread == 0.0:
    return float('nan')
  return float((actual[picked].max() - behaviour_value) / spread)


def _normalise(regret, best):
  with np.errstate(divide='ignore', invalid='ignore'):
    return np.where(best != 0, regret / np.abs(best), np.nan)


def normalized_regret_at_k(statistic, actual, k: int,
                           higher_is_better: bool = True) -> float:
  """regret@k divided by |best actual value|."""
  regret = regret_at_k(statistic, actual, k, higher_is_better)
  best = np.max(actual) if np.size(actual) else np.nan
  return float(_normalise(regret, best))


def median_regret(actual) -> float:
  """Regret of picking the policy of median value: max - median."""
  actual = np.asarray(actual, dtype=np.float64)
  if not actual.size:
    return float('nan')
  return float(actual.max() - np.median(actual))


def normalized_median_regret(actual) -> float:
  """Median-policy regret divided by |best actual value|."""
  if not np.size(actual):
    return float('nan')
  return float(_normalise(median_regret(actual), np.max(actual)))


def abs_error(estimate, actual) -> float:
  """Mean absolute error |estimate - actual| over policies."""
  estimate, actual = _as_arrays(estimate, actual)
  return float(np.mean(np.abs(estimate - actual))) if actual.size else np.nan


def overestimation(estimate, actual) -> float:
  """Mean signed over-estimation, estimate - actual, over policies."""
  estimate, actual = _as_arrays(estimate, actual)
  return float(np.mean(estimate - actual)) if actual.size else np.nan


def _average_ranks(x):
  """Ranks 1..N along axis 1 of [R, N], ties sharing their average rank.

  The same as `scipy.stats.rankdata(x, axis=1)`, vectorised over rows (scipy
  loops over them in Python, too slow for 1000 resamples of many groups).
  """
  n = x.shape[1]
  order = np.argsort(x, axis=1, kind='stable')
  ordered = np.take_along_axis(x, order, axis=1)
  starts = np.ones_like(ordered, dtype=bool)
  starts[:, 1:] = ordered[:, 1:] != ordered[:, :-1]
  ends = np.ones_like(starts)
  ends[:, :-1] = starts[:, 1:]
  position = np.arange(n)
  first = np.maximum.accumulate(np.where(starts, position, 0), axis=1)
  last = np.minimum.accumulate(
      np.where(ends, position, n - 1)[:, ::-1], axis=1)[:, ::-1]
  ranks = np.empty(x.shape, dtype=np.float64)
  np.put_along_axis(ranks, order, (first + last) / 2.0 + 1.0, axis=1)
  return ranks


def _rowwise_spearman(statistic, actual):
  """Spearman of each row pair of [R, N] arrays (average ranks for ties)."""
  rs = _average_ranks(statistic)
  ra = _average_ranks(actual)
  rs -= rs.mean(axis=1, keepdims=True)
  ra -= ra.mean(axis=1, keepdims=True)
  denominator = np.sqrt((rs**2).sum(axis=1) * (ra**2).sum(axis=1))
  with np.errstate(divide='ignore', invalid='ignore'):
    return np.where(denominator > 0, (rs * ra).sum(axis=1) / denominator,
                    np.nan)


def _rowwise_normalized_regret(statistic, actual, k):
  """Normalised regret@k of each row pair of [R, N] arrays."""
  key = np.where(np.isnan(statistic), np.inf, -statistic)
  order = np.argsort(key, axis=1, kind='stable')[:, :k]
  best = actual.max(axis=1)
  picked = np.take_along_axis(actual, order, axis=1).max(axis=1)
  return _normalise(best - picked, best)


def _interval(samples, confidence):
  samples = samples[np.isfinite(samples)]
  if not samples.size:
    return (float('nan'), float('nan'))
  tail = 100 * (1 - confidence) / 2
  low, high = np.percentile(samples, [tail, 100 - tail])
  return (float(low), float(high))


def bootstrap_intervals(statistic, actual, ks: Sequence[int] = DEFAULT_K,
                        higher_is_better: bool = True,
                        num_resamples: int = BOOTSTRAP_RESAMPLES,
                        confidence: float = CONFIDENCE,
                        seed: int = 0) -> Dict[str, object]:
  """Bootstrap percentile intervals over the policy set.

  Args:
    statistic: [N] statistic of each policy.
    actual: [N] actual value of each policy.
    ks: the k of each normalised regret@k interval.
    higher_is_better: False ranks the statistic ascending.
    num_resamples: resamples of the N policies, with replacement.
    confidence: coverage of the interval, e.g. 0.95 for 2.5 to 97.5 %.
    seed: the resampling seed; the same seed gives the same intervals.

  Returns:
    `{"spearman": (low, high), "normalized_regret_at_k": {k: (low, high)}}`,
    NaN bounds when the metric is undefined on every resample.
  """
  statistic, actual = _as_arrays(statistic, actual)
  nan = (float('nan'), float('nan'))
  if statistic.size < 2:
    return {'spearman': nan, 'normalized_regret_at_k': {k: nan for k in ks}}
  rng = np.random.default_rng(seed)
  index = rng.integers(0, statistic.size, size=[num_resamples, statistic.size])
  sample_statistic = statistic[index] * (1.0 if higher_is_better else -1.0)
  sample_actual = actual[index]
  return {
      'spearman': _interval(
          _rowwise_spearman(sample_statistic, sample_actual), confidence),
      'normalized_regret_at_k': {
          k: _interval(_rowwise_normalized_regret(
              sample_statistic, sample_actual, k), confidence) for k in ks},
  }


def split_halves(returns: Optional[Sequence[float]]) -> Optional[List[float]]:
  """[mean of the even, mean of the odd] episodes' returns (the report's
  split-half check of the ground truth); None for fewer than 2 returns."""
  if not returns or len(returns) < 2:
    return None
  even, odd = list(returns[0::2]), list(returns[1::2])
  return [sum(even) / len(even), sum(odd) / len(odd)]
