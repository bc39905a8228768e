"""Serving a fixed dataset from Reverb: tables, a loader node, batch iterators.

A dataset program has one `lp.ReverbNode(make_tables_fn(...))` and one
`DatasetLoader` CourierNode that fills it. Two tables hold the data:

- `TABLE`: one item per transition (Uniform sampler, MinSize(1), max_size the
  dataset; never SampleToInsertRatio, which stalls once inserts stop). Learners
  stream batches from it (`make_iterator(..., mode='stream')`). Filled only
  when some reader streams: a sweep whose learners all sample locally skips
  it (`DatasetLoader(transitions=False)`), since 2M per-transition inserts
  take minutes.
- `WHOLE_TABLE`: a single item holding the whole dataset, so a learner can
  fetch it once and sample locally (`mode='local'`, the default when the data
  fits in memory). Streaming every sample from another process delivers
  batches far more slowly than a small learner consumes them, so it would
  starve the learner; fetching once and sampling locally is as fast as the
  in-process path (figures: BENCHMARKS.md, benchmarks/data_throughput.py).

Pixel tasks (observations a dict of 'state' and uint8 images) use the same
tables and calls: TABLE's items are Transitions of that nest, written step by
step so that an item's observation and next observation are two consecutive
steps of one stream (Reverb shares the chunks: no frame is sent or held
twice); WHOLE_TABLE's item is the compact dataset (`compact_signature`: each
frame once, plus the rows each transition reads), which `fetch_whole` turns
back into IndexedFrames. Every function keeps its signature; `make_tables`
takes an observation size (state tasks, as before) or a task spec.

Note for local runs: a Reverb 0.7 server listens on all interfaces without
authentication, and its Python API takes no bind address.
"""

import functools
import time
from typing import Any, Dict, Iterator, List, Optional

from acme import types
import numpy as np
import reverb
import tensorflow as tf
import tree

from offline import dataset as dataset_lib
from offline import errors
from offline import frames as frames_lib
from offline import observations
from offline import specs
from offline import tf_dataset

TABLE = 'offline_transitions'
WHOLE_TABLE = 'offline_dataset'
MODES = ('local', 'stream')


def _observation_signature(observation, leading) -> Any:
  """TensorSpecs of observations: an int (flat float32) or a task spec."""
  observation = observations.flat_observation_spec(observation)
  if isinstance(observation, str):
    observation = specs.task_spec(observation)
  if isinstance(observation, specs.TaskSpec):
    observation = observation.observation_spec()
  return tree.map_structure(
      lambda a: tf.TensorSpec(leading + tuple(a.shape), tf.as_dtype(a.dtype)),
      observation)


def transition_signature(observation_size, action_size: int,
                         leading=()) -> types.Transition:
  """The TensorSpecs of a Transition.

  Args:
    observation_size: the flat observation size (a state task), or a
      `specs.TaskSpec`, task name or `observation_spec()` nest (any task:
      a pixel task's dict of 'state' and uint8 images).
    action_size: A.
    leading: leading dimensions of every field.
  """
  leading = tuple(leading)
  observation = _observation_signature(observation_size, leading)
  return types.Transition(
      observation=observation,
      action=tf.TensorSpec(leading + (action_size,), tf.float32),
      reward=tf.TensorSpec(leading, tf.float32),
      discount=tf.TensorSpec(leading, tf.float32),
      next_observation=observation,
      extras=())


