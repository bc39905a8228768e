"""Generation speed: seconds per D4PG episode, the new generator against the old.

One cartpole_swingup D4PG run each way, through `offline.generation.
run_episodes` (what `ohs-make-dataset` plays), 1000-step episodes, samples per
insert 32 and batch 256 (125 learner updates an episode once 1000 steps are
in):

  ours      behaviour 'd4pg': Acme's D4PGLearner on a synchronous, seeded
            in-process replay, the learner step and the policy XLA-compiled,
            TensorFlow on one thread with op determinism, as every run process
            of ohs-make-dataset has it
  baseline  'd4pg_acme': Acme's single-process D4PG agent (Reverb replay,
            prefetching learner), the generator before, in a process with
            TensorFlow's default threads as `ohs-make-dataset --jobs=1` ran it

Each runs in its own spawned process; episodes are interleaved one by one
(ours, baseline, ours, ...) so load from other processes on a shared machine
falls on both alike. The first `--warmup` episodes of each (filling the
replay to 1000, compiling the learner) are not timed. Per episode, the time
is split into learner updates, policy calls, replay writes (Reverb inserts /
n-step transitions into the ring buffer), environment steps and the rest.
ratio = baseline / ours (a speed-up).

Usage: python benchmarks/generation_speed.py [--quick] [--episodes N]
Writes benchmarks/results/generation_speed.json.
"""

import argparse
import collections
import multiprocessing
import os
import statistics
import sys
import time

import result_file  # benchmarks/result_file.py, beside this script

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

RESULT = os.path.join(_ROOT, 'benchmarks', 'results', 'generation_speed.json')
TASK = 'cartpole_swingup'
SEED = 0
PARTS = ('learner', 'policy', 'replay_write', 'environment')


def _timed(timers, name, fn):
  def wrapper(*args, **kwargs):
    start = time.perf_counter()
    try:
      return fn(*args, **kwargs)
    finally:
      timers[name] += time.perf_counter() - start
  return wrapper


def _instrument(play, environments, timers):
  """Wraps the agents' and environment's calls with timers."""
  make_env = environments.make_environment

  def environment(*args, **kwargs):
    env = make_env(*args, **kwargs)
    env.step = _timed(timers, 'environment', env.step)
    return env

  play.environments.make_environment = environment
  make_new, make_old = play.make_d4pg_agent, play.make_acme_d4pg_agent

  def new_agent(*args, **kwargs):
    agent = make_new(*args, **kwargs)
    agent.learner.step = _timed(timers, 'learner', agent.learner.step)
    # pylint: disable=protected-access
    agent._policy = _timed(timers, 'policy', agent._policy)
    agent._replay.add = _timed(timers, 'replay_write', agent._replay.add)
    agent._transitions.step = _timed(timers, 'replay_write',
                                     agent._transitions.step)
    return agent

  def old_agent(*args, **kwargs):
    agent = make_old(*args, **kwargs)
    # pylint: disable=protected-access
    agent._learner.step = _timed(timers, 'learner', agent._learner.step)
    agent._actor.select_action = _timed(timers, 'policy',
                                        agent._actor.select_action)
    agent._actor._adder.add = _timed(timers, 'replay_write',
                                     agent._actor._adder.add)
    agent._actor._adder.add_first = _timed(timers, 'replay_write',
                                           agent._actor._adder.add_first)
    return agent

  play.make_d4pg_agent = new_agent
  play.make_acme_d4pg_agent = old_agent


def _play(behaviour, episodes, connection):
  """A child process: plays one run, one episode per 'go' from the parent."""
  # pylint: disable=g-import-not-at-top
  from offline.generation import play
  from offline import environments
  from offline.generation import synchronous_d4pg
  # pylint: enable=g-import-not-at-top
  if behaviour == 'd4pg':
    synchronous_d4pg.configure_tensorflow(threads=1)
  timers = collections.defaultdict(float)
  _instrument(play, environments, timers)

  def on_episode(index, episode_return, length, seconds):
    parts = {k: round(timers[k], 4) for k in PARTS}
    parts['other'] = round(seconds - sum(parts.values()), 4)
    connection.send({'index': index, 'return': episode_return,
                     'length': length, 'seconds': seconds, 'parts': parts})
    timers.clear()
    connection.recv()  # Wait for our turn.

  connection.recv()
  play.run_episodes(TASK, behaviour, episodes, seed=SEED,
                          on_episode=on_episode)
  connection.close()


def measure(episodes, warmup):
  """Per-episode records of both ways, interleaved episode by episode."""
  context = multiprocessing.get_context('spawn')
  ways = {'ours': 'd4pg', 'baseline': 'd4pg_acme'}
  children, pipes = {}, {}
  for name, behaviour in ways.items():
    parent, child = context.Pipe()
    process = context.Process(target=_play,
                              args=(behaviour, warmup + episodes, child))
    process.start()
    children[name], pipes[name] = process, parent
  records = {name: [] for name in ways}
  for index in range(warmup + episodes):
    for name in ways:
      pipes[name].send('go')
      record = pipes[name].recv()
      print(f'{name:8s} episode {index}: {record["seconds"]:.2f} s, return '
            f'{record["return"]:.1f}, {record["parts"]}', flush=True)
      if index >= warmup:
        records[name].append(record)
  for name in ways:
    pipes[name].send('go')
    children[name].join()
  return records


def summary(records):
  seconds = [r['seconds'] for r in records]
  parts = {k: round(statistics.median(r['parts'][k] for r in records), 3)
           for k in PARTS + ('other',)}
  return round(statistics.median(seconds), 3), seconds, parts


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--quick', action='store_true',
                      help='3 timed episodes each after 2 warm-up episodes')
  parser.add_argument('--episodes', type=int, default=None,
                      help='timed episodes each (default 10; 3 with --quick)')
  parser.add_argument('--warmup', type=int, default=2,
                      help='untimed episodes first (the learner starts at the '
                      'end of the first)')
  args = parser.parse_args(argv)
  episodes = args.episodes or (3 if args.quick else 10)
  command = 'python benchmarks/generation_speed.py' + (
      ' --quick' if args.quick else '') + (
          f' --episodes {args.episodes}' if args.episodes else '')
  start = time.time()
  records = measure(episodes, args.warmup)
  ours, ours_all, ours_parts = summary(records['ours'])
  base, base_all, base_parts = summary(records['baseline'])
  result = {
      'name': 'generation_speed',
      'metric': ('seconds per D4PG episode, cartpole_swingup, 1000 steps, '
                 '125 learner updates (median)'),
      'ours': ours,
      'baseline': base,
      'ratio': round(base / ours, 2),
      'unit': 's',
      'command': command,
      'baseline_name': ("Acme's single-process TF D4PG agent with Reverb "
                        "(behaviour 'd4pg_acme'), TF default threads"),
      'ours_name': ("Acme's D4PGLearner, synchronous seeded replay, XLA, "
                    "TF on 1 thread (behaviour 'd4pg')"),
      'episodes_timed': episodes,
      'warmup_episodes': args.warmup,
      'ours_seconds': [round(s, 3) for s in ours_all],
      'baseline_seconds': [round(s, 3) for s in base_all],
      'ours_breakdown_s': ours_parts,
      'baseline_breakdown_s': base_parts,
      'cpu_count': os.cpu_count(),
      'seconds': round(time.time() - start, 1),
  }
  result_file.write(RESULT, result)


if __name__ == '__main__':
  main()
