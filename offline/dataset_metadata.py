"""`metadata.json`, written beside a generated dataset's shards.

It records what made the data: the task, the `GenerationConfig`, every run's
seed, returns and kept episodes, the dataset's returns, and the versions of
the packages that decide the data.
"""

import dataclasses
import datetime
from importlib import metadata
import json
import os
import sys
from typing import Any, Dict, List, Sequence

import numpy as np

from offline import rlu_format

METADATA_FILE = 'metadata.json'
FORMAT = 'rl_unplugged/dm_control_suite'
# The packages whose versions decide the data (with Python's).
VERSIONED_PACKAGES = ('ohs', 'dm-acme', 'tensorflow', 'dm-control', 'mujoco',
                      'dm-reverb', 'dm-sonnet', 'numpy')


def versions() -> Dict[str, str]:
  """Versions of the packages that decide the data."""
  out = {'python': sys.version.split()[0]}
  for name in VERSIONED_PACKAGES:
    try:
      out[name] = metadata.version(name)
    except metadata.PackageNotFoundError:
      pass
  return out


def build(config: Any,
          episodes: Sequence[rlu_format.Episode],
          run_infos: List[Dict[str, Any]]) -> Dict[str, Any]:
  """The metadata of a generated dataset.

  Args:
    config: the `offline.generation.config.GenerationConfig` that generated
      it (not imported here, so readers of the file need no generation code).
    episodes: the dataset's episodes, in the order stored.
    run_infos: each run's info (`run.json`, with its `kept_episodes`).

  Returns:
    The JSON-serialisable metadata (its `created` time is now, UTC).
  """
  returns = [e.episode_return for e in episodes]
  return {
      'task': config.task,
      'format': FORMAT,
      'config': dataclasses.asdict(config),
      'episodes': len(episodes),
      'transitions': int(sum(e.num_transitions for e in episodes)),
      'episode_returns': returns,
      'episode_return_min': float(np.min(returns)),
      'episode_return_median': float(np.median(returns)),
      'episode_return_max': float(np.max(returns)),
      'runs': run_infos,
      'created': datetime.datetime.utcnow().isoformat() + 'Z',
      'versions': versions(),
  }


def write(directory: str, metadata: Dict[str, Any]) -> None:
  """Writes `metadata` to `directory`/metadata.json."""
  with open(os.path.join(directory, METADATA_FILE), 'w') as f:
    json.dump(metadata, f, indent=1)


def read(directory: str) -> Dict[str, Any]:
  """The metadata beside a dataset's shards ({} when there is none)."""
  path = os.path.join(directory, METADATA_FILE)
  if not os.path.exists(path):
    return {}
  with open(path) as f:
    return json.load(f)
