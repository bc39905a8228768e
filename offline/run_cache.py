"""The per-run cache: every episode of a finished behaviour run, on disk.

The runs of a dataset at `<output>` live in `<output>.runs/<run name>/`, each
holding `episodes.npz` (all the run's episodes, concatenated) and `run.json`
(its info). A run directory is published whole once its run is over, so one
that has `run.json` is finished and is never played again.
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


def load_run(directory: str
            ) -> Tuple[Dict[str, Any], List[rlu_format.Episode]]:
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
