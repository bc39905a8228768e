#!/usr/bin/env python3
"""A-OPS's released cartpole_swingup policy set as an `ohs-select --replay` file.

  git clone https://github.com/google-deepmind/active_ops /tmp/active_ops
  python scripts/aops_replay_file.py --active_ops=/tmp/active_ops --output=/tmp/aops.npz
  ohs-select --replay=/tmp/aops.npz --repetitions=100 --budget=100 --subset=50

Active Offline Policy Selection (Konyushkova, Chen, Paine et al., NeurIPS 2021)
released, for 76 cartpole_swingup policies, 5000 sampled episode returns each
(`data/full_reward_samples.pkl`), their FQE estimates (`data/ope_values.pkl`)
and their actions on 1000 dataset states (`data/actions.pkl`, [76, 1] per
state). This script reads those three files of a checkout of their repository
and writes them in the replay format of `evaluation.active.replay`
(`returns` [P, M], `ope` [P], `actions` [S, P, A], `policy_ids` [P]), in the
order of their actions file, so that our selectors run on the very data their
paper's notebook used. The files are Python pickles: open only a checkout you
trust. Nothing of theirs is kept in this repository.
"""

import argparse
import os
import pickle
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from evaluation.active import replay  # pylint: disable=g-import-not-at-top,wrong-import-position

FILES = ('actions.pkl', 'full_reward_samples.pkl', 'ope_values.pkl')


def load_released_set(active_ops: str) -> replay.PolicySet:
  """The released policies of a checkout (its `data/` folder) as a PolicySet."""
  data = os.path.join(active_ops, 'data')
  missing = [f for f in FILES if not os.path.exists(os.path.join(data, f))]
  if missing:
    raise SystemExit(f'{data} lacks {", ".join(missing)}; give the root of a '
                     'checkout of github.com/google-deepmind/active_ops.')
  loaded = {}
  for name in FILES:
    with open(os.path.join(data, name), 'rb') as f:
      loaded[name] = pickle.load(f)
  actions = loaded['actions.pkl']
  index = actions['policy_keys']  # policy key -> column of each [P, A] array
  ids = sorted(index, key=index.get)
  returns = loaded['full_reward_samples.pkl']
  ope = loaded['ope_values.pkl']
  lacking = [p for p in ids if p not in returns or p not in ope]
  if lacking:
    raise SystemExit(f'{len(lacking)} policies of actions.pkl have no returns '
                     f'or OPE value (first: {lacking[0]}); the checkout is '
                     'incomplete.')
  stacked = np.stack([np.asarray(a, np.float32) for a in actions['actions']])
  return replay.make_policy_set(
      returns=np.stack([np.asarray(returns[p], np.float64) for p in ids]),
      ope=np.asarray([float(ope[p]) for p in ids]),
      actions=stacked[:, [index[p] for p in ids], :], policy_ids=ids)


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--active_ops', required=True,
                      help='Root of a checkout of google-deepmind/active_ops.')
  parser.add_argument('--output', required=True, help='The .npz to write.')
  args = parser.parse_args(argv)
  policy_set = load_released_set(args.active_ops)
  path = replay.save_replay_file(args.output, policy_set)
  print(f'{path}: {policy_set.num_policies} policies, '
        f'{policy_set.returns.shape[1]} returns each, '
        f'{policy_set.actions.shape[0]} states')


if __name__ == '__main__':
  main()
