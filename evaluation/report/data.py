"""The report's tables: statistics per policy, metrics per group, selections.

Works on the report's policies (`evaluation.report.records.ReportPolicy`;
their JSON is report.json's policy objects, docs/contracts.md). Statistic
keys are flat: `v_s0`, `soft_opc_p50` (one per Soft OPC threshold found in the
data), `avg_q`, `td_err`. A policy without a statistic (FQE not finished yet)
or without ground truth is left out of the metrics that need it, so a report
rendered mid-sweep is correct for what is finished. A critic source no
policy has (ORL of a sweep of policies trained elsewhere, which have no
critic of their own) is left out of every table (`critics`), so the report
shows no columns, rows or panels that could only be empty. The
recommendation and the strategies compared for it are
`evaluation.report.recommendation`'s.
"""

import math
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from agents import statistics
from common import critics as critics_lib
from common import numbers as numbers_lib
from evaluation import metrics
from evaluation.report import records

ALL = 'all'
SOFT_OPC = records.SOFT_OPC
# Paper order for the algorithms it names; others follow, sorted.
KNOWN_ALGORITHMS = ('bc', 'crr', 'd4pg')
# A policy trained elsewhere (`common.critics.EXTERNAL`) has OPE statistics
# only, no hyperparameters and no learner steps of ours; its group comes after
# the algorithms trained here.
NO_ORL_NOTE = ('ORL statistics do not exist for policies trained elsewhere '
               '(they have no critic of their own), so only OPE (FQE) '
               'statistics are shown.')


# A finite real number (not a bool): a value the report can use.
is_number = numbers_lib.is_number
Policies = Sequence[records.ReportPolicy]


def algorithms(policies: Policies) -> List[str]:
  """Algorithm names found in the data, the paper's first, external last."""
  return ordered_algorithms(p.algorithm for p in policies)


def ordered_algorithms(names) -> List[str]:
  """The distinct algorithm names, the paper's first, external last."""
  names = set(names)
  known = [a for a in KNOWN_ALGORITHMS if a in names]
  last = [critics_lib.EXTERNAL] if critics_lib.EXTERNAL in names else []
  return known + sorted(names - set(known) - set(last)) + last


def critics(policies: Policies) -> List[str]:
  """The critic sources of CRITICS that at least one policy has.

  The others would be columns, metric rows and figure panels with nothing
  in them: ORL when every policy was trained elsewhere, either source
  before FQE has reported for any policy (ORL arrives with OPE).
  """
  return [c for c in critics_lib.CRITICS if any(p.has_critic(c) for p in policies)]


def notes(policies: Policies) -> List[str]:
  """Sentences the report states about its content, shown near its top.

  Policies trained elsewhere lack ORL statistics by nature, not because
  their evaluation has not finished; the report says so, so that a reader
  does not wait for them. With no ORL at all it is NO_ORL_NOTE; in a mixed
  sweep, which policies the ORL metrics are over.
  """
  external = [p for p in policies
              if p.is_external and not p.has_critic(critics_lib.ORL)]
  if not external:
    return []
  with_orl = sum(p.has_critic(critics_lib.ORL) for p in policies)
  if not with_orl:
    return [NO_ORL_NOTE]
  return [f'ORL statistics do not exist for the {len(external)} policies '
          'trained elsewhere (they have no critic of their own), so their '
          'ORL cells are empty and every ORL metric is over the '
          f'{with_orl} policies trained here that have them.']


def soft_opc_keys(policies: Policies) -> List[str]:
  """Soft OPC threshold keys ('p50', ...) of any policy, by percentile."""
  keys = set()
  for policy in policies:
    for stats in (policy.statistics or {}).values():
      keys.update(((stats or {}).get(SOFT_OPC) or {}).keys())

  def percentile(key):
    try:
      return (float(key.lstrip('p')), key)
    except ValueError:
      return (math.inf, key)

  return sorted(keys, key=percentile)


def statistic_keys(policies: Policies) -> List[str]:
  """Flat statistic keys in the paper's order."""
  return (['v_s0'] + [f'{SOFT_OPC}_{k}' for k in soft_opc_keys(policies)] +
          ['avg_q', 'td_err'])


