"""Ground-truth speed: batched lockstep rollouts vs acme.EnvironmentLoop.

One cartpole_swingup policy (the learners' deterministic pi_e, hidden 64, one
residual block, as a tf.function) runs N episodes three ways in the same
process and run:

  ours            evaluation.ground_truth.ground_truth_return (default M envs)
  EnvironmentLoop acme.EnvironmentLoop with an acme FeedForwardActor around the
                  same policy, on the same wrapped environment
  bare physics    env.step with a fixed action, no policy, same environment

and, to show where the time goes, the bare dm_control environment under the
acme wrappers stepped with a fixed action. ratio = EnvironmentLoop / ours.
The episodes run in chunks (default 20, the library's default M), the three
ways interleaved chunk by chunk, so load from other processes on a shared
machine falls on all three alike. TF runs on one thread, as a node sized to
one core would.

Usage: python benchmarks/ground_truth_speed.py [--quick] [--episodes N]
Writes benchmarks/results/ground_truth_speed.json.
"""

import argparse
import os
import sys
import time

import result_file  # benchmarks/result_file.py, beside this script

import numpy as np

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

from evaluation import ground_truth  # pylint: disable=g-import-not-at-top
from offline import environments  # pylint: disable=g-import-not-at-top
from offline import specs  # pylint: disable=g-import-not-at-top

TASK = 'cartpole_swingup'
RESULT = os.path.join(_ROOT, 'benchmarks', 'results', 'ground_truth_speed.json')


def make_policy(observation_size, action_size):
  """A pi_e like the learners' (hidden 64, one block) and its tf.function."""
  # pylint: disable=g-import-not-at-top
  import tensorflow as tf
  from agents import networks
  # pylint: enable=g-import-not-at-top
  tf.random.set_seed(0)
  policy = networks.DeterministicPolicy(action_size, hidden_size=64,
                                        num_blocks=1)
  pi_e = tf.function(policy.pi_e, input_signature=[
      tf.TensorSpec([None, observation_size], tf.float32)])
  pi_e(tf.zeros([1, observation_size]))  # Builds variables and traces.
  return policy, pi_e


def time_ours(pi_e, episodes, seed):
  policy_fn = lambda o: pi_e(o).numpy()
  return ground_truth.ground_truth_return(
      policy_fn, TASK, num_episodes=episodes, seed=seed, num_envs=episodes)


def time_environment_loop(policy, episodes, seed):
  """acme.EnvironmentLoop + FeedForwardActor, the usual Acme evaluation."""
  # pylint: disable=g-import-not-at-top
  import acme
  from acme.agents.tf import actors
  from acme.tf import utils as tf2_utils
  from acme.utils import loggers
  import sonnet as snt
  # pylint: enable=g-import-not-at-top
  tic = time.perf_counter()
  env = environments.make_environment(TASK, seed)
  network = snt.Sequential([tf2_utils.batch_concat, policy.pi_e])
  actor = actors.FeedForwardActor(network)
  returns = []

  class _Logger(loggers.NoOpLogger):

    def write(self, data):
      returns.append(float(data['episode_return']))

  loop = acme.EnvironmentLoop(env, actor, logger=_Logger(),
                              should_update=False)
  loop.run(num_episodes=episodes)
  return time.perf_counter() - tic, returns


def time_bare_physics(episodes, seed, bare):
  """env.step with a fixed action; `bare` skips the acme wrappers."""
  tic = time.perf_counter()
  env = environments.make_environment(TASK, seed)
  action = np.zeros(env.action_spec().shape, np.float32)
  if bare:
    env = env.environment.environment  # The dm_control environment.
    action = action.astype(np.float64)
  steps = 0
  for _ in range(episodes):
    timestep = env.reset()
    while not timestep.last():
      timestep = env.step(action)
      steps += 1
  return time.perf_counter() - tic, steps


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--quick', action='store_true',
                      help='20 episodes in chunks of 10 (under 2 minutes)')
  parser.add_argument('--episodes', type=int, default=None)
  parser.add_argument('--chunk', type=int, default=None,
                      help='episodes per interleaved chunk, = our M')
  parser.add_argument('--out', default=RESULT)
  args = parser.parse_args(argv)
  episodes = args.episodes or (20 if args.quick else 100)
  chunk = min(episodes, args.chunk or (
      10 if args.quick else ground_truth.DEFAULT_NUM_ENVS))
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  tf.config.threading.set_intra_op_parallelism_threads(1)
  tf.config.threading.set_inter_op_parallelism_threads(1)
  spec = specs.task_spec(TASK)
  policy, pi_e = make_policy(spec.observation_size, spec.action_size)

  bare_s = control_s = ours_s = policy_s = loop_s = 0.0
  ours_returns, loop_returns, steps = [], [], 0
  for start in range(0, episodes, chunk):
    n = min(chunk, episodes - start)
    seed = specs.GROUND_TRUTH_SEED_BASE + start
    t, k = time_bare_physics(n, seed, bare=False)
    bare_s += t
    steps += k
    control_s += time_bare_physics(n, seed, bare=True)[0]
    ours = time_ours(pi_e, n, seed)
    ours_s += ours.wall_time_s
    policy_s += ours.policy_time_s
    ours_returns += list(ours.undiscounted_returns)
    t, returns = time_environment_loop(policy, n, seed)
    loop_s += t
    loop_returns += returns
    print(f'{start + n}/{episodes} episodes: bare physics {bare_s:.1f} s, '
          f'bare dm_control {control_s:.1f} s, ours {ours_s:.1f} s '
          f'(policy {policy_s:.1f} s), EnvironmentLoop {loop_s:.1f} s',
          flush=True)
  # A sanity check, not an equality: the loop reuses one environment per
  # chunk, so only each chunk's first episode shares our initial state.
  ours_mean = float(np.mean(ours_returns))
  loop_mean = float(np.mean(loop_returns))

  command = 'python benchmarks/ground_truth_speed.py' + (
      ' --quick' if args.quick else '') + (
          f' --episodes {args.episodes}' if args.episodes else '') + (
              f' --chunk {args.chunk}' if args.chunk else '')
  result = {
      'name': 'ground_truth_speed',
      'metric': f'wall time for {episodes} {TASK} episodes of one policy',
      'ours': round(ours_s, 3),
      'baseline': round(loop_s, 3),
      'ratio': round(loop_s / ours_s, 2),
      'unit': 's',
      'command': command,
      'baseline_name': 'acme.EnvironmentLoop + FeedForwardActor',
      'episodes': episodes,
      'chunk_num_envs': chunk,
      'env_steps': steps,
      'ours_policy_s': round(policy_s, 3),
      'ours_env_steps_per_s': round(steps / ours_s),
      'loop_env_steps_per_s': round(steps / loop_s),
      'bare_physics_s': round(bare_s, 3),
      'ours_over_bare_physics': round(ours_s / bare_s, 3),
      'bare_dm_control_no_wrappers_s': round(control_s, 3),
      'ours_undiscounted_mean': round(ours_mean, 3),
      'loop_undiscounted_mean': round(loop_mean, 3),
      'targets': {'ratio_at_least': 3.0, 'ours_over_bare_physics_at_most': 1.5},
      'policy': 'agents.networks.DeterministicPolicy(hidden 64, 1 block) '
                'pi_e as tf.function, TF on 1 thread',
  }
  result_file.write(args.out, result)


if __name__ == '__main__':
  main()
