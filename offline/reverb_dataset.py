"""Serving a fixed dataset from Reverb: tables, a loader node, batch iterators.

A dataset program has one `lp.ReverbNode(make_tables_fn(...))` and one
`DatasetLoader` CourierNode that fills it. Two tables hold the data:

- `TABLE`: one item per transition (Uniform sampler, MinSize(1), max_size the
  dataset; never SampleToInsertRatio, which stalls once inserts stop). Learners
  stream batches from it (`make_iterator(..., mode='stream')`).
- `WHOLE_TABLE`: a single item holding the whole dataset, so a learner can
  fetch it once and sample locally (`mode='local'`, the default when the data
  fits in memory). Streaming every sample from another process delivers
  batches far more slowly than a small learner consumes them, so it would
  starve the learner; fetching once and sampling locally is as fast as the
  in-process path (figures: BENCHMARKS.md, benchmarks/data_throughput.py).

Note for local runs: a Reverb 0.7 server listens on all interfaces without
authentication, and its Python API takes no bind address.
"""

import functools
import time
from typing import Iterator, List, Optional

from acme import types
import numpy as np
import reverb
import tensorflow as tf

from offline import dataset as dataset_lib
from offline import errors
from offline import specs
from offline import tf_dataset

TABLE = 'offline_transitions'
WHOLE_TABLE = 'offline_dataset'
MODES = ('local', 'stream')


def transition_signature(observation_size: int, action_size: int,
                         leading=()) -> types.Transition:
  """The TensorSpecs of a Transition with flat observations."""
  leading = tuple(leading)
  return types.Transition(
      observation=tf.TensorSpec(leading + (observation_size,), tf.float32),
      action=tf.TensorSpec(leading + (action_size,), tf.float32),
      reward=tf.TensorSpec(leading, tf.float32),
      discount=tf.TensorSpec(leading, tf.float32),
      next_observation=tf.TensorSpec(leading + (observation_size,),
                                     tf.float32),
      extras=())


def make_tables(num_transitions: int, observation_size: int,
                action_size: int) -> List[reverb.Table]:
  """The two tables of a fixed dataset (see the module docstring)."""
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
      signature=transition_signature(observation_size, action_size,
                                     (num_transitions,)))
  return [transitions, whole]


def make_tables_fn(dataset: dataset_lib.OfflineDataset):
  """A picklable `priority_tables_fn` for `lp.ReverbNode` sized to `dataset`."""
  return functools.partial(make_tables, dataset.num_transitions,
                           int(dataset.transitions.observation.shape[1]),
                           int(dataset.transitions.action.shape[1]))


def fill(client: reverb.Client, dataset: dataset_lib.OfflineDataset,
         whole: Optional[bool] = None) -> int:
  """Inserts every transition as one item of TABLE (and all as WHOLE_TABLE).

  Args:
    client: a client of the server holding `make_tables`' tables.
    dataset: the dataset to serve.
    whole: also insert the whole dataset as the single item of WHOLE_TABLE;
      None to do so when it fits in one item (`fits_one_item`).

  Returns:
    The number of transition items inserted.
  """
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


def table_size(client: reverb.Client, table: str = TABLE) -> int:
  return int(client.server_info()[table].current_size)


def wait_until_filled(client: reverb.Client, num_transitions: int,
                      whole: bool = True, timeout: float = 600.,
                      poll: float = 0.2) -> None:
  """Blocks until TABLE holds the dataset (and WHOLE_TABLE its item)."""
  deadline = time.time() + timeout
  while True:
    info = client.server_info()
    if info[TABLE].current_size >= num_transitions:
      if not whole or info[WHOLE_TABLE].current_size >= 1:
        return
      raise errors.DatasetError(
          f'The served dataset ({num_transitions} transitions) has no '
          f'{WHOLE_TABLE!r} item (too large for one); use mode="stream".')
    if time.time() > deadline:
      raise TimeoutError(
          f'Reverb table {TABLE!r} holds {info[TABLE].current_size} of '
          f'{num_transitions} transitions after {timeout:.0f} s; is the '
          'dataset loader node running?')
    time.sleep(poll)


def fetch_whole(client: reverb.Client) -> types.Transition:
  """The whole dataset as a Transition of numpy arrays, in one fetch."""
  sample = next(client.sample(WHOLE_TABLE, 1, emit_timesteps=False,
                              unpack_as_table_signature=True))
  return _as_transition(sample.data, np.asarray)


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
                  num_transitions: Optional[int] = None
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

  Returns:
    An endless iterator of Transitions of [batch_size, ...] tensors.
  """
  if mode not in MODES:
    raise ValueError(f'Unknown mode {mode!r}; use one of {", ".join(MODES)}.')
  client = reverb.Client(server_address)
  if num_transitions is not None:
    wait_until_filled(client, num_transitions, whole=mode == 'local')
  if mode == 'local':
    return iter(tf_dataset.transitions_dataset(fetch_whole(client), batch_size,
                                               seed))
  return iter(stream_dataset(server_address, batch_size, table))


class DatasetLoader:
  """The node that loads a dataset from disk and fills the Reverb tables.

  Use as `lp.CourierNode(DatasetLoader, reverb_handle, path, task)`;
  Launchpad hands it a dereferenced `reverb.Client`.
  """

  def __init__(self, client: reverb.Client, path: str, task: str):
    self._client = client
    self._path = path
    self._task = task
    self._num_transitions = None

  def load(self) -> int:
    """Fills the tables (once) and returns the number of transitions."""
    if self._num_transitions is None:
      dataset = dataset_lib.load_dataset(self._path, self._task)
      if table_size(self._client) == 0:
        fill(self._client, dataset)
      self._num_transitions = dataset.num_transitions
    return self._num_transitions

  def run(self):
    self.load()


def fits_one_item(dataset: dataset_lib.OfflineDataset,
                  max_bytes: int = 2 ** 30) -> bool:
  """Whether the whole dataset is small enough for one WHOLE_TABLE item."""
  return sum(np.asarray(getattr(dataset.transitions, n)).nbytes
             for n in specs.TRANSITION_FIELDS) <= max_bytes
