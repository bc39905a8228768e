"""RLDS datasets (TensorFlow Datasets directories) as RL Unplugged windows.

`--dataset` may name the version folder TensorFlow Datasets writes, for
example `~/tensorflow_datasets/rlu_control_suite/cartpole_swingup/1.0.0`
(it holds `dataset_info.json` and `features.json`). Its episodes follow the
RLDS conventions: an episode's `steps` hold, at step t, the observation o_t,
the action a_t taken in it, the reward r_t that followed and the discount
d_t; `is_first` marks step 0, `is_last` the final step, which holds only
the final observation o_T (its action, reward and discount are not used),
and `is_terminal` on it marks a true terminal. RL Unplugged's TFDS release
(`rlu_control_suite`) stores exactly that: `steps/observation/<key>`,
`steps/action` [A], scalar `steps/reward` and `steps/discount`, and the
three flags.

`read_windows` turns the T + 1 steps of each episode into its T transitions
(o_t, a_t, r_t, d_t, o_{t+1}), d_{T-1} = 0 after a terminal, in the same
window layout `offline.dataset` reads from RL Unplugged shards, so the same
validation and `OfflineDataset` follow. Episodes are read one at a time
into arrays as the shard reader does, so memory is that of the transitions.

State tasks only: a pixel task's frames are read from RL Unplugged shards.
"""

import os
from typing import Any, Dict, List

import numpy as np

from offline import errors
from offline import rlu_format
from offline import specs

_FLAGS = ('is_first', 'is_last', 'is_terminal')
_STEP_KEYS = ('observation', 'action', 'reward', 'discount') + _FLAGS


def is_rlds_directory(path: str) -> bool:
  """True for a TensorFlow Datasets version folder (its two JSON files)."""
  return (os.path.isfile(os.path.join(path, 'dataset_info.json')) and
          os.path.isfile(os.path.join(path, 'features.json')))


def _fail(path: str, what: str) -> errors.DatasetError:
  return errors.DatasetError(f'RLDS dataset {path!r} {what}')


def _step_features(path: str, features) -> Any:
  """The steps' FeaturesDict of the dataset's features, checked."""
  import tensorflow_datasets as tfds  # pylint: disable=g-import-not-at-top
  steps = features['steps'] if 'steps' in features else None
  if not isinstance(steps, tfds.features.Dataset):
    raise _fail(path, 'has no steps feature (a Dataset of step dicts); it '
                'is not an RLDS dataset.')
  step = steps.feature
  missing = [k for k in _STEP_KEYS if k not in step]
  if missing:
    raise _fail(path, f'steps lack {", ".join(missing)}; RLDS steps hold '
                'observation, action, reward, discount, is_first, is_last '
                'and is_terminal.')
  return step


