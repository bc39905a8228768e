"""The report's answer and how far to trust it: strategies, pick, intervals.

Users run a sweep for one answer, which policy to deploy, so the report puts
every strategy of `evaluation.selection` side by side on the same policies
(each one's pick and its regret@k over all algorithms and within each),
recommends by one of them with a one-sentence reason, and says how far the
FQE estimates behind it can be trusted: the share of policies whose actual
value lies inside its bootstrap interval (calibration) and which policies'
FQE stopped at its cap before it converged.

Works on the report's policies (`evaluation.report.records.ReportPolicy`). The bootstrap keys of an OPE
statistics dict (`v_s0_std`, `v_s0_ci`, `confidence`, `v_s0_replicates`,
`num_replicates`, `fqe_steps`, `converged`; docs/contracts.md) are optional:
without them (an older run, or one replicate) a policy has no interval, is
left out of the calibration, and every strategy falls back to its mean.
"""

from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np
from scipy import stats as scipy_stats

from common import critics
from evaluation import metrics
from evaluation.report import data as report_data
from evaluation.report import records
from evaluation import selection

STATISTIC = 'v_s0'
FALLS_BACK_TO_NEAR_DATA = selection.FALLS_BACK_TO_NEAR_DATA
# The model-based V(s0)'s interval: where one more member's would fall, 90%.
MODEL_INTERVAL_CONFIDENCE = 0.9
# The regret@k the page and the figure compare strategies by.
SHOWN_KS = (1, 5)


Policy = records.ReportPolicy


def v_s0_interval(policy: Policy,
                  critic: str = critics.OPE) -> Optional[List[float]]:
  """[low, high] of the policy's bootstrap V(s0) interval, None without one."""
  ci = policy.critic_statistics(critic).get('v_s0_ci')
  if (isinstance(ci, (list, tuple)) and len(ci) == 2 and
      all(report_data.is_number(x) for x in ci)):
    return [float(ci[0]), float(ci[1])]
  return None


def v_s0_std(policy: Policy) -> Optional[float]:
  """The bootstrap standard deviation of OPE V(s0), None without one."""
  std = policy.critic_statistics(critics.OPE).get('v_s0_std')
  return float(std) if report_data.is_number(std) else None


def fqe_status(policy: Policy) -> Dict[str, Any]:
  """`fqe_steps` (int) and `converged` (bool) of the policy's FQE, or None."""
  stats = policy.critic_statistics(critics.OPE)
  steps, converged = stats.get('fqe_steps'), stats.get('converged')
  return {'fqe_steps': int(steps) if report_data.is_number(steps) else None,
          'converged': converged if isinstance(converged, bool) else None}


def interval_confidence(policies) -> Optional[float]:
  """The nominal confidence of the policies' intervals (None if mixed/none)."""
  found = {float(p.critic_statistics(critics.OPE)['confidence'])
           for p in policies if v_s0_interval(p) and report_data.is_number(
               p.critic_statistics(critics.OPE).get('confidence'))}
  return found.pop() if len(found) == 1 else None


def ope_estimates(policies) -> selection.Estimates:
  """What the strategies see of the policies, in the policies' order."""
  return selection.Estimates.of(
      mean=[p.statistic(critics.OPE, STATISTIC) for p in policies],
      std=[np.nan if v_s0_std(p) is None else v_s0_std(p) for p in policies],
      replicates=_padded([
          p.critic_statistics(critics.OPE).get('v_s0_replicates') or []
          for p in policies]),
      orl=[p.statistic(critics.ORL, STATISTIC) for p in policies],
      data_distance=[p.data_distance for p in policies],
      model=[p.statistic(critics.MODEL, STATISTIC) for p in policies],
      model_std=[p.statistic(critics.MODEL, 'v_s0_std') for p in policies],
      model_members=_padded([
          p.critic_statistics(critics.MODEL).get('member_v_s0') or []
          for p in policies]))