def critic_keys(policies: Policies, critic: str) -> List[str]:
  """The flat statistic keys `critic` gives (`critics.STATISTICS`): all of
  `statistic_keys` for ORL and OPE, V(s0) alone for the model."""
  only = critics_lib.STATISTICS.get(critic)
  return [k for k in statistic_keys(policies)
          if only is None or base_statistic(k) in only]


def base_statistic(key: str) -> str:
  return SOFT_OPC if key.startswith(SOFT_OPC + '_') else key


def higher_is_better(key: str) -> bool:
  return base_statistic(key) not in statistics.LOWER_IS_BETTER


def soft_opc_threshold(policies: Policies, critic: str,
                       key: str) -> Optional[float]:
  """The return threshold behind a Soft OPC key (the same for all policies)."""
  for policy in policies:
    stats = policy.critic_statistics(critic)
    entry = (stats.get(SOFT_OPC) or {}).get(key[len(SOFT_OPC) + 1:])
    if entry and is_number(entry.get('threshold')):
      return float(entry['threshold'])
  return None


def groups(policies) -> List[str]:
  return algorithms(policies) + [ALL]


def in_group(policy: records.ReportPolicy, group: str) -> bool:
  return group == ALL or policy.algorithm == group


# x (or each of a list) as a float, None where it is not a finite number.
nan_to_none = numbers_lib.finite_or_none


def regrets(stat, actual, ks: Sequence[int],
            up: bool = True) -> Dict[str, Dict[str, Optional[float]]]:
  """`regret_at_k` and `normalized_regret_at_k`, keyed by str(k)."""
  return {
      'regret_at_k': {str(k): nan_to_none(
          metrics.regret_at_k(stat, actual, k, up)) for k in ks},
      'normalized_regret_at_k': {str(k): nan_to_none(
          metrics.normalized_regret_at_k(stat, actual, k, up)) for k in ks}}


def metric_entry(policies, critic: str, key: str, group: str,
                 ks: Sequence[int], num_resamples: int, confidence: float,
                 seed: int) -> Dict[str, Any]:
  """The `report.json` metric object of one (critic, statistic, algorithm)."""
  chosen = [p for p in policies if in_group(p, group) and p.has_ground_truth
            and not math.isnan(p.statistic(critic, key))]
  stat = np.array([p.statistic(critic, key) for p in chosen])
  actual = np.array([float(p.actual_value) for p in chosen])
  up = higher_is_better(key)
  entry = {
      'critic': critic, 'statistic': key, 'algorithm': group,
      'base_statistic': base_statistic(key), 'higher_is_better': up,
      'n_policies': len(chosen)}
  if base_statistic(key) == SOFT_OPC:
    entry['threshold'] = key[len(SOFT_OPC) + 1:]
    entry['threshold_value'] = soft_opc_threshold(policies, critic, key)
  if chosen:
    ci = metrics.bootstrap_intervals(stat, actual, ks, up, num_resamples,
                                     confidence, seed)
    entry.update({
        'spearman': nan_to_none(metrics.spearman(stat, actual, up)),
        'spearman_ci': nan_to_none(ci['spearman']),
        **regrets(stat, actual, ks, up),
        'normalized_regret_at_k_ci': {
            str(k): nan_to_none(ci['normalized_regret_at_k'][k])
            for k in ks},
        'median_regret': nan_to_none(metrics.median_regret(actual)),
        'normalized_median_regret': nan_to_none(
            metrics.normalized_median_regret(actual)),
    })
  else:
    entry.update({
        'spearman': None, 'spearman_ci': [None, None],
        'regret_at_k': {str(k): None for k in ks},
        'normalized_regret_at_k': {str(k): None for k in ks},
        'normalized_regret_at_k_ci': {str(k): [None, None] for k in ks},
        'median_regret': None, 'normalized_median_regret': None})
  is_value = key == 'v_s0' and chosen
  entry['abs_error'] = (nan_to_none(metrics.abs_error(stat, actual))
                        if is_value else None)
  entry['overestimation'] = (nan_to_none(metrics.overestimation(stat, actual))
                             if is_value else None)
  return entry


