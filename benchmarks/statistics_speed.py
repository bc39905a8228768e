"""Statistics speed: one chunked pass reusing rows vs one pass per statistic.

A distributional critic and a deterministic pi_e like the learners' (agents.
networks, hidden 256, two blocks, as tf.functions) are scored on a synthetic
cartpole-sized dataset (obs 5, action 1) two ways in the same process:

  ours      agents.statistics.compute_statistics: one pass in chunks of
            1024 transitions (its default), one policy call and one critic
            call per chunk for Q(s,a) and Q(s,pi(s)); Q(s',pi(s')) and
            Q(s0,pi(s0)) reuse those rows, evaluated again only at episode
            ends
  baseline  one evaluator per statistic (V(s0), avg_q, Soft OPC, td_err),
            each making its own pass in batches of 1024, as per-statistic
            evaluators (d3rlpy's, for example) do

Both give the same numbers (checked). The two alternate, repeat by repeat.
TF runs on one thread, as a node sized to one core would, so the process's
CPU time is the work done whatever else runs on the shared machine: `ours`
and `baseline` are median CPU seconds (wall seconds are recorded beside
them). ratio = baseline / ours.

Usage: python benchmarks/statistics_speed.py [--quick] [--transitions N]
Writes benchmarks/results/statistics_speed.json.
"""

import argparse
import collections
import os
import sys
import time

import result_file  # benchmarks/result_file.py, beside this script

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

from agents import statistics  # pylint: disable=g-import-not-at-top

RESULT = os.path.join(_ROOT, 'benchmarks', 'results', 'statistics_speed.json')
OBS, ACT, HIDDEN, BLOCKS = 5, 1, 256, 2
BASELINE_BATCH = 1024

Transitions = collections.namedtuple(
    'Transitions', 'observation action reward discount next_observation')
Episodes = collections.namedtuple(
    'Episodes', 'initial_observations returns lengths transition_episode')
Dataset = collections.namedtuple('Dataset', 'task path transitions episodes')


def make_dataset(num_transitions, episode_length, seed=0):
  """Episodes as RL Unplugged stores them: s'_t is s_{t+1} within one."""
  rng = np.random.default_rng(seed)
  e = num_transitions // episode_length
  n = e * episode_length
  states = rng.normal(size=[e, episode_length + 1, OBS]).astype(np.float32)
  episode = np.repeat(np.arange(e), episode_length)
  reward = rng.uniform(size=[n]).astype(np.float32)
  returns = np.bincount(episode, weights=reward).astype(np.float32)
  return Dataset('synthetic', '', Transitions(
      states[:, :-1].reshape(n, OBS),
      rng.uniform(-1, 1, size=[n, ACT]).astype(np.float32), reward,
      np.ones([n], np.float32), states[:, 1:].reshape(n, OBS)),
                 Episodes(states[:, 0], returns,
                          np.full([e], episode_length), episode))


def make_networks():
  # pylint: disable=g-import-not-at-top
  import tensorflow as tf
  from agents import networks
  # pylint: enable=g-import-not-at-top
  tf.random.set_seed(0)
  policy = networks.DeterministicPolicy(ACT, HIDDEN, BLOCKS)
  critic = networks.Critic(HIDDEN, BLOCKS,
                           networks.value_support((0.0, 1.0), 0.99))
  networks.create_variables(policy, critic, OBS, ACT)
  pi = tf.function(policy.pi_e, input_signature=[
      tf.TensorSpec([None, OBS], tf.float32)])
  q = tf.function(critic.mean, input_signature=[
      tf.TensorSpec([None, OBS], tf.float32),
      tf.TensorSpec([None, ACT], tf.float32)])
  return (lambda o, a: q(o, a).numpy()), (lambda o: pi(o).numpy())