def _padded(rows) -> np.ndarray:
  """[N, max length] of the rows' numbers, NaN-padded."""
  rows = [[float(v) for v in row if report_data.is_number(v)] for row in rows]
  out = np.full([len(rows), max(map(len, rows), default=0)], np.nan)
  for line, values in zip(out, rows):
    line[:len(values)] = values
  return out


def description(name: str, estimates: selection.Estimates) -> str:
  """The strategy's one-line description, as it ranks these policies.

  rank_consensus averages OPE and ORL ranks; without any ORL V(s0)
  (policies trained elsewhere have no critic of their own) it ranks by OPE
  alone, and its description says so rather than name a critic not there.
  """
  text = selection.STRATEGIES[name][1]
  if name == 'rank_consensus' and not np.isfinite(estimates.orl).any():
    text += ' (here the OPE ranks alone: no policy has ORL V(s0))'
  if name in FALLS_BACK_TO_NEAR_DATA and not selection.model_ranks(
      name, estimates):
    text = f'{selection.STRATEGIES["near_data_lcb"][1]} ({name} ' + (
        'without a model-based estimate: no policy has one)'
        if not np.isfinite(estimates.model).any() else
        'with the model-based estimate set aside: its ensemble members order '
        'the policies too differently, mean pairwise Spearman '
        f'{selection.model_agreement(estimates):.2f} against the '
        f'{selection.MODEL_AGREEMENT_THRESHOLD:g} the README\'s rule asks)')
  return text


def shown_ks(ks: Sequence[int]) -> List[int]:
  """The ks of SHOWN_KS the report has, or all of its ks if none."""
  return [k for k in ks if k in SHOWN_KS] or list(ks)


def _best_value(policies) -> Optional[float]:
  best = report_data.best_policy(policies)
  return best.actual_value if best else None


def _entry(policy, critic, score, best_value) -> Dict[str, Any]:
  """A pick: its estimate, score, interval, FQE status, actual value, regret."""
  return dict(report_data.pick_entry(policy, critic, STATISTIC, best_value),
              score=report_data.nan_to_none(score),
              interval=v_s0_interval(policy, critic),
              v_s0_std=v_s0_std(policy) if critic == critics.OPE else None,
              model_v_s0=report_data.nan_to_none(
                  policy.statistic(critics.MODEL, STATISTIC)),
              model_v_s0_std=report_data.nan_to_none(
                  policy.statistic(critics.MODEL, 'v_s0_std')),
              **fqe_status(policy))


def _actual(policies) -> np.ndarray:
  return np.array([p.actual_value if p.has_ground_truth
                   else np.nan for p in policies], dtype=np.float64)


def _group_regrets(policies, score, actual, group, ks,
                   behaviour_value=None) -> Dict[str, Any]:
  """regret@k, worst@k, SharpeRatio@k of ranking the group's policies by `score`.

  Over every policy of the group with ground truth, so regret is against
  the group's best even when the strategy ranks only some policies (NaN
  scores: the bootstrap candidates, the near half); its top k are taken
  among those it ranks (`n_ranked`).
  """
  mine = [i for i, p in enumerate(policies)
          if report_data.in_group(p, group) and np.isfinite(actual[i])]
  stat, values = score[mine], actual[mine]
  behaviour = (float(behaviour_value) if report_data.is_number(behaviour_value)
               else float('nan'))
  return dict(
      n_policies=len(mine), n_ranked=int(np.isfinite(stat).sum()),
      worst_at_k={str(k): report_data.nan_to_none(
          metrics.worst_at_k(stat, values, k)) for k in ks},
      sharpe_ratio_at_k={str(k): report_data.nan_to_none(
          metrics.sharpe_ratio_at_k(stat, values, k, behaviour)) for k in ks},
      **report_data.regrets(stat, values, ks))


