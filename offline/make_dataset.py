"""`ohs-make-dataset`: generate an RL Unplugged-format dataset (paper App. F).

Several independent behaviour runs (Acme's TF D4PG by default), each long
enough to learn; every episode of every run is kept in a per-run cache, and the
dataset takes an even subsample of each run (for example every third episode)
so it spans poor to good behaviour. Each run is written atomically to its own
directory under `<output>.runs/`, so an interrupted generation resumes at the
first unfinished run and a finished run is never played again.

  ohs-make-dataset --task=cartpole_swingup --output=/tmp/cartpole
  ohs-make-dataset --output=/tmp/tiny --behaviour=random --episodes=6 \\
      --runs=2 --time_limit=0.2
"""

import dataclasses
import datetime
import glob
import json
import os
import shutil
import sys
import time
from typing import Any, Dict, List, Optional, Sequence

from absl import flags
import numpy as np

from common import cli
from offline import errors
from offline import generation
from offline import rlu_format
from offline import specs

MAX_SEED = specs.DATASET_SEED_LIMIT  # Ground truth's seeds are far above.
DEFAULT_EPISODES = 100  # Paper Table 4 for cartpole_swingup.
DEFAULT_RUNS = 3
# A D4PG run on cartpole_swingup learns within about 100 episodes.
DEFAULT_D4PG_EPISODES_PER_RUN = 100
# Tasks where D4PG needs longer runs or more updates per step to learn (so
# that the data spans poor to good behaviour): measured here, RESULTS.md.
TASK_D4PG_DEFAULTS = {
    # At samples_per_insert 32, 70 episodes kept returns near 3 (no running).
    'cheetah_run': {'episodes_per_run': 150, 'samples_per_insert': 64.0},
}
RUN_FILE = 'run.json'
EPISODES_FILE = 'episodes.npz'