def metrics_table(policies, ks: Sequence[int] = metrics.DEFAULT_K,
                  num_resamples: int = metrics.BOOTSTRAP_RESAMPLES,
                  confidence: float = metrics.CONFIDENCE,
                  seed: int = 0) -> List[Dict[str, Any]]:
  """Metrics of every (critic, statistic, algorithm); [] without any truth.

  Only the critics some policy has (`critics`), and per algorithm only the
  critics some policy of it has: policies trained elsewhere have no ORL, so
  a mixed sweep has no ORL rows for their group (rows that could only be
  empty), and its ORL rows over all policies rank those trained here.
  """
  if not any(p.has_ground_truth for p in policies):
    return []
  return [metric_entry(policies, critic, key, group, ks, num_resamples,
                       confidence, seed)
          for critic in critics(policies) for key in critic_keys(policies,
                                                                  critic)
          for group in groups(policies)
          if group == ALL or any(in_group(p, group) and p.has_critic(critic)
                                 for p in policies)]


def best_soft_opc(metric_rows, policies) -> Dict[str, Optional[str]]:
  """Per critic, the Soft OPC key with the highest Spearman over all policies.

  This is how the paper reports Soft OPC ("we try different values for this
  threshold and pick the best one"); it uses ground truth, so the figures
  label it. Without ground truth (or all NaN) the first threshold is used.
  Only the critics some policy has.
  """
  keys = [f'{SOFT_OPC}_{k}' for k in soft_opc_keys(policies)]
  out = {}
  for critic in critics(policies):
    if not any(k in keys for k in critic_keys(policies, critic)):
      out[critic] = None  # the model gives no Soft OPC
      continue
    scores = {m['statistic']: m['spearman'] for m in metric_rows
              if m['critic'] == critic and m['algorithm'] == ALL
              and m['statistic'] in keys and m['spearman'] is not None}
    best = None
    for key in keys:  # First key wins ties.
      if key in scores and (best is None or scores[key] > scores[best]):
        best = key
    out[critic] = best or (keys[0] if keys else None)
  return out


def ranking(policies, critic: str, key: str) -> List[int]:
  """Indices of the policies that have the statistic, preferred first."""
  return ranked([p.statistic(critic, key) for p in policies],
                higher_is_better(key))


def ranked(values, up: bool = True) -> List[int]:
  """Indices of the finite values, preferred first (ties: the first given)."""
  values = np.asarray(values, dtype=np.float64).reshape(-1)
  order = metrics.selection_order(values, up)
  return [int(i) for i in order if np.isfinite(values[i])]


def best_policy(policies: Policies) -> Optional[records.ReportPolicy]:
  """The policy with the highest actual value (the first of ties)."""
  with_gt = [p for p in policies if p.has_ground_truth]
  return max(with_gt, key=lambda p: p.actual_value) if with_gt else None


def pick_entry(policy: records.ReportPolicy, critic: str, key: str,
               best_value: Optional[float]) -> Dict[str, Any]:
  """A picked policy: its id, estimate, actual value and (normalised) regret."""
  actual = policy.actual_value if policy.has_ground_truth else None
  regret = (best_value - actual
            if actual is not None and best_value is not None else None)
  return {
      'policy_id': policy.policy_id, 'algorithm': policy.algorithm,
      'estimate': nan_to_none(policy.statistic(critic, key)),
      'actual_value': actual, 'regret': regret,
      'normalized_regret': (regret / abs(best_value)
                            if regret is not None and best_value else None)}


def selection(policies) -> List[Dict[str, Any]]:
  """For every (critic, statistic), the policy it picks and its actual value.

  Only the critics some policy has.
  """
  best = best_policy(policies)
  best_value = best.actual_value if best else None
  out = []
  for critic in critics(policies):
    for key in critic_keys(policies, critic):
      order = ranking(policies, critic, key)
      entry = {'critic': critic, 'statistic': key}
      if order:
        entry.update(pick_entry(policies[order[0]], critic, key, best_value))
      else:
        entry.update({'policy_id': None, 'algorithm': None, 'estimate': None,
                      'actual_value': None, 'regret': None,
                      'normalized_regret': None})
      out.append(entry)
  return out


