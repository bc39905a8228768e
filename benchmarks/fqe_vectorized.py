"""Vectorised FQE: wall time of K policies at once vs K single-policy runs.

For 16 policies (D4PG-style deterministic networks with different weights) on
a cartpole_swingup-shaped dataset (observation 5, action 1, random
behaviour), FQE runs two ways in the same process, same FQEConfig:

  sequential   16 calls of agents.fqe.fitted_q_evaluation, one per policy
               (the baseline: our own single-policy FQE)
  vectorised   one agents.fqe.vectorized_fitted_q_evaluation of all 16

Both include everything a caller waits for: building, XLA compilation,
pi_e(s') precomputation, the updates and the statistics at every curve point.
ratio = sequential time / vectorised time, at 2x64 (hidden 64, one residual
block: the CPU default) and 2x256. Also reported: steady-state updates/s of
single-policy FQE and of the vectorised learner (critic updates/s = K times
its updates/s; `per_critic_ratio` = critic updates/s over the single
policy's, what each member of an ensemble of critics costs), an Acme-style reference (critic.CriticUpdate, one update
per tf.function call fed by
offline.tf_dataset.make_iterator, no XLA), and V(s0) on constant reward 1
with time-limit ends (true value 100) after the default num_steps for target
periods 10 (the CPU default) and 100 (the paper's), the evidence for the CPU
default's period; without --quick also off-policy V(s0) of 4 policies with the
CPU default against period 100 run ten times longer (`stability()`).

Where the time goes (`flops`): the matmul FLOPs of one critic update
(forward and backward of the online critic, forward of the target) times the
measured updates/s gives the GFLOP/s each way reaches; the same run measures
XLA's own rate on the vectorised update's hidden-layer matmul
([16, 256, h] x [16, h, h]) and on a lone critic's ([256, h] x [h, h]), both
inside a compiled loop as the updates run. The stacked rate over a single
update's bounds what any vectorisation can gain on the updates themselves
(with the per-run fixed cost, the whole ratio: `amdahl_bound`); the stacked
rate over the lone one (`stacking_matmul_ratio`) is what stacking gains on
the matmuls alone. TF runs on --threads threads (default 1, as an
FQE node sized to one core does).

Usage: python benchmarks/fqe_vectorized.py [--quick]
Writes benchmarks/results/fqe_vectorized.json.
"""

import argparse
import json
import os
import sys
import time

import result_file  # benchmarks/result_file.py, beside this script

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

# pylint: disable=g-import-not-at-top,wrong-import-position
from agents import critic as critic_lib  # First: quiets TensorFlow's logs.
from agents import fqe
from agents import networks
from agents.fqe import initial_critic
from agents.fqe import learning
from agents.fqe import policies as policies_lib
from agents.fqe import synthetic
import numpy as np
from offline import tf_dataset
import tensorflow as tf
# pylint: enable=g-import-not-at-top,wrong-import-position

OUT = os.path.join(_ROOT, 'benchmarks', 'results', 'fqe_vectorized.json')


def make_dataset(num_episodes, length, seed=0):
  """Random states and actions; reward 0.8 + 0.2 tanh(s_0 - a) in [0.6, 1].

  Values (about 80) lie far from the critic's initial value (the support's
  middle, 50), so agreement means convergence, not the starting point.
  """
  rng = np.random.default_rng(seed)
  observations = rng.normal(size=[num_episodes, length + 1, 5])
  actions = rng.uniform(-1, 1, size=[num_episodes, length, 1])
  rewards = 0.8 + 0.2 * np.tanh(observations[:, :-1, 0] - actions[..., 0])
  return synthetic.from_episodes(observations, actions, rewards,
                                 terminal=False)


def make_policies(num_policies, seed=0):
  tf.random.set_seed(seed)
  policies = []
  for _ in range(num_policies):
    policy = networks.DeterministicPolicy(1, 64, 1)
    networks.create_variables(policy, None, 5, 1)
    policies.append(policy)
  return policies


def timed(fn):
  start = time.perf_counter()
  out = fn()
  return time.perf_counter() - start, out


