"""The bootstrap over a dataset's episodes, as weights on its transitions.

An FQE estimate is uncertain for two reasons: the critic is fitted to one
finite dataset, and V(s0) averages over that dataset's initial states. The
bootstrap (as in DOPE's FQE code, one fit per resample) captures both: each
replicate draws the dataset's E episodes with replacement and fits its own
critic to them. Here a replicate is the multinomial count of every episode in
its resample, so all replicates share the sampled batches: a transition of an
episode drawn c times weighs c in that replicate's loss (in expectation the
same loss as sampling the resample itself) and its initial state weighs c in
that replicate's V(s0). K replicates of P policies are then one stacked run
of K * P critics (`learning.FQELearner`).

Resamples depend on (seed, replicate) only and are the same for every
policy, so policies are compared on the same resamples.
"""

from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np
from scipy import stats as scipy_stats

from agents import critic_statistics


def episode_counts(num_episodes: int, num_replicates: int,
                   seed: int) -> np.ndarray:
  """Times each episode is drawn in each replicate's resample, [K, E].

  With one replicate there is no resampling: every count is 1.

  Args:
    num_episodes: E, episodes in the dataset.
    num_replicates: K.
    seed: the FQE seed.
  """
  if num_replicates == 1:
    return np.ones([1, num_episodes], np.float32)
  counts = [np.random.default_rng([seed, replicate]).multinomial(
      num_episodes, np.full(num_episodes, 1.0 / num_episodes))
            for replicate in range(num_replicates)]
  return np.asarray(counts, np.float32)


def replicate_v_s0(q_s0: np.ndarray, counts: np.ndarray) -> np.ndarray:
  """Each replicate's V(s0): Q(s0, pi(s0)) averaged over its resample.

  Args:
    q_s0: [K, E] every replicate critic's value of every episode's s0.
    counts: [K, E] episode counts of the replicates' resamples.

  Returns:
    [K] the count-weighted mean of each row.
  """
  return np.sum(q_s0 * counts, 1) / np.sum(counts, 1)


def normal_interval(center: float, std: float,
                    confidence: float) -> List[float]:
  """[center - z * std, center + z * std], z the two-sided normal quantile."""
  z = float(scipy_stats.norm.ppf(0.5 + confidence / 2))
  return [center - z * std, center + z * std]


def interval(replicates: np.ndarray,
             confidence: float) -> Dict[str, Optional[float]]:
  """Mean, standard deviation and a normal interval of replicate estimates.

  The interval is mean +- z * std with z the two-sided normal quantile of
  `confidence` (a percentile interval needs far more replicates than a CPU
  affords). With one replicate there is no spread: std and the interval
  are None.

  Args:
    replicates: [K] estimates.
    confidence: coverage, for example 0.9.

  Returns:
    {'mean', 'std', 'low', 'high'}.
  """
  replicates = np.asarray(replicates, np.float64)
  mean = float(np.mean(replicates))
  if replicates.size < 2:
    return {'mean': mean, 'std': None, 'low': None, 'high': None}
  std = float(np.std(replicates, ddof=1))
  low, high = normal_interval(mean, std, confidence)
  return {'mean': mean, 'std': std, 'low': low, 'high': high}


def _mean_statistics(member_stats: Sequence[critic_statistics.CriticStatistics]
                     ) -> critic_statistics.CriticStatistics:
  """The replicates' statistics averaged key by key (Soft OPC values too)."""
  mean = lambda values: float(np.mean(list(values)))
  return critic_statistics.CriticStatistics(
      v_s0=mean(s.v_s0 for s in member_stats),
      avg_q=mean(s.avg_q for s in member_stats),
      td_err=mean(s.td_err for s in member_stats),
      soft_opc={
          key: critic_statistics.SoftOPC(
              threshold=entry.threshold,
              value=mean(s.soft_opc[key].value for s in member_stats))
          for key, entry in member_stats[0].soft_opc.items()})


def estimate(replicate_v_s0: np.ndarray, confidence: float
             ) -> critic_statistics.CriticStatistics:
  """A policy's V(s0) and its `Replicates` from its replicates' V(s0)."""
  spread = interval(replicate_v_s0, confidence)
  ci = (None if spread['low'] is None else
        [spread['low'], spread['high']])
  return critic_statistics.CriticStatistics(
      v_s0=spread['mean'], replicates=critic_statistics.Replicates(
          v_s0_std=spread['std'], v_s0_ci=ci, confidence=confidence,
          v_s0_replicates=[float(v) for v in replicate_v_s0],
          num_replicates=int(len(replicate_v_s0))))


def policy_statistics(
    member_stats: Sequence[critic_statistics.CriticStatistics],
    replicate_v_s0: np.ndarray,
    confidence: float) -> critic_statistics.CriticStatistics:
  """One policy's statistics from those of its R replicate critics.

  V(s0) is the mean of the replicates' resample V(s0) (`replicate_v_s0`),
  with their standard deviation and interval; avg_q, td_err and Soft OPC
  are the means of the replicates' statistics on the whole dataset.

  Args:
    member_stats: R `statistics.compute_statistics` records.
    replicate_v_s0: [R] each replicate's V(s0) over its resample.
    confidence: the interval's coverage.
  """
  point = estimate(replicate_v_s0, confidence)
  return _mean_statistics(member_stats).replace(
      v_s0=point.v_s0, replicates=point.replicates)


# The keys a candidate's bootstrap lends its 'ope' statistics.
_BOOTSTRAP_KEYS = ('v_s0_std', 'v_s0_replicates', 'num_replicates',
                   'confidence')


def with_bootstrap(ope: Mapping[str, Any],
                   boot: Mapping[str, Any]) -> Dict[str, Any]:
  """A candidate's 'ope' statistics with its bootstrap's spread.

  Both are stored rows (`CriticStatistics.to_json()`, of any age), so this
  reads and returns JSON dicts; the keys it adds are `CriticStatistics`'
  `bootstrap` group. V(s0) stays the screen's estimate (FQE on the whole
  dataset, the one every policy has, so rankings compare like with like);
  the bootstrap gives its standard deviation and the normal interval around
  it, v_s0 +- z std with z from the bootstrap's confidence. The bootstrap's
  own mean and steps are kept as `v_s0_bootstrap_mean` and
  `bootstrap_fqe_steps`.
  """
  out = dict(ope)
  out.update({k: boot.get(k) for k in _BOOTSTRAP_KEYS})
  out['v_s0_bootstrap_mean'] = boot.get('v_s0')
  out['bootstrap_fqe_steps'] = boot.get('fqe_steps')
  out['bootstrap_converged'] = boot.get('converged')
  std, value = boot.get('v_s0_std'), ope.get('v_s0')
  if std is not None and value is not None:
    out['v_s0_ci'] = normal_interval(value, std, float(boot['confidence']))
  return out
