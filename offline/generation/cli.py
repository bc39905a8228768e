"""`ohs-make-dataset`: generate an RL Unplugged-format dataset (paper App. F).

Several independent behaviour runs (D4PG, Acme's learner, by default), each
long enough to learn; the dataset takes an even subsample of each run (for
example every third episode) so it spans poor to good behaviour. Runs are
played and cached under `<output>.runs/`, and a D4PG run checkpoints itself
there every --checkpoint_seconds (two minutes; a save takes about 0.3 s on a
cheetah_run run of 300k transitions), so an interrupted generation (Ctrl-C,
kill, end of session) resumes within the run it was playing, from that run's
latest checkpoint, with finished runs kept (`offline.generation.assembly`). The same
flags make the same bytes on one machine and software stack, whatever --jobs
(runs side by side, one process each; default one per core) and wherever it
was interrupted. One generation at a time writes an output: a second one
started on the same --output is refused while the first runs.

  ohs-make-dataset --task=cartpole_swingup --output=/tmp/cartpole
  ohs-make-dataset --output=/tmp/tiny --behaviour=random --episodes=6 \\
      --runs=2 --time_limit=0.2

Pixel tasks (camera frames stored as uint8 bytes, rendered with
MUJOCO_GL=egl or osmesa):

  cartpole_swingup_pixels: --from_state_dataset=<a cartpole_swingup dataset>
      renders that dataset's very episodes (same actions, rewards and
      transitions; offline/generation/rendering.py), so pixel and state learners compare
      on the same data:
        ohs-make-dataset --task=cartpole_swingup_pixels \\
            --from_state_dataset=/tmp/cartpole --output=/tmp/cartpole_pixels
  humanoid_corridor, humanoid_gaps, jaco_lift_brick (and
  cartpole_swingup_pixels without --from_state_dataset): --behaviour=random
      only (uniform random actions). No online learner learns these from
      pixels on 2 cores, so these datasets are FOR FUNCTION, NOT FOR RESULTS:
      they exercise the pipeline end to end; rankings on them mean nothing.
      (A humanoid step with its camera takes about 40 ms, 1000 steps an
      episode: use --time_limit for small ones.)

This module is the command line only.
"""

import json
import os
from typing import Sequence

from absl import flags

from common import cli
from offline.generation import assembly
from offline.generation import dataset_cache
from offline.generation import config as generation_config
from offline.generation import run_checkpoint

# The names other packages import from here, kept for them.
GenerationConfig = generation_config.GenerationConfig
make_dataset = assembly.make_dataset
default_dataset_path = dataset_cache.default_dataset_path
ensure_default_dataset = dataset_cache.ensure_default_dataset