def strategies(policies, ks: Sequence[int] = metrics.DEFAULT_K,
               recommended: str = selection.DEFAULT_STRATEGY,
               behaviour_value: Optional[float] = None
               ) -> List[Dict[str, Any]]:
  """Every strategy's pick, scores and regret@k (all and per algorithm).

  Args:
    policies: the report's policies.
    ks: the k of regret@k.
    recommended: the strategy the report recommends by (flagged).
    behaviour_value: J(pi_b), the data's mean discounted return, for
      SharpeRatio@k (None: not computed).

  Returns:
    One entry per strategy in `selection.STRATEGIES` order (those that rank
    by the model-based estimate only when some policy has one): `name`,
    `description`, `recommended`, `pick` (None when no policy has OPE V(s0)),
    `regret` {group: {n_policies, n_ranked, regret_at_k,
    normalized_regret_at_k, worst_at_k, sharpe_ratio_at_k}} over the
    policies with ground truth (None values without any), and `scores`
    {policy_id: score or None}.
  """
  estimates = ope_estimates(policies)
  best_value = _best_value(policies)
  actual = _actual(policies)
  out = []
  for name in selection.STRATEGIES:
    if not selection.available(name, estimates):
      continue  # a model strategy without model estimates
    score = selection.scores(name, estimates)
    i = selection.pick(score)
    out.append({
        'name': name, 'description': description(name, estimates),
        'recommended': name == recommended,
        'pick': (None if i is None else
                 _entry(policies[i], critics.OPE, score[i], best_value)),
        'regret': {g: _group_regrets(policies, score, actual, g, ks,
                                     behaviour_value)
                   for g in report_data.groups(policies)},
        'scores': {p.policy_id: report_data.nan_to_none(s)
                   for p, s in zip(policies, score)}})
  return out


def _why(strategy, policies, estimates, order) -> str:
  """One sentence: why this policy is the recommendation."""
  if strategy is None:
    return ('FQE has not finished for any policy yet, so this is the highest '
            'ORL V(s0), from the learners\' own critics; every strategy '
            'needs FQE\'s estimates.')
  has_model = (selection.model_ranks(strategy, estimates)
               if strategy in FALLS_BACK_TO_NEAR_DATA else
               selection.model_usable(estimates))
  if strategy == 'pessimistic_min' and has_model:
    reason = ((
        'the default strategy, by the rule the README gives'
        if strategy == selection.DEFAULT_STRATEGY else
        'the strategy this report was asked to use') + (
            ': FQE over-estimates the policies that act far from the data '
            'and the dynamics model the poor ones that act like it, so a '
            'policy counts by the lower of its two estimates'))
  elif strategy == 'model_mean' and has_model:
    reason = ('the strategy this report was asked to use: the dynamics '
              'model\'s rollouts alone' + (
                  '' if selection.model_agreement(estimates) is None else
                  ', whose members agree on the order here'))
  elif strategy in (selection.DEFAULT_STRATEGY, 'near_data_lcb'):
    reason = ('the default strategy, by the rule the README gives: FQE '
              'over-estimates the policies that act far from the data, so the '
              'pick trusts it only on the half of the policies nearest the '
              'data' + ('' if strategy in FALLS_BACK_TO_NEAR_DATA or
                        np.isfinite(estimates.model).any() else
                        ' (no policy has a model-based estimate)'))
  else:
    reason = 'the strategy this report was asked to use'
  near_rule = strategy == 'near_data_lcb' or (
      strategy in FALLS_BACK_TO_NEAR_DATA and not has_model)
  why = f'Ranked by {description(strategy, estimates)}, {reason}'
  needs_spread = near_rule or strategy in ('lower_confidence_bound',
                                           'replicate_quantile')
  if needs_spread and not np.isfinite(estimates.std).any():
    why += ('; no policy has bootstrap replicates, so a strategy that needs '
            'their spread ranks by the mean')
  elif (near_rule and np.isfinite(estimates.data_distance).any() and
        not (selection.near_data(estimates) &
             np.isfinite(estimates.std)).any()):
    why += ('; none of the policies near the data is a bootstrap candidate '
            '(the candidates are the highest OPE V(s0) of all), so they are '
            'ranked by their mean')
  highest = selection.pick(estimates.mean)
  if highest is not None and highest != order[0]:
    if highest in order:
      ranked = f'this strategy ranks at {order.index(highest) + 1}'
      if strategy in FALLS_BACK_TO_NEAR_DATA and has_model:
        ranked += (f' (its model-based V(s0) is '
                   f'{estimates.model[highest]:.4g})')
    elif near_rule and not selection.near_data(estimates)[highest]:
      ranked = (f'acts farther from the data (distance '
                f'{estimates.data_distance[highest]:.3g}) than half the '
                'policies, so this strategy does not rank it')
    else:
      ranked = 'this strategy does not rank (it has no bootstrap interval)'
    why += (f'; it passes over {policies[highest].policy_id}, whose mean '
            f'V(s0) {estimates.mean[highest]:.4g} is higher than the pick\'s '
            f'{estimates.mean[order[0]]:.4g} but which {ranked}')
  return why + '.'


