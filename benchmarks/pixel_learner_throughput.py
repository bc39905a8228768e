"""Pixel learner throughput: our D4PG against Acme 0.4.0's D4PGLearner.

Learner steps (updates) per second at batch 256 on cartpole_swingup_pixels
observations ({'pixels': uint8 [64, 64, 3]}, 1 action). Acme's own
`acme.agents.tf.d4pg.learning.D4PGLearner` runs on the SAME networks (our
pixel DeterministicPolicy and distributional Critic from
`networks.make_task_networks`, each with its own `encoders.ImageEncoder`:
ConvTorso of three strided 3x3 convolutions of 32 channels, a linear layer to
64 features, then the CRR torso) and the same tf.data pipeline of uint8
frames.

Each learner runs in a process of its own, as a sweep's learner node does, so
that each gets the TensorFlow kernels its program would: TensorFlow reads
TF_ENABLE_ONEDNN_OPTS once, when it is imported. The baseline is Acme's
learner in a plain TF 2.8 process (oneDNN off, TF 2.8's default); ours is our
learner in a process that imported ohs (`common.quiet` turns oneDNN's
convolution kernels on, TF 2.9's default). A third process runs Acme's
learner with oneDNN on too, so the JSON also says how much of the ratio is
the kernels (`same_kernels_ratio`: ours / Acme, both with oneDNN). The
parent times the processes in interleaved rounds (each learner once per
round, the others idle waiting on their stdin; median over rounds), so load
from other processes falls on all alike; compilation is excluded; TF runs on
`--threads` threads (default 1, a learner node's share).

ratio = our D4PG / Acme D4PG (plain TF) steps/s at hidden 256, 1 block. Ours
runs with the pixel default jit_compile 'auto' = off (XLA's CPU convolutions
are slower than TF's own kernels: `conv_cost` measures one torso's forward
and backward both ways, with and without oneDNN) and `--steps_per_call`
updates per call.

Also measured without --quick (`fqe`): FQE critic updates/s for P stacked
pixel critics (`agents.fqe.learning.FQELearner`, one image encoder per
member, in-graph sampling of IndexedFrames) against P = 1, the per-member
encoders being the expensive part.

Usage: python benchmarks/pixel_learner_throughput.py [--quick]
Writes benchmarks/results/pixel_learner_throughput.json.
"""

import argparse
import collections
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
from agents import encoders
from agents import networks
import learners as learners_lib  # benchmarks/learners.py, beside this
from offline import specs
# pylint: enable=g-import-not-at-top,wrong-import-position

RESULT = os.path.join(_ROOT, 'benchmarks', 'results',
                      'pixel_learner_throughput.json')
TASK = 'cartpole_swingup_pixels'
BATCH_SIZE = 256
NUM_FRAMES = 2_000

def make_dataset(seed=0):
  """Random uint8 frames and transitions, sampled uniformly by tf.data."""
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  from acme import types  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(seed)
  n = NUM_FRAMES
  frames = tf.constant(rng.integers(0, 256, [n, 64, 64, 3], dtype=np.uint8))
  action = tf.constant(rng.uniform(-1, 1, [n, 1]).astype(np.float32))
  reward = tf.constant(rng.uniform(0, 1, n).astype(np.float32))

  def batch(index):
    return types.Transition(
        observation={'pixels': tf.gather(frames, index)},
        action=tf.gather(action, index), reward=tf.gather(reward, index),
        discount=tf.ones([BATCH_SIZE]),
        next_observation={'pixels': tf.gather(frames, (index + 1) % n)},
        extras=())
  return (tf.data.Dataset.random(seed=seed)
          .map(lambda x: tf.math.floormod(x, n))
          .batch(BATCH_SIZE, drop_remainder=True)
          .map(batch).prefetch(2))


def build(kind, hidden, blocks, dataset, steps_per_call):
  """A learner and the number of updates one `step()` performs."""
  spec = specs.task_spec(TASK)
  support = networks.value_support(spec.reward_range, 0.99)
  policy, q = networks.make_task_networks('deterministic', spec, hidden,
                                          blocks, support)
  if kind == 'acme_d4pg':
    return learners_lib.acme_d4pg(policy, q, dataset), 1
  from agents import registry  # pylint: disable=g-import-not-at-top
  if kind != 'd4pg':
    policy, q = networks.make_task_networks('gaussian', spec, hidden, blocks,
                                            support)
  jit = registry.resolve_jit('auto', has_images=True)
  return (learners_lib.ours(kind, policy, q, dataset, steps_per_call, jit),
          steps_per_call)


def conv_cost(repeats=3, jit_options=(False, True)):
  """Seconds per forward+backward of one ConvTorso at batch 256, TF vs XLA."""
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  torso = encoders.ConvTorso((64, 64, 3))
  images = tf.constant(np.random.default_rng(0).integers(
      0, 256, [BATCH_SIZE, 64, 64, 3], dtype=np.uint8))

  def grad(x):
    with tf.GradientTape() as tape:
      loss = tf.reduce_sum(tf.square(torso(x)))
    return tape.gradient(loss, torso.trainable_variables)
  out = {}
  for jit in jit_options:
    fn = tf.function(grad, jit_compile=jit)
    fn(images)
    times = []
    for _ in range(repeats):
      t = time.time()
      fn(images)[0].numpy()
      times.append(time.time() - t)
    out['xla' if jit else 'tf'] = round(float(np.median(times)), 3)
  return out


