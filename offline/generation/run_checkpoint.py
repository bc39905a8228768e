"""A D4PG run's checkpoint: all that its next episodes depend on, on disk.

`generation.run_episodes` saves one at an episode boundary, at most every
`DEFAULT_SECONDS` of play, inside the unfinished run's directory
(`offline.generation.run_cache`), and a run started on a directory that has one
continues from the episode after it:

  checkpoint.json            the latest checkpoint's directory and episodes
  checkpoint-<episodes>/
    state.npz                the episodes played so far; the agent's replay
                             (the arrays' filled part, insert position, size),
                             the exploration-noise and replay-sampling
                             generators' states (`bit_generator.state`), the
                             Agent-schedule counter and the learner's counter;
                             the environment task's RandomState (every reset
                             draws from it)
    agent.index, agent.data-00000-of-00001
                             `tf.train.Checkpoint` of the learner: networks,
                             target networks, Adam states, step counter

A checkpoint is written whole under a temporary name (`checkpoint.tmp-<pid>`),
flushed to disk (fsync, about 0.05 s of a save), renamed, and only then named
by `checkpoint.json`, itself written to a temporary file and `os.replace`d;
older checkpoints are removed after. A run killed at any point of a save (or
a machine that loses power) therefore resumes from the checkpoint before.
A checkpoint that cannot be read all the same (a disk's lost write, a file
edited by hand) is refused by `restore` in one sentence naming the file,
rather than quietly replaying hours of run: deleting `checkpoint.json` plays
the run from its start.

Restoring all of this into a freshly built agent and environment of the same
seed makes the resumed run bitwise the uninterrupted one: between episodes
the agent's n-step accumulator is empty, no TensorFlow op draws random
numbers after the initialisers, and a suite environment's reset clears the
physics and draws from its task's RandomState only
(tests/test_generation_resume.py).
"""

import glob
import json
import os
import shutil
from typing import Any, Dict, List, Tuple

import numpy as np

from offline import errors
from offline import rlu_format
from offline.generation import run_cache

# Seconds of play between checkpoints: an interruption loses at most this
# and one episode. A save of a 300k-transition cheetah_run run (79 MiB) takes
# about 0.3 s, an eighth of one of its episodes (benchmarks/checkpoint_cost.py).
DEFAULT_SECONDS = 120.
POINTER_FILE = 'checkpoint.json'
STATE_FILE = 'state.npz'
AGENT_PREFIX = 'agent'
FORMAT = 1
_VALUES = 'values.json'  # The state's JSON values, one string in STATE_FILE.
_EPISODES = 'episodes/'
_AGENT = 'agent/'


def saved_episodes(run_dir: str) -> int:
  """Episodes the latest checkpoint in `run_dir` holds (0 without one)."""
  try:
    return int(_read_pointer(run_dir)['episodes'])
  except (OSError, ValueError, KeyError, TypeError):
    return 0


def save(run_dir: str, episodes: List[rlu_format.Episode], agent,
         environment) -> str:
  """Checkpoints a run after `episodes`; returns the checkpoint's directory.

  Args:
    run_dir: the unfinished run's directory.
    episodes: every episode the run has played.
    agent: a `SynchronousD4PG` between episodes.
    environment: the run's environment (a suite task's, `make_environment`).
  """
  tmp = os.path.join(run_dir, f'checkpoint.tmp-{os.getpid()}')
  shutil.rmtree(tmp, ignore_errors=True)
  os.makedirs(tmp)
  arrays, values = _split(_run_state(episodes, agent, environment))
  _write_state(os.path.join(tmp, STATE_FILE), arrays, values)
  _agent_checkpoint(agent).write(os.path.join(tmp, AGENT_PREFIX))
  for file_name in os.listdir(tmp):
    _fsync(os.path.join(tmp, file_name))
  name = f'checkpoint-{len(episodes):06d}'
  final = os.path.join(run_dir, name)
  shutil.rmtree(final, ignore_errors=True)  # An earlier attempt's, unnamed.
  os.rename(tmp, final)
  _fsync(run_dir)
  _write_pointer(run_dir, {'format': FORMAT, 'directory': name,
                           'episodes': len(episodes)})
  _remove_checkpoints(run_dir, keep=name)
  return final


