"""Replay of active selection on stored returns: regret against the online budget.

Research on selection needs many runs of a selector, and each real episode
costs; replay draws the selector's episodes from returns stored in advance
(the ground-truth episodes of a sweep, or any policy set in one .npz), as the
A-OPS paper's protocol does. A repetition draws a random subset of K
policies; each episode given to policy i is one of i's M stored returns drawn
at random (with replacement). The draws are shared by the strategies of a
repetition (common random numbers: the j-th episode of policy i is the same
return whichever strategy asks for it), so their curves differ by their
choices, not by luck.

The true value of a policy is the mean of all its M stored returns; the raw
regret after b episodes is the best true value of the subset minus the true
value of the strategy's pick; normalised regret divides it by |best| as
evaluation.metrics does (the paper's normalisation).

The .npz format (`load_replay_file`): `returns` [P, M], `ope` [P], `actions`
[S, P, A] (optional; without it only the strategies without the kernel run),
and optionally `policy_ids` [P].
"""

import dataclasses
import os
from typing import Dict, Mapping, Optional, Sequence

import numpy as np

from common import numbers
from evaluation.active import aops as active_selection
from evaluation import policy_kernel

DEFAULT_BUDGET = 200
DEFAULT_REPETITIONS = 100
DEFAULT_SUBSET = 50


class ReplayError(ValueError):
  """A replay file or argument that does not fit, named in one sentence."""


@dataclasses.dataclass(frozen=True)
class PolicySet:
  """What replay needs of P policies.

  Attributes:
    returns: [P, M] discounted returns of M episodes per policy.
    ope: [P] OPE estimates.
    actions: [S, P, A] actions on shared states, or None.
    policy_ids: [P] names.
  """
  returns: np.ndarray
  ope: np.ndarray
  actions: Optional[np.ndarray]
  policy_ids: Sequence[str]

  @property
  def num_policies(self) -> int:
    return int(self.returns.shape[0])

  def true_values(self) -> np.ndarray:
    return self.returns.mean(axis=1)


def make_policy_set(returns, ope, actions=None, policy_ids=None,
                    where: str = 'the policy set') -> PolicySet:
  """Checks shapes and values; ReplayError naming `where` if they do not fit."""
  returns = np.asarray(returns, np.float64)
  ope = np.asarray(ope, np.float64)
  if returns.ndim != 2 or returns.shape[0] < 1 or returns.shape[1] < 1:
    raise ReplayError(f'returns in {where} has shape {returns.shape}; it must '
                      'be [P, M], M discounted returns of each of P policies.')
  p = returns.shape[0]
  if ope.shape != (p,):
    raise ReplayError(f'ope in {where} has shape {ope.shape} but returns has '
                      f'{p} policies; give one OPE estimate per policy.')
  if not (np.isfinite(returns).all() and np.isfinite(ope).all()):
    raise ReplayError(f'returns or ope in {where} holds NaN or infinite '
                      'values; give finite numbers.')
  if actions is not None:
    actions = np.asarray(actions, np.float32)
    if actions.ndim != 3 or actions.shape[1] != p:
      raise ReplayError(f'actions in {where} has shape {actions.shape}; it '
                        f'must be [S, {p}, A], each policy\'s action on the '
                        'same S states.')
  if policy_ids is None:
    policy_ids = [str(i) for i in range(p)]
  policy_ids = [str(x) for x in policy_ids]
  if len(policy_ids) != p:
    raise ReplayError(f'policy_ids in {where} has {len(policy_ids)} names for '
                      f'{p} policies.')
  return PolicySet(returns, ope, actions, policy_ids)


def load_replay_file(path: str) -> PolicySet:
  """Reads a replay .npz (see the module docstring)."""
  if not os.path.isfile(path):
    raise FileNotFoundError(f'{path} is not a file; give an .npz with '
                            'returns [P, M], ope [P] and actions [S, P, A].')
  try:
    data = np.load(path, allow_pickle=False)
  except (ValueError, OSError) as e:
    raise ReplayError(f'{path} is not a readable .npz file ({e}).') from e
  with data:
    missing = [k for k in ('returns', 'ope') if k not in data.files]
    if missing:
      raise ReplayError(f'{path} lacks {", ".join(missing)}; a replay file '
                        'holds returns [P, M], ope [P] and actions [S, P, A].')
    return make_policy_set(
        data['returns'], data['ope'],
        data['actions'] if 'actions' in data.files else None,
        data['policy_ids'] if 'policy_ids' in data.files else None,
        where=path)


def save_replay_file(path: str, policy_set: PolicySet) -> str:
  """Writes `policy_set` in the replay format; returns `path`."""
  arrays = {'returns': policy_set.returns, 'ope': policy_set.ope,
            'policy_ids': np.asarray(policy_set.policy_ids)}
  if policy_set.actions is not None:
    arrays['actions'] = policy_set.actions
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  np.savez(path, **arrays)
  return path