def compact_signature(spec: specs.TaskSpec, num_transitions: int,
                      num_frames: Optional[int] = None) -> Dict[str, Any]:
  """A pixel dataset in one item: each frame once, rows per transition.

  `frames[key]` [F, H, W, C] uint8, `index[key]` / `next_index[key]` [N]
  int64 (the rows of a transition's observation and next observation),
  `state` / `next_state` [N, state_size] float32 (when the task has state
  keys), `action` [N, A], `reward` [N], `discount` [N].
  """
  n = int(num_transitions)
  out = {
      'frames': {k: tf.TensorSpec((num_frames,) + tuple(
          spec.observation_shapes[k]), tf.uint8) for k in spec.image_keys},
      'index': {k: tf.TensorSpec((n,), tf.int64) for k in spec.image_keys},
      'next_index': {k: tf.TensorSpec((n,), tf.int64)
                     for k in spec.image_keys},
      'action': tf.TensorSpec((n, spec.action_size), tf.float32),
      'reward': tf.TensorSpec((n,), tf.float32),
      'discount': tf.TensorSpec((n,), tf.float32),
  }
  if spec.state_keys:
    out['state'] = tf.TensorSpec((n, spec.state_size), tf.float32)
    out['next_state'] = out['state']
  return out


def make_tables(num_transitions: int, observation_size,
                action_size: int,
                num_frames: Optional[int] = None) -> List[reverb.Table]:
  """The two tables of a fixed dataset (see the module docstring).

  Args:
    num_transitions: N, the dataset's transitions.
    observation_size: the flat observation size of a state task, or a pixel task's `specs.TaskSpec` (or name).
    action_size: A.
    num_frames: a pixel dataset's frames per image key (None: any).
  """
  if isinstance(observation_size, str):
    observation_size = specs.task_spec(observation_size)
  pixels = (isinstance(observation_size, specs.TaskSpec) and
            observation_size.has_images)
  transitions = reverb.Table(
      name=TABLE,
      sampler=reverb.selectors.Uniform(),
      remover=reverb.selectors.Fifo(),
      max_size=max(int(num_transitions), 1),
      rate_limiter=reverb.rate_limiters.MinSize(1),
      signature=transition_signature(observation_size, action_size))
  whole = reverb.Table(
      name=WHOLE_TABLE,
      sampler=reverb.selectors.Uniform(),
      remover=reverb.selectors.Fifo(),
      max_size=1,
      rate_limiter=reverb.rate_limiters.MinSize(1),
      signature=(compact_signature(observation_size, num_transitions,
                                   num_frames) if pixels else
                 transition_signature(observation_size, action_size,
                                      (num_transitions,))))
  return [transitions, whole]


def make_tables_fn(dataset: dataset_lib.OfflineDataset):
  """A picklable `priority_tables_fn` for `lp.ReverbNode` sized to `dataset`."""
  spec = specs.task_spec(dataset.task)
  if spec.has_images:
    return functools.partial(make_tables, dataset.num_transitions, spec.name,
                             spec.action_size, _num_frames(dataset))
  return functools.partial(make_tables, dataset.num_transitions,
                           int(dataset.transitions.observation.shape[1]),
                           int(dataset.transitions.action.shape[1]))


def _images(observation) -> Dict[str, frames_lib.IndexedFrames]:
  if not isinstance(observation, dict):
    return {}
  return {k: v for k, v in observation.items() if frames_lib.is_indexed(v)}


def _num_frames(dataset: dataset_lib.OfflineDataset) -> Optional[int]:
  sizes = {v.frames.shape[0]
           for v in _images(dataset.transitions.observation).values()}
  return sizes.pop() if len(sizes) == 1 else None


def compact(dataset: dataset_lib.OfflineDataset) -> Dict[str, Any]:
  """A pixel dataset as `compact_signature`'s numpy arrays (no copy)."""
  t = dataset.transitions
  images = _images(t.observation)
  next_images = _images(t.next_observation)
  out = {
      'frames': {k: v.frames for k, v in images.items()},
      'index': {k: v.index for k, v in images.items()},
      'next_index': {k: v.index for k, v in next_images.items()},
      'action': t.action, 'reward': t.reward, 'discount': t.discount,
  }
  if observations.STATE_KEY in t.observation:
    out['state'] = t.observation[observations.STATE_KEY]
    out['next_state'] = t.next_observation[observations.STATE_KEY]
  return out