def read_windows(path: str, spec: specs.TaskSpec) -> Dict[str, Any]:
  """Every transition of the dataset as RL Unplugged 2-step windows.

  Args:
    path: the TensorFlow Datasets version folder.
    spec: the task's spec (keys, shapes, action size).

  Returns:
    The window dict `offline.dataset` builds its transitions from: `length`
    (all 2), `step_type` (FIRST at each episode's first transition),
    `observation` and `next_observation` {key: [N, size]}, `action` [N, A],
    `reward` and `discount` [N].

  Raises:
    offline.errors.DatasetError: not RLDS, a pixel task, keys, shapes or
      dtypes unlike the task's, broken RLDS flags, or an episode of one step.
  """
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  import tensorflow_datasets as tfds  # pylint: disable=g-import-not-at-top
  if spec.has_images:
    raise _fail(path, f'is RLDS, but task {spec.name!r} observes camera '
                'frames, which are read from RL Unplugged shards only; '
                'convert the data with ohs-make-dataset or use a state task.')
  try:
    builder = tfds.core.builder_from_directory(path)
  except Exception as e:  # pylint: disable=broad-except
    raise _fail(path, f'cannot be opened by tensorflow_datasets '
                f'({type(e).__name__}: {e}).') from e
  step = _step_features(path, builder.info.features)
  observation = step['observation']
  keys = sorted(observation.keys()) if isinstance(
      observation, tfds.features.FeaturesDict) else []
  if keys != sorted(spec.observation_shapes):
    raise _fail(path, f'has observation keys {keys} but task {spec.name!r} '
                f'has {sorted(spec.observation_shapes)}; check --task.')
  splits = sorted(builder.info.splits)
  split = 'train' if 'train' in splits else '+'.join(splits)
  out: Dict[str, List[np.ndarray]] = {
      'step_type': [], 'action': [], 'reward': [], 'discount': []}
  obs: Dict[str, List[np.ndarray]] = {k: [] for k in keys}
  next_obs: Dict[str, List[np.ndarray]] = {k: [] for k in keys}
  has_id = 'episode_id' in builder.info.features
  ids: List[int] = []
  for index, episode in enumerate(builder.as_dataset(split=split)):
    ids.append(int(episode['episode_id']) if has_id else index)
    steps = tf.data.experimental.get_single_element(
        episode['steps'].batch(1 << 30))
    where = f'episode {index}'
    flags = {k: steps[k].numpy().astype(bool).reshape(-1) for k in _FLAGS}
    num_steps = flags['is_first'].size
    if num_steps < 2:
      raise _fail(path, f'{where} has {num_steps} step(s); an episode needs '
                  'two steps (an action and the observation it led to).')
    if not flags['is_first'][0] or flags['is_first'][1:].any():
      raise _fail(path, f'{where} does not have is_first on its first step '
                  'only; RLDS episodes start with one is_first step.')
    if not flags['is_last'][-1] or flags['is_last'][:-1].any():
      raise _fail(path, f'{where} does not have is_last on its last step '
                  'only; RLDS episodes end with one is_last step.')
    if flags['is_terminal'][:-1].any():
      raise _fail(path, f'{where} has is_terminal before its last step; '
                  'only the final step can be terminal.')
    t = num_steps - 1  # transitions
    for key in keys:
      value = steps['observation'][key].numpy()
      size = int(np.prod(spec.observation_shapes[key]))
      if value.dtype.kind != 'f' or int(np.prod(value.shape[1:])) != size:
        raise _fail(path, f'{where} has observation {key!r} of dtype '
                    f'{value.dtype} and per-step shape {value.shape[1:]} but '
                    f'task {spec.name!r} has float values of shape '
                    f'{spec.observation_shapes[key]}; check --task.')
      value = value.reshape(num_steps, size).astype(np.float32)
      obs[key].append(value[:-1])
      next_obs[key].append(value[1:])
    action = steps['action'].numpy()
    if action.ndim != 2 or action.shape[1] != spec.action_size:
      raise _fail(path, f'{where} has actions of per-step shape '
                  f'{action.shape[1:]} but task {spec.name!r} has '
                  f'({spec.action_size},); check --task.')
    discount = steps['discount'].numpy().reshape(num_steps).astype(
        np.float32)[:t]
    if flags['is_terminal'][-1]:
      discount[-1] = 0.0  # astype made it a copy
    step_type = np.full(t, rlu_format.MID, np.float32)
    step_type[0] = rlu_format.FIRST
    out['step_type'].append(step_type)
    out['action'].append(action[:t].astype(np.float32))
    out['reward'].append(
        steps['reward'].numpy().reshape(num_steps).astype(np.float32)[:t])
    out['discount'].append(discount)
  if not out['reward']:
    raise _fail(path, f'split {split!r} holds no episodes.')
  # TensorFlow Datasets stores episodes shuffled; episode_id restores the
  # order they were logged in (file order where there is none).
  order = np.argsort(np.asarray(ids), kind='stable')
  for lists in (out, obs, next_obs):
    for key in lists:
      lists[key] = [lists[key][i] for i in order]
  windows = {k: np.concatenate(v) for k, v in out.items()}
  windows['length'] = np.full(windows['reward'].shape, 2)
  windows['observation'] = {k: np.concatenate(v) for k, v in obs.items()}
  windows['next_observation'] = {k: np.concatenate(v)
                                 for k, v in next_obs.items()}
  for name, values in [('action', windows['action']),
                       ('reward', windows['reward']),
                       ('discount', windows['discount']),
                       *windows['observation'].items(),
                       *windows['next_observation'].items()]:
    if not np.all(np.isfinite(values)):
      raise _fail(path, f'has NaN or inf in {name!r}; clean the data.')
  actions = windows['action']
  if actions.min() < -1.0 or actions.max() > 1.0:
    raise _fail(path, f'has actions in [{actions.min():.3g}, '
                f'{actions.max():.3g}] outside [-1, 1]; rescale them to the '
                'canonical action range.')
  return windows