def default_strategies(policy_set: PolicySet) -> Sequence[str]:
  """Every strategy the set supports (the kernel ones need actions)."""
  if policy_set.actions is None:
    return (active_selection.GP_NO_KERNEL, active_selection.UNIFORM,
            active_selection.OPE_ARGMAX)
  return active_selection.STRATEGIES


def replay(policy_set: PolicySet, budget: int = DEFAULT_BUDGET,
           repetitions: int = DEFAULT_REPETITIONS,
           subset: Optional[int] = DEFAULT_SUBSET, seed: int = 0,
           strategies: Optional[Sequence[str]] = None,
           config: active_selection.GPConfig = active_selection.GPConfig()
           ) -> Dict[str, np.ndarray]:
  """Raw regret of each strategy after 0..budget episodes, per repetition.

  Repetition r draws from numpy's default_rng([seed, r]): first the subset
  of policies, then the [K, budget] indices of the returns handed out, so
  a seed gives the same numbers every time and any repetition can be re-run
  alone.

  Args:
    policy_set: the policies.
    budget: N, online episodes.
    repetitions: R.
    subset: K policies per repetition (None or more than P: all P).
    seed: the base seed.
    strategies: names (default `default_strategies`).
    config: the GP's hyperparameters.

  Returns:
    {name: [R, N + 1] raw regret}, also {'best_value': [R]}.
  """
  for name, value, low in (('budget', budget, 0),
                           ('repetitions', repetitions, 1)):
    if int(value) != value or value < low:
      raise ReplayError(f'{name}={value!r} must be an integer of at least '
                        f'{low}.')
  p = policy_set.num_policies
  k = p if subset is None else int(subset)
  if k < 1:
    raise ReplayError(f'subset={subset!r} must be at least 1 policy.')
  k = min(k, p)
  strategies = tuple(strategies or default_strategies(policy_set))
  distances = None
  if policy_set.actions is not None:
    distances = policy_kernel.action_distances(policy_set.actions)
  values = policy_set.true_values()
  m = policy_set.returns.shape[1]
  out = {name: np.zeros((repetitions, budget + 1)) for name in strategies}
  out['best_value'] = np.zeros(repetitions)
  for r in range(repetitions):
    rng = np.random.default_rng([seed, r])
    ids = np.sort(rng.choice(p, k, replace=False))
    draws = rng.integers(m, size=(k, max(budget, 1)))
    best = values[ids].max()
    out['best_value'][r] = best
    sub_distances = None if distances is None else distances[np.ix_(ids, ids)]
    chosen = active_selection.make_strategies(
        policy_set.ope[ids], sub_distances, config, strategies)
    for name, strategy in chosen.items():
      out[name][r] = best - values[ids[_picks(
          strategy, policy_set.returns[ids], draws, budget)]]
  return out


def _picks(strategy: active_selection.Strategy, returns: np.ndarray,
           draws: np.ndarray, budget: int) -> np.ndarray:
  """The strategy's pick after 0..budget episodes drawn from `returns`."""
  observations = active_selection.Observations(returns.shape[0])
  picks = np.zeros(budget + 1, np.int64)
  for b in range(budget + 1):
    decision = strategy.decide(observations)
    picks[b] = decision.pick
    if b < budget:
      i = decision.next
      observations.add(i, returns[i, draws[i, observations.counts[i]]])
  return picks


def summarise(regrets: Mapping[str, np.ndarray]) -> Dict[str, object]:
  """The `ohs-select --replay` JSON: budgets and each strategy's curves.

  Each strategy has mean_regret and median_regret (raw) and their
  normalised versions (divided by |best value| of each repetition), and
  `normalized_regret_ci`: the mean's 95% normal interval over repetitions.
  """
  best = np.abs(regrets['best_value'])
  names = [n for n in regrets if n != 'best_value']
  budget = regrets[names[0]].shape[1] - 1
  strategies = {}
  for name in names:
    raw = regrets[name]
    with np.errstate(invalid='ignore', divide='ignore'):
      normalised = np.where(best[:, None] > 0, raw / best[:, None], np.nan)
    half = 1.96 * normalised.std(axis=0, ddof=1) / np.sqrt(
        raw.shape[0]) if raw.shape[0] > 1 else np.zeros(budget + 1)
    mean = normalised.mean(axis=0)
    curves = {'mean_regret': raw.mean(axis=0),
              'median_regret': np.median(raw, axis=0),
              'mean_normalized_regret': mean,
              'median_normalized_regret': np.median(normalised, axis=0)}
    strategies[name] = {k: numbers.finite_or_none(list(v))
                        for k, v in curves.items()}
    strategies[name]['normalized_regret_ci'] = [
        numbers.finite_or_none(list(mean - half)),
        numbers.finite_or_none(list(mean + half))]
  return {'budget': list(range(budget + 1)), 'strategies': strategies}

