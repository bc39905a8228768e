"""Playing a dataset's behaviour runs into the run cache, one or many at once.

Each run is played by `offline.generation.play.run_episodes` in its run directory
(`offline.generation.run_cache`), logged episode by episode to `episodes.csv`; a D4PG
run checkpoints itself there every `checkpoint_seconds` (at an episode
boundary, `offline.generation.run_checkpoint`), so a run interrupted by Ctrl-C, a kill
or the end of a session continues, when played again, from the episode after
its latest checkpoint, with the same episodes as if it had never stopped. Its
log is cut back to the checkpoint's episodes first. The run's episodes and
`run.json` are written once it is over.

D4PG runs are always played in spawned processes, one fresh process per run
(up to `jobs` side by side), with TensorFlow pinned to one thread and op
determinism on (`synchronous_d4pg.configure_tensorflow`): a run then depends
on its seed only, not on `jobs`, on what the calling process did before, or on
how many cores the machine has, nor on where it was interrupted. Random runs
use no TensorFlow and play in this process unless `jobs` > 1; they are not
checkpointed. The progress bar follows the runs' logs, from the episodes
restored on.
"""

import glob
import multiprocessing
import os
import shutil
import sys
import threading
import time
from typing import Optional, Sequence

from offline.generation import play
from offline.generation import config as generation_config
from offline.generation import run_cache
from offline.generation import run_checkpoint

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
              jobs: Optional[int] = None,
              checkpoint_seconds: float = run_checkpoint.DEFAULT_SECONDS
             ) -> None:
  """Plays `runs` into their directories, each from its checkpoint if any.

  Args:
    config: what to generate.
    runs: indices of the runs to play.
    run_dirs: the directory of every run of `config`, by index.
    bar: a progress bar to advance per episode, or None.
    jobs: runs played side by side, each in its own process (None:
      `default_jobs` for D4PG, 1 for random). D4PG runs always get a process
      each; random runs with `jobs` 1 play one after another in this process.
    checkpoint_seconds: seconds of a D4PG run's play between checkpoints.
  """
  if not runs:
    return
  for run in runs:
    _remove_stale_temporaries(run_dirs[run])
  if jobs is None:
    jobs = default_jobs(len(runs)) if config.behaviour == 'd4pg' else 1
  if config.behaviour == 'd4pg' or (jobs > 1 and len(runs) > 1):
    play_runs_in_processes(config, runs, run_dirs, bar, jobs,
                           checkpoint_seconds)
  else:
    for run in runs:
      play_run(config, run, run_dirs[run], bar, checkpoint_seconds)


def play_run(config: generation_config.GenerationConfig, run: int,
             run_dir: str, bar=None,
             checkpoint_seconds: float = run_checkpoint.DEFAULT_SECONDS
            ) -> None:
  """Plays one run in `run_dir`, from its checkpoint if any, to its end."""
  os.makedirs(run_dir, exist_ok=True)
  restored = run_checkpoint.saved_episodes(run_dir)
  log = _open_log(run_dir, restored)
  if bar is not None and restored:
    bar.update(restored)
    _show(bar, None, None)

  def on_episode(index, episode_return, length, seconds):
    log.write(f'{index},{episode_return:.3f},{length},{seconds:.2f}\n')
    log.flush()
    if bar is not None:
      bar.update(1)
      _show(bar, run, episode_return)

  with log:
    episodes = play.run_episodes(
        config.task, config.behaviour, config.run_episodes(),
        seed=config.run_seed(run), time_limit=config.time_limit,
        on_episode=on_episode, samples_per_insert=config.samples_per_insert,
        min_replay_size=config.min_replay_size, checkpoint_dir=run_dir,
        checkpoint_seconds=checkpoint_seconds)
  info = {
      'run': run, 'seed': config.run_seed(run), 'task': config.task,
      'behaviour': config.behaviour, 'time_limit': config.time_limit,
      'episode_returns': [e.episode_return for e in episodes],
  }
  if config.behaviour == 'd4pg':
    info['generator'] = play.D4PG_GENERATOR
  run_cache.save_run(run_dir, episodes, info)
  run_checkpoint.remove(run_dir)


def _init_process(parent: int) -> None:
  """First thing in a run process: it dies with `parent`; TensorFlow on one
  thread, deterministic.

  A run process killed with its parent is what a checkpointed run expects;
  one that outlived it would go on writing the run's checkpoints beside the
  next generation of the same output (which the output's lock, held by the
  parent, no longer keeps out).
  """
  _die_with_parent(parent)
  from offline.generation import synchronous_d4pg  # pylint: disable=g-import-not-at-top
  synchronous_d4pg.configure_tensorflow(threads=1)


