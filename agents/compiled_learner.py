"""Acme's learner shape, written once: N updates per compiled call.

An Acme learner is `__init__`, a compiled `_step` that returns fetches,
`step()` and `get_variables()`. `CompiledLearner` is that shape for every
learner here (`agents.learning.OfflineLearner`, hence BC, CRR, D4PG, and
`agents.fqe.learning.FQELearner`), with one difference from Acme's: `_step`
runs N updates inside ONE `tf.function` (XLA-compiled when `jit_compile`),
an explicit `tf.while_loop` traced once with autograph off, so the
per-call overhead is paid once per N updates. A subclass writes

- `_update(inputs) -> {name: tensor}`: one update (graph ops only, no new
  variables);
- `_prepare(sample)`: the inputs of one update from one iterator sample
  (default: the sample as a float32 `Transition`); it runs outside XLA, so
  it may call functions XLA cannot compile (a restored pi_e);
- `_sample_in_graph()`, only if it runs without an iterator: the inputs of
  the next update, made inside the compiled call;
- `num_steps` and `get_variables`;
- optionally `_fetch_structure` (the fetches' specs, when known without a
  trace) and `_check_divergence` (FQE records a diverged policy instead of
  raising).

`step(num_updates)` then takes the batches (pulled eagerly from a Python
iterator, fetched inside the graph from a `tf.data` iterator, or sampled in
the graph without one), runs the updates, and returns the mean fetches as
Python numbers after checking them for divergence, counting the updates
and the wall time with the Acme counter, checkpointing (when the subclass
set `_checkpointer`) and writing them to the Acme logger.
"""

import time
from typing import Any, Dict, Iterator, Optional

import acme
from acme import types
from acme.utils import counting
from acme.utils import loggers
import numpy as np
import tensorflow as tf
import tree

from offline import specs


def as_float32(x) -> tf.Tensor:
  """A leaf as float32, except uint8 images, which stay uint8 (the networks
  scale them inside their graph, `agents.encoders`)."""
  x = tf.convert_to_tensor(x)
  return x if x.dtype == tf.uint8 else tf.cast(x, tf.float32)


def as_transition(sample) -> types.Transition:
  """A Transition of float32 tensors (uint8 images kept) from a Transition
  or a Reverb sample; observations may be nests."""
  data = getattr(sample, 'data', sample)
  return types.Transition(
      *[tree.map_structure(as_float32, getattr(data, f))
        for f in specs.TRANSITION_FIELDS], extras=())