def restore(run_dir: str, agent, environment) -> List[rlu_format.Episode]:
  """Restores `run_dir`'s latest checkpoint into `agent` and `environment`.

  Args:
    run_dir: the unfinished run's directory.
    agent: a `SynchronousD4PG` built as the run's (same seed and settings),
      not yet played.
    environment: the run's environment, built with the run's seed.

  Returns:
    The episodes the checkpoint holds, in order; [] when there is none.

  Raises:
    errors.DatasetError: a checkpoint that cannot be read or does not match
      the run, naming its file.
  """
  pointer = os.path.join(run_dir, POINTER_FILE)
  if not os.path.exists(pointer):
    return []
  try:
    latest = _read_pointer(run_dir)
    if latest['format'] != FORMAT:
      raise ValueError(f'format {latest["format"]}, not {FORMAT}')
    directory = os.path.join(run_dir, latest['directory'])
  except (OSError, ValueError, KeyError, TypeError) as e:
    raise _unreadable(pointer, e, pointer) from e
  path = os.path.join(directory, STATE_FILE)
  try:
    arrays, values = _read_state(path)
    episodes = _set_run_state({**arrays, **values}, agent, environment)
    if len(episodes) != latest['episodes']:
      raise ValueError(f'{len(episodes)} episodes, not the '
                       f'{latest["episodes"]} of {POINTER_FILE}')
    path = os.path.join(directory, AGENT_PREFIX)
    _agent_checkpoint(agent).read(path).assert_consumed()
  except Exception as e:  # pylint: disable=broad-except
    # Whatever the file's damage: zip, npz, JSON or TensorFlow's errors.
    raise _unreadable(path, e, pointer) from e
  return episodes


def remove(run_dir: str) -> None:
  """Removes every checkpoint from `run_dir` (its run is finished)."""
  _remove_checkpoints(run_dir, keep=None)
  try:
    os.remove(os.path.join(run_dir, POINTER_FILE))
  except FileNotFoundError:
    pass


def environment_random(environment) -> np.random.RandomState:
  """The RandomState a suite environment's resets draw from (its task's)."""
  return environment.task.random


def _run_state(episodes, agent, environment) -> Dict[str, Any]:
  """The run's state: flat keys, each an array or a JSON value."""
  state = {_EPISODES + k: v
           for k, v in run_cache.episode_arrays(episodes).items()}
  state.update({_AGENT + k: v for k, v in agent.get_state().items()})
  kind, key, position, has_gauss, gauss = environment_random(
      environment).get_state()
  state.update({'environment/random_key': key,
                'environment/random': [kind, position, has_gauss, gauss]})
  return state


def _set_run_state(state: Dict[str, Any], agent,
                   environment) -> List[rlu_format.Episode]:
  """Sets `agent` and `environment` from `_run_state`'s; its episodes."""
  agent.set_state({k[len(_AGENT):]: v for k, v in state.items()
                   if k.startswith(_AGENT)})
  kind, position, has_gauss, gauss = state['environment/random']
  environment_random(environment).set_state(
      (kind, state['environment/random_key'], position, has_gauss, gauss))
  return run_cache.episodes_of({k[len(_EPISODES):]: v
                                for k, v in state.items()
                                if k.startswith(_EPISODES)})


def _agent_checkpoint(agent):
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  return tf.train.Checkpoint(**agent.checkpoint_objects())


def _split(state: Dict[str, Any]) -> Tuple[Dict[str, np.ndarray],
                                           Dict[str, Any]]:
  """(the arrays, the JSON values) of a flat state."""
  arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
  values = {k: v for k, v in state.items() if k not in arrays}
  return arrays, values


def _write_state(path: str, arrays: Dict[str, np.ndarray],
                 values: Dict[str, Any]) -> None:
  """One uncompressed npz: the arrays, and the values as one JSON string."""
  with open(path, 'wb') as f:
    np.savez(f, **arrays, **{_VALUES: np.array(json.dumps(values))})


def _read_state(path: str) -> Tuple[Dict[str, np.ndarray], Dict[str, Any]]:
  with np.load(path, allow_pickle=False) as data:
    arrays = {k: data[k] for k in data.files}
  values = json.loads(str(arrays.pop(_VALUES)))
  return arrays, values


def _read_pointer(run_dir: str) -> Dict[str, Any]:
  with open(os.path.join(run_dir, POINTER_FILE)) as f:
    return json.load(f)


def _write_pointer(run_dir: str, latest: Dict[str, Any]) -> None:
  """Names the latest checkpoint: the save's one atomic step."""
  path = os.path.join(run_dir, POINTER_FILE)
  with open(path + '.tmp', 'w') as f:
    json.dump(latest, f)
    f.flush()
    os.fsync(f.fileno())
  os.replace(path + '.tmp', path)
  _fsync(run_dir)


def _fsync(path: str) -> None:
  """Flushes a file's data, or a directory's entries, to disk."""
  descriptor = os.open(path, os.O_RDONLY)
  try:
    os.fsync(descriptor)
  finally:
    os.close(descriptor)


def _remove_checkpoints(run_dir: str, keep) -> None:
  """Removes the checkpoint directories but `keep`, and unfinished saves."""
  for path in glob.glob(os.path.join(glob.escape(run_dir), 'checkpoint[-.]*')):
    if os.path.basename(path) not in (keep, POINTER_FILE):
      if os.path.isdir(path):
        shutil.rmtree(path, ignore_errors=True)
      else:
        os.remove(path)


def _unreadable(path: str, error: Exception, pointer: str
               ) -> errors.DatasetError:
  return errors.DatasetError(
      f'Run checkpoint {path} cannot be restored ({type(error).__name__}: '
      f'{error}); delete {pointer} to play this run again from its first '
      'episode.')
