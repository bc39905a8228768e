"""Run checkpoint cost: seconds per save and size on disk, against an episode.

A cheetah_run D4PG agent (samples per insert 64, cheetah_run's default: 250
learner updates an episode) whose replay holds N transitions and whose run
has played the episodes that made them (1000 steps, 1004 transitions each),
checkpointed as `ohs-make-dataset --task=cheetah_run`'s run processes do
(`offline.generation.run_checkpoint.save`, here in this process):

  ours      seconds per `run_checkpoint.save` (median of 3) of that run, and
            of its `restore` into a freshly built agent
  baseline  seconds of one cheetah_run D4PG episode of the same agent, played
            right after (its learner updating on that replay)

ratio = ours / baseline: the save's cost in episodes. N is 300k (a
cheetah_run run of 150 episodes, the task's default) and, without --quick,
670k (one of the 3 runs of a paper-size 2000-episode dataset, at its end).
The replay and episodes hold random numbers: the checkpoint is uncompressed,
so its cost does not depend on them.

Usage: python benchmarks/checkpoint_cost.py [--quick]
Writes benchmarks/results/checkpoint_cost.json.
"""

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time

import result_file  # benchmarks/result_file.py, beside this script

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

RESULT = os.path.join(_ROOT, 'benchmarks', 'results', 'checkpoint_cost.json')
TASK = 'cheetah_run'
SAMPLES_PER_INSERT = 64.
EPISODE_STEPS = 1000
TRANSITIONS_PER_EPISODE = EPISODE_STEPS + 4  # Acme's n-step adder, n = 5.


def _fake_run(transitions: int, seed: int = 0):
  """An agent, environment and episodes as after `transitions` of a run."""
  # pylint: disable=g-import-not-at-top
  import numpy as np
  from offline.generation import play
  from offline import environments
  from offline import rlu_format
  from offline import specs
  # pylint: enable=g-import-not-at-top
  rng = np.random.default_rng(seed)
  environment = environments.make_environment(TASK, seed=seed)
  agent = play.make_d4pg_agent(environment, seed, SAMPLES_PER_INSERT)
  state = agent.get_state()
  observation_size = state['replay/observation'].shape[1]
  action_size = state['replay/action'].shape[1]
  uniform = lambda *shape: rng.uniform(-1, 1, shape).astype(np.float32)
  for key, shape in (('observation', (observation_size,)),
                     ('next_observation', (observation_size,)),
                     ('action', (action_size,)), ('reward', ()),
                     ('discount', ())):
    state['replay/' + key] = uniform(transitions, *shape)
  state.update({'replay/size': transitions, 'replay/next': transitions,
                'num_observations': transitions // TRANSITIONS_PER_EPISODE *
                                    EPISODE_STEPS})
  agent.set_state(state)
  shapes = specs.task_spec(TASK).observation_shapes
  episodes = [
      rlu_format.Episode(
          observations={k: uniform(EPISODE_STEPS + 1, int(np.prod(s)))
                        for k, s in shapes.items()},
          actions=uniform(EPISODE_STEPS, action_size),
          rewards=uniform(EPISODE_STEPS), discounts=uniform(EPISODE_STEPS))
      for _ in range(transitions // TRANSITIONS_PER_EPISODE)]
  return agent, environment, episodes


def _measure(transitions: int, repeats: int):
  # pylint: disable=g-import-not-at-top
  from offline.generation import play
  from offline import environments
  from offline.generation import run_checkpoint
  # pylint: enable=g-import-not-at-top
  agent, environment, episodes = _fake_run(transitions)
  run_dir = tempfile.mkdtemp(prefix='ohs_checkpoint_cost_')
  try:
    saves = []
    for _ in range(repeats):
      start = time.perf_counter()
      directory = run_checkpoint.save(run_dir, episodes, agent, environment)
      saves.append(time.perf_counter() - start)
    size = sum(os.path.getsize(os.path.join(directory, name))
               for name in os.listdir(directory))
    fresh_env = environments.make_environment(TASK, seed=0)
    fresh = play.make_d4pg_agent(fresh_env, 0, SAMPLES_PER_INSERT)
    start = time.perf_counter()
    run_checkpoint.restore(run_dir, fresh, fresh_env)
    restore = time.perf_counter() - start
    play.play_episode(environment, agent)  # Compiles the learner step.
    start = time.perf_counter()
    play.play_episode(environment, agent)
    episode = time.perf_counter() - start
  finally:
    shutil.rmtree(run_dir, ignore_errors=True)
  return {'transitions': transitions, 'episodes': len(episodes),
          'save_seconds': statistics.median(saves),
          'save_seconds_all': saves, 'restore_seconds': restore,
          'size_mib': size / 2**20, 'episode_seconds': episode}


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--quick', action='store_true',
                      help='300k transitions only.')
  args = parser.parse_args()
  from offline.generation import synchronous_d4pg  # pylint: disable=g-import-not-at-top
  synchronous_d4pg.configure_tensorflow(threads=1)  # As a run process.
  sizes = (300_000,) if args.quick else (300_000, 670_000)
  rows = [_measure(n, repeats=3) for n in sizes]
  first = rows[0]
  result_file.write(RESULT, {
      'name': 'checkpoint_cost',
      'metric': 'seconds per run checkpoint save (cheetah_run, 300k '
                'transitions), against one cheetah_run D4PG episode',
      'ours': round(first['save_seconds'], 3),
      'baseline': round(first['episode_seconds'], 3),
      'ratio': round(first['save_seconds'] / first['episode_seconds'], 3),
      'unit': 's',
      'command': 'python benchmarks/checkpoint_cost.py' +
                 (' --quick' if args.quick else ''),
      'rows': [{k: (round(v, 3) if isinstance(v, float) else
                    [round(x, 3) for x in v] if isinstance(v, list) else v)
                for k, v in row.items()} for row in rows],
      'load_average': os.getloadavg()[0],
  })


if __name__ == '__main__':
  main()