def fqe_rank_correlation(policies, fqe_curves) -> List[Dict[str, Any]]:
  """Spearman of OPE V(s0) against actual value at each FQE step count.

  A fit that stopped early (converged, its critic frozen) keeps its last
  estimate at the later step counts, so every point ranks the same
  policies: those whose curve has begun. `mean_v_s0` is their mean estimate.
  """
  if not fqe_curves:
    return []
  by_id = {p.policy_id: p for p in policies if p.has_ground_truth}
  curves: Dict[str, Dict[int, float]] = {}
  for point in fqe_curves:
    value = (point.get('statistics') or {}).get('v_s0')
    if point.get('policy_id') in by_id and is_number(value):
      curves.setdefault(point['policy_id'], {})[
          int(point['fqe_steps'])] = float(value)
  all_steps = sorted({s for curve in curves.values() for s in curve})
  out = []
  for steps in all_steps:
    at_steps = {}
    for policy_id, curve in curves.items():
      reached = [s for s in curve if s <= steps]
      if reached:
        at_steps[policy_id] = curve[max(reached)]
    for group in groups(list(by_id.values())):
      ids = [i for i in at_steps if in_group(by_id[i], group)]
      stat = [at_steps[i] for i in ids]
      actual = [by_id[i].actual_value for i in ids]
      out.append({'fqe_steps': steps, 'algorithm': group,
                  'statistic': 'v_s0', 'n_policies': len(ids),
                  'mean_v_s0': float(np.mean(stat)) if stat else None,
                  'spearman': nan_to_none(metrics.spearman(stat, actual))})
  return out


# Below this split-half Spearman the report warns that its ground truth does
# not rank the policies (rankings against it are then mostly noise).
RELIABLE_SPLIT_HALF = 0.5


def ground_truth_reliability(policies) -> Optional[Dict[str, Any]]:
  """How well the ground truth itself ranks the policies, per group.

  Each policy's ground-truth episodes split in two halves (even and odd
  episodes, the same environment seeds for every policy); the Spearman
  correlation of the policies' two half means says whether their actual
  values differ by more than the episodes' noise. Near 1 the ground truth
  ranks them; near 0 no statistic can be judged against it.

  Returns:
    None without two halves for three policies; otherwise {'groups': [{
    'algorithm', 'n_policies', 'split_half_spearman'}], 'episodes_per_half',
    'threshold', 'warning'} (warning: a sentence when the 'all' value is
    below RELIABLE_SPLIT_HALF, else None).
  """
  halved = [p for p in policies if p.has_ground_truth and
            isinstance(p.actual_value_halves, (list, tuple)) and
            len(p.actual_value_halves) == 2 and
            all(is_number(x) for x in p.actual_value_halves)]
  if len(halved) < 3:
    return None
  rows = []
  for group in groups(halved):
    members = [p for p in halved if in_group(p, group)]
    first = [p.actual_value_halves[0] for p in members]
    second = [p.actual_value_halves[1] for p in members]
    value = metrics.spearman(first, second) if len(members) >= 3 else None
    rows.append({'algorithm': group, 'n_policies': len(members),
                 'split_half_spearman': nan_to_none(value)})
  overall = next(r['split_half_spearman'] for r in rows
                 if r['algorithm'] == ALL)
  episodes = int(np.median([p.gt_episodes or 0 for p in halved]))
  warning = None
  if overall is None or overall < RELIABLE_SPLIT_HALF:
    # round() then + 0.0: -0.004 reads 0.00, not -0.00.
    shown = ('undefined' if overall is None else
             f'{round(overall, 2) + 0.0:.2f}')
    warning = (
        f'The ground truth does not rank these policies: their actual values '
        f'from even and odd episodes correlate at Spearman {shown} (below '
        f'{RELIABLE_SPLIT_HALF}), so their differences are mostly episode '
        f'noise and every ranking metric here is too; run more ground-truth '
        f'episodes (--gt_episodes, now {episodes}) or train policies that '
        f'differ more.')
  return {'groups': rows, 'episodes_per_half': episodes // 2,
          'threshold': RELIABLE_SPLIT_HALF, 'warning': warning}