def fqe_rates(num_policies_list, rounds, updates, steps_per_call):
  """Critic updates/s of FQE with P stacked pixel critics, for each P."""
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  from agents import fqe  # pylint: disable=g-import-not-at-top
  from agents.fqe import learning  # pylint: disable=g-import-not-at-top
  from agents.fqe import policies as policies_lib  # pylint: disable=g-import-not-at-top
  from agents.fqe import synthetic  # pylint: disable=g-import-not-at-top
  dataset = synthetic.random_pixel_dataset(10, 100, task=TASK)
  spec = specs.task_spec(TASK)
  support = networks.value_support(spec.reward_range, 0.99)
  config = fqe.FQEConfig(batch_size=BATCH_SIZE,
                         steps_per_call=steps_per_call)
  learners = {}
  for p in num_policies_list:
    policies = []
    for seed in range(p):
      tf.random.set_seed(seed)
      policy, _ = networks.make_task_networks('deterministic', spec, 64, 1,
                                              support)
      policies.append(policies_lib.as_evaluated_policy(policy, seed))
    learner = learning.FQELearner(policies, dataset, config)
    t = time.time()
    learner.step()
    print(f'FQE P={p}: compiled in {time.time() - t:.1f} s', flush=True)
    learners[p] = learner
  rates = collections.defaultdict(list)
  for _ in range(rounds):
    for p, learner in learners.items():
      calls = max(1, updates // steps_per_call)
      t = time.time()
      for _ in range(calls):
        learner.step()
      rates[p].append(calls * steps_per_call / (time.time() - t))
  out = {}
  for p, values in rates.items():
    per_second = float(np.median(values))
    out[f'P={p}'] = {'updates_per_s': round(per_second, 3),
                     'critic_updates_per_s': round(p * per_second, 3)}
  base = out[f'P={num_policies_list[0]}']['critic_updates_per_s']
  for row in out.values():
    row['critic_rate_vs_P1'] = round(row['critic_updates_per_s'] / base, 2)
  return out


# The processes the parent times: name -> (learner kind, TF_ENABLE_ONEDNN_OPTS
# for its process; None: whatever importing ohs sets, as in a sweep).
PLAIN_TF = '0'  # TF 2.8's own default: what an Acme program runs with.
ONEDNN = '1'
PROCESSES = {
    'acme_d4pg': ('acme_d4pg', PLAIN_TF),
    'acme_d4pg_onednn': ('acme_d4pg', ONEDNN),
    'd4pg': ('d4pg', None),
    'd4pg_plain_tf': ('d4pg', PLAIN_TF),
    'bc': ('bc', None),
    'crr': ('crr', None),
}


def _set_threads(threads):
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  if threads:
    tf.config.threading.set_intra_op_parallelism_threads(threads)
    tf.config.threading.set_inter_op_parallelism_threads(threads)


def _reply(value):
  """One protocol line to the parent (stdout carries nothing else)."""
  sys.__stdout__.write(json.dumps(value) + '\n')
  sys.__stdout__.flush()


def worker(args):
  """A learner in this process: builds it, then times `run N` on request."""
  sys.stdout = sys.stderr  # Library prints must not reach the protocol.
  _set_threads(args.threads)
  if args.worker == 'conv':
    _reply(conv_cost(args.repeats, (False,) if args.quick else (False, True)))
    return
  if args.worker == 'fqe':
    _reply(fqe_rates(args.fqe_policies, args.rounds, args.updates,
                     args.steps_per_call))
    return
  learner, per_step = build(args.worker, args.hidden, args.blocks,
                            make_dataset(), args.steps_per_call)
  t = time.time()
  learner.step()  # Trace (and compile) outside the timing.
  print(f'{args.worker} {args.hidden}x{args.blocks} (oneDNN '
        f'{os.environ.get("TF_ENABLE_ONEDNN_OPTS")}): first step in '
        f'{time.time() - t:.1f} s', file=sys.stderr, flush=True)
  _reply({'ready': True, 'onednn': os.environ.get('TF_ENABLE_ONEDNN_OPTS')})
  for line in sys.stdin:
    calls = max(1, int(line) // per_step)
    start = time.time()
    for _ in range(calls):
      learner.step()
    _reply(calls * per_step / (time.time() - start))


def _spawn(worker_args, onednn, threads):
  env = dict(os.environ)
  env.pop('TF_ENABLE_ONEDNN_OPTS', None)
  if onednn is not None:
    env['TF_ENABLE_ONEDNN_OPTS'] = onednn
  return subprocess.Popen(
      [sys.executable, os.path.abspath(__file__), f'--threads={threads}']
      + worker_args, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
      text=True)


def _read(process):
  line = process.stdout.readline()
  if not line:
    raise RuntimeError(f'benchmark worker {process.args} died; see its '
                       'output above.')
  return json.loads(line)


def _once(worker_args, onednn, threads):
  """Runs a one-shot worker (conv, fqe) and returns its reply."""
  process = _spawn(worker_args, onednn, threads)
  try:
    return _read(process)
  finally:
    process.stdin.close()
    process.wait()


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--quick', action='store_true',
                      help='Acme (plain TF and oneDNN) and our D4PG at 256x1 '
                      'only, fewer rounds, the torso without XLA, no FQE.')
  parser.add_argument('--rounds', type=int, default=None)
  parser.add_argument('--updates', type=int, default=None,
                      help='updates per learner per round')
  parser.add_argument('--steps_per_call', type=int, default=4)
  parser.add_argument('--threads', type=int, default=1,
                      help='TF intra- and inter-op threads (0: TF default)')
  # A worker process's own flags (the parent sets them).
  parser.add_argument('--worker', default=None, help=argparse.SUPPRESS)
  parser.add_argument('--hidden', type=int, default=256, help=argparse.SUPPRESS)
  parser.add_argument('--blocks', type=int, default=1, help=argparse.SUPPRESS)
  parser.add_argument('--repeats', type=int, default=3, help=argparse.SUPPRESS)
  parser.add_argument('--fqe_policies', type=int, nargs='+', default=(1, 2),
                      help=argparse.SUPPRESS)
  args = parser.parse_args(argv)
  if args.worker:
    worker(args)
    return

  if args.quick:
    names = ('acme_d4pg', 'acme_d4pg_onednn', 'd4pg')
    configs = [(256, 1)]
    rounds, updates = args.rounds or 3, args.updates or 4
  else:
    names = tuple(PROCESSES)
    configs = [(64, 1), (256, 1)]
    rounds, updates = args.rounds or 5, args.updates or 8
    fqe_policies, fqe_rounds = (1, 4, 8), rounds
  command = 'python benchmarks/pixel_learner_throughput.py' + (
      ' --quick' if args.quick else '')

  start = time.time()
  processes = {}
  try:
    for hidden, blocks in configs:
      for name in names:
        kind, onednn = PROCESSES[name]
        processes[(name, hidden, blocks)] = _spawn(
            [f'--worker={kind}', f'--hidden={hidden}', f'--blocks={blocks}',
             f'--steps_per_call={args.steps_per_call}'], onednn, args.threads)
    kernels = {key[0]: _read(p)['onednn'] for key, p in processes.items()}
    rates = collections.defaultdict(list)
    for _ in range(rounds):
      for key, process in processes.items():
        process.stdin.write(f'{updates}\n')
        process.stdin.flush()
        rates[key].append(_read(process))
  finally:
    for process in processes.values():
      process.stdin.close()
      process.wait()
  table = learners_lib.median_table(rates, 3)
  for row in table.values():
    row['same_kernels_ratio'] = round(row['d4pg'] / row['acme_d4pg_onednn'],
                                      2)

  conv = {('onednn' if onednn == ONEDNN else 'plain_tf'): _once(
      ['--worker=conv', f'--repeats={2 if args.quick else 5}']
      + (['--quick'] if args.quick else []), onednn, args.threads)
           for onednn in (PLAIN_TF, ONEDNN)}
  fqe = None
  if not args.quick:
    fqe = _once(['--worker=fqe', f'--rounds={fqe_rounds}',
                 f'--updates={args.steps_per_call * 2}',
                 f'--steps_per_call={args.steps_per_call}', '--fqe_policies']
                + [str(p) for p in fqe_policies], None, args.threads)
    print('FQE', fqe, flush=True)
  headline = table['256x1']
  result = {
      'name': 'pixel_learner_throughput',
      'metric': ('learner steps/s, D4PG on 64x64x3 uint8 pixels, hidden 256, '
                 '1 block, batch 256, each learner in its own process'),
      'ours': headline['d4pg'],
      'baseline': headline['acme_d4pg'],
      'ratio': headline['d4pg_ratio'],
      'same_kernels_ratio': headline['same_kernels_ratio'],
      'unit': 'steps/s',
      'command': command,
      'per_config': table,
      'config_key': 'hidden x num_blocks (CRR residual blocks)',
      'processes': {name: {'learner': PROCESSES[name][0],
                           'TF_ENABLE_ONEDNN_OPTS': kernels[name]}
                    for name in names},
      'torso': 'ConvTorso: 3x (3x3 conv, 32 ch, stride 2, ReLU), linear 64, '
               'LayerNorm, tanh; one per network',
      'batch_size': BATCH_SIZE,
      'steps_per_call': args.steps_per_call,
      'jit_compile': False,
      'tf_threads': args.threads or 'default',
      'rounds': rounds,
      'updates_per_round': updates,
      'conv_torso_fwd_bwd_seconds': conv,
      'fqe_stacked_pixel_critics': fqe or 'not measured by --quick',
      'seconds': round(time.time() - start, 1),
  }
  result_file.write(RESULT, result)


if __name__ == '__main__':
  main()