def from_compact(data: Dict[str, Any]) -> types.Transition:
  """`compact`'s arrays back as a Transition with IndexedFrames leaves."""
  data = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
  observation, next_observation = {}, {}
  for key, frames in data['frames'].items():
    frames = np.asarray(frames)
    if frames.ctypes.data % 64:
      # Page-aligned, as load_dataset's: TensorFlow then shares the frames
      # instead of holding a second copy (this one replaces Reverb's).
      aligned = dataset_lib.aligned_empty(frames.shape)
      aligned[...] = frames
      frames = aligned
    observation[key] = frames_lib.IndexedFrames(frames, data['index'][key])
    next_observation[key] = frames_lib.IndexedFrames(
        frames, data['next_index'][key])
  if 'state' in data:
    observation[observations.STATE_KEY] = np.asarray(data['state'])
    next_observation[observations.STATE_KEY] = np.asarray(data['next_state'])
  return types.Transition(
      observation=observation, action=np.asarray(data['action']),
      reward=np.asarray(data['reward']),
      discount=np.asarray(data['discount']),
      next_observation=next_observation, extras=())


def fill(client: reverb.Client, dataset: dataset_lib.OfflineDataset,
         whole: Optional[bool] = None, transitions: bool = True) -> int:
  """Inserts every transition as one item of TABLE (and all as WHOLE_TABLE).

  Args:
    client: a client of the server holding `make_tables`' tables.
    dataset: the dataset to serve.
    whole: also insert the whole dataset as the single item of WHOLE_TABLE;
      None to do so when it fits in one item (`fits_one_item`).
    transitions: insert every transition into TABLE (what 'stream' mode
      samples). Local-mode readers need only the whole item: one insert
      instead of one per transition (200k transitions: about 1 s against 74
      s, on a loaded machine; BENCHMARKS.md, Reverb fill).

  Returns:
    The number of transition items inserted.
  """
  if _images(dataset.transitions.observation):
    return _fill_pixels(client, dataset, whole, transitions)
  t = dataset.transitions
  fields = specs.TRANSITION_FIELDS
  columns = [np.asarray(getattr(t, name)) for name in fields]
  # The whole item goes first: once TABLE is full, it is there if ever.
  if whole or (whole is None and fits_one_item(dataset)):
    with client.trajectory_writer(num_keep_alive_refs=1) as writer:
      writer.append(dict(zip(fields, columns)))
      step = writer.history
      writer.create_item(
          WHOLE_TABLE, 1.0,
          types.Transition(**{name: step[name][-1] for name in fields},
                           extras=()))
      writer.flush()
  if not transitions:
    return 0
  with client.trajectory_writer(num_keep_alive_refs=1) as writer:
    for i in range(dataset.num_transitions):
      writer.append({name: col[i] for name, col in zip(fields, columns)})
      step = writer.history
      writer.create_item(
          TABLE, 1.0,
          types.Transition(**{name: step[name][-1] for name in fields},
                           extras=()))
    writer.flush()
  return dataset.num_transitions


