"""The in-memory dataset: validated transitions and their episodes.

`load_dataset(path, task)` reads RL Unplugged shards in file order (never
shuffled, so episodes stay together), checks everything a learner or a
statistic relies on, and returns an `OfflineDataset` of numpy arrays.

A pixel task's camera frames (uint8 bytes features) are decoded straight into
one uint8 array per image key, each step's frame once (allocated once at
its final size, page-aligned so TensorFlow shares it without a copy),
and transitions see them through `offline.frames.IndexedFrames`: a dataset of
F frames holds F * H * W * C bytes of frames plus 8 bytes per transition per
index, never float32 frames and never a second copy for next observations.
"""

import ctypes
import dataclasses
import mmap
import os
from typing import Any, Dict, List, Optional

from acme import types
import numpy as np
import tree

from offline import dataset_metadata
from offline import errors
from offline import frames as frames_lib
from offline import rlds
from offline import rlu_format
from offline import observations
from offline import specs


@dataclasses.dataclass(frozen=True)
class EpisodeView:
  """Which transitions form which episode, and what V(s0) and Soft OPC need.

  Attributes:
    initial_observations: [E, obs] the flat first observation of each episode
      (a pixel task: the network-observation dict, images `IndexedFrames`).
    returns: [E] undiscounted sum of each episode's rewards.
    lengths: [E] number of transitions in each episode.
    transition_episode: [N] index of the episode of each transition.
  """
  initial_observations: Any
  returns: np.ndarray
  lengths: np.ndarray
  transition_episode: np.ndarray

  @property
  def num_episodes(self) -> int:
    return int(self.returns.shape[0])


@dataclasses.dataclass(frozen=True)
class OfflineDataset:
  """A whole dataset in memory: flat float32 transitions and their episodes."""
  task: str
  path: str
  transitions: types.Transition
  episodes: EpisodeView

  @property
  def num_transitions(self) -> int:
    return int(self.transitions.reward.shape[0])

  def discounted_returns(self, discount: float) -> np.ndarray:
    """[E] each episode's sum of discount^t r_t from its initial state,
    t counting its transitions (the return ground truth measures), stopped
    at a terminal transition (data discount 0)."""
    episode = self.episodes.transition_episode
    starts = np.concatenate([[0], np.cumsum(self.episodes.lengths)[:-1]])
    t = np.arange(self.num_transitions) - starts[episode]
    alive = np.ones(self.num_transitions)
    terminal = np.flatnonzero(self.transitions.discount == 0.)
    for i in terminal:  # transitions after a terminal one in its episode
      alive[i + 1:starts[episode[i]] + self.episodes.lengths[episode[i]]] = 0.
    weights = np.power(float(discount), t) * alive
    return np.bincount(episode, weights=weights * self.transitions.reward,
                       minlength=self.episodes.num_episodes)

  def metadata(self) -> Dict[str, Any]:
    """The metadata file beside the shards ({} when there is none)."""
    return dataset_metadata.read(self.path)

  def summary(self) -> Dict[str, Any]:
    """The `ohs-dataset-info` JSON object."""
    spec = specs.task_spec(self.task)
    returns = self.episodes.returns.astype(np.float64)
    reward = self.transitions.reward
    return {
        'task': self.task,
        'path': self.path,
        'episodes': self.episodes.num_episodes,
        'transitions': self.num_transitions,
        'initial_states': int(len(tree.flatten(
            self.episodes.initial_observations)[0])),
        'mean_episode_return': float(returns.mean()),
        'median_episode_return': float(np.median(returns)),
        'min_episode_return': float(returns.min()),
        'max_episode_return': float(returns.max()),
        'mean_episode_length': float(self.episodes.lengths.mean()),
        'observation_keys': {k: list(v) for k, v in
                             sorted(spec.observation_shapes.items())},
        'observation_size': (None if spec.has_images else
                             int(self.transitions.observation.shape[1])),
        'state_size': spec.state_size,
        'image_keys': {k: {'shape': list(spec.observation_shapes[k]),
                           'dtype': 'uint8'} for k in spec.image_keys},
        **self._frame_summary(),
        'action_shape': list(self.transitions.action.shape[1:]),
        'reward_min': float(reward.min()),
        'reward_max': float(reward.max()),
        'terminal_transitions': int(np.sum(self.transitions.discount == 0.)),
        'metadata': self.metadata(),
    }


  def _frame_summary(self) -> Dict[str, Any]:
    """Frames stored and their bytes (pixel tasks only)."""
    obs = self.transitions.observation
    if not isinstance(obs, dict):
      return {}
    images = [v for v in obs.values() if frames_lib.is_indexed(v)]
    return {'frames': int(images[0].frames.shape[0]),
            'frame_bytes': int(sum(v.frames.nbytes for v in images))}


