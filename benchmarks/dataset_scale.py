"""FQE and the statistics at the paper's dataset sizes: time and memory.

cheetah_run and finger_turn_hard datasets in the paper hold 2000 episodes of
1000 steps, 2M transitions, 20x the 100-episode datasets this project has run
so far. This measures, on a synthetic cheetah-sized dataset (observation 17,
action 6, episodes of 1000 steps, s'_t = s_{t+1} within an episode), what a
sweep's FQE node does with it: vectorised FQE of P policies for a fixed
number of updates, then every policy's final statistics over all
transitions (FQE's `MemberStatistics`, the ORL statistics' code) and the
snapshot's own-critic statistics (`agents.statistics.compute_statistics`),
each at N transitions and at N / 20 in the same process:

  ours      seconds and peak-RSS growth at N transitions (default 2M)
  baseline  the same at N / 20 (100k: today's datasets)
  ratio     ours / baseline; 20 means the stage scales linearly with N

Each size runs in a fresh process (memory freed by one stage would otherwise
be reused by the next without showing), and each stage's peak is the
process's high-water mark (VmHWM) above its RSS before the stage, the mark
reset first (writing 5 to /proc/self/clear_refs). TF runs on one thread, as
a node sized to one core.

Usage: python benchmarks/dataset_scale.py [--quick] [--transitions N]
  --quick: 400k transitions against 20k (under 2 minutes).
Writes benchmarks/results/dataset_scale.json.
"""

import argparse
import json
import os
import subprocess
import sys
import time

import result_file  # benchmarks/result_file.py, beside this script

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

# pylint: disable=g-import-not-at-top,wrong-import-position
import tensorflow as tf

from agents import fqe
from agents import networks
from agents import statistics
from agents.fqe import synthetic
# pylint: enable=g-import-not-at-top,wrong-import-position

RESULT = os.path.join(_ROOT, 'benchmarks', 'results', 'dataset_scale.json')
OBS, ACT, LENGTH = 17, 6, 1000
NUM_POLICIES = 16
FQE_STEPS = 500


def _hwm_mib() -> float:
  with open('/proc/self/status') as f:
    for line in f:
      if line.startswith('VmHWM:'):
        return int(line.split()[1]) / 1024.
  return float('nan')


def _rss_mib() -> float:
  with open('/proc/self/status') as f:
    for line in f:
      if line.startswith('VmRSS:'):
        return int(line.split()[1]) / 1024.
  return float('nan')


def _reset_hwm() -> None:
  with open('/proc/self/clear_refs', 'w') as f:
    f.write('5')


def measure(fn):
  """(result, seconds, peak RSS above the RSS before, MiB)."""
  _reset_hwm()
  before = _rss_mib()
  start = time.perf_counter()
  out = fn()
  return out, time.perf_counter() - start, _hwm_mib() - before


def make_dataset(num_transitions: int, seed: int = 0):
  episodes = max(1, num_transitions // LENGTH)
  rng = np.random.default_rng(seed)
  observations = rng.normal(size=[episodes, LENGTH + 1, OBS]).astype(
      np.float32)
  actions = rng.uniform(-1, 1, size=[episodes, LENGTH, ACT]).astype(
      np.float32)
  rewards = rng.uniform(0, 1, size=[episodes, LENGTH]).astype(np.float32)
  return synthetic.from_episodes(observations, actions, rewards,
                                 terminal=False)


def policies():
  """P deterministic policies, each a different fixed linear map."""
  out = []
  for i in range(NUM_POLICIES):
    w = tf.constant(np.random.default_rng(i).normal(
        size=[OBS, ACT]).astype(np.float32) / np.sqrt(OBS))
    out.append(tf.function(lambda o, w=w: tf.tanh(tf.matmul(o, w))))
  return out


def stages(num_transitions: int):
  """Seconds and peak MiB of each stage on a dataset of that size."""
  dataset, load_s, load_mib = measure(lambda: make_dataset(num_transitions))
  config = fqe.FQEConfig(num_steps=FQE_STEPS, eval_every=FQE_STEPS)
  evaluated = policies()
  _, fqe_s, fqe_mib = measure(lambda: fqe.vectorized_fitted_q_evaluation(
      evaluated, dataset, config))
  support = networks.value_support((0.0, 1.0), 0.99)
  policy, critic = networks.make_networks('deterministic', OBS, ACT, 64, 1,
                                          support)
  q_fn = tf.function(lambda o, a: critic(o, a).mean())
  pi_fn = tf.function(policy.pi_e)
  _, orl_s, orl_mib = measure(lambda: statistics.compute_statistics(
      lambda o, a: q_fn(o, a).numpy(), lambda o: pi_fn(o).numpy(), dataset,
      0.99))
  return {'transitions': int(dataset.num_transitions),
          'dataset_mib': round(load_mib, 1), 'dataset_seconds': round(load_s, 2),
          'fqe_seconds': round(fqe_s, 2), 'fqe_peak_mib': round(fqe_mib, 1),
          'orl_statistics_seconds': round(orl_s, 2),
          'orl_statistics_peak_mib': round(orl_mib, 1)}


def _stages_in_a_fresh_process(num_transitions: int):
  done = subprocess.run(
      [sys.executable, os.path.abspath(__file__),
       f'--stage={num_transitions}'], capture_output=True, text=True,
      check=True)
  return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--quick', action='store_true',
                      help='400k transitions against 20k (under 2 minutes).')
  parser.add_argument('--transitions', type=int, default=2_000_000)
  parser.add_argument('--stage', type=int, default=None,
                      help=argparse.SUPPRESS)  # one size, in this process
  args = parser.parse_args(argv)
  tf.config.threading.set_intra_op_parallelism_threads(1)
  tf.config.threading.set_inter_op_parallelism_threads(1)
  if args.stage:
    print(json.dumps(stages(args.stage)))
    return 0
  large = 400_000 if args.quick else args.transitions
  small = _stages_in_a_fresh_process(large // 20)
  big = _stages_in_a_fresh_process(large)
  ratio = round(big['fqe_peak_mib'] / max(small['fqe_peak_mib'], 1e-9), 2)
  result_file.write(RESULT, {
      'name': 'dataset_scale',
      'metric': (f'peak RSS growth of vectorised FQE ({NUM_POLICIES} '
                 f'policies, {FQE_STEPS} updates, final statistics) at '
                 f'{large:,} transitions vs {large // 20:,}'),
      'ours': big['fqe_peak_mib'], 'baseline': small['fqe_peak_mib'],
      'ratio': ratio, 'unit': 'MiB',
      'command': 'python benchmarks/dataset_scale.py' +
                 (' --quick' if args.quick else ''),
      'large': big, 'small': small,
      'seconds_ratio': {
          k: round(big[k] / max(small[k], 1e-9), 2)
          for k in ('fqe_seconds', 'orl_statistics_seconds')},
  })
  return 0


if __name__ == '__main__':
  sys.exit(main())
