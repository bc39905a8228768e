"""Model-based OPE's cost against the FQE screen of the same policies.

The model-based estimator (agents/dynamics) fits one ensemble per dataset
and rolls every policy out in it; FQE fits one critic per policy (stacked).
Both run here in the same process on the same dataset and policies, each
with its defaults, and each timed as a sweep's node waits for it:

  FQE screen   agents.fqe.vectorized_fitted_q_evaluation of the K policies
               (FQEConfig defaults: converged fits, pi_e(s') precomputed,
               statistics at every check) - the baseline
  model        agents.dynamics.train_ensemble (DynamicsConfig defaults,
               early-stopped on held-out episodes) plus model_values of the K
               policies for the horizon, from 50 start states

ratio = FQE screen seconds / model seconds (above 1: the model costs less).
The data: --dataset (a directory of shards, with --task), or by default
cartpole_swingup-shaped random episodes (5 states, 1 action, 1000 steps)
with K random D4PG-style policies. --quick shrinks both sides alike: 8
policies, 20 episodes, FQE capped at 1000 updates without the convergence
rule, the model at 1000 updates, horizon 250 (its ratio is of those
budgets, not of the defaults). TF runs on --threads threads (default 1, as a
node sized to one core does).

Usage: python benchmarks/model_ope.py [--quick] [--dataset=DIR --task=NAME]
Writes benchmarks/results/model_ope.json.
"""

import argparse
import glob
import os
import sys
import time

import result_file  # benchmarks/result_file.py, beside this script

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

# pylint: disable=g-import-not-at-top,wrong-import-position
from agents import critic as critic_lib  # First: quiets TensorFlow's logs.
from agents import dynamics
from agents import fqe
from agents import networks
from agents import snapshots
from agents.fqe import synthetic
import numpy as np
import tensorflow as tf
# pylint: enable=g-import-not-at-top,wrong-import-position

del critic_lib
OUT = os.path.join(_ROOT, 'benchmarks', 'results', 'model_ope.json')


def random_dataset(num_episodes, length, seed=0):
  """Random-walk states, random actions; reward depends on state and action."""
  rng = np.random.default_rng(seed)
  steps = rng.normal(scale=0.1, size=[num_episodes, length + 1, 5])
  observations = np.cumsum(steps, axis=1)
  actions = rng.uniform(-1, 1, size=[num_episodes, length, 1])
  rewards = 0.5 + 0.5 * np.tanh(observations[:, :-1, 0] - actions[..., 0])
  return synthetic.from_episodes(observations, actions, rewards,
                                 terminal=False)


class _Policy:
  """A random D4PG-style policy as the sweep's snapshots present it."""

  def __init__(self, seed):
    tf.random.set_seed(seed)
    self._network = networks.DeterministicPolicy(1, 64, 1)
    networks.create_variables(self._network, None, 5, 1)
    self.policy_tf = tf.function(self._network.pi_e)

  def pi_e(self, observation):
    return self._network.pi_e(observation)


def timed(fn):
  start = time.perf_counter()
  out = fn()
  return time.perf_counter() - start, out


def main():
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--quick', action='store_true')
  parser.add_argument('--dataset', default=None)
  parser.add_argument('--task', default=None)
  parser.add_argument('--policies', default=None,
                      help='A sweep\'s WORKDIR/policies: its snapshots '
                      '(default: random policies).')
  parser.add_argument('--num_policies', type=int, default=None)
  parser.add_argument('--threads', type=int, default=1)
  args = parser.parse_args()
  tf.config.threading.set_intra_op_parallelism_threads(args.threads)
  tf.config.threading.set_inter_op_parallelism_threads(1)
  k = args.num_policies or (8 if args.quick else 16)
  if args.dataset:
    from offline import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
    dataset = dataset_lib.load_dataset(args.dataset, args.task)
  else:
    dataset = random_dataset(20 if args.quick else 100, 1000)
  if args.policies:
    paths = sorted(p for p in glob.glob(os.path.join(args.policies, '*'))
                   if snapshots.is_complete(p))[:k]
    policies = [snapshots.load_snapshot(p) for p in paths]
  else:
    policies = [_Policy(seed) for seed in range(k)]
  k = len(policies)
  if args.quick:
    fqe_config = fqe.FQEConfig(num_steps=1000, convergence_tolerance=None)
    model_config = dynamics.DynamicsConfig(max_steps=1000)
    horizon = 250
  else:
    fqe_config = fqe.FQEConfig()
    model_config = dynamics.DynamicsConfig()
    horizon = 1000

  fqe_seconds, _ = timed(lambda: fqe.vectorized_fitted_q_evaluation(
      policies, dataset, fqe_config))
  fit_seconds, model = timed(lambda: dynamics.train_ensemble(dataset,
                                                             model_config))
  starts = dynamics.start_states(dataset.episodes.initial_observations,
                                 model_config.num_starts)
  rollout_seconds, _ = timed(lambda: dynamics.model_values(
      model.ensemble, [p.policy_tf for p in policies], starts, horizon,
      model_config.discount))
  model_seconds = fit_seconds + rollout_seconds
  command = 'python benchmarks/model_ope.py' + (' --quick' if args.quick
                                                else '')
  if args.dataset:
    command += f' --dataset={args.dataset} --task={args.task}'
  if args.policies:
    command += f' --policies={args.policies}'
  result_file.write(OUT, {
      'name': 'model_ope',
      'metric': f'FQE screen seconds / model seconds (fit + rollouts), {k} '
                'policies',
      'ours': round(model_seconds, 1),
      'baseline': round(fqe_seconds, 1),
      'ratio': round(fqe_seconds / model_seconds, 3),
      'unit': 's',
      'command': command,
      'policies': k,
      'transitions': dataset.num_transitions,
      'model_fit_seconds': round(fit_seconds, 1),
      'model_fit_updates': model.steps,
      'rollout_seconds': round(rollout_seconds, 1),
      'rollout_seconds_per_policy': round(rollout_seconds / k, 2),
      'horizon': horizon,
      'num_starts': len(starts),
      'members': model_config.num_members,
      'threads': args.threads,
      'quick': args.quick,
  })


if __name__ == '__main__':
  main()