def load_dataset(path: str, task: str) -> OfflineDataset:
  """Reads and validates a dataset directory of RL Unplugged shards.

  Args:
    path: the directory of `train-XXXXX-of-YYYYY` shards (or an RL Unplugged
      root holding `dm_control_suite/<task>/`), or an RLDS dataset: the
      version folder TensorFlow Datasets writes (`offline.rlds`).
    task: RL Unplugged task name; its spec fixes the keys and shapes.

  Returns:
    The dataset, with every transition in file order.

  Raises:
    offline.errors.DatasetError: missing directory or shards, a corrupt
      shard, keys or shapes unlike the task's, NaN or inf, actions outside
      [-1, 1], no transitions, or episodes that are not contiguous.
    offline.specs.UnknownTaskError: an unknown task name.
  """
  spec = specs.task_spec(task)
  if rlds.is_rlds_directory(path):
    return _build(path, task, rlds.read_windows(path, spec))
  shards = rlu_format.find_shards(path, task)
  if spec.has_images:
    return _load_pixels(path, spec, shards)
  windows = [_read_windows(shard, spec) for shard in shards]
  windows = [w for w in windows if w['length'].size]
  if not windows:
    raise errors.DatasetError(
        f'Dataset {path!r} has no transitions; its shards are empty.')
  merged = {k: np.concatenate([w[k] for w in windows]) for k in windows[0]
            if k not in ('observation', 'next_observation')}
  merged['observation'] = {
      k: np.concatenate([w['observation'][k] for w in windows])
      for k in spec.observation_shapes}
  merged['next_observation'] = {
      k: np.concatenate([w['next_observation'][k] for w in windows])
      for k in spec.observation_shapes}
  return _build(path, task, merged)


def _corrupt(shard: str, e: Exception) -> errors.DatasetError:
  return errors.DatasetError(
      f'Shard {shard!r} is truncated or corrupt ({type(e).__name__}); '
      'replace or regenerate that file.')


def _read_windows(shard: str, spec: specs.TaskSpec,
                  on_bytes=None, batch_size: int = 8192) -> Dict[str, Any]:
  """Decodes one shard into per-window arrays; raises naming the shard.

  The float keys (for a pixel task its state keys) come back as arrays; each
  batch of a pixel task's image bytes goes to `on_bytes` (see
  `rlu_format.read_shard`) in the same pass.
  """
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  prefix = rlu_format.OBSERVATION_PREFIX
  try:
    kinds = rlu_format.first_example_kinds(shard)
    if not kinds:
      return {'length': np.zeros((0,))}
    keys = sorted(kinds)
    _check_keys(keys, spec, shard)
    for key in spec.image_keys:
      if kinds[prefix + key] != 'bytes_list':
        raise errors.DatasetError(
            f'Shard {shard!r} stores {prefix + key!r} as {kinds[prefix + key]}'
            f' but task {spec.name!r} expects uint8 camera frames stored as '
            'bytes (one string per step, as RL Unplugged stores them); '
            'regenerate the data with ohs-make-dataset or check --task.')
    obs_keys = [prefix + k for k in spec.observation_shapes
                if k not in spec.image_keys]
    step_keys = [k for k in rlu_format.STEP_KEYS if k in keys]
    raw = rlu_format.read_shard(
        shard, obs_keys + step_keys, batch_size=batch_size,
        bytes_keys=[prefix + k for k in spec.image_keys], on_bytes=on_bytes)
  except (tf.errors.OpError, ValueError) as e:
    if isinstance(e, errors.DatasetError):
      raise
    raise _corrupt(shard, e) from e

  length = raw['step_type'][1]
  if np.any((length < 1) | (length > 2)):
    raise errors.DatasetError(
        f'Shard {shard!r} holds windows of {sorted(set(length.tolist()))} '
        'steps; RL Unplugged windows hold 1 or 2 steps.')
  shapes = {rlu_format.OBSERVATION_PREFIX + k: v
            for k, v in spec.observation_shapes.items()}
  shapes.update(action=(spec.action_size,), reward=(), discount=(),
                episodic_reward=(), step_type=())
  out = {'length': length, 'observation': {}, 'next_observation': {}}
  for key, (values, sizes) in raw.items():
    size = int(np.prod(shapes[key]))
    bad = np.flatnonzero(sizes != length * size)
    if bad.size:
      got = sizes[bad[0]] // max(length[bad[0]], 1)
      raise errors.DatasetError(
          f'Shard {shard!r} has {key!r} of {got} values per step where task '
          f'{spec.name!r} has shape {shapes[key]}; check --task or the data.')
    if not np.all(np.isfinite(values)):
      raise errors.DatasetError(
          f'Shard {shard!r} has NaN or inf in {key!r}; clean or regenerate '
          'that shard.')
    starts = np.cumsum(sizes) - sizes
    first = values[starts[:, None] + np.arange(size)]
    pairs = length == 2
    second = np.zeros_like(first)
    second[pairs] = values[starts[pairs, None] + size + np.arange(size)]
    if key.startswith(rlu_format.OBSERVATION_PREFIX):
      obs_key = key[len(rlu_format.OBSERVATION_PREFIX):]
      out['observation'][obs_key] = first
      out['next_observation'][obs_key] = second
    elif key == 'step_type':
      out['step_type'] = first[:, 0]
      out['next_step_type'] = np.where(pairs, second[:, 0], -1.)
    else:
      out[key] = first if key == 'action' else first[:, 0]
  actions = out['action'][length == 2]
  if actions.size and (actions.min() < -1. or actions.max() > 1.):
    raise errors.DatasetError(
        f'Shard {shard!r} has actions in [{actions.min():.3g}, '
        f'{actions.max():.3g}] outside [-1, 1]; rescale them to the '
        'canonical action range.')
  return out


