"""Playing a dataset's behaviour runs into the run cache, one or many at once.

Each run is played by `offline.generation.run_episodes`, logged episode by
episode to `episodes.csv` and written to a temporary sibling of its run
directory, which is renamed into place only once the run is over
(`offline.run_cache`).

D4PG runs are always played in spawned processes, one fresh process per run
(up to `jobs` side by side), with TensorFlow pinned to one thread and op
determinism on (`synchronous_d4pg.configure_tensorflow`): a run then depends
on its seed only, not on `jobs`, on what the calling process did before, or on
how many cores the machine has. Random runs use no TensorFlow and play in this
process unless `jobs` > 1. The progress bar follows the runs' logs.
"""

import glob
import os
import shutil
import sys
import time
from typing import Optional, Sequence

from offline import generation
from offline import generation_config
from offline import rlu_format
from offline import run_cache

LOG_FILE = 'episodes.csv'
LOG_HEADER = 'episode,return,length,seconds\n'


def default_jobs(runs: int) -> int:
  """Runs played side by side by default: one per core, at most `runs`."""
  try:
    cores = len(os.sched_getaffinity(0))
  except AttributeError:  # Not Linux.
    cores = os.cpu_count() or 1
  return max(1, min(runs, cores))


def progress_bar(config: generation_config.GenerationConfig, output: str,
                 progress: bool):
  """A tqdm bar over every episode of every run, or None without `progress`."""
  if not progress:
    return None
  import tqdm  # pylint: disable=g-import-not-at-top
  return tqdm.tqdm(total=config.runs * config.run_episodes(), unit='episode',
                   desc=os.path.basename(output.rstrip(os.sep)),
                   file=sys.stderr, dynamic_ncols=True)


def play_runs(config: generation_config.GenerationConfig,
              runs: Sequence[int],
              run_dirs: Sequence[str],
              bar=None,
              jobs: Optional[int] = None) -> None:
  """Plays `runs` into their directories.

  Args:
    config: what to generate.
    runs: indices of the runs to play.
    run_dirs: the directory of every run of `config`, by index.
    bar: a progress bar to advance per episode, or None.
    jobs: runs played side by side, each in its own process (None:
      `default_jobs` for D4PG, 1 for random). D4PG runs always get a process
      each; random runs with `jobs` 1 play one after another in this process.
  """
  if not runs:
    return
  for run in runs:
    _remove_stale_temporaries(run_dirs[run])
  if jobs is None:
    jobs = default_jobs(len(runs)) if config.behaviour == 'd4pg' else 1
  if config.behaviour == 'd4pg' or (jobs > 1 and len(runs) > 1):
    play_runs_in_processes(config, runs, run_dirs, bar, jobs)
  else:
    for run in runs:
      play_run(config, run, run_dirs[run], bar)


def play_run(config: generation_config.GenerationConfig, run: int,
             run_dir: str, bar=None) -> None:
  """Plays one run and writes all its episodes to `run_dir` atomically."""
  tmp = run_dir + f'.tmp-{os.getpid()}'
  shutil.rmtree(tmp, ignore_errors=True)
  os.makedirs(tmp)
  log = open(os.path.join(tmp, LOG_FILE), 'w')
  log.write(LOG_HEADER)

  def on_episode(index, episode_return, length, seconds):
    log.write(f'{index},{episode_return:.3f},{length},{seconds:.2f}\n')
    log.flush()
    if bar is not None:
      bar.set_postfix(run=run, latest_return=f'{episode_return:.1f}')
      bar.update(1)

  episodes = generation.run_episodes(
      config.task, config.behaviour, config.run_episodes(),
      seed=config.run_seed(run), time_limit=config.time_limit,
      on_episode=on_episode, samples_per_insert=config.samples_per_insert,
      min_replay_size=config.min_replay_size)
  log.close()
  info = {
      'run': run, 'seed': config.run_seed(run), 'task': config.task,
      'behaviour': config.behaviour, 'time_limit': config.time_limit,
      'episode_returns': [e.episode_return for e in episodes],
  }
  if config.behaviour == 'd4pg':
    info['generator'] = generation.D4PG_GENERATOR
  run_cache.save_run(tmp, episodes, info)
  rlu_format.publish(tmp, run_dir, overwrite=True)


def _init_process() -> None:
  """First thing in a run process: TensorFlow on one thread, deterministic."""
  from offline import synchronous_d4pg  # pylint: disable=g-import-not-at-top
  synchronous_d4pg.configure_tensorflow(threads=1)


def play_runs_in_processes(config: generation_config.GenerationConfig,
                           runs: Sequence[int], run_dirs: Sequence[str],
                           bar, jobs: int) -> None:
  """Plays `runs` in fresh processes, up to `jobs` at once; the bar follows."""
  import multiprocessing  # pylint: disable=g-import-not-at-top
  context = multiprocessing.get_context('spawn')  # TF does not survive fork.
  with context.Pool(min(jobs, len(runs)), initializer=_init_process,
                    maxtasksperchild=1) as pool:
    pending = [pool.apply_async(play_run, (config, run, run_dirs[run], None))
               for run in runs]
    shown = 0
    while not all(p.ready() for p in pending):
      time.sleep(0.5)
      done, latest = 0, None
      for run in runs:
        count, last_return = _episodes_logged(run_dirs[run])
        done += count
        if last_return is not None:
          latest = (run, last_return)
      if bar is not None and done > shown:
        if latest is not None:
          bar.set_postfix(run=latest[0], latest_return=f'{latest[1]:.1f}')
        bar.update(done - shown)
        shown = done
    for p in pending:
      p.get()  # Re-raises a run's error here.
    if bar is not None:
      bar.update(config.run_episodes() * len(runs) - shown)


def _remove_stale_temporaries(run_dir: str) -> None:
  """Removes what interrupted attempts at a run left behind."""
  for path in glob.glob(glob.escape(run_dir) + '.tmp-*'):
    shutil.rmtree(path, ignore_errors=True)


def _episodes_logged(run_dir: str):
  """(episodes a run has finished so far, the latest one's return or None)."""
  logs = glob.glob(glob.escape(run_dir) + f'.tmp-*/{LOG_FILE}') + glob.glob(
      os.path.join(glob.escape(run_dir), LOG_FILE))
  count, latest = 0, None
  for path in logs:
    try:
      with open(path) as f:
        lines = f.read().splitlines()[1:]
    except OSError:
      continue
    if len(lines) > count:
      count = len(lines)
      try:
        latest = float(lines[-1].split(',')[1])
      except (IndexError, ValueError):  # A line half written.
        latest = None
  return count, latest
