"""Pixel datasets with the very episodes of a state dataset: re-rendering.

`cartpole_swingup_pixels` learners see only pixels, and their results must
compare with state learners' on the same episodes. Rather than play new
episodes with frames recorded beside (D4PG learns from state; its frames
would be new episodes), `render_state_dataset` takes a `cartpole_swingup`
dataset and renders each of its steps: the physics is set to the state the
observation holds (qpos = [cart x, atan2(sin, cos) of the pole], qvel = the
velocity), kinematics recomputed (`mj_forward`), and camera 0 rendered at
64x64, as dm_control's pixels wrapper renders the live environment. Actions,
rewards, discounts and episode boundaries are copied unchanged, so the pixel
dataset has the same transitions as the state one, only observed through the
camera. The state is stored in float32, so a rendered frame can differ from
the live one where a pole edge falls on a pixel boundary
(tests/test_offline_pixels.py measures how much).
"""

import hashlib
import json
import os
import shutil
import sys
from typing import Any, Dict, List, Optional

import numpy as np

from offline import dataset_metadata
from offline import environments
from offline import errors
from offline import rlu_format
from offline import specs

# Pixel task -> the state task whose datasets it can render.
STATE_TWIN = {'cartpole_swingup_pixels': 'cartpole_swingup'}


def cartpole_physics_state(position: np.ndarray, velocity: np.ndarray):
  """(qpos [T, 2], qvel [T, 2]) of cartpole observations [T, 3] and [T, 2]."""
  position = np.asarray(position, np.float64)
  qpos = np.stack([position[:, 0],
                   np.arctan2(position[:, 2], position[:, 1])], axis=1)
  return qpos, np.asarray(velocity, np.float64)