def _check_keys(keys: List[str], spec: specs.TaskSpec, shard: str) -> None:
  prefix = rlu_format.OBSERVATION_PREFIX
  got = {k[len(prefix):] for k in keys if k.startswith(prefix)}
  want = set(spec.observation_shapes)
  if got != want:
    missing, extra = sorted(want - got), sorted(got - want)
    raise errors.DatasetError(
        f'Shard {shard!r} has observation keys {sorted(got)} but task '
        f'{spec.name!r} has {sorted(want)} (missing {missing}, unexpected '
        f'{extra}); check --task.')
  for key in ('action', 'reward', 'discount', 'step_type'):
    if key not in keys:
      raise errors.DatasetError(
          f'Shard {shard!r} has no {key!r} feature; it is not an RL '
          'Unplugged DM Control shard.')


class _FrameReader:
  """Decodes a pixel task's frame bytes into one uint8 array per key.

  Row w of `frames[key]` is the first step's frame of window w (global, over
  all shards in order). The arrays are allocated once at their final size
  (the caller counts the windows), in anonymous memory maps: page-aligned,
  so TensorFlow takes them without a copy (`tf.convert_to_tensor` aliases
  aligned numpy memory), outside the malloc heap, and untouched rows cost
  nothing. A 2-step window's second frame is checked against the next
  window's first; where the next window starts another episode (the shard
  has no final 1-step window) it is kept in `extra` as that transition's
  next frame.
  """

  def __init__(self, spec: specs.TaskSpec, capacity: int):
    self.spec = spec
    self.frames = {k: aligned_empty((max(int(capacity), 1),) + tuple(
        spec.observation_shapes[k])) for k in spec.image_keys}
    # key -> {global window index: its second frame}, resolved in finish().
    self.pending = {k: {} for k in spec.image_keys}
    self.extra = {k: {} for k in spec.image_keys}
    self.shard = ''
    self.offset = 0

  def _reserve(self, key: str, rows: int) -> np.ndarray:
    """Room for `rows` frames (a copy only if the count was wrong)."""
    frames = self.frames[key]
    if frames.shape[0] < rows:
      bigger = aligned_empty((max(rows, frames.shape[0] * 3 // 2),) +
                             frames.shape[1:])
      bigger[:frames.shape[0]] = frames
      self.frames[key] = frames = bigger
    return frames

  def __call__(self, feature: str, strings, lengths: np.ndarray,
               start: int) -> None:
    import tensorflow as tf  # pylint: disable=g-import-not-at-top
    key = feature[len(rlu_format.OBSERVATION_PREFIX):]
    shape = tuple(self.spec.observation_shapes[key])
    size = int(np.prod(shape))
    if np.any((lengths < 1) | (lengths > 2)):
      return  # _read_windows names the bad window lengths.
    nbytes = tf.strings.length(strings).numpy()
    bad = np.flatnonzero(nbytes != size)
    if bad.size:
      got = int(nbytes[bad[0]])
      raise errors.DatasetError(
          f'Shard {self.shard!r} has a frame of {got} bytes{_guess(got)} in '
          f'{feature!r} where task {self.spec.name!r} expects uint8 '
          f'{"x".join(map(str, shape))} frames ({size} bytes); check --task '
          'or regenerate that shard at the task\'s image size.')
    flat = tf.io.decode_raw(strings, tf.uint8).numpy().reshape((-1,) + shape)
    firsts = np.cumsum(lengths) - lengths
    begin = self.offset + start
    end = begin + lengths.shape[0]
    out = self._reserve(key, end)
    np.take(flat, firsts, axis=0, out=out[begin:end])
    pairs = np.flatnonzero(lengths == 2)
    inside = pairs[pairs + 1 < lengths.shape[0]]
    words = _words(flat)
    same = np.all(words[firsts[inside] + 1] == words[firsts[inside + 1]],
                  axis=1)
    for i in inside[~same]:
      self.pending[key][begin + int(i)] = flat[firsts[i] + 1].copy()
    if pairs.size and pairs[-1] + 1 == lengths.shape[0]:
      last = int(pairs[-1])
      self.pending[key][begin + last] = flat[firsts[last] + 1].copy()

  def finish(self, path: str, step_type: np.ndarray) -> None:
    """Trims the frames, resolves the pending second frames.

    Args:
      path: the dataset, for messages.
      step_type: the step type of every window's first step (global).
    """
    for key, frames in self.frames.items():
      self.frames[key] = frames[:step_type.shape[0]]  # A view: no copy.
    for key, pending in self.pending.items():
      frames = self.frames[key]
      for w, frame in sorted(pending.items()):
        if w + 1 < frames.shape[0] and np.array_equal(frames[w + 1], frame):
          continue
        if w + 1 < frames.shape[0] and step_type[w + 1] != rlu_format.FIRST:
          raise errors.DatasetError(
              f'Dataset {path!r}: the frame after window {w} of '
              f'{key!r} does not continue it; keep each episode\'s windows '
              'in order in the shards (as RL Unplugged writes them).')
        self.extra[key][w] = frame
      pending.clear()


def aligned_empty(shape) -> np.ndarray:
  """An uninitialised uint8 array in its own anonymous memory map.

  Page-aligned (TensorFlow then shares it instead of copying), returned to
  the system when the array goes, and only the rows written cost memory.
  """
  shape = tuple(int(d) for d in shape)
  size = int(np.prod(shape))
  if size == 0:
    return np.zeros(shape, np.uint8)
  return np.frombuffer(mmap.mmap(-1, size), np.uint8).reshape(shape)


def _release_free_heap() -> None:
  """Gives the heap the parsing freed back to the system (glibc only)."""
  try:
    ctypes.CDLL(None).malloc_trim(0)
  except (OSError, AttributeError):
    pass


def _words(frames: np.ndarray) -> np.ndarray:
  """[n, ...] uint8 frames as [n, words] rows, 8 bytes a word when they fit
  (comparing frames 8 bytes at a time)."""
  rows = frames.reshape(frames.shape[0], -1)
  if rows.shape[1] % 8 == 0 and rows.flags.c_contiguous:
    return rows.view(np.uint64)
  return rows


def _guess(nbytes: int) -> str:
  """' (32x32x3?)' when the size looks like a square RGB frame."""
  side = int(round((nbytes / 3) ** 0.5))
  return f' ({side}x{side}x3?)' if side * side * 3 == nbytes else ''


def _load_pixels(path: str, spec: specs.TaskSpec,
                 shards: List[str]) -> OfflineDataset:
  """`load_dataset` for a task with camera images (see the module doc)."""
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  # The frames' count: a generated dataset's metadata says it; otherwise
  # one pass over the shards counts the windows (decompression only).
  meta = dataset_metadata.read(rlu_format.dataset_directory(shards[0]))
  count = (int(meta.get('transitions', 0)) + int(meta.get('episodes', 0))
           if meta.get('task') == spec.name else 0)
  if not count:
    for shard in shards:
      try:
        count += rlu_format.count_records(shard)
      except tf.errors.OpError as e:
        raise _corrupt(shard, e) from e
  reader = _FrameReader(spec, count)
  windows = []
  for shard in shards:
    reader.shard = shard
    # Small batches: a batch's frames are decoded (twice over, the windows
    # overlap) before being copied into place.
    w = _read_windows(shard, spec, on_bytes=reader, batch_size=256)
    reader.offset += w['length'].size
    if w['length'].size:
      windows.append(w)
  if not windows:
    raise errors.DatasetError(
        f'Dataset {path!r} has no transitions; its shards are empty.')
  merged = {k: np.concatenate([w[k] for w in windows]) for k in windows[0]
            if k not in ('observation', 'next_observation')}
  for field in ('observation', 'next_observation'):
    merged[field] = {k: np.concatenate([w[field][k] for w in windows])
                     for k in spec.state_keys}
  reader.finish(path, merged['step_type'])
  dataset = _build(path, spec.name, merged, reader)
  del merged, windows
  _release_free_heap()
  return dataset


def _take(value: Any, index: np.ndarray) -> Any:
  """Rows `index` of an array, or an IndexedFrames sharing its frames."""
  if frames_lib.is_indexed(value):
    return value.take(index)
  return value[index]


def _image_observations(reader: _FrameReader, pairs: np.ndarray):
  """(observation, next_observation) IndexedFrames per image key."""
  window = np.flatnonzero(pairs)
  observation, next_observation = {}, {}
  for key, frames in reader.frames.items():
    next_index = window + 1
    extra = reader.extra[key]
    if extra:
      # Only shards without final 1-step windows: those episodes' last frames
      # are appended (one copy of the frames, once).
      where = {w: i for i, w in enumerate(window)}
      rows = [where[w] for w in sorted(extra)]
      next_index[rows] = frames.shape[0] + np.arange(len(rows))
      grown = aligned_empty((frames.shape[0] + len(rows),) + frames.shape[1:])
      grown[:frames.shape[0]] = frames
      grown[frames.shape[0]:] = np.stack([extra[w] for w in sorted(extra)])
      frames = grown
    observation[key] = frames_lib.IndexedFrames(frames, window)
    next_observation[key] = frames_lib.IndexedFrames(frames, next_index)
  return observation, next_observation


def _build(path: str, task: str, w: Dict[str, Any],
           reader: Optional[_FrameReader] = None) -> OfflineDataset:
  """Turns merged windows (file order) into transitions and episodes."""
  spec = specs.task_spec(task)
  pairs = w['length'] == 2
  step_type = w['step_type'][pairs]
  if step_type.size == 0:
    raise errors.DatasetError(
        f'Dataset {path!r} has no transitions; its episodes have one step.')
  if step_type[0] != rlu_format.FIRST:
    raise errors.DatasetError(
        f'Dataset {path!r} starts in the middle of an episode; its first '
        'shard must begin with an episode\'s first step.')

  def flat(obs):
    return observations.flatten_observation(
        {k: v[pairs] for k, v in obs.items()}, batch_dims=1)

  num = int(np.sum(pairs))
  if reader is None or spec.state_keys:
    observation = flat(w['observation'])
    next_observation = flat(w['next_observation'])
  else:
    observation = next_observation = np.zeros((num, 0), np.float32)
  starts = step_type == rlu_format.FIRST
  transition_episode = np.cumsum(starts) - 1
  # Within an episode each transition must continue the one before it.
  same_episode = ~starts[1:]
  broken = same_episode & np.any(
      observation[1:] != next_observation[:-1], axis=1)
  if np.any(broken):
    raise errors.DatasetError(
        f'Dataset {path!r}: transition {int(np.flatnonzero(broken)[0]) + 1} '
        'does not continue the one before it; keep each episode\'s windows '
        'in order in the shards (as RL Unplugged writes them).')
  reward = w['reward'][pairs].astype(np.float32)
  num_episodes = int(transition_episode[-1]) + 1
  returns = np.bincount(transition_episode, weights=reward,
                        minlength=num_episodes).astype(np.float32)
  lengths = np.bincount(transition_episode, minlength=num_episodes)
  if reader is not None:
    images, next_images = _image_observations(reader, pairs)
    state = {observations.STATE_KEY: observation} if spec.state_keys else {}
    next_state = ({observations.STATE_KEY: next_observation} if spec.state_keys
                  else {})
    observation = {**images, **state}
    next_observation = {**next_images, **next_state}
  transitions = types.Transition(
      observation=observation,
      action=w['action'][pairs].astype(np.float32),
      reward=reward,
      discount=w['discount'][pairs].astype(np.float32),
      next_observation=next_observation,
      extras=())
  episodes = EpisodeView(
      initial_observations=tree.map_structure(
          lambda x: _take(x, np.flatnonzero(starts)), observation),
      returns=returns,
      lengths=lengths.astype(np.int64),
      transition_episode=transition_episode.astype(np.int64))
  return OfflineDataset(task=task, path=os.path.abspath(path),
                        transitions=transitions, episodes=episodes)
