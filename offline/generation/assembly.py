"""Making a dataset from its runs: resume, subsample, write (paper App. F).

Several independent behaviour runs, each long enough to learn; every episode
of every run is kept in the run cache (`offline.generation.run_cache`), and the dataset
takes an even subsample of each run (for example every third episode) so it
spans poor to good behaviour. Finished runs are reused and an unfinished
D4PG run continues from its latest checkpoint (`offline.generation.run_checkpoint`), so
an interrupted generation resumes within the run it was playing, and makes
the same dataset as an uninterrupted one. The shards and `metadata.json` are
written to `<output>.writing` and renamed into place, all under the dataset's
lock (`run_cache.locked`): a second generation of the same output is refused.
"""

import os
from typing import Any, Dict, List, Optional

import numpy as np

from offline import dataset_metadata
from offline import errors
from offline.generation import config as generation_config
from offline.generation import runs as generation_runs
from offline import rlu_format
from offline.generation import run_cache
from offline.generation import run_checkpoint


def make_dataset(config: generation_config.GenerationConfig,
                 output: str,
                 progress: bool = True,
                 overwrite: bool = False,
                 jobs: Optional[int] = None,
                 checkpoint_seconds: float = run_checkpoint.DEFAULT_SECONDS
                ) -> Dict[str, Any]:
  """Plays (or reuses) every run, subsamples them and writes the dataset.

  Args:
    config: what to generate.
    output: the dataset directory (must not exist unless `overwrite`).
    progress: show a tqdm bar with episodes done and the latest return.
    overwrite: replace an existing dataset at `output`.
    jobs: runs played side by side, each in its own process (None: for D4PG
      one per core, at most `config.runs`). The dataset does not depend on it.
    checkpoint_seconds: seconds of a D4PG run's play between its checkpoints
      (0: after every episode). The dataset does not depend on it either.

  Returns:
    The metadata written beside the shards.
  """
  config.validate()
  if os.path.exists(output) and not overwrite:
    raise errors.DatasetError(
        f'{output!r} already exists; remove it, pass --overwrite or choose '
        'another --output.')
  with run_cache.locked(output):
    return _make_dataset(config, output, progress, overwrite, jobs,
                         checkpoint_seconds)


def _make_dataset(config, output, progress, overwrite, jobs,
                  checkpoint_seconds) -> Dict[str, Any]:
  """make_dataset's work, with the dataset's lock held."""
  per_run = config.run_episodes()
  bar = generation_runs.progress_bar(config, output, progress)
  run_infos, selected = [], []
  keep = split_evenly(config.episodes, config.runs)
  run_dirs = [os.path.join(run_cache.runs_dir(output), config.run_name(run))
              for run in range(config.runs)]
  missing = [run for run, run_dir in enumerate(run_dirs)
             if not run_cache.is_finished(run_dir)]
  try:
    if bar is not None:
      bar.update(per_run * (config.runs - len(missing)))
    generation_runs.play_runs(config, missing, run_dirs, bar, jobs,
                              checkpoint_seconds)
    for run, run_dir in enumerate(run_dirs):
      info, episodes = run_cache.load_run(run_dir)
      index = subsample(len(episodes), keep[run])
      info['kept_episodes'] = index.tolist()
      run_infos.append(info)
      selected.extend(episodes[i] for i in index)
  finally:
    if bar is not None:
      bar.close()
  rlu_format.write_shards(output + '.writing', selected, config.num_shards,
                          overwrite=True, progress=progress)
  metadata = dataset_metadata.build(config, selected, run_infos)
  dataset_metadata.write(output + '.writing', metadata)
  rlu_format.publish(output + '.writing', output, overwrite=overwrite)
  return metadata


def split_evenly(total: int, parts: int) -> List[int]:
  """`total` split into `parts` counts that differ by at most one."""
  return [total // parts + (1 if i < total % parts else 0)
          for i in range(parts)]


def subsample(num_episodes: int, keep: int) -> np.ndarray:
  """Indices of `keep` episodes evenly spread over a run, first and last in."""
  return np.linspace(0, num_episodes - 1, keep).round().astype(int)