def steady_rate(policies, dataset, config, seconds):
  """Updates/s of an FQELearner after its first (compiling) call."""
  evaluated = [policies_lib.as_evaluated_policy(p, i)
               for i, p in enumerate(policies)]
  learner = learning.FQELearner(evaluated, dataset, config)
  learner.step(config.steps_per_call)
  count, start = 0, time.perf_counter()
  while time.perf_counter() - start < seconds:
    learner.step(config.steps_per_call)
    count += config.steps_per_call
  return count / (time.perf_counter() - start)


def acme_style_rate(dataset, hidden_size, seconds, batch_size=256):
  """Updates/s of the plain shape: one CriticUpdate per call, Acme's loss."""
  support = initial_critic.critic_support(dataset, 0.99)
  critic = networks.Critic(hidden_size, 1, support)
  networks.create_variables(None, critic, 5, 1)
  update = critic_lib.CriticUpdate(critic, critic_lib.make_target(critic),
                                   learning_rate=3e-4,
                                   target_update_period=10)
  policy = make_policies(1)[0]
  iterator = tf_dataset.make_iterator(dataset, batch_size)

  @tf.function
  def step(batch):
    return update(batch, policy.pi_e(batch.next_observation))

  step(next(iterator))
  count, start = 0, time.perf_counter()
  while time.perf_counter() - start < seconds:
    step(next(iterator))
    count += 1
  return count / (time.perf_counter() - start)


def compare(policies, dataset, config, sequential_policies):
  """Sequential and vectorised wall times and their agreement.

  The sequential runs are independent and cost the same, so --quick times
  the first `sequential_policies` of them and scales to all (the JSON says
  how many were timed).
  """
  measured, singles = timed(lambda: [
      fqe.fitted_q_evaluation(p, dataset, config)
      for p in policies[:sequential_policies]])
  sequential_time = measured * len(policies) / sequential_policies
  vectorised_time, together = timed(
      lambda: fqe.vectorized_fitted_q_evaluation(policies, dataset, config))
  gap = max(abs(a.statistics.v_s0 - b.statistics.v_s0)
            for a, b in zip(singles, together))
  return {
      'policies': len(policies),
      'num_steps': config.num_steps,
      'sequential_s': round(sequential_time, 2),
      'sequential_timed_policies': sequential_policies,
      'sequential_timed_s': round(measured, 2),
      'vectorised_s': round(vectorised_time, 2),
      'ratio': round(sequential_time / vectorised_time, 2),
      'max_v_s0_difference_vs_single': float(gap),
  }


def update_matmul_flops(config, input_size, num_atoms=51):
  """Matmul FLOPs of one single-critic FQE update (batch config.batch_size).

  Forward MACs per row: input layer, two per residual block, the head. The
  online critic costs forward + weight gradients + input gradients (none for
  the input layer), the target critic one forward.
  """
  h = config.hidden_size
  first, blocks, head = input_size * h, 2 * h * h * config.num_blocks, \
      h * num_atoms
  forward = first + blocks + head
  per_row = forward + forward + (blocks + head) + forward
  return 2 * config.batch_size * per_row