# Real episodes the report suggests when the candidates are near-ties: A-OPS
# reached a mean normalised regret of 0.14 after 50 on its own cartpole
# policies (the reference's replay; RESULTS.md, active selection), and, from
# the model's V(s0) with the learned prior width, at most 0.032 after 50 on
# six of our reports and 0.10 on walker_walk's `long` grid
# (docs/active_selection.md, "Where the episodes start").
ONLINE_EPISODES = 50
ONLINE_COMMAND = f'ohs-select --workdir=WORKDIR --online_episodes={ONLINE_EPISODES}'


def decision(top: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
  """Whether the offline estimates single out the pick, in one sentence.

  The shortlist is the pick and every policy of the top k whose interval
  reaches the pick's lower end: offline, none of them can be ruled out in
  the pick's favour. Without the pick's interval there is no shortlist.

  Args:
    top: the recommendation's top k, pick first (`score_interval`, else
      `interval`: [low, high] or None).

  Returns:
    `shortlist` (policy ids, or None), `settled` (True when the shortlist
    is the pick alone), `sentence`, and `command` (the `ohs-select` run that
    settles a near-tie with real episodes, or None).
  """
  top = [dict(t, interval=t.get('score_interval') or t.get('interval'))
         for t in top]
  pick = top[0] if top else None
  if not pick or not pick.get('interval'):
    return {'shortlist': None, 'settled': None, 'command': None,
            'sentence': ('No interval for the pick, so the report cannot say '
                         'whether its estimate stands out; run the top '
                         f'{len(top)} online if you can.')}
  low = pick['interval'][0]
  shortlist = [t['policy_id'] for t in top
               if t.get('interval') and t['interval'][1] >= low]
  if len(shortlist) == 1:
    return {'shortlist': shortlist, 'settled': True, 'command': None,
            'sentence': ('No other candidate\'s interval reaches the pick\'s '
                         'lower end: offline, it stands out.')}
  return {'shortlist': shortlist, 'settled': False, 'command': ONLINE_COMMAND,
          'sentence': (f'The top {len(shortlist)} cannot be told apart '
                       'offline: their intervals reach the pick\'s lower end. '
                       f'{ONLINE_EPISODES} real episodes spent by active '
                       'selection settle it.')}


def model_interval(policy: Policy,
                   confidence: float = MODEL_INTERVAL_CONFIDENCE
                   ) -> Optional[List[float]]:
  """The model-based V(s0)'s interval: where one more member's would fall.

  Student's t prediction interval over the ensemble's E members, mean plus or
  minus t(1 - (1 - confidence) / 2, E - 1) * sqrt(1 + 1 / E) * their standard
  deviation (ddof 1): E members estimate their spread poorly, and the model's
  error is taken to be like one more member's. The point itself with a
  single member; None without the model's V(s0).
  """
  model = policy.statistic(critics.MODEL, STATISTIC)
  if not np.isfinite(model):
    return None
  members = policy.critic_statistics(critics.MODEL).get('member_v_s0') or []
  spread = policy.statistic(critics.MODEL, 'v_s0_std')
  if len(members) < 2 or not np.isfinite(spread):
    return [float(model), float(model)]
  count = len(members)
  half = (scipy_stats.t.ppf(1 - (1 - confidence) / 2, count - 1)
          * np.sqrt(1 + 1 / count) * spread)
  return [float(model - half), float(model + half)]


def score_interval(policy: Policy, strategy: str = selection.DEFAULT_STRATEGY
                   ) -> Optional[List[float]]:
  """The interval of a policy's score under `model_mean` or `pessimistic_min`.

  `model_mean`'s is `model_interval`. `pessimistic_min`'s, of min(OPE,
  model), comes from the OPE bootstrap interval (or the OPE V(s0) itself
  when the policy was not a bootstrap candidate) and `model_interval`: the
  minimum of two quantities lies between the minimum of their lower ends and
  that of their upper ends. None without both estimates.
  """
  if strategy not in FALLS_BACK_TO_NEAR_DATA:
    raise ValueError(f'strategy {strategy!r} has no score interval; choose '
                     f'one of {", ".join(FALLS_BACK_TO_NEAR_DATA)}.')
  both = _both_intervals(policy)
  if both is None:
    return None
  if strategy == 'model_mean':
    return both[1]
  (ope_low, ope_high), (model_low, model_high) = both
  return [min(ope_low, model_low), min(ope_high, model_high)]


def value_interval(policy: Policy) -> Optional[List[float]]:
  """The default's interval of a policy's value: both estimators' together.

  From the lower of the two estimators' lower ends to the higher of their
  upper ends (OPE's bootstrap interval, or its V(s0) without one, and
  `model_interval`): FQE's bias where a policy leaves the data is shared by
  every bootstrap replicate, and the model errs otherwise, so where the two
  disagree the value may lie anywhere between them. None without both.
  """
  both = _both_intervals(policy)
  if both is None:
    return None
  (ope_low, ope_high), (model_low, model_high) = both
  return [min(ope_low, model_low), max(ope_high, model_high)]


def _both_intervals(policy: Policy):
  """(OPE's interval, or its V(s0) twice; `model_interval`), or None."""
  ope = policy.statistic(critics.OPE, STATISTIC)
  model = model_interval(policy)
  if not np.isfinite(ope) or model is None:
    return None
  return tuple(v_s0_interval(policy) or (float(ope), float(ope))), model


def recommendation(policies, k: int = 5,
                   strategy: str = selection.DEFAULT_STRATEGY
                   ) -> Optional[Dict[str, Any]]:
  """The strategy's pick and top k (ORL V(s0) when no FQE has finished).

  Args:
    policies: the report's policies.
    k: how many of the best-ranked policies to list.
    strategy: a name of `selection.STRATEGIES`.

  Returns:
    `critic`, `statistic`, `strategy` (None on the ORL fallback),
    `description`, `fallback`, `why` (one sentence), `confidence` (of the
    intervals), `model_agreement` (`selection.model_agreement`), `policy`
    (the pick, with `interval`, `v_s0_std`, `score`,
    `fqe_steps`, `converged`), `top_k`, `n_ranked` and `decision`
    (`decision()`); None when no policy has either V(s0).

  Raises:
    ValueError: `strategy` is not a known strategy.
  """
  estimates = ope_estimates(policies)
  critic, score = critics.OPE, selection.scores(strategy, estimates)
  order = report_data.ranked(score)
  if not order:
    critic, score, strategy = critics.ORL, estimates.orl, None
    order = report_data.ranked(score)
  if not order:
    return None
  best_value = _best_value(policies)
  top = [dict(_entry(policies[i], critic, score[i], best_value), rank=r + 1,
              hparams=policies[i].hparams,
              learner_steps=policies[i].learner_steps)
         for r, i in enumerate(order[:k])]
  if (strategy in FALLS_BACK_TO_NEAR_DATA and
      np.isfinite(estimates.model).any()):
    usable = selection.model_ranks(strategy, estimates)
    for entry, i in zip(top, order):
      if usable:  # the decision compares the score intervals
        entry['score_interval'] = score_interval(policies[i], strategy)
      entry['value_interval'] = value_interval(policies[i])
  settle = decision(top) if strategy else {
      'shortlist': None, 'settled': None, 'command': None,
      'sentence': 'FQE has not finished, so nothing is settled yet.'}
  return {'critic': critic, 'statistic': STATISTIC, 'strategy': strategy,
          'decision': settle,
          'description': (description(strategy, estimates) if strategy
                          else 'the highest ORL V(s0)'),
          'fallback': strategy is None,
          'why': _why(strategy, policies, estimates, order),
          'confidence': interval_confidence(policies),
          'model_agreement': selection.model_agreement(estimates),
          'policy': top[0], 'top_k': top, 'n_ranked': len(order)}


def _inside_share(rows) -> Dict[str, Any]:
  inside = sum(low <= actual <= high for actual, (low, high) in rows)
  return {'n_policies': len(rows), 'n_inside': int(inside),
          'share_inside': inside / len(rows) if rows else None,
          'mean_width': (float(np.mean([h - l for _, (l, h) in rows]))
                         if rows else None)}


def calibration(policies) -> Dict[str, Any]:
  """Share of policies whose actual value lies in its interval.

  Over the policies with ground truth and an interval, bounds included, all
  together and per algorithm. The actual value is itself a mean over
  ground-truth episodes; its standard error is not added to the interval.

  Returns:
    `confidence` (the intervals' nominal one) and `by_algorithm` {group:
    {n_policies, n_inside, share_inside, mean_width}}, "all" included; with
    the model's V(s0), `default`: the same for the default's intervals
    (`value_interval`, given for every policy with both estimates), its
    `by_algorithm` and `candidates` (over the bootstrap candidates only),
    and `interval` (how it is made, in words).
  """
  out = {'confidence': interval_confidence(policies),
         'by_algorithm': _inside_by_group(policies, v_s0_interval)}
  if any(np.isfinite(p.statistic(critics.MODEL, STATISTIC))
         for p in policies):
    candidates = [p for p in policies if v_s0_interval(p)]
    out['default'] = {
        'interval': ('from the lower of the lower ends to the higher of the '
                     "upper ends of OPE's bootstrap interval (or its V(s0)) "
                     "and the model's prediction interval for one more "
                     'member'),
        'by_algorithm': _inside_by_group(policies, value_interval),
        'candidates': interval_share(candidates, value_interval)}
  return out


def interval_share(policies, interval) -> Dict[str, Any]:
  """{n_policies, n_inside, share_inside, mean_width} of `interval` (a
  policy -> [low, high] or None) over the policies with ground truth and
  an interval."""
  return _inside_share([(p.actual_value, ci)
                        for p, ci in _with_interval(policies, interval)])


def _with_interval(policies, interval):
  """(policy, its interval) for the policies with ground truth and one."""
  rows = [(p, interval(p)) for p in policies if p.has_ground_truth]
  return [(p, ci) for p, ci in rows if ci]


def _inside_by_group(policies, interval) -> Dict[str, Dict[str, Any]]:
  rows = _with_interval(policies, interval)
  return {g: _inside_share([(p.actual_value, ci) for p, ci in rows
                            if report_data.in_group(p, g)])
          for g in report_data.groups(policies)}


def convergence(policies) -> Dict[str, Any]:
  """How many policies' FQE converged, and which stopped at the cap.

  Returns:
    `n_fqe` (policies with OPE statistics), `n_reported` (of those, with a
    `converged` flag), `n_converged`, `n_not_converged` and `not_converged`
    [{policy_id, algorithm, fqe_steps}].
  """
  fqe = [p for p in policies if p.has_critic(critics.OPE)]
  status = [(p, fqe_status(p)) for p in fqe]
  reported = [(p, s) for p, s in status if s['converged'] is not None]
  stopped = [{'policy_id': p.policy_id, 'algorithm': p.algorithm,
              'fqe_steps': s['fqe_steps']}
             for p, s in reported if not s['converged']]
  return {'n_fqe': len(fqe), 'n_reported': len(reported),
          'n_converged': len(reported) - len(stopped),
          'n_not_converged': len(stopped), 'not_converged': stopped}