def _fill_pixels(client: reverb.Client, dataset: dataset_lib.OfflineDataset,
                 whole: Optional[bool], transitions: bool = True) -> int:
  """`fill` for a pixel dataset: steps appended once, items over two steps.

  Each appended step holds one row of the observation nest (each frame
  once) and the action, reward and discount of the transition that starts
  there; a transition's item takes its observation (and action, reward,
  discount) from the step before and its next observation from the step
  just appended. Only a transition whose observation is not the previous
  one's next observation (a new episode) appends an extra step first.
  """
  t = dataset.transitions
  if whole or (whole is None and fits_one_item(dataset)):
    with client.trajectory_writer(num_keep_alive_refs=1) as writer:
      writer.append(compact(dataset))
      writer.create_item(WHOLE_TABLE, 1.0,
                         tree.map_structure(lambda c: c[-1], writer.history))
      writer.flush()
  if not transitions:
    return 0
  images, next_images = _images(t.observation), _images(t.next_observation)
  keys = sorted(images)
  first = images[keys[0]]
  state = t.observation.get(observations.STATE_KEY)
  next_state = t.next_observation.get(observations.STATE_KEY)
  size = first.frames.shape[0]
  # The transition that starts at each row of the frames (-1: none).
  starts = np.full((size,), -1, np.int64)
  starts[first.index] = np.arange(first.index.shape[0])
  zeros = (np.zeros_like(t.action[0]), np.float32(0.), np.float32(0.))

  def step(row: int, state_row):
    observation = {k: images[k].frames[row] for k in keys}
    if state_row is not None:
      observation[observations.STATE_KEY] = state_row
    i = starts[row]
    action, reward, discount = zeros if i < 0 else (
        t.action[i], t.reward[i], t.discount[i])
    return {'observation': observation, 'action': action, 'reward': reward,
            'discount': discount}

  with client.trajectory_writer(num_keep_alive_refs=2) as writer:
    last = -1
    for i in range(dataset.num_transitions):
      row, next_row = int(first.index[i]), int(next_images[keys[0]].index[i])
      if row != last:
        writer.append(step(row, None if state is None else state[i]))
      writer.append(step(next_row, None if next_state is None
                         else next_state[i]))
      last = next_row
      h = writer.history
      writer.create_item(TABLE, 1.0, types.Transition(
          observation=tree.map_structure(lambda c: c[-2], h['observation']),
          action=h['action'][-2], reward=h['reward'][-2],
          discount=h['discount'][-2],
          next_observation=tree.map_structure(lambda c: c[-1],
                                              h['observation']),
          extras=()))
    writer.flush()
  return dataset.num_transitions


def table_size(client: reverb.Client, table: str = TABLE) -> int:
  return int(client.server_info()[table].current_size)


def wait_until_filled(client: reverb.Client, num_transitions: int,
                      whole: bool = True, timeout: float = 600.,
                      poll: float = 0.2) -> None:
  """Blocks until WHOLE_TABLE has its item (whole) or TABLE the dataset.

  Args:
    client: a client of the dataset's server.
    num_transitions: the dataset's transitions.
    whole: wait for the whole item ('local' mode; the loader inserts it
      first, and TABLE may stay empty); else for every transition in TABLE.
    timeout: seconds before giving up.
    poll: seconds between looks.
  """
  deadline = time.time() + timeout
  while True:
    info = client.server_info()
    if whole and info[WHOLE_TABLE].current_size >= 1:
      return
    if info[TABLE].current_size >= num_transitions:
      if not whole:
        return
      raise errors.DatasetError(
          f'The served dataset ({num_transitions} transitions) has no '
          f'{WHOLE_TABLE!r} item (too large for one); use mode="stream".')
    if time.time() > deadline:
      raise TimeoutError(
          f'Reverb table {TABLE!r} holds {info[TABLE].current_size} of '
          f'{num_transitions} transitions (and {WHOLE_TABLE!r} '
          f'{info[WHOLE_TABLE].current_size} items) after {timeout:.0f} s; '
          'is the dataset loader node running?')
    time.sleep(poll)


def fetch_whole(client: reverb.Client) -> types.Transition:
  """The whole dataset as a Transition of numpy arrays, in one fetch."""
  sample = next(client.sample(WHOLE_TABLE, 1, emit_timesteps=False,
                              unpack_as_table_signature=True))
  data = sample.data
  if isinstance(data, dict) and 'frames' in data:
    return from_compact(data)
  return _as_transition(data, np.asarray)


def _as_transition(data, convert=lambda x: x) -> types.Transition:
  """Reverb gives back its own namedtuple type (or a dict): make it acme's."""
  get = (lambda n: data[n]) if isinstance(data, dict) else (
      lambda n: getattr(data, n))
  return types.Transition(
      **{n: convert(get(n)) for n in specs.TRANSITION_FIELDS}, extras=())