@dataclasses.dataclass(frozen=True)
class GenerationConfig:
  """Everything that decides a generated dataset's content.

  Attributes:
    task: RL Unplugged task name.
    episodes: episodes in the dataset, over all runs.
    runs: independent behaviour runs.
    behaviour: 'd4pg' or 'random'.
    episodes_per_run: episodes each run plays; None for the default (100 for
      d4pg so it learns, just enough for `episodes` for random).
    time_limit: episode length in seconds (None: the task's 1000 steps).
    seed: base seed; run i uses seed + i.
    num_shards: shard files in the dataset.
    samples_per_insert: D4PG's replay ratio; samples_per_insert / 256 learner
      updates per environment step; None for the task's default (32, enough
      for cartpole_swingup, or TASK_D4PG_DEFAULTS).
  """
  task: str
  episodes: int = DEFAULT_EPISODES
  runs: int = DEFAULT_RUNS
  behaviour: str = 'd4pg'
  episodes_per_run: Optional[int] = None
  time_limit: Optional[float] = None
  seed: int = 0
  num_shards: int = 10
  samples_per_insert: Optional[float] = None

  def __post_init__(self):
    if self.samples_per_insert is None:
      object.__setattr__(self, 'samples_per_insert', float(
          TASK_D4PG_DEFAULTS.get(self.task, {}).get(
              'samples_per_insert', generation.D4PG_SAMPLES_PER_INSERT)))

  def run_episodes(self) -> int:
    needed = -(-self.episodes // self.runs)
    if self.episodes_per_run is not None:
      return self.episodes_per_run
    if self.behaviour == 'd4pg':
      return max(needed, TASK_D4PG_DEFAULTS.get(self.task, {}).get(
          'episodes_per_run', DEFAULT_D4PG_EPISODES_PER_RUN))
    return needed

  def run_seed(self, run: int) -> int:
    return self.seed + run

  def run_name(self, run: int) -> str:
    name = (f'run{run:02d}-{self.behaviour}-seed{self.run_seed(run)}-'
            f'{self.run_episodes()}ep')
    if self.time_limit is not None:
      name += f'-tl{self.time_limit:g}'
    if (self.behaviour == 'd4pg' and
        self.samples_per_insert != generation.D4PG_SAMPLES_PER_INSERT):
      name += f'-spi{self.samples_per_insert:g}'
    return name

  def validate(self) -> None:
    specs.task_spec(self.task)
    if self.behaviour not in generation.BEHAVIOURS:
      raise ValueError(f'--behaviour={self.behaviour!r} is unknown; use one '
                       f'of {", ".join(generation.BEHAVIOURS)}.')
    if self.runs < 1 or self.episodes < self.runs:
      raise ValueError(f'--episodes={self.episodes} and --runs={self.runs}: '
                       'need at least one run and one episode per run.')
    if self.run_episodes() * self.runs < self.episodes:
      raise ValueError(f'--episodes_per_run={self.episodes_per_run} is too '
                       f'few for {self.episodes} episodes over {self.runs} '
                       'runs; raise it.')
    if not 0 <= self.seed or self.seed + self.runs > MAX_SEED:
      raise ValueError(f'--seed={self.seed} must be in [0, '
                       f'{MAX_SEED - self.runs}] (ground truth uses seeds '
                       f'from 1e9 up).')
    if self.time_limit is not None and self.time_limit <= 0:
      raise ValueError(f'--time_limit={self.time_limit} must be positive.')
    if not self.samples_per_insert > 0:
      raise ValueError(f'--samples_per_insert={self.samples_per_insert} must '
                       'be positive.')


def cache_root() -> str:
  """$OHS_CACHE, or ~/.cache/ohs."""
  return os.environ.get('OHS_CACHE',
                        os.path.join(os.path.expanduser('~'), '.cache', 'ohs'))


def default_dataset_path(task: str) -> str:
  """Where the default dataset of a task is cached."""
  specs.task_spec(task)
  return os.path.join(cache_root(), 'datasets', task)


def is_complete(directory: str) -> bool:
  """True when `directory` holds a finished generated dataset."""
  return (os.path.exists(os.path.join(directory, 'metadata.json')) and
          any(rlu_format.SHARD_RE.match(n) for n in os.listdir(directory)))


def ensure_default_dataset(task: str,
                           directory: Optional[str] = None,
                           progress: bool = True,
                           **overrides) -> str:
  """Returns a finished default dataset of `task`, generating it if needed.

  Args:
    task: RL Unplugged task name.
    directory: where the dataset lives (for example inside a workdir); None
      for `default_dataset_path(task)`, shared by every workdir.
    progress: show a progress bar while generating.
    **overrides: GenerationConfig fields to change (episodes, runs, ...).

  Returns:
    The dataset directory.
  """
  directory = directory or default_dataset_path(task)
  if os.path.isdir(directory) and is_complete(directory):
    return directory
  make_dataset(GenerationConfig(task=task, **overrides), directory,
               progress=progress)
  return directory


def runs_dir(output: str) -> str:
  return os.path.abspath(output).rstrip(os.sep) + '.runs'


def make_dataset(config: GenerationConfig,
                 output: str,
                 progress: bool = True,
                 overwrite: bool = False,
                 jobs: int = 1) -> Dict[str, Any]:
  """Plays (or reuses) every run, subsamples them and writes the dataset.

  Args:
    config: what to generate.
    output: the dataset directory (must not exist unless `overwrite`).
    progress: show a tqdm bar with episodes done and the latest return.
    overwrite: replace an existing dataset at `output`.
    jobs: runs played side by side, each in its own process.

  Returns:
    The metadata written beside the shards.
  """
  config.validate()
  if os.path.exists(output) and not overwrite:
    raise errors.DatasetError(
        f'{output!r} already exists; remove it, pass --overwrite or choose '
        'another --output.')
  per_run = config.run_episodes()
  bar = _progress_bar(config, output, progress)
  run_infos, selected = [], []
  keep = _split(config.episodes, config.runs)
  run_dirs = [os.path.join(runs_dir(output), config.run_name(run))
              for run in range(config.runs)]
  missing = [run for run, run_dir in enumerate(run_dirs)
             if not os.path.exists(os.path.join(run_dir, RUN_FILE))]
  try:
    if bar is not None:
      bar.update(per_run * (config.runs - len(missing)))
    if jobs > 1 and len(missing) > 1:
      _play_runs_in_parallel(config, missing, run_dirs, bar, jobs)
    else:
      for run in missing:
        _play_run(config, run, run_dirs[run], bar)
    for run, run_dir in enumerate(run_dirs):
      info, episodes = load_run(run_dir)
      index = np.linspace(0, len(episodes) - 1, keep[run]).round().astype(int)
      info['kept_episodes'] = index.tolist()
      run_infos.append(info)
      selected.extend(episodes[i] for i in index)
  finally:
    if bar is not None:
      bar.close()
  rlu_format.write_shards(output + '.writing', selected, config.num_shards,
                          overwrite=True)
  returns = [e.episode_return for e in selected]
  metadata = {
      'task': config.task,
      'format': 'rl_unplugged/dm_control_suite',
      'config': dataclasses.asdict(config),
      'episodes': len(selected),
      'transitions': int(sum(e.num_transitions for e in selected)),
      'episode_returns': returns,
      'episode_return_min': float(np.min(returns)),
      'episode_return_median': float(np.median(returns)),
      'episode_return_max': float(np.max(returns)),
      'runs': run_infos,
      'created': datetime.datetime.utcnow().isoformat() + 'Z',
      'versions': versions(),
  }
  with open(os.path.join(output + '.writing', 'metadata.json'), 'w') as f:
    json.dump(metadata, f, indent=1)
  rlu_format.publish(output + '.writing', output, overwrite=overwrite)
  return metadata


def _split(total: int, parts: int) -> List[int]:
  return [total // parts + (1 if i < total % parts else 0)
          for i in range(parts)]


def _progress_bar(config, output, progress):
  if not progress:
    return None
  import tqdm  # pylint: disable=g-import-not-at-top
  return tqdm.tqdm(total=config.runs * config.run_episodes(), unit='episode',
                   desc=os.path.basename(output.rstrip(os.sep)),
                   file=sys.stderr, dynamic_ncols=True)


def _play_run(config: GenerationConfig, run: int, run_dir: str, bar) -> None:
  """Plays one run and writes all its episodes to `run_dir` atomically."""
  from offline import generation  # pylint: disable=g-import-not-at-top
  tmp = run_dir + f'.tmp-{os.getpid()}'
  shutil.rmtree(tmp, ignore_errors=True)
  os.makedirs(tmp)
  log = open(os.path.join(tmp, 'episodes.csv'), 'w')
  log.write('episode,return,length,seconds\n')

  def on_episode(index, episode_return, length, seconds):
    log.write(f'{index},{episode_return:.3f},{length},{seconds:.2f}\n')
    log.flush()
    if bar is not None:
      bar.set_postfix(run=run, latest_return=f'{episode_return:.1f}')
      bar.update(1)

  episodes = generation.run_episodes(
      config.task, config.behaviour, config.run_episodes(),
      seed=config.run_seed(run), time_limit=config.time_limit,
      on_episode=on_episode, samples_per_insert=config.samples_per_insert)
  log.close()
  save_run(tmp, episodes, {
      'run': run, 'seed': config.run_seed(run), 'task': config.task,
      'behaviour': config.behaviour, 'time_limit': config.time_limit,
      'episode_returns': [e.episode_return for e in episodes],
  })
  rlu_format.publish(tmp, run_dir, overwrite=True)


def _play_runs_in_parallel(config: GenerationConfig, runs: Sequence[int],
                           run_dirs: Sequence[str], bar, jobs: int) -> None:
  """Plays `runs` in up to `jobs` processes; the bar follows their logs."""
  import multiprocessing  # pylint: disable=g-import-not-at-top
  context = multiprocessing.get_context('spawn')  # TF does not survive fork.
  with context.Pool(min(jobs, len(runs))) as pool:
    pending = [pool.apply_async(_play_run, (config, run, run_dirs[run], None))
               for run in runs]
    shown = 0
    while not all(p.ready() for p in pending):
      time.sleep(1.0)
      done = sum(_episodes_logged(run_dirs[run]) for run in runs)
      if bar is not None and done > shown:
        bar.update(done - shown)
        shown = done
    for p in pending:
      p.get()  # Re-raises a run's error here.
    if bar is not None:
      bar.update(config.run_episodes() * len(runs) - shown)


def _episodes_logged(run_dir: str) -> int:
  """Episodes a run has finished so far: its published or temporary log."""
  logs = glob.glob(run_dir + '.tmp-*/episodes.csv') + glob.glob(
      os.path.join(run_dir, 'episodes.csv'))
  count = 0
  for path in logs:
    try:
      with open(path) as f:
        count = max(count, sum(1 for _ in f) - 1)
    except OSError:
      pass
  return count


def save_run(directory: str, episodes: Sequence[rlu_format.Episode],
             info: Dict[str, Any]) -> None:
  """Writes a run's episodes (npz, all of them) and its info (run.json)."""
  arrays = {
      'lengths': np.array([e.num_transitions for e in episodes]),
      'actions': np.concatenate([e.actions for e in episodes]),
      'rewards': np.concatenate([e.rewards for e in episodes]),
      'discounts': np.concatenate([e.discounts for e in episodes]),
  }
  for key in episodes[0].observations:
    arrays['observation/' + key] = np.concatenate(
        [e.observations[key] for e in episodes])
  np.savez_compressed(os.path.join(directory, EPISODES_FILE), **arrays)
  with open(os.path.join(directory, RUN_FILE), 'w') as f:
    json.dump(info, f, indent=1)


def load_run(directory: str):
  """(info, episodes) of a finished run directory."""
  with open(os.path.join(directory, RUN_FILE)) as f:
    info = json.load(f)
  with np.load(os.path.join(directory, EPISODES_FILE)) as data:
    lengths = data['lengths']
    ends = np.cumsum(lengths)
    obs_ends = np.cumsum(lengths + 1)
    arrays = {k: data[k] for k in data.files}
  episodes = []
  for i, length in enumerate(lengths):
    a, b = ends[i] - length, ends[i]
    oa, ob = obs_ends[i] - length - 1, obs_ends[i]
    episodes.append(rlu_format.Episode(
        observations={k[len('observation/'):]: v[oa:ob]
                      for k, v in arrays.items()
                      if k.startswith('observation/')},
        actions=arrays['actions'][a:b],
        rewards=arrays['rewards'][a:b],
        discounts=arrays['discounts'][a:b]))
  return info, episodes


def versions() -> Dict[str, str]:
  """Versions of the packages that decide the data."""
  from importlib import metadata  # pylint: disable=g-import-not-at-top
  out = {'python': sys.version.split()[0]}
  for name in ('ohs', 'dm-acme', 'tensorflow', 'dm-control', 'mujoco',
               'dm-reverb', 'dm-sonnet', 'numpy'):
    try:
      out[name] = metadata.version(name)
    except metadata.PackageNotFoundError:
      pass
  return out


def define_flags() -> None:
  """Defines the CLI's flags; `run()` calls it, so imports never clash."""
  if 'episodes_per_run' in flags.FLAGS:
    return
  flags.DEFINE_string('task', 'cartpole_swingup', 'RL Unplugged task name.')
  flags.DEFINE_string('output', None,
                      'Dataset directory to write (default: the cache, '
                      '$OHS_CACHE or ~/.cache/ohs, datasets/<task>).')
  flags.DEFINE_integer('episodes', DEFAULT_EPISODES,
                       'Episodes in the dataset, over all runs.')
  flags.DEFINE_integer('runs', DEFAULT_RUNS, 'Independent behaviour runs.')
  flags.DEFINE_integer('episodes_per_run', None,
                       'Episodes each run plays (default: 100 for d4pg, so it '
                       'learns, 150 for cheetah_run; just enough for '
                       '--episodes for random).')
  flags.DEFINE_enum('behaviour', 'd4pg', ['d4pg', 'random'],
                    'Behaviour policy: online D4PG or uniform random actions.')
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
  flags.DEFINE_integer('jobs', 1, 'Runs played side by side, one process '
                       'each.')
  flags.DEFINE_bool('overwrite', False, 'Replace an existing dataset.')
  flags.DEFINE_bool('progress', True, 'Show a progress bar.')


def main(argv: Sequence[str]) -> int:
  if len(argv) > 1:
    raise ValueError(f'Unexpected arguments {argv[1:]}; use --flags only.')
  f = flags.FLAGS
  config = GenerationConfig(
      task=f.task, episodes=f.episodes, runs=f.runs, behaviour=f.behaviour,
      episodes_per_run=f.episodes_per_run, time_limit=f.time_limit,
      seed=f.seed, num_shards=f.shards,
      samples_per_insert=f.samples_per_insert)
  config.validate()
  if f.jobs < 1:
    raise ValueError(f'--jobs={f.jobs} must be at least 1.')
  output = f.output or default_dataset_path(f.task)
  metadata = make_dataset(config, output, progress=f.progress,
                          overwrite=f.overwrite, jobs=f.jobs)
  print(json.dumps({
      'output': os.path.abspath(output),
      'episodes': metadata['episodes'],
      'transitions': metadata['transitions'],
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
