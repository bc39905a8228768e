"""Writes an FQE result into a snapshot directory: fqe_critic/ and fqe.json."""

import dataclasses
import json
import os
import shutil
import uuid

from agents import critic_statistics
from agents import snapshots
from agents.fqe import run

FQE_JSON = 'fqe.json'


def save_fqe_critic(result: run.FQEResult, snapshot_dir: str) -> str:
  """Saves the fitted critic as `snapshot_dir/fqe_critic/` plus `fqe.json`.

  The critic SavedModel has the signature of the snapshot's `critic/`
  ((observation, action) -> mean Q [B], and `logits` when distributional), so
  `agents.snapshots.load_critic` reads both. `fqe.json` holds the FQE config,
  the final statistics and the curve. The critic directory is written beside
  its final place and renamed into it, so an existing one is complete.

  Args:
    result: an FQEResult (its `error` must be None).
    snapshot_dir: the policy's snapshot directory (or any output directory).

  Returns:
    The path of the saved critic.

  Raises:
    errors.FQEDivergedError: the result's loss diverged; nothing is saved.
  """
  if result.error is not None:
    raise result.error
  os.makedirs(snapshot_dir, exist_ok=True)
  path = os.path.join(snapshot_dir, snapshots.FQE_CRITIC_DIR)
  tmp = os.path.join(snapshot_dir, f'.tmp-fqe-critic-{uuid.uuid4().hex[:8]}')
  try:
    observation = (result.observation_spec
                   if result.observation_spec is not None and
                   not result.observation_size else result.observation_size)
    snapshots.save_critic(tmp, result.critic, observation,
                          result.action_size)
    if os.path.exists(path):
      shutil.rmtree(path)
    os.rename(tmp, path)
  finally:
    if os.path.exists(tmp):
      shutil.rmtree(tmp, ignore_errors=True)
  with open(os.path.join(snapshot_dir, FQE_JSON), 'w') as f:
    json.dump(fqe_record(result), f, indent=2, sort_keys=True)
  return path


def fqe_record(result: run.FQEResult) -> dict:
  """The JSON record of an FQE run: config, statistics, curve."""
  return {
      'config': dataclasses.asdict(result.config),
      'fqe_steps': result.fqe_steps,
      'statistics': (None if result.statistics is None else
                     result.statistics.to_json()),
      'curve': critic_statistics.curve_json(result.curve),
  }
