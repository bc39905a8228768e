"""A trained ensemble on disk: WORKDIR/model/ (or any directory).

  model.json     sizes, settings, the fit's summary and the dataset it fits
  checkpoint*    the weights and the normaliser (tf.train.Checkpoint)

Written to a temporary directory and renamed, so a directory with model.json
holds a whole model; a sweep that resumes loads it instead of fitting again
when its settings and dataset are the same (`load_model_if_matches`).
"""

import json
import os
import shutil
from typing import Any, Dict, Optional

import numpy as np
import tensorflow as tf

from agents.dynamics import config as config_lib
from agents.dynamics import ensemble as ensemble_lib
from agents.dynamics import training

MODEL_JSON = 'model.json'
_CHECKPOINT = 'weights'


def dataset_key(dataset) -> Dict[str, Any]:
  """What identifies the data a model was fitted to."""
  reward = np.asarray(dataset.transitions.reward, np.float64)
  return {'task': dataset.task, 'transitions': int(reward.shape[0]),
          'episodes': int(dataset.episodes.num_episodes),
          'reward_sum': round(float(reward.sum()), 3)}


def save_model(path: str, model: training.TrainedModel, dataset) -> None:
  """Writes `model` to directory `path`, replacing what is there."""
  tmp = path.rstrip('/') + '.tmp'
  shutil.rmtree(tmp, ignore_errors=True)
  os.makedirs(tmp)
  ensemble = model.ensemble
  tf.train.Checkpoint(model=ensemble).write(os.path.join(tmp, _CHECKPOINT))
  meta = {
      'observation_size': ensemble.observation_size,
      'action_size': ensemble.action_size,
      'has_terminals': ensemble.has_terminals,
      'config': model.config.to_json(),
      'dataset': dataset_key(dataset),
      'fit': model.summary(),
  }
  with open(os.path.join(tmp, MODEL_JSON), 'w') as f:
    json.dump(meta, f, indent=1)
  shutil.rmtree(path, ignore_errors=True)
  os.replace(tmp, path)


def load_meta(path: str) -> Optional[Dict[str, Any]]:
  """model.json of a saved model, None if `path` holds none."""
  try:
    with open(os.path.join(path, MODEL_JSON)) as f:
      return json.load(f)
  except (OSError, ValueError):
    return None


def load_model(path: str) -> ensemble_lib.AutoregressiveEnsemble:
  """The ensemble saved in `path`.

  Raises:
    FileNotFoundError: `path` holds no saved model.
  """
  meta = load_meta(path)
  if meta is None:
    raise FileNotFoundError(
        f'{path} holds no trained dynamics model ({MODEL_JSON}); train one '
        'with ohs-model-ope --save_model or let ohs-sweep fit it.')
  config = config_lib.DynamicsConfig.from_json(meta['config'])
  o, a = int(meta['observation_size']), int(meta['action_size'])
  blank = ensemble_lib.Normaliser(
      *[np.zeros(n, np.float32) for n in (o, o, o + 1, o + 1, o, o)],
      reward_low=0.0, reward_high=0.0)
  ensemble = ensemble_lib.AutoregressiveEnsemble(
      o, a, config.num_members, config.trunk_sizes, config.head_size,
      config.seed, blank, has_terminals=bool(meta['has_terminals']))
  tf.train.Checkpoint(model=ensemble).read(
      os.path.join(path, _CHECKPOINT)).assert_existing_objects_matched()
  return ensemble


def record_rollout_settings(path: str,
                            config: config_lib.DynamicsConfig) -> bool:
  """Makes `config` the saved model's settings when only its rollout
  settings differ (the sweep's rollouts read them from there); True if
  model.json changed.

  Raises:
    ValueError: no model in `path`, or one fitted with other training
      settings (fit it again instead).
  """
  meta = load_meta(path)
  if meta is None:
    raise ValueError(f'{path} holds no trained dynamics model ({MODEL_JSON}).')
  saved = config_lib.DynamicsConfig.from_json(meta['config'])
  if saved.training_json() != config.training_json():
    raise ValueError(f'The model in {path} was fitted with other settings; '
                     'fit it again rather than relabel it.')
  if saved.to_json() == config.to_json():
    return False
  meta['config'] = config.to_json()
  tmp = os.path.join(path, MODEL_JSON + '.tmp')
  with open(tmp, 'w') as f:
    json.dump(meta, f, indent=1)
  os.replace(tmp, os.path.join(path, MODEL_JSON))
  return True


def load_model_if_matches(path: str, config: config_lib.DynamicsConfig,
                          dataset
                          ) -> Optional[ensemble_lib.AutoregressiveEnsemble]:
  """The saved ensemble if it was fitted with `config`'s training settings
  to this dataset, else None (fit it again)."""
  meta = load_meta(path)
  if meta is None:
    return None
  saved = config_lib.DynamicsConfig.from_json(meta['config'])
  if (saved.training_json() != config.training_json() or
      meta.get('dataset') != dataset_key(dataset)):
    return None
  return load_model(path)