def per_statistic_passes(q_fn, policy_fn, dataset, discount, percentiles):
  """The baseline: each statistic evaluates the critic on its own."""
  t, e = dataset.transitions, dataset.episodes
  batch = BASELINE_BATCH
  v_s0 = statistics.v_s0(q_fn, policy_fn, e.initial_observations, batch)
  avg_q = statistics.avg_q(q_fn, policy_fn, t.observation, batch)
  n = t.observation.shape[0]
  q_sa = np.concatenate([q_fn(t.observation[i:i + batch],
                              t.action[i:i + batch])
                         for i in range(0, n, batch)])
  soft_opc = {
      key: statistics.soft_opc(q_sa, e.transition_episode, e.returns, th)
      for key, th in statistics.soft_opc_thresholds(
          e.returns, percentiles).items()}
  q_sa_td = np.concatenate([q_fn(t.observation[i:i + batch],
                                 t.action[i:i + batch])
                            for i in range(0, n, batch)])
  q_next = statistics.policy_values(q_fn, policy_fn, t.next_observation,
                                    batch)
  td = statistics.td_err(q_sa_td, q_next, t.reward, t.discount, discount)
  return {'v_s0': v_s0, 'avg_q': avg_q, 'td_err': td, 'soft_opc': soft_opc}


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--quick', action='store_true',
                      help='50k transitions, 3 repeats (under 2 minutes)')
  parser.add_argument('--transitions', type=int, default=None)
  parser.add_argument('--repeats', type=int, default=None)
  parser.add_argument('--out', default=RESULT)
  args = parser.parse_args(argv)
  n = args.transitions or (50_000 if args.quick else 200_000)
  repeats = args.repeats or 3
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  tf.config.threading.set_intra_op_parallelism_threads(1)
  tf.config.threading.set_inter_op_parallelism_threads(1)
  dataset = make_dataset(n, episode_length=1000)
  q_fn, policy_fn = make_networks()
  percentiles = statistics.SOFT_OPC_PERCENTILES
  # Warm up both call shapes once so tracing is not timed.
  statistics.compute_statistics(q_fn, policy_fn, make_dataset(5000, 1000),
                                0.99)
  per_statistic_passes(q_fn, policy_fn, make_dataset(5000, 1000), 0.99,
                       percentiles)
  ours_s, base_s, ours_wall, base_wall = [], [], [], []
  for r in range(repeats):
    tic, cpu = time.perf_counter(), time.process_time()
    ours = statistics.compute_statistics(q_fn, policy_fn, dataset, 0.99)
    ours_s.append(time.process_time() - cpu)
    ours_wall.append(time.perf_counter() - tic)
    tic, cpu = time.perf_counter(), time.process_time()
    base = per_statistic_passes(q_fn, policy_fn, dataset, 0.99, percentiles)
    base_s.append(time.process_time() - cpu)
    base_wall.append(time.perf_counter() - tic)
    print(f'repeat {r + 1}/{repeats}: ours {ours_s[-1]:.2f} CPU s, '
          f'per-statistic {base_s[-1]:.2f} CPU s', flush=True)
  ours = ours.to_json()  # The comparison reads the stored form; not timed.
  for key in ('v_s0', 'avg_q', 'td_err'):
    np.testing.assert_allclose(ours[key], base[key], rtol=1e-4, atol=1e-4)
  for key, value in ours['soft_opc'].items():
    np.testing.assert_allclose(value['value'], base['soft_opc'][key],
                               rtol=1e-4, atol=1e-4)
  ours_t, base_t = float(np.median(ours_s)), float(np.median(base_s))
  command = 'python benchmarks/statistics_speed.py' + (
      ' --quick' if args.quick else '')
  result = {
      'name': 'statistics_speed',
      'metric': (f'CPU time (1 TF thread) of all four statistics of one '
                 f'critic on {n} transitions, median of repeats'),
      'ours': round(ours_t, 3),
      'baseline': round(base_t, 3),
      'ratio': round(base_t / ours_t, 2),
      'unit': 's',
      'command': command,
      'baseline_name': (f'one pass per statistic in batches of '
                        f'{BASELINE_BATCH}'),
      'transitions': n,
      'episodes': int(dataset.episodes.returns.size),
      'repeats': repeats,
      'ours_wall_s': round(float(np.median(ours_wall)), 3),
      'baseline_wall_s': round(float(np.median(base_wall)), 3),
      'chunk_size': statistics.CHUNK_SIZE,
      'ours_transitions_per_cpu_s': round(n / ours_t),
      'baseline_transitions_per_cpu_s': round(n / base_t),
      'networks': (f'agents.networks DeterministicPolicy + distributional '
                   f'Critic, hidden {HIDDEN}, {BLOCKS} blocks, tf.function, '
                   'TF on 1 thread'),
      'same_numbers': True,
  }
  result_file.write(args.out, result)
  return 0


if __name__ == '__main__':
  sys.exit(main())
