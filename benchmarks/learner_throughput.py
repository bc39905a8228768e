"""Learner throughput: our BC, CRR, D4PG against Acme 0.4.0's D4PGLearner.

Learner steps (updates) per second at batch 256 on cartpole_swingup-sized data
(5 observation dims, 1 action), for each (hidden size, num blocks). Acme's
own `acme.agents.tf.d4pg.learning.D4PGLearner` runs on the SAME networks (our
DeterministicPolicy and distributional Critic, CRR torso) and the same
in-memory tf.data pipeline (offline.tf_dataset, the sweep's local path), in
the same process. Learners are timed in
interleaved rounds (every learner once per round, median over rounds), so
load from other processes falls on all alike. Compilation is excluded: each
learner steps once before timing. TF runs on `--threads` threads (default 1,
intra- and inter-op), as a sweep learner node sized to one core does
(launch.nodes.LearnerWorker's default), which also keeps the comparison
independent of how busy the shared machine's other core is.

ratio = our D4PG / Acme D4PG at hidden 256, 1 block (the torso closest to
Acme's default 2x256 LayerNormMLP: two 256x256 layers per pass), also reported
per configuration (e.g. hidden 64, 2 blocks). Both learners compute the same
matmuls, so where those dominate (hidden 256, 2 blocks) the ratio is bounded
by the machine: the run also measures XLA's own matmul throughput (a chain of
256x256 matmuls) for comparison.

Usage: python benchmarks/learner_throughput.py [--quick] [--rounds N]
Writes benchmarks/results/learner_throughput.json.
"""

import argparse
import os
import sys
import time

import result_file  # benchmarks/result_file.py, beside this script

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

# pylint: disable=g-import-not-at-top
from agents import networks
import learners as learners_lib  # benchmarks/learners.py, beside this
# pylint: enable=g-import-not-at-top

RESULT = os.path.join(_ROOT, 'benchmarks', 'results',
                      'learner_throughput.json')
BATCH_SIZE = 256
OBSERVATION_SIZE = 5
ACTION_SIZE = 1
DATASET_SIZE = 10_000

def make_dataset():
  """Random transitions sampled by offline.tf_dataset, batched to 256."""
  from acme import types  # pylint: disable=g-import-not-at-top
  from offline import tf_dataset  # pylint: disable=g-import-not-at-top
  rng = np.random.RandomState(0)
  n, o, a = DATASET_SIZE, OBSERVATION_SIZE, ACTION_SIZE
  data = types.Transition(
      observation=rng.randn(n, o).astype(np.float32),
      action=rng.uniform(-1, 1, (n, a)).astype(np.float32),
      reward=rng.rand(n).astype(np.float32),
      discount=np.ones(n, np.float32),
      next_observation=rng.randn(n, o).astype(np.float32), extras=())
  return tf_dataset.transitions_dataset(data, BATCH_SIZE, seed=0)


def build(kind, hidden, blocks, dataset, steps_per_call, jit_compile):
  """A learner and the number of updates one `step()` performs."""
  support = networks.value_support((0.0, 1.0), 0.99)
  policy_kind = 'gaussian' if kind in ('bc', 'crr') else 'deterministic'
  policy, q = networks.make_networks(policy_kind, OBSERVATION_SIZE,
                                     ACTION_SIZE, hidden, blocks, support)
  if kind == 'acme_d4pg':
    return learners_lib.acme_d4pg(policy, q, dataset), 1
  return (learners_lib.ours(kind, policy, q, dataset, steps_per_call,
                        jit_compile), steps_per_call)


def matmul_gflops(size=256, steps=500):
  """GFLOP/s of a chain of [size, size] matmuls under XLA (the ceiling)."""
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  x = tf.random.normal([size, size])
  w = tf.Variable(tf.random.normal([size, size]) / size**0.5)

  @tf.function(jit_compile=True)
  def chain(x):
    body = lambda i, x: (i + 1, tf.tanh(tf.matmul(x, w)))
    return tf.while_loop(lambda i, _: i < steps, body, (0, x))[1]

  chain(x)
  t = time.time()
  chain(x).numpy()
  return round(steps * 2 * size**3 / (time.time() - t) / 1e9, 1)


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--quick', action='store_true',
                      help='D4PG and Acme only, at 64x2 and 256x1.')
  parser.add_argument('--rounds', type=int, default=None)
  parser.add_argument('--updates', type=int, default=None,
                      help='updates per learner per round')
  parser.add_argument('--steps_per_call', type=int, default=50)
  parser.add_argument('--no_jit', action='store_true')
  parser.add_argument('--threads', type=int, default=1,
                      help='TF intra- and inter-op threads (0: TF default)')
  args = parser.parse_args(argv)
  if args.threads:
    import tensorflow as tf  # pylint: disable=g-import-not-at-top
    tf.config.threading.set_intra_op_parallelism_threads(args.threads)
    tf.config.threading.set_inter_op_parallelism_threads(args.threads)

  if args.quick:
    kinds = ('acme_d4pg', 'd4pg')
    configs = [(64, 2), (256, 1)]
    rounds, updates = args.rounds or 5, args.updates or 100
  else:
    kinds = ('acme_d4pg', 'd4pg', 'bc', 'crr')
    configs = [(64, 1), (64, 2), (256, 1), (256, 2)]
    rounds, updates = args.rounds or 5, args.updates or 200
  command = 'python benchmarks/learner_throughput.py' + (
      ' --quick' if args.quick else '')

  dataset = make_dataset()
  start = time.time()
  learners = {}
  for hidden, blocks in configs:
    for kind in kinds:
      learner, per_step = build(kind, hidden, blocks, dataset,
                                args.steps_per_call, not args.no_jit)
      t = time.time()
      learner.step()  # Trace and compile outside the timing.
      print(f'{kind} {hidden}x{blocks}: compiled in {time.time() - t:.1f} s',
            flush=True)
      learners[(kind, hidden, blocks)] = (learner, per_step)

  rates = learners_lib.interleaved_rates(learners, rounds, updates)
  table = learners_lib.median_table(rates, 1)

  headline = table['256x1']
  result = {
      'name': 'learner_throughput',
      'metric': 'learner steps/s, D4PG, hidden 256, 1 block, batch 256',
      'ours': headline['d4pg'],
      'baseline': headline['acme_d4pg'],
      'ratio': headline['d4pg_ratio'],
      'unit': 'steps/s',
      'command': command,
      'per_config': table,
      'config_key': 'hidden x num_blocks (CRR residual blocks)',
      'batch_size': BATCH_SIZE,
      'steps_per_call': args.steps_per_call,
      'jit_compile': not args.no_jit,
      'tf_threads': args.threads or 'default',
      'rounds': rounds,
      'updates_per_round': updates,
      'xla_matmul_gflops': matmul_gflops(),
      'seconds': round(time.time() - start, 1),
  }
  result_file.write(RESULT, result)


if __name__ == '__main__':
  main()
