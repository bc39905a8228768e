"""Playing a dataset's behaviour runs into the run cache, one or many at once.

Each run is played by `offline.generation.run_episodes`, logged episode by
episode to `episodes.csv` and written to a temporary sibling of its run
directory, which is renamed into place only once the run is over
(`offline.run_cache`). Several runs can be played side by side, each in its
own spawned process; the progress bar then follows their logs.
"""

import glob
import os
import shutil
import sys
import time
from typing import Sequence

from offline import generation
from offline import generation_config
from offline import rlu_format
from offline import run_cache

LOG_FILE = 'episodes.csv'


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
              jobs: int = 1) -> None:
  """Plays `runs` into their directories, in up to `jobs` processes.

  Args:
    config: what to generate.
    runs: indices of the runs to play.
    run_dirs: the directory of every run of `config`, by index.
    bar: a progress bar to advance per episode, or None.
    jobs: runs played side by side, each in its own process; with 1 (or a
      single run) they are played one after another in this process.
  """
  if jobs > 1 and len(runs) > 1:
    play_runs_in_parallel(config, runs, run_dirs, bar, jobs)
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
  run_cache.save_run(tmp, episodes, {
      'run': run, 'seed': config.run_seed(run), 'task': config.task,
      'behaviour': config.behaviour, 'time_limit': config.time_limit,
      'episode_returns': [e.episode_return for e in episodes],
  })
  rlu_format.publish(tmp, run_dir, overwrite=True)


def play_runs_in_parallel(config: generation_config.GenerationConfig,
                          runs: Sequence[int], run_dirs: Sequence[str],
                          bar, jobs: int) -> None:
  """Plays `runs` in up to `jobs` processes; the bar follows their logs."""
  import multiprocessing  # pylint: disable=g-import-not-at-top
  context = multiprocessing.get_context('spawn')  # TF does not survive fork.
  with context.Pool(min(jobs, len(runs))) as pool:
    pending = [pool.apply_async(play_run, (config, run, run_dirs[run], None))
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
  logs = glob.glob(run_dir + f'.tmp-*/{LOG_FILE}') + glob.glob(
      os.path.join(run_dir, LOG_FILE))
  count = 0
  for path in logs:
    try:
      with open(path) as f:
        count = max(count, sum(1 for _ in f) - 1)
    except OSError:
      pass
  return count
