"""Camera frames held once in memory and seen through transitions.

A pixel dataset's transitions (o_t, a_t, r_t, d_t, o_{t+1}) would hold every
frame twice, once as an observation and once as the previous step's next
observation. `IndexedFrames` stores each step's frame once, uint8
[S, H, W, C] (S = transitions + episodes), and a transition's observation is
row `index[i]` of it; a next observation is the row after. So
`transitions.observation[key]` and `transitions.next_observation[key]` are
two `IndexedFrames` that share one `frames` array, and a dataset of 100k
frames costs its raw uint8 size plus 8 bytes per transition for each index.

An `IndexedFrames` indexes like the [N, H, W, C] array it stands for:
`x[i]`, `x[3:10]`, `x[indices]` and `x[mask]` return uint8 numpy arrays
gathered from `frames`; `len(x)`, `x.shape` and `x.dtype` are those of that
array. `tree`, `tf.nest` and `jax.tree_util` do not look inside it (it is a
leaf), so `tree.map_structure(lambda v: v[chunk], observation)` slices a
network-observation nest whatever its leaves are. `np.asarray(x)`
materialises the whole [N, H, W, C] array: code that walks all transitions
should go in chunks.
"""

from typing import Any, Union

import numpy as np

Index = Union[int, slice, np.ndarray]


class IndexedFrames:
  """An [N, H, W, C] uint8 array stored as rows `index` of `frames`.

  Attributes:
    frames: [S, H, W, C] uint8, every step's frame once (shared).
    index: [N] int64, the row of `frames` for each of the N entries.
  """

  __slots__ = ('frames', 'index')

  def __init__(self, frames: np.ndarray, index: np.ndarray):
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim < 2:
      raise ValueError(
          f'Frames must be a uint8 array [S, H, W, C], got {frames.dtype} '
          f'{frames.shape}.')
    index = np.asarray(index, np.int64)
    if index.ndim != 1:
      raise ValueError(f'The frame index must be 1-D, got {index.shape}.')
    if index.size and (index.min() < 0 or index.max() >= frames.shape[0]):
      raise ValueError(
          f'Frame index in [{index.min()}, {index.max()}] outside the '
          f'{frames.shape[0]} frames.')
    self.frames = frames
    self.index = index

  @property
  def shape(self):
    return (self.index.shape[0],) + self.frames.shape[1:]

  @property
  def dtype(self):
    return self.frames.dtype

  @property
  def ndim(self) -> int:
    return self.frames.ndim

  def __len__(self) -> int:
    return int(self.index.shape[0])

  def __getitem__(self, item: Index) -> np.ndarray:
    return self.frames[self.index[item]]

  def __array__(self, dtype=None) -> np.ndarray:
    out = self.frames[self.index]
    return out if dtype is None else out.astype(dtype)

  def take(self, item: Index) -> 'IndexedFrames':
    """A subset that still shares `frames` (no copy of any frame)."""
    return IndexedFrames(self.frames, np.atleast_1d(self.index[item]))

  def shifted(self, offset: int) -> 'IndexedFrames':
    """The same frames, each entry `offset` rows later (next observations)."""
    return IndexedFrames(self.frames, self.index + offset)

  @property
  def nbytes(self) -> int:
    """Bytes held: the shared frames plus this index."""
    return int(self.frames.nbytes + self.index.nbytes)

  def __repr__(self) -> str:
    return (f'IndexedFrames(shape={self.shape}, dtype={self.dtype}, '
            f'frames={self.frames.shape[0]})')


def is_indexed(value: Any) -> bool:
  return isinstance(value, IndexedFrames)