def _die_with_parent(parent: int, poll_seconds: float = 0.5) -> None:
  """Ends this process within `poll_seconds` of its parent's end.

  A daemon thread watches the parent's pid (an orphan is re-parented, so
  getppid() changes). Not PR_SET_PDEATHSIG: that signal follows the parent
  *thread* that started the process, and the pool starts its replacement
  workers (maxtasksperchild=1) from its worker-handler thread, which ends
  inside Pool.terminate; the signal then killed an idle worker holding the
  task queue's lock, and terminate waited for that lock for ever (every
  generation with more runs than jobs, the default 3 runs on 2 cores, hung
  once its runs were done).
  """
  def watch():
    while os.getppid() == parent:
      time.sleep(poll_seconds)
    os._exit(1)  # pylint: disable=protected-access
  threading.Thread(target=watch, name='die_with_parent', daemon=True).start()


def run_pool(jobs: int):
  """The pool runs play in: `jobs` fresh spawned processes, one run each.

  A process per run (maxtasksperchild=1; TensorFlow does not survive fork),
  each dying with this process (`_init_process`).
  """
  context = multiprocessing.get_context('spawn')
  return context.Pool(jobs, initializer=_init_process,
                      initargs=(os.getpid(),), maxtasksperchild=1)


def play_runs_in_processes(
    config: generation_config.GenerationConfig, runs: Sequence[int],
    run_dirs: Sequence[str], bar, jobs: int,
    checkpoint_seconds: float = run_checkpoint.DEFAULT_SECONDS) -> None:
  """Plays `runs` in fresh processes, up to `jobs` at once; the bar follows."""
  for run in runs:  # The bar starts at the episodes restored.
    if os.path.exists(os.path.join(run_dirs[run], LOG_FILE)):
      _rewind_log(run_dirs[run], run_checkpoint.saved_episodes(run_dirs[run]))
  with run_pool(min(jobs, len(runs))) as pool:
    pending = [pool.apply_async(play_run, (config, run, run_dirs[run], None,
                                           checkpoint_seconds))
               for run in runs]
    shown = 0
    while True:
      done, latest_run, latest_return = 0, None, None
      for run in runs:
        count, last_return = _episodes_logged(run_dirs[run])
        done += count
        if last_return is not None:
          latest_run, latest_return = run, last_return
      if bar is not None and done > shown:
        bar.update(done - shown)
        shown = done
        _show(bar, latest_run, latest_return)
      if all(p.ready() for p in pending):
        break
      time.sleep(0.5)
    for p in pending:
      p.get()  # Re-raises a run's error here.
    if bar is not None:
      bar.update(config.run_episodes() * len(runs) - shown)


def _show(bar, run: Optional[int], latest_return: Optional[float]) -> None:
  """Redraws the bar now, with the latest episode's run and return if any.

  tqdm skips drawing an update that follows another within 0.1 s; the
  redraw shows the count just reached (the episodes restored, at first).
  """
  if latest_return is None:
    bar.refresh()
  else:
    bar.set_postfix(run=run, latest_return=f'{latest_return:.1f}')


def _remove_stale_temporaries(run_dir: str) -> None:
  """Removes what interrupted attempts of an earlier layout left behind.

  Runs used to play in a temporary sibling `<run dir>.tmp-<pid>`.
  """
  for path in glob.glob(glob.escape(run_dir) + '.tmp-*'):
    shutil.rmtree(path, ignore_errors=True)


def _open_log(run_dir: str, keep: int):
  """The run's log, cut back to its first `keep` episodes, open to append."""
  _rewind_log(run_dir, keep)
  return open(os.path.join(run_dir, LOG_FILE), 'a')


def _rewind_log(run_dir: str, keep: int) -> None:
  """Keeps the header and the first `keep` episodes of the run's log.

  Episodes logged after the latest checkpoint are played again. Writes the
  header alone where there is no log yet.
  """
  path = os.path.join(run_dir, LOG_FILE)
  lines = []
  if keep and os.path.exists(path):
    with open(path) as f:
      lines = f.read().splitlines(keepends=True)[1:keep + 1]
  with open(path + '.tmp', 'w') as f:
    f.write(LOG_HEADER + ''.join(lines))
  os.replace(path + '.tmp', path)


def _episodes_logged(run_dir: str):
  """(episodes a run has finished so far, the latest one's return or None)."""
  try:
    with open(os.path.join(run_dir, LOG_FILE)) as f:
      lines = f.read().splitlines()[1:]
  except OSError:
    return 0, None
  try:
    latest = float(lines[-1].split(',')[1]) if lines else None
  except (IndexError, ValueError):  # A line half written.
    latest = None
  return len(lines), latest