class CompiledLearner(acme.Learner):
  """A learner whose `step()` runs N updates in one compiled call."""

  # The Acme counter key `step()` increments by the number of updates.
  _counter_key = 'steps'

  def __init__(self,
               iterator: Optional[Iterator[Any]],
               steps_per_call: int,
               jit_compile: bool,
               counter: Optional[counting.Counter] = None,
               logger: Optional[loggers.Logger] = None):
    """Initializes the bookkeeping.

    Args:
      iterator: yields the samples `_prepare` turns into update inputs; None
        when the subclass samples in the graph (`_sample_in_graph`).
      steps_per_call: updates per `step()` unless it is given a number.
      jit_compile: compile the updates with XLA.
      counter: the Acme counter; a fresh one if None.
      logger: the Acme logger for the fetches; a no-op logger if None.
    """
    self._iterator = iterator
    self._steps_per_call = int(steps_per_call)
    self._counter = counter or counting.Counter()
    self._logger = logger or loggers.NoOpLogger()
    self._checkpointer = None
    self._compiled_updates = tf.function(self._updates,
                                         jit_compile=jit_compile,
                                         autograph=False)
    self._fetch_and_update = {}
    self._fetch_specs = None
    self._timestamp = None

  def set_iterator(self, iterator: Optional[Iterator[Any]]) -> None:
    """Replaces the iterator; only before the first `step()` (train_cell
    makes a resumed cell's iterator once the checkpoint gave its step)."""
    if self._fetch_and_update:
      raise RuntimeError('set_iterator after the first step() would leave '
                         'the traced graphs reading the old iterator.')
    self._iterator = iterator

  # --- What a subclass writes. -------------------------------------------

  def _update(self, inputs) -> Dict[str, tf.Tensor]:
    """One update on one batch's inputs; returns its fetches."""
    raise NotImplementedError

  def _prepare(self, sample):
    """The inputs of one `_update` from one iterator sample (graph ops)."""
    return as_transition(sample)

  def _sample_in_graph(self):
    """The inputs of the next `_update`, made inside the compiled call."""
    raise NotImplementedError(
        f'{type(self).__name__} needs an iterator: it does not sample its '
        'batches in the graph.')

  @property
  def num_steps(self) -> int:
    """Updates taken so far."""
    raise NotImplementedError

  # --- The shared shape. --------------------------------------------------

  def _fetch_structure(self, element_spec) -> Dict[str, tf.TensorSpec]:
    """Names, shapes and dtypes of `_update`'s fetches (one cheap trace).

    Args:
      element_spec: the spec of one update's inputs; None when they are
        sampled in the graph.
    """
    if self._fetch_specs is None:
      if element_spec is None:
        traced = tf.function(lambda: self._update(self._sample_in_graph()),
                             autograph=False).get_concrete_function()
      else:
        traced = tf.function(self._update,
                             autograph=False).get_concrete_function(
                                 element_spec)
      self._fetch_specs = {k: tf.TensorSpec(v.shape, v.dtype)
                           for k, v in traced.structured_outputs.items()}
    return self._fetch_specs

  def _updates(self, inputs, num_updates) -> Dict[str, tf.Tensor]:
    """`_update` `num_updates` times, in one graph; the mean fetches.

    Args:
      inputs: the stacked inputs of the updates, [K, ...] per leaf; None to
        take each update's inputs from `_sample_in_graph()`.
      num_updates: K, a Python int (with stacked inputs) or an int tensor
        (one trace serves every count).

    Returns:
      The fetches, each averaged over the updates.
    """
    if inputs is None:
      inputs_at = lambda i: self._sample_in_graph()
      element_spec = None
    else:
      inputs_at = lambda i: tree.map_structure(lambda x: x[i], inputs)
      element_spec = tree.map_structure(
          lambda x: tf.TensorSpec(x.shape[1:], x.dtype), inputs)
    if not tf.is_tensor(num_updates) and num_updates == 1:
      return self._update(inputs_at(0))
    zeros = {k: tf.zeros(s.shape, s.dtype)
             for k, s in self._fetch_structure(element_spec).items()}

    def body(i, totals):
      fetches = self._update(inputs_at(i))
      return i + 1, {k: totals[k] + fetches[k] for k in totals}

    # An explicit while_loop, its body traced and compiled once: autograph is
    # off, as it would spend seconds converting Sonnet and TFP code.
    _, totals = tf.while_loop(lambda i, _: i < num_updates, body,
                              (tf.constant(0), zeros))
    count = tf.cast(num_updates, tf.float32)
    return {k: v / count for k, v in totals.items()}

  def _fetch_in_graph(self, num_updates: int):
    """K prepared samples of a tf.data iterator, stacked, as graph ops."""
    first = self._prepare(self._iterator.get_next())
    arrays = tree.map_structure(
        lambda x: tf.TensorArray(x.dtype, size=num_updates,
                                 element_shape=x.shape).write(0, x), first)

    def body(i, arrays):
      sample = self._prepare(self._iterator.get_next())
      return i + 1, tree.map_structure(lambda ta, x: ta.write(i, x), arrays,
                                       sample)

    _, arrays = tf.while_loop(lambda i, _: i < num_updates, body,
                              (tf.constant(1), arrays))
    return tree.map_structure(lambda ta: ta.stack(), arrays)

  def _step(self, num_updates: int) -> Dict[str, tf.Tensor]:
    """Runs `num_updates` updates in one compiled call; the mean fetches."""
    if self._iterator is None:
      return self._compiled_updates(None, tf.constant(num_updates))
    if not isinstance(self._iterator, tf.data.Iterator):
      # Any Python iterator: batches are pulled eagerly, then one graph call.
      samples = [self._prepare(next(self._iterator))
                 for _ in range(num_updates)]
      inputs = tree.map_structure(lambda *xs: tf.stack(xs), *samples)
      return self._compiled_updates(inputs, num_updates)
    # A tf.data iterator: fetching happens inside the same graph call, which
    # saves the eager overhead of K next() calls (most of a small step).
    graph = self._fetch_and_update.get(num_updates)
    if graph is None:
      graph = tf.function(
          lambda: self._compiled_updates(self._fetch_in_graph(num_updates),
                                         num_updates),
          autograph=False)
      self._fetch_and_update[num_updates] = graph
    return graph()

  def _check_divergence(self, result: Dict[str, Any]) -> None:
    """Raises FloatingPointError if a fetch is NaN or infinite."""
    diverged = sorted(k for k, v in result.items()
                      if not np.all(np.isfinite(v)))
    if diverged:
      raise FloatingPointError(
          f'Learner diverged ({", ".join(diverged)} not finite) in the '
          f'updates ending at step {self.num_steps}; lower the learning rate.')

  def step(self, num_updates: Optional[int] = None) -> Dict[str, Any]:
    """Runs `num_updates` (default `steps_per_call`) updates in one graph.

    Args:
      num_updates: updates to run; `steps_per_call` if None.

    Returns:
      The logged fetches: the mean of each over the updates (a float, or a
      list for vector fetches) plus the counts.

    Raises:
      FloatingPointError: if a fetch became NaN or infinite (subclasses may
        record divergence instead, see `_check_divergence`).
    """
    num_updates = int(num_updates or self._steps_per_call)
    fetches = self._step(num_updates)
    timestamp = time.time()
    elapsed = timestamp - self._timestamp if self._timestamp else 0
    self._timestamp = timestamp
    result = {k: v.numpy().tolist() for k, v in fetches.items()}
    self._check_divergence(result)
    result.update(self._counter.increment(
        **{self._counter_key: num_updates, 'walltime': elapsed}))
    if self._checkpointer is not None:
      self._checkpointer.save()
    self._logger.write(result)
    return result