class CartpoleRenderer:
  """Renders cartpole states with the pixel task's camera and size."""

  def __init__(self, task: str = 'cartpole_swingup_pixels'):
    from dm_control import suite  # pylint: disable=g-import-not-at-top
    spec = specs.task_spec(task)
    (self._key,) = spec.image_keys
    self._height, self._width, _ = spec.observation_shapes[self._key]
    self._physics = suite.load(spec.domain, spec.task).physics
    environments.free_rendering_at_exit(self._physics)

  def render(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """uint8 [T, H, W, 3] frames of T observations."""
    qpos, qvel = cartpole_physics_state(position, velocity)
    physics = self._physics
    out = np.empty((qpos.shape[0], self._height, self._width, 3), np.uint8)
    for t in range(qpos.shape[0]):
      with physics.reset_context():  # Runs mj_forward on exit.
        physics.data.qpos[:] = qpos[t]
        physics.data.qvel[:] = qvel[t]
      out[t] = physics.render(self._height, self._width, camera_id=0)
    return out


def state_episodes(path: str, task: str) -> List[rlu_format.Episode]:
  """A state dataset's episodes back as `rlu_format.Episode`s, in order."""
  from offline import dataset as dataset_lib  # pylint: disable=g-import-not-at-top
  data = dataset_lib.load_dataset(path, task)
  spec = specs.task_spec(task)
  t = data.transitions
  episodes = []
  ends = np.cumsum(data.episodes.lengths)
  for end, length in zip(ends, data.episodes.lengths):
    rows = slice(end - length, end)
    flat = np.concatenate([t.observation[rows], t.next_observation[end - 1:end]])
    observations, start = {}, 0
    for key in spec.observation_keys:
      size = int(np.prod(spec.observation_shapes[key]))
      observations[key] = flat[:, start:start + size]
      start += size
    episodes.append(rlu_format.Episode(
        observations=observations, actions=t.action[rows],
        rewards=t.reward[rows], discounts=t.discount[rows]))
  return episodes


def render_state_dataset(state_path: str, output: str,
                         task: str = 'cartpole_swingup_pixels',
                         num_shards: int = 10, overwrite: bool = False,
                         progress: bool = False) -> Dict[str, Any]:
  """Writes `task`'s pixel dataset of the state dataset's episodes.

  Atomic and resumable as every generation: each episode's frames are
  cached in `<output>.render/` (one file per episode, written whole, keyed
  by the state dataset's fingerprint, `_fingerprint`), so an interrupted
  render resumes at the first episode not yet rendered; shards and
  metadata.json go to `<output>.writing`, renamed into place once complete.
  Rendering is deterministic: the same state dataset gives the same frames
  on one machine and software stack.

  Args:
    state_path: a dataset of the task's state twin (`STATE_TWIN`).
    output: the pixel dataset directory.
    task: the pixel task.
    num_shards: shard files.
    overwrite: replace an existing `output`.
    progress: a tqdm bar over episodes.

  Returns:
    The metadata written beside the shards.
  """
  if task not in STATE_TWIN:
    raise ValueError(
        f'--from_state_dataset renders only {sorted(STATE_TWIN)}, not '
        f'{task!r}; use --behaviour=random for other pixel tasks.')
  if os.path.exists(output) and not overwrite:
    raise errors.DatasetError(
        f'{output!r} already exists; remove it, pass --overwrite or choose '
        'another --output.')
  twin = STATE_TWIN[task]
  episodes = state_episodes(state_path, twin)
  renderer = CartpoleRenderer(task)
  (key,) = specs.task_spec(task).image_keys
  bar = None
  if progress:
    import tqdm  # pylint: disable=g-import-not-at-top
    bar = tqdm.tqdm(total=len(episodes), unit='episode', file=sys.stderr,
                    desc=os.path.basename(output.rstrip(os.sep)))
  cache = _render_cache(output, state_path, episodes)
  rendered = []
  for index, episode in enumerate(episodes):
    cached = os.path.join(cache, f'episode-{index:06d}.npy')
    if os.path.exists(cached):
      frames = np.load(cached)
    else:
      frames = renderer.render(episode.observations['position'],
                               episode.observations['velocity'])
      with open(cached + '.tmp', 'wb') as f:
        np.save(f, frames)
      os.replace(cached + '.tmp', cached)
    rendered.append(rlu_format.Episode(
        observations={key: frames}, actions=episode.actions,
        rewards=episode.rewards, discounts=episode.discounts))
    if bar is not None:
      bar.update(1)
  if bar is not None:
    bar.close()
  rlu_format.write_shards(output + '.writing', rendered, num_shards,
                          overwrite=True, progress=progress)
  returns = [e.episode_return for e in rendered]
  metadata = {
      'task': task,
      'format': dataset_metadata.FORMAT,
      'config': {'task': task, 'from_state_dataset': os.path.abspath(
          state_path), 'state_task': twin, 'num_shards': num_shards},
      'rendered_from': {'path': os.path.abspath(state_path), 'task': twin,
                        'metadata': dataset_metadata.read(state_path)},
      'episodes': len(rendered),
      'transitions': int(sum(e.num_transitions for e in rendered)),
      'episode_returns': returns,
      'episode_return_min': float(np.min(returns)),
      'episode_return_median': float(np.median(returns)),
      'episode_return_max': float(np.max(returns)),
      'versions': dataset_metadata.versions(),
  }
  dataset_metadata.write(output + '.writing', metadata)
  rlu_format.publish(output + '.writing', output, overwrite=overwrite)
  shutil.rmtree(cache, ignore_errors=True)
  return metadata


def _fingerprint(state_path: str, episodes) -> Dict[str, Any]:
  """What identifies the state data being rendered."""
  digest = hashlib.sha256()
  for episode in episodes:
    for key in sorted(episode.observations):
      digest.update(np.ascontiguousarray(episode.observations[key]).tobytes())
    digest.update(episode.actions.tobytes())
  return {'path': os.path.abspath(state_path), 'episodes': len(episodes),
          'sha256': digest.hexdigest()}


def _render_cache(output: str, state_path: str, episodes) -> str:
  """`<output>.render/`, emptied unless it holds this state data's frames."""
  cache = os.path.abspath(output).rstrip(os.sep) + '.render'
  source = os.path.join(cache, 'source.json')
  fingerprint = _fingerprint(state_path, episodes)
  if os.path.exists(source):
    with open(source) as f:
      if json.load(f) == fingerprint:
        return cache
    shutil.rmtree(cache)
  os.makedirs(cache, exist_ok=True)
  with open(source + '.tmp', 'w') as f:
    json.dump(fingerprint, f)
  os.replace(source + '.tmp', source)
  return cache


def live_frames(seed: int, actions: np.ndarray,
                time_limit: Optional[float] = None):
  """(state observations, live pixel frames) of one episode played twice
  with the same seed and actions: for checking `CartpoleRenderer`."""
  state_env = environments.make_environment('cartpole_swingup', seed,
                                            time_limit)
  pixel_env = environments.make_environment('cartpole_swingup_pixels', seed,
                                            time_limit)
  ts, tp = state_env.reset(), pixel_env.reset()
  position, velocity, frames = [], [], []
  for action in list(actions) + [None]:
    position.append(ts.observation['position'])
    velocity.append(ts.observation['velocity'])
    frames.append(tp.observation['pixels'])
    if action is None or ts.last():
      break
    ts, tp = state_env.step(action), pixel_env.step(action)
  return np.stack(position), np.stack(velocity), np.stack(frames)
