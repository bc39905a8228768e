"""The default dataset of each task, cached and shared by every workdir.

`default_dataset_path(task)` is `$OHS_CACHE/datasets/<task>` (or
`~/.cache/ohs/...`); `ensure_default_dataset` generates it with the default
`GenerationConfig` the first time it is needed, and again once if it was made
by an earlier D4PG generator (one whose runs were not reproducible), so every
machine's default dataset comes from the current one.
"""

import os
from typing import Optional

from offline.generation import assembly
from offline import dataset_metadata
from offline.generation import play
from offline.generation import config as generation_config
from offline import rlu_format
from offline import specs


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
  return (os.path.exists(os.path.join(directory,
                                      dataset_metadata.METADATA_FILE)) and
          any(rlu_format.SHARD_RE.match(n) for n in os.listdir(directory)))


def is_current(directory: str) -> bool:
  """True when `directory` is complete and its D4PG runs are the current
  generator's (random runs never changed)."""
  if not (os.path.isdir(directory) and is_complete(directory)):
    return False
  runs = dataset_metadata.read(directory).get('runs', [])
  return all(r.get('behaviour') != 'd4pg' or
             r.get('generator') == play.D4PG_GENERATOR for r in runs)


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
  if is_current(directory):
    return directory
  assembly.make_dataset(
      generation_config.GenerationConfig(task=task, **overrides), directory,
      progress=progress,
      overwrite=os.path.isdir(directory) and is_complete(directory))
  return directory
