"""RL Unplugged DM Control Suite shards: GZIP TFRecords of 2-step tf.Examples.

The layout follows `rl_unplugged/dm_control_suite.py`: every Example holds a
window of one or two consecutive steps of an episode, each key a float list of
`length * prod(shape)` values (`observation/<name>`, `action`, `reward`,
`discount`, `episodic_reward`, `step_type`), except camera images: a uint8
image key (DM Locomotion's `observation/walker/egocentric_camera`) is a bytes
list of `length` strings, one per step, each the frame's raw uint8 [H, W, C]
bytes (read back with `tf.io.decode_raw(..., tf.uint8)` and a reshape). The reward and discount stored on a
step are the result of that step's action, so a window (t, t+1) is the
transition (o_t, a_t, r_t, d_t, o_{t+1}). An episode of T transitions is written
as T + 1 windows: T of length 2 and a last one of length 1.

This module only encodes and decodes; `offline.dataset` validates and builds
the in-memory view.
"""

import dataclasses
import os
import re
import shutil
import sys
from typing import (Any, Callable, Dict, Iterable, Iterator, List, Mapping,
                    Optional, Sequence)

import numpy as np

from offline import errors

SHARD_RE = re.compile(r'^train-(\d{5})-of-(\d{5})$')
OBSERVATION_PREFIX = 'observation/'
STEP_KEYS = ('action', 'reward', 'discount', 'episodic_reward', 'step_type')

# dm_env.StepType values, as stored in `step_type`.
FIRST, MID, LAST = 0, 1, 2


@dataclasses.dataclass
class Episode:
  """One episode as numpy arrays, T transitions and T + 1 observations.

  Attributes:
    observations: key (without prefix) -> [T + 1, *shape] float32, or uint8
      for camera images (written as bytes, one string per step).
    actions: [T, A] float32, the action taken at each of the first T steps.
    rewards: [T] float32, the reward that followed each action.
    discounts: [T] float32, 0.0 after a true terminal, else 1.0.
  """
  observations: Dict[str, np.ndarray]
  actions: np.ndarray
  rewards: np.ndarray
  discounts: np.ndarray

  @property
  def num_transitions(self) -> int:
    return int(self.actions.shape[0])

  @property
  def episode_return(self) -> float:
    return float(np.sum(self.rewards, dtype=np.float64))


def shard_name(index: int, num_shards: int) -> str:
  return f'train-{index:05d}-of-{num_shards:05d}'


def find_shards(directory: str, task: Optional[str] = None) -> List[str]:
  """The dataset's shard files in order, or raises naming the directory.

  Accepts the shard directory itself or an RL Unplugged root holding
  `dm_control_suite/<task>/` (a pixel task: its `shard_directory`, for
  example `dm_locomotion/humanoid_corridor/seq2/`).

  Args:
    directory: a directory of `train-XXXXX-of-YYYYY` files, or their root.
    task: the task name, used to look under `dm_control_suite/<task>`.

  Returns:
    Paths of the shards, sorted by shard index.
  """
  if not os.path.isdir(directory):
    what = 'is not a directory' if os.path.exists(directory) else (
        'does not exist')
    raise errors.DatasetError(
        f'Dataset directory {directory!r} {what}; pass the directory '
        'that holds the train-XXXXX-of-YYYYY shards (or make one with '
        'ohs-make-dataset).')
  candidates = [directory]
  if task:
    from offline import specs  # pylint: disable=g-import-not-at-top
    spec = specs.TASKS.get(task)
    candidates.append(os.path.join(
        directory, spec.shard_directory if spec else
        os.path.join('dm_control_suite', task)))
  for candidate in candidates:
    if not os.path.isdir(candidate):
      continue
    names = sorted(n for n in os.listdir(candidate) if SHARD_RE.match(n))
    if names:
      return [os.path.join(candidate, n) for n in names]
  raise errors.DatasetError(
      f'No shards named train-XXXXX-of-YYYYY in {directory!r}; pass the '
      'directory that holds the RL Unplugged shard files.')