def stream_dataset(server_address: str, batch_size: int,
                   table: str = TABLE) -> tf.data.Dataset:
  """Batches streamed from TABLE (one Reverb sample per transition)."""
  ds = reverb.TrajectoryDataset.from_table_signature(
      server_address=server_address, table=table,
      max_in_flight_samples_per_worker=2 * batch_size)
  ds = ds.map(lambda sample: _as_transition(sample.data))
  return ds.batch(batch_size, drop_remainder=True).prefetch(
      tf.data.AUTOTUNE)


def make_iterator(server_address: str,
                  table: str = TABLE,
                  batch_size: int = 256,
                  mode: str = 'local',
                  seed: int = 0,
                  num_transitions: Optional[int] = None,
                  start_step: int = 0,
                  whole: Optional[types.Transition] = None
                 ) -> Iterator[types.Transition]:
  """Iterator of Transition batches served by a dataset's Reverb server.

  Args:
    server_address: 'host:port' of the ReverbNode.
    table: the transitions table (TABLE unless renamed).
    batch_size: transitions per batch.
    mode: 'local' fetches the whole dataset once from WHOLE_TABLE and samples
      it in process (fast; the dataset must fit in memory); 'stream' samples
      every batch from the server.
    seed: seed of local sampling ('stream' sampling is the server's).
    num_transitions: when given, first wait until the loader has inserted
      this many transitions.
    start_step: 'local' mode: the first batch's index (a learner resumed at
      step s continues the batch sequence from s).
    whole: 'local' mode: the dataset `fetch_whole` returned before, to
      sample again without a second fetch.

  Returns:
    An endless iterator of Transitions of [batch_size, ...] tensors.
  """
  if mode not in MODES:
    raise ValueError(f'Unknown mode {mode!r}; use one of {", ".join(MODES)}.')
  if mode == 'local' and whole is not None:
    return iter(tf_dataset.transitions_dataset(whole, batch_size, seed,
                                               start_step))
  client = reverb.Client(server_address)
  if num_transitions is not None:
    wait_until_filled(client, num_transitions, whole=mode == 'local')
  if mode == 'local':
    return iter(tf_dataset.transitions_dataset(fetch_whole(client), batch_size,
                                               seed, start_step))
  return iter(stream_dataset(server_address, batch_size, table))


class DatasetLoader:
  """The node that loads a dataset from disk and fills the Reverb tables.

  Use as `lp.CourierNode(DatasetLoader, reverb_handle, path, task)`;
  Launchpad hands it a dereferenced `reverb.Client`. With `transitions`
  False (a program whose readers all use 'local' mode) only the whole item
  is inserted: at 2M transitions the per-transition items would take
  minutes, during which the learners wait (`fill`).
  """

  def __init__(self, client: reverb.Client, path: str, task: str,
               transitions: bool = True):
    self._client = client
    self._path = path
    self._task = task
    self._transitions = transitions
    self._num_transitions = None

  def load(self) -> int:
    """Fills the tables (once) and returns the number of transitions."""
    if self._num_transitions is None:
      dataset = dataset_lib.load_dataset(self._path, self._task)
      if (table_size(self._client) == 0 and
          table_size(self._client, WHOLE_TABLE) == 0):
        fill(self._client, dataset, transitions=self._transitions)
      self._num_transitions = dataset.num_transitions
    return self._num_transitions

  def run(self):
    self.load()


def fits_one_item(dataset: dataset_lib.OfflineDataset,
                  max_bytes: int = 2 ** 30) -> bool:
  """Whether the whole dataset is small enough for one WHOLE_TABLE item."""
  if _images(dataset.transitions.observation):
    leaves = tree.flatten(compact(dataset))
  else:
    leaves = [getattr(dataset.transitions, n)
              for n in specs.TRANSITION_FIELDS]
  return sum(np.asarray(x).nbytes for x in leaves) <= max_bytes