def define_flags() -> None:
  """Defines the CLI's flags; `run()` calls it, so imports never clash."""
  if 'episodes_per_run' in flags.FLAGS:
    return
  flags.DEFINE_string('task', 'cartpole_swingup', 'RL Unplugged task name.')
  flags.DEFINE_string('output', None,
                      'Dataset directory to write (default: the cache, '
                      '$OHS_CACHE or ~/.cache/ohs, datasets/<task>).')
  flags.DEFINE_integer('episodes', generation_config.DEFAULT_EPISODES,
                       'Episodes in the dataset, over all runs.')
  flags.DEFINE_integer('runs', generation_config.DEFAULT_RUNS,
                       'Independent behaviour runs.')
  flags.DEFINE_integer('episodes_per_run', None,
                       'Episodes each run plays (default: 100 for d4pg, so it '
                       'learns, 150 for cheetah_run; just enough for '
                       '--episodes for random).')
  flags.DEFINE_enum('behaviour', 'd4pg', ['d4pg', 'random'],
                    'Behaviour policy: online D4PG or uniform random actions '
                    '(pixel tasks: random only, datasets for function, not '
                    'results).')
  flags.DEFINE_float('time_limit', None,
                     'Episode length in seconds (default: the task\'s, 1000 '
                     'steps); shorter for tests.')
  flags.DEFINE_integer('seed', 0, 'Base seed; run i uses seed + i (< 1e6).')
  flags.DEFINE_integer('shards', 10, 'Shard files in the dataset.')
  flags.DEFINE_float('samples_per_insert', None,
                     'D4PG replay ratio: samples_per_insert / 256 learner '
                     'updates per environment step (default: the task\'s; 32, '
                     'which learns cartpole_swingup in 100 episodes; 64 for '
                     'cheetah_run).')
  flags.DEFINE_integer('min_replay_size', None,
                       'D4PG environment steps before its first learner step '
                       '(default 1000, as Acme; at least 256 in effect); '
                       'smaller so that short test runs learn.')
  flags.DEFINE_integer('jobs', None, 'Runs played side by side, one process '
                       'each (default: one per core, at most --runs). The '
                       'dataset is the same for any value.')
  flags.DEFINE_float('checkpoint_seconds', run_checkpoint.DEFAULT_SECONDS,
                     'Seconds of a D4PG run\'s play between its checkpoints, '
                     'saved after an episode in <output>.runs/<run>/ (0: '
                     'after every episode); an interrupted run resumes from '
                     'its latest. The dataset is the same for any value.')
  flags.DEFINE_string('from_state_dataset', None,
                      'cartpole_swingup_pixels only: render the episodes of '
                      'this cartpole_swingup dataset instead of playing new '
                      'ones (the run flags are then unused).')
  flags.DEFINE_bool('overwrite', False, 'Replace an existing dataset.')
  flags.DEFINE_bool('progress', True, 'Show a progress bar.')


def main(argv: Sequence[str]) -> int:
  if len(argv) > 1:
    raise ValueError(f'Unexpected arguments {argv[1:]}; use --flags only.')
  f = flags.FLAGS
  if f.from_state_dataset:
    return _render(f)
  config = generation_config.GenerationConfig(
      task=f.task, episodes=f.episodes, runs=f.runs, behaviour=f.behaviour,
      episodes_per_run=f.episodes_per_run, time_limit=f.time_limit,
      seed=f.seed, num_shards=f.shards,
      samples_per_insert=f.samples_per_insert,
      min_replay_size=f.min_replay_size)
  config.validate()
  if f.jobs is not None and f.jobs < 1:
    raise ValueError(f'--jobs={f.jobs} must be at least 1.')
  if f.checkpoint_seconds < 0:
    raise ValueError(f'--checkpoint_seconds={f.checkpoint_seconds} must not '
                     'be negative.')
  output = f.output or dataset_cache.default_dataset_path(f.task)
  metadata = assembly.make_dataset(config, output, progress=f.progress,
                                   overwrite=f.overwrite, jobs=f.jobs,
                                   checkpoint_seconds=f.checkpoint_seconds)
  print(json.dumps({
      'output': os.path.abspath(output),
      'episodes': metadata['episodes'],
      'transitions': metadata['transitions'],
      'episode_return_min': metadata['episode_return_min'],
      'episode_return_median': metadata['episode_return_median'],
      'episode_return_max': metadata['episode_return_max'],
  }))
  return 0


def _render(f) -> int:
  """--from_state_dataset: a pixel dataset of a state dataset's episodes."""
  from offline.generation import rendering  # pylint: disable=g-import-not-at-top
  output = f.output or dataset_cache.default_dataset_path(f.task)
  metadata = rendering.render_state_dataset(
      f.from_state_dataset, output, task=f.task, num_shards=f.shards,
      overwrite=f.overwrite, progress=f.progress)
  print(json.dumps({
      'output': os.path.abspath(output),
      'episodes': metadata['episodes'],
      'transitions': metadata['transitions'],
      'rendered_from': metadata['rendered_from']['path'],
      'episode_return_min': metadata['episode_return_min'],
      'episode_return_median': metadata['episode_return_median'],
      'episode_return_max': metadata['episode_return_max'],
  }))
  return 0


def run():
  define_flags()
  cli.run_main(main)


if __name__ == '__main__':
  run()