def dataset_directory(shard: str) -> str:
  """The directory of a shard (where metadata.json sits)."""
  return os.path.dirname(os.path.abspath(shard))


def episode_windows(episode: Episode,
                    episodic_reward: Optional[float] = None
                   ) -> Iterator[Dict[str, np.ndarray]]:
  """Yields the T + 1 windows of an episode: key -> [length, *shape]."""
  num = episode.num_transitions
  action_size = episode.actions.shape[-1]
  total = episode.episode_return if episodic_reward is None else episodic_reward
  # Per-step arrays of length T + 1; the last step has no action of its own.
  actions = np.concatenate(
      [episode.actions, np.zeros((1, action_size), np.float32)])
  rewards = np.append(episode.rewards, 0.0).astype(np.float32)
  discounts = np.append(episode.discounts, 1.0).astype(np.float32)
  step_types = np.full((num + 1,), MID, np.float32)
  step_types[0], step_types[-1] = FIRST, LAST
  episodic = np.full((num + 1,), total, np.float32)
  for t in range(num + 1):
    end = min(t + 2, num + 1)
    window = {OBSERVATION_PREFIX + k: v[t:end]
              for k, v in episode.observations.items()}
    window['action'] = actions[t:end]
    window['reward'] = rewards[t:end]
    window['discount'] = discounts[t:end]
    window['episodic_reward'] = episodic[t:end]
    window['step_type'] = step_types[t:end]
    yield window


def serialize_window(window: Mapping[str, np.ndarray]) -> bytes:
  """One window as a serialised tf.Example, the same bytes in every process.

  uint8 arrays (camera images) become a bytes list with one string per step
  (RL Unplugged's uint8 features); everything else a float list.
  """
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  feature = {}
  for k, v in window.items():
    v = np.asarray(v)
    if v.dtype == np.uint8:
      feature[k] = tf.train.Feature(bytes_list=tf.train.BytesList(
          value=[np.ascontiguousarray(step).tobytes() for step in v]))
    else:
      feature[k] = tf.train.Feature(float_list=tf.train.FloatList(
          value=np.asarray(v, np.float32).ravel()))
  # deterministic=True: a protobuf map's serialised order otherwise changes
  # from process to process, and with it the shards' bytes.
  return tf.train.Example(features=tf.train.Features(
      feature=feature)).SerializeToString(deterministic=True)


def write_shards(directory: str,
                 episodes: Sequence[Episode],
                 num_shards: int = 1,
                 overwrite: bool = False,
                 progress: bool = False) -> List[str]:
  """Writes episodes as RL Unplugged shards, atomically.

  The shards go to a temporary sibling directory that is renamed to
  `directory` once every shard is closed, so a crash never leaves a directory
  that looks complete. Each episode stays whole inside one shard, in order.

  Args:
    directory: destination; must not exist unless `overwrite`.
    episodes: the episodes, in the order to store them.
    num_shards: number of shard files (at most the number of episodes).
    overwrite: replace an existing directory.
    progress: show a tqdm bar over the episodes written (2M transitions take
      minutes).

  Returns:
    The shard paths.
  """
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  import tqdm  # pylint: disable=g-import-not-at-top
  if not episodes:
    raise errors.DatasetError(f'No episodes to write to {directory!r}.')
  if os.path.exists(directory) and not overwrite:
    raise errors.DatasetError(
        f'{directory!r} already exists; remove it or pass another output.')
  num_shards = max(1, min(num_shards, len(episodes)))
  tmp = _temporary_sibling(directory)
  os.makedirs(tmp)
  bounds = np.linspace(0, len(episodes), num_shards + 1).round().astype(int)
  names = []
  with tqdm.tqdm(total=len(episodes), unit='episode', disable=not progress,
                 desc='writing', file=sys.stderr,
                 dynamic_ncols=True) as bar:
    for i in range(num_shards):
      name = shard_name(i, num_shards)
      names.append(name)
      with tf.io.TFRecordWriter(os.path.join(tmp, name), 'GZIP') as writer:
        for episode in episodes[bounds[i]:bounds[i + 1]]:
          for window in episode_windows(episode):
            writer.write(serialize_window(window))
          bar.update(1)
  publish(tmp, directory, overwrite)
  return [os.path.join(directory, n) for n in names]


