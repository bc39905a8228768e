"""The per-run cache: every episode of a finished behaviour run, on disk.

The runs of a dataset at `<output>` live in `<output>.runs/<run name>/`. A run
plays in its directory: while unfinished it holds the run's log
(`episodes.csv`) and, for D4PG, its latest checkpoint
(`offline.run_checkpoint`), from which an interrupted run resumes. Once the
run is over, `episodes.npz` (all its episodes, concatenated) and then
`run.json` (its info) are written, each under a temporary name and renamed
into place, and the checkpoint is removed: a run directory that has
`run.json` is finished and is never played again.
"""

import json
import os
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from offline import rlu_format

RUN_FILE = 'run.json'
EPISODES_FILE = 'episodes.npz'


def runs_dir(output: str) -> str:
  """The directory of the cached runs of the dataset at `output`."""
  return os.path.abspath(output).rstrip(os.sep) + '.runs'


def is_finished(run_dir: str) -> bool:
  """True when `run_dir` holds a finished run."""
  return os.path.exists(os.path.join(run_dir, RUN_FILE))


def save_run(directory: str, episodes: Sequence[rlu_format.Episode],
             info: Dict[str, Any]) -> None:
  """Writes a run's episodes (npz, all of them), then its info (run.json).

  Each file is written under a temporary name and renamed, `run.json` last:
  its presence marks the run finished.
  """
  episodes_file = os.path.join(directory, EPISODES_FILE)
  with open(episodes_file + '.tmp', 'wb') as f:
    np.savez_compressed(f, **episode_arrays(episodes))
  os.replace(episodes_file + '.tmp', episodes_file)
  run_file = os.path.join(directory, RUN_FILE)
  with open(run_file + '.tmp', 'w') as f:
    json.dump(info, f, indent=1)
  os.replace(run_file + '.tmp', run_file)


def load_run(directory: str
            ) -> Tuple[Dict[str, Any], List[rlu_format.Episode]]:
  """(info, episodes) of a finished run directory."""
  with open(os.path.join(directory, RUN_FILE)) as f:
    info = json.load(f)
  with np.load(os.path.join(directory, EPISODES_FILE)) as data:
    arrays = {k: data[k] for k in data.files}
  return info, episodes_of(arrays)


def episode_arrays(episodes: Sequence[rlu_format.Episode]
                  ) -> Dict[str, np.ndarray]:
  """Episodes as concatenated arrays ('lengths', 'actions', 'observation/k')."""
  arrays = {
      'lengths': np.array([e.num_transitions for e in episodes], np.int64),
      'actions': np.concatenate([e.actions for e in episodes]),
      'rewards': np.concatenate([e.rewards for e in episodes]),
      'discounts': np.concatenate([e.discounts for e in episodes]),
  }
  for key in episodes[0].observations:
    arrays['observation/' + key] = np.concatenate(
        [e.observations[key] for e in episodes])
  return arrays


def episodes_of(arrays: Dict[str, np.ndarray]) -> List[rlu_format.Episode]:
  """The episodes `episode_arrays` made `arrays` of (views into them)."""
  lengths = arrays['lengths']
  ends = np.cumsum(lengths)
  obs_ends = np.cumsum(lengths + 1)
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
  return episodes
