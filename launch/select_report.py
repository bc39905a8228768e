"""The report's active-selection section, from a sweep's workdir.

`write_workdir_report` puts it under report.json's `run.active_selection`
and evaluation/active/figures.py draws it:
  replay  regret against 0..200 online episodes for each strategy, replayed
          on the stored ground-truth returns (100 repetitions of 50 policies;
          skipped, with the reason, below REPORT_MIN_RETURNS returns per
          policy or with fewer than two policies);
  live    the live run's pick and episodes per policy (`ohs-select
          --online_episodes`), when it has any.
A replay takes seconds to a minute and the policy kernel's actions load
every snapshot, so the replay is cached in WORKDIR/selection/replay.json,
keyed by a digest of its inputs, and a partial (mid-sweep) report only reads
that cache, never computes.
"""

import hashlib
import json
import os
from typing import Any, Dict

from evaluation.active import replay as selection_replay
from launch import select_data
from launch import select_program

REPORT_BUDGET = 200
REPORT_REPETITIONS = 100
REPORT_SUBSET = 50
REPORT_MIN_RETURNS = 10
REPLAY_CACHE = os.path.join('selection', 'replay.json')


def selection_section(workdir: str, store, partial: bool = False
                      ) -> Dict[str, Any]:
  """{"replay": curves or None, "replay_skipped": why, "live": ... or None}."""
  out: Dict[str, Any] = {'replay': None, 'live': None}
  try:
    policies = select_data.workdir_policies(store)
  except ValueError as e:
    out['replay_skipped'] = str(e)
    return out
  try:
    out['replay'] = _cached_replay(workdir, policies, partial)
    if out['replay'] is None:
      out['replay_skipped'] = 'The sweep is still running.'
  except Exception as e:  # pylint: disable=broad-except
    # Never the report's end: a missing dataset, a snapshot TF cannot load.
    out['replay_skipped'] = str(e) if isinstance(e, ValueError) else (
        f'{type(e).__name__}: {e}')
  episodes = store.online_episodes()
  if episodes:
    try:
      out['live'] = select_program.live_summary(workdir, policies, episodes)
    except Exception as e:  # pylint: disable=broad-except
      # The policy set changed since the episodes, or its actions are gone.
      out['live_skipped'] = f'{type(e).__name__}: {e}'
  return out


def _cached_replay(workdir, policies, partial):
  counts = [len(policies.returns.get(p) or ()) for p in policies.policy_ids]
  if max(counts) < REPORT_MIN_RETURNS:
    raise ValueError(
        f'Replay needs at least {REPORT_MIN_RETURNS} ground-truth returns per '
        f'policy and the policies have at most {max(counts)}.')
  digest = hashlib.sha256(json.dumps(
      [policies.policy_ids, policies.ope.tolist(),
       [policies.returns.get(p) for p in policies.policy_ids],
       REPORT_BUDGET, REPORT_REPETITIONS, REPORT_SUBSET]).encode()).hexdigest()
  path = os.path.join(workdir, REPLAY_CACHE)
  if os.path.exists(path):
    with open(path) as f:
      cached = json.load(f)
    if cached.get('digest') == digest or partial:
      return cached['replay']
  if partial:
    return None
  policy_set = select_data.replay_policy_set(workdir, policies,
                                             REPORT_MIN_RETURNS)
  replay = selection_replay.summarise(selection_replay.replay(
      policy_set, budget=REPORT_BUDGET, repetitions=REPORT_REPETITIONS,
      subset=REPORT_SUBSET, seed=0))
  replay.update(repetitions=REPORT_REPETITIONS, policies=policy_set.num_policies,
                subset=min(REPORT_SUBSET, policy_set.num_policies),
                returns_per_policy=int(policy_set.returns.shape[1]))
  os.makedirs(os.path.dirname(path), exist_ok=True)
  with open(path + '.tmp', 'w') as f:
    json.dump({'digest': digest, 'replay': replay}, f)
  os.replace(path + '.tmp', path)
  return replay
