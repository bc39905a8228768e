"""Pixel FQE: the fit against the dataset-wide statistics at its curve points.

FQE of P pixel policies (`agents.fqe.learning.FQELearner`, batch 64, one
ConvTorso per critic) on a synthetic cartpole_swingup_pixels dataset of
uint8 64x64 frames. In the same process it times, for the same learner:

* `fit`: the FQE updates of a whole fit (`--steps`);
* `statistics`: one pass of the full statistics (V(s0), avg_q, td_err, Soft
  OPC over every transition: a critic and policy convolution per frame),
  `agents.fqe.run._full_statistics`;
* `check`: one cheap curve point (V(s0) over the initial states and the
  Bellman residual on a fixed sample), `FQELearner.check`.

A fit without a convergence rule records `NUM_POINTS` curve points. Before
check points, every point ran the full statistics (the baseline,
fit + 4 statistics); now the points before the last are checks and only the
last runs the statistics (ours, fit + 3 checks + 1 statistics). ratio =
baseline / ours wall time, both built from the same measured parts.

Usage: python benchmarks/pixel_fqe_statistics.py [--quick]
Writes benchmarks/results/pixel_fqe_statistics.json.
"""

import argparse
import os
import sys
import time

import result_file  # benchmarks/result_file.py, beside this script

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

# pylint: disable=g-import-not-at-top,wrong-import-position
from agents import networks
from offline import specs
# pylint: enable=g-import-not-at-top,wrong-import-position

RESULT = os.path.join(_ROOT, 'benchmarks', 'results',
                      'pixel_fqe_statistics.json')
TASK = 'cartpole_swingup_pixels'
NUM_POINTS = 4  # config.DEFAULT_NUM_EVALUATIONS: points of a fixed-length fit


def _seconds(fn):
  start = time.time()
  fn()
  return time.time() - start


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--quick', action='store_true',
                      help='20k frames, 2 policies, 200 updates')
  parser.add_argument('--threads', type=int, default=1)
  args = parser.parse_args(argv)
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  from agents import fqe  # pylint: disable=g-import-not-at-top
  from agents.fqe import synthetic  # pylint: disable=g-import-not-at-top
  from agents.fqe import learning  # pylint: disable=g-import-not-at-top
  from agents.fqe import policies as policies_lib  # pylint: disable=g-import-not-at-top
  from agents.fqe import run as run_lib  # pylint: disable=g-import-not-at-top
  tf.config.threading.set_intra_op_parallelism_threads(args.threads)
  tf.config.threading.set_inter_op_parallelism_threads(args.threads)
  episodes, length = (20, 1000) if args.quick else (100, 1000)
  num_policies, steps = (2, 200) if args.quick else (4, 2000)
  start = time.time()
  dataset = synthetic.random_pixel_dataset(episodes, length, task=TASK)
  spec = specs.task_spec(TASK)
  support = networks.value_support(spec.reward_range, 0.99)
  policies = []
  for seed in range(num_policies):
    tf.random.set_seed(seed)
    policy, _ = networks.make_task_networks('deterministic', spec, 64, 1,
                                            support)
    policies.append(policies_lib.as_evaluated_policy(policy, seed))
  config = fqe.FQEConfig(batch_size=64, num_steps=steps,
                         steps_per_call=min(500, steps))
  learner = learning.FQELearner(policies, dataset, config)
  learner.step(1)  # Trace outside the timing.
  learner.check()
  fit = _seconds(lambda: learner.step(steps - 1))
  check = _seconds(learner.check)
  stats = _seconds(lambda: run_lib._full_statistics(  # pylint: disable=protected-access
      learner, policies, dataset, config, list(range(num_policies))))
  baseline = fit + NUM_POINTS * stats
  ours = fit + (NUM_POINTS - 1) * check + stats
  frames = episodes * (length + 1)
  result_file.write(RESULT, {
      'name': 'pixel_fqe_statistics',
      'metric': (f'wall time of a fixed-length pixel FQE fit with its '
                 f'{NUM_POINTS} curve points, {num_policies} policies, '
                 f'{frames:,} frames, {steps} updates at batch 64'),
      'ours': round(ours, 1),
      'baseline': round(baseline, 1),
      'ratio': round(baseline / ours, 2),
      'unit': 's',
      'command': 'python benchmarks/pixel_fqe_statistics.py' + (
          ' --quick' if args.quick else ''),
      'fit_seconds': round(fit, 1),
      'full_statistics_seconds': round(stats, 1),
      'check_seconds': round(check, 2),
      'statistics_vs_fit': round(stats / fit, 2),
      'tf_threads': args.threads,
      'seconds': round(time.time() - start, 1),
  })


if __name__ == '__main__':
  main()