def xla_matmul_gflops(members, batch_size, hidden, seconds):
  """XLA's rate on [members, batch, hidden] x [members, hidden, hidden].

  Inside one compiled while loop, as FQE's updates run (`steps_per_call` per
  call): timed per call, a lone [256, 64] x [64, 64] matmul would count the
  call's overhead and look half as fast as it runs in the update's loop.
  """
  x = tf.random.normal([members, batch_size, hidden])
  w = tf.random.normal([members, hidden, hidden]) / np.sqrt(hidden)

  @tf.function(jit_compile=True)
  def chain(x, n):
    def body(i, x):
      for _ in range(20):
        x = tf.matmul(x, w) * 0.5
      return i + 1, x
    return tf.while_loop(lambda i, _: i < n, body, [tf.constant(0), x])[1]

  n = max(1, 1600 // members)
  chain(x, tf.constant(1)).numpy()
  count, start = 0, time.perf_counter()
  while time.perf_counter() - start < seconds:
    chain(x, tf.constant(n)).numpy()
    count += 20 * n
  elapsed = time.perf_counter() - start
  return 2 * members * batch_size * hidden * hidden * count / elapsed / 1e9


def flops(entry, config, input_size, members, seconds):
  """GFLOP/s of single and vectorised updates, XLA's rate, the bounds."""
  per_update = update_matmul_flops(config, input_size)
  single = entry['single_updates_per_s'] * per_update / 1e9
  vectorised = entry['vectorised_critic_updates_per_s'] * per_update / 1e9
  peak = xla_matmul_gflops(members, config.batch_size, config.hidden_size,
                           seconds)
  lone = xla_matmul_gflops(1, config.batch_size, config.hidden_size, seconds)
  update_bound = peak / single
  # Fixed cost of one run: what a sequential run spends beyond its updates.
  single_run = entry['sequential_s'] / members
  updates = config.num_steps / entry['single_updates_per_s']
  fixed = max(single_run - updates, 0.0)
  # Best case: the vectorised run pays one run's fixed cost and its updates
  # reach XLA's matmul rate.
  best_vectorised = fixed + members * updates / update_bound
  return {
      'matmul_mflop_per_critic_update': round(per_update / 1e6, 2),
      'single_gflops': round(single, 1),
      'vectorised_gflops': round(vectorised, 1),
      'xla_matmul_gflops': round(peak, 1),
      # The same matmul for one critic: what stacking gains on the matmuls
      # themselves is their quotient (the per_critic_ratio's ceiling where
      # the update is all matmul).
      'xla_lone_matmul_gflops': round(lone, 1),
      'stacking_matmul_ratio': round(peak / lone, 2),
      'single_fraction_of_xla_rate': round(single / peak, 2),
      'update_speedup_bound': round(update_bound, 2),
      'fixed_s_per_run': round(fixed, 2),
      'updates_s_per_run': round(updates, 2),
      'amdahl_bound': round(entry['sequential_s'] / best_vectorised, 2),
  }


def convergence(num_steps):
  """V(s0) (true value 100) after num_steps for target periods 10 and 100."""
  dataset = synthetic.constant_reward_dataset(1.0, 20, 100, terminal=False)
  zero = lambda o: tf.zeros([tf.shape(o)[0], 1])
  out = {}
  for period in (10, 100):
    config = fqe.FQEConfig(num_steps=num_steps, target_update_period=period)
    result = fqe.fitted_q_evaluation(zero, dataset, config)
    out[f'period_{period}'] = [
        {'fqe_steps': p.fqe_steps,
         'v_s0': round(p.statistics.v_s0, 2)} for p in result.curve]
  return out


def stability(dataset, policies):
  """Off-policy V(s0): CPU default (period 10) vs the paper's period, 10x long.

  The policies are not the data's behaviour (random actions), so this is the
  off-policy case where a short target period could destabilise FQE; the
  reference is period 100 run for ten times the updates (the same number of
  backups as the default, each fitted ten times longer).
  """
  default = fqe.FQEConfig()
  reference = default.replace(
      target_update_period=100, num_steps=10 * default.num_steps)
  short = fqe.vectorized_fitted_q_evaluation(policies, dataset, default)
  long = fqe.vectorized_fitted_q_evaluation(policies, dataset, reference)
  pairs = [(a.statistics.v_s0, b.statistics.v_s0)
           for a, b in zip(short, long)]
  return {
      'policies': len(policies),
      'default_v_s0': [round(a, 3) for a, _ in pairs],
      'period_100_10x_steps_v_s0': [round(b, 3) for _, b in pairs],
      'max_relative_difference': round(
          max(abs(a - b) / abs(b) for a, b in pairs), 4),
  }


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--quick', action='store_true',
                      help='Fewer steps and transitions (under 2 minutes).')
  parser.add_argument('--output', default=OUT, help='Where the JSON goes.')
  parser.add_argument('--sizes', default=None,
                      help='Critic sizes to run, comma-separated (2x64 first '
                           'is the headline; default 2x64 with --quick, '
                           'else 2x64,2x256).')
  parser.add_argument('--skip_stability', action='store_true',
                      help='Leave out the off-policy stability check.')
  parser.add_argument('--threads', type=int, default=1,
                      help='TensorFlow intra- and inter-op threads.')
  args = parser.parse_args()
  tf.config.threading.set_intra_op_parallelism_threads(args.threads)
  tf.config.threading.set_inter_op_parallelism_threads(args.threads)
  command = ' '.join(['python benchmarks/fqe_vectorized.py'] + sys.argv[1:])
  if args.quick:
    dataset = make_dataset(20, 500)
    seconds = 1.5
    # size: (num_steps, sequential runs timed)
    plan = {'2x64': (500, 2), '2x256': (100, 1)}
  else:
    dataset = make_dataset(100, 1000)
    seconds = 10.0
    default_steps = fqe.FQEConfig().num_steps
    plan = {'2x64': (default_steps, 16), '2x256': (default_steps, 16)}
  sizes = (args.sizes or ('2x64' if args.quick else '2x64,2x256')).split(',')
  unknown = [size for size in sizes if size not in plan]
  if unknown or sizes[0] != '2x64':
    parser.error(f'--sizes={args.sizes}: give 2x64 first, then optionally '
                 '2x256.')
  plan = {size: plan[size] for size in sizes}
  policies = make_policies(16)
  # TF converts the update's Python code once per process (autograph); pay
  # that before timing, so that it does not count against the first run.
  fqe.fitted_q_evaluation(policies[0], dataset,
                          fqe.FQEConfig(num_steps=2, steps_per_call=2))
  results = {}
  for size, (num_steps, sequential_policies) in plan.items():
    hidden = int(size.split('x')[1])
    config = fqe.FQEConfig(hidden_size=hidden, num_steps=num_steps,
                           steps_per_call=min(500, num_steps))
    entry = compare(policies, dataset, config, sequential_policies)
    entry['single_updates_per_s'] = round(
        steady_rate(policies[:1], dataset, config, seconds), 1)
    rate = steady_rate(policies, dataset, config.replace(steps_per_call=50),
                       seconds)
    entry['vectorised_updates_per_s'] = round(rate, 1)
    entry['vectorised_critic_updates_per_s'] = round(rate * len(policies), 1)
    # Each stacked critic's update rate against a lone critic's: what an
    # ensemble of critics costs per member (above 1, stacking saves).
    entry['per_critic_ratio'] = round(
        rate * len(policies) / entry['single_updates_per_s'], 2)
    if size == '2x64' or not args.quick:
      entry['acme_style_single_updates_per_s'] = round(
          acme_style_rate(dataset, hidden, seconds), 1)
    input_size = (int(dataset.transitions.observation.shape[1]) +
                  int(dataset.transitions.action.shape[1]))
    entry['flops'] = flops(entry, config, input_size, len(policies), seconds)
    results[size] = entry
    print(size, json.dumps(entry), flush=True)
  main_entry = results['2x64']
  report = {
      'name': 'fqe_vectorized',
      'metric': 'wall time of FQE for 16 policies, 2x64 critics, '
                f'{main_entry["num_steps"]} steps each',
      'ours': main_entry['vectorised_s'],
      'baseline': main_entry['sequential_s'],
      'ratio': main_entry['ratio'],
      'per_critic_ratio': main_entry['per_critic_ratio'],
      'unit': 's (ratio = sequential / vectorised)',
      'command': command,
      'note': (
          'quick: few updates per policy, so the fixed costs that '
          'vectorising shares (compilation, pi_e(s\') precomputation, '
          'per-run setup) dominate; run without --quick for the CPU '
          'default length, where the updates themselves dominate and are '
          'FLOP-bound for both ways' if args.quick else
          'CPU default length: the updates dominate; single-policy FQE is '
          'already one XLA loop per call, so vectorising shares fixed costs '
          'and per-op overhead but not FLOPs'),
      'dataset_transitions': int(dataset.num_transitions),
      'sizes': results,
      'convergence_v_s0_true_100': convergence(fqe.FQEConfig().num_steps),
      'stability_off_policy': (
          None if args.quick or args.skip_stability else
          stability(dataset, policies[:4])),
      'cpu_count': os.cpu_count(),
      'tf_threads': args.threads,
  }
  result_file.write(args.output, report, indent=1)


if __name__ == '__main__':
  main()
