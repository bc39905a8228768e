#!/usr/bin/env python3
"""Where the dynamics model's rollouts leave the real dynamics, per policy.

  scripts/model_drift.py --workdir=WORKDIR [--policies=ID,ID] [--episodes=10]
                         [--noise=0,1]

For policies of a finished sweep (default: its best, median and worst by
actual value), prints in Markdown each one's mean reward per step in blocks of
steps, in real episodes of the task (seeds of the ground truth's range) and in
the sweep's kept model (WORKDIR/model, every member, the data's start states)
at each rollout noise (`DynamicsConfig.rollout_noise`: 0 steps to each
member's mean prediction, 1 samples its whole predicted spread), with the
discounted return of each. A model whose rewards fall away from the real ones
after a few steps is drifting, whatever its one-step likelihood.
"""

import argparse
import json
import os
import sys
from typing import List, Sequence

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(
    __file__))))
# pylint: disable=g-import-not-at-top,wrong-import-position
from common import quiet
# pylint: enable=g-import-not-at-top,wrong-import-position

BLOCKS = ((0, 20), (20, 50), (50, 100), (100, 200), (200, 400), (400, 1000))


def real_rewards(snapshot, task: str, episodes: int,
                 time_limit=None) -> np.ndarray:
  """[steps] mean reward per step over `episodes` real episodes."""
  from offline import environments  # pylint: disable=g-import-not-at-top
  from offline import observations  # pylint: disable=g-import-not-at-top
  from offline import specs  # pylint: disable=g-import-not-at-top
  rows = []
  for i in range(episodes):
    env = environments.make_environment(
        task, seed=specs.GROUND_TRUTH_SEED_BASE + i, time_limit=time_limit)
    timestep, rewards = env.reset(), []
    while not timestep.last():
      observation = observations.flatten_observation(timestep.observation)
      timestep = env.step(snapshot.policy_fn(observation[None])[0])
      rewards.append(timestep.reward)
    env.close()
    rows.append(rewards)
  return np.mean(np.asarray(rows, np.float64), 0)


def block_means(rewards: np.ndarray) -> List[float]:
  """The mean reward of each block of BLOCKS that the episode reaches."""
  return [float(np.mean(rewards[a:b])) for a, b in BLOCKS if a < len(rewards)]


def default_policies(report) -> List[str]:
  """The best, median and worst policy by actual value (else the first 3)."""
  known = [p for p in report['policies'] if p.get('actual_value') is not None]
  if not known:
    return [p['policy_id'] for p in report['policies'][:3]]
  known.sort(key=lambda p: -p['actual_value'])
  picks = [known[0], known[len(known) // 2], known[-1]]
  return list(dict.fromkeys(p['policy_id'] for p in picks))


def table(rows) -> List[str]:
  """Markdown: one line per (policy, source)."""
  heads = [f'{a}-{b}' for a, b in BLOCKS]
  lines = ['| policy | rewards of | discounted return | mean reward, steps ' +
           ' / '.join(heads) + ' |', '| --- | --- | --- | --- |']
  for policy_id, source, value, blocks in rows:
    lines.append(f'| {policy_id} | {source} | {value:.2f} | ' +
                 ' / '.join(f'{x:.3f}' for x in blocks) + ' |')
  return lines


def main(argv: Sequence[str] = None) -> int:
  parser = argparse.ArgumentParser(
      description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('--workdir', required=True)
  parser.add_argument('--policies', default='',
                      help='Policy ids, comma-separated (default: the best, '
                      'median and worst by actual value).')
  parser.add_argument('--episodes', type=int, default=10,
                      help='Real episodes per policy.')
  parser.add_argument('--noise', default='0,1',
                      help='Rollout noise scales, comma-separated.')
  args = parser.parse_args(argv)
  quiet.configure()
  # pylint: disable=g-import-not-at-top
  from agents import snapshots
  from agents.dynamics import evaluate
  from agents.dynamics import rollout
  from agents.dynamics import saving
  from launch import results_store
  from offline import dataset as dataset_lib
  # pylint: enable=g-import-not-at-top
  store = results_store.ResultsStore(
      results_store.results_path(args.workdir), readonly=True)
  run = store.run_config()
  if run is None:
    parser.error(f'{args.workdir} holds no sweep (no results.sqlite run).')
  with open(os.path.join(args.workdir, 'report', 'report.json')) as f:
    report = json.load(f)
  task, discount = run['task'], float(run['discount'])
  ids = [p for p in args.policies.split(',') if p] or default_policies(report)
  model = saving.load_model(os.path.join(args.workdir, 'model'))
  config = saving.load_meta(os.path.join(args.workdir, 'model'))['config']
  dataset = dataset_lib.load_dataset(run['dataset']['path'], task)
  starts = rollout.start_states(dataset.episodes.initial_observations,
                                config.get('num_starts'))
  horizon = evaluate.episode_steps(task, run.get('time_limit'))
  rows = []
  for policy_id in ids:
    snapshot = snapshots.load_snapshot(
        os.path.join(args.workdir, 'policies', policy_id))
    real = real_rewards(snapshot, task, args.episodes, run.get('time_limit'))
    weights = discount ** np.arange(len(real))
    rows.append((policy_id, f'{args.episodes} real episodes',
                 float(weights @ real), block_means(real)))
    for noise in (float(x) for x in args.noise.split(',') if x):
      curve = rollout.reward_curve(model, snapshot.policy_tf, starts, horizon,
                                   noise_scale=noise).mean(1)
      rows.append((policy_id, f'model, noise {noise:g}',
                   float(discount ** np.arange(horizon) @ curve),
                   block_means(curve)))
  print('\n'.join(table(rows)))
  return 0


if __name__ == '__main__':
  sys.exit(main())