def _temporary_sibling(directory: str) -> str:
  directory = os.path.abspath(directory)
  parent, base = os.path.split(directory)
  os.makedirs(parent, exist_ok=True)
  return os.path.join(parent, f'.{base}.tmp-{os.getpid()}')


def publish(tmp: str, directory: str, overwrite: bool = False) -> None:
  """Renames a finished temporary directory to its final name."""
  if os.path.exists(directory):
    if not overwrite:
      shutil.rmtree(tmp)
      raise errors.DatasetError(
          f'{directory!r} already exists; remove it or pass another output.')
    old = _temporary_sibling(directory) + '.old'
    os.rename(directory, old)
    os.rename(tmp, directory)
    shutil.rmtree(old)
  else:
    os.rename(tmp, directory)


def first_example_keys(shard: str) -> List[str]:
  """The feature keys of a shard's first Example (empty for an empty shard)."""
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  for record in tf.data.TFRecordDataset(shard, compression_type='GZIP').take(1):
    example = tf.train.Example.FromString(record.numpy())
    return sorted(example.features.feature.keys())
  return []


def first_example_kinds(shard: str) -> Dict[str, str]:
  """Feature key -> 'float_list', 'bytes_list' or 'int64_list' of the first
  Example ({} for an empty shard)."""
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  for record in tf.data.TFRecordDataset(shard, compression_type='GZIP').take(1):
    example = tf.train.Example.FromString(record.numpy())
    return {k: f.WhichOneof('kind')
            for k, f in example.features.feature.items()}
  return {}


def count_records(shard: str) -> int:
  """The number of Examples (windows) in a shard, without parsing them."""
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  ds = tf.data.TFRecordDataset(shard, compression_type='GZIP',
                               buffer_size=1 << 22)
  return int(ds.reduce(np.int64(0), lambda count, _: count + 1))


def read_shard(shard: str, keys: Iterable[str],
               batch_size: int = 8192,
               bytes_keys: Sequence[str] = (),
               on_bytes: Optional[Callable[[str, Any, np.ndarray, int],
                                           None]] = None
              ) -> Dict[str, np.ndarray]:
  """Reads every Example of a shard, in file order.

  Args:
    shard: path of a GZIP TFRecord shard.
    keys: float feature keys to read (with the 'observation/' prefix).
    batch_size: Examples parsed per call.
    bytes_keys: bytes features (uint8 camera images) parsed in the same pass
      but not kept: each batch goes to `on_bytes`.
    on_bytes: called per batch and bytes key with (key, the tf.string tensor
      of the batch's strings, [batch] strings per window, index of the
      batch's first window in the shard).

  Returns:
    key -> (flat float32 values of all windows concatenated, [num_windows]
    number of values of each window) for the float keys. Decoded with
    tf.io.RaggedFeature so a window's true size is checked rather than padded.
  """
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  keys = list(keys)
  bytes_keys = list(bytes_keys)
  features = {k: tf.io.RaggedFeature(tf.float32) for k in keys}
  features.update({k: tf.io.RaggedFeature(tf.string) for k in bytes_keys})
  values = {k: [] for k in keys}
  sizes = {k: [] for k in keys}
  ds = tf.data.TFRecordDataset(shard, compression_type='GZIP')
  ds = ds.batch(batch_size).map(lambda x: tf.io.parse_example(x, features))
  start = 0
  for batch in ds:
    for k in keys:
      values[k].append(batch[k].flat_values.numpy())
      sizes[k].append(batch[k].row_lengths().numpy())
    rows = 0
    for k in bytes_keys:
      lengths = batch[k].row_lengths().numpy()
      rows = lengths.shape[0]
      on_bytes(k, batch[k].flat_values, lengths, start)
    start += rows
  out = {}
  for k in keys:
    if values[k]:
      out[k] = (np.concatenate(values[k]), np.concatenate(sizes[k]))
    else:
      out[k] = (np.zeros((0,), np.float32), np.zeros((0,), np.int64))
  return out
