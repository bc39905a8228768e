"""What `ohs-model-ope` and the sweep's model node run: fit (or load) the
ensemble of a dataset, then roll out snapshots in it.

  model = fit_or_load(dataset, config, model_dir)   # kept in model_dir
  values = evaluate_snapshots(model, snapshots, dataset, config, horizon)
"""

import os
from typing import Callable, List, Optional, Sequence

import numpy as np

from agents.dynamics import config as config_lib
from agents.dynamics import ensemble as ensemble_lib
from agents.dynamics import rollout
from agents.dynamics import saving
from agents.dynamics import training

# Policies rolled out in one graph (their rows share every member's step).
DEFAULT_ROLLOUT_BATCH = 16


def episode_steps(task: str, time_limit: Optional[float] = None) -> int:
  """Steps (rewards) of one episode of the task, as ground truth runs it."""
  from offline import environments  # pylint: disable=g-import-not-at-top
  env = environments.make_environment(task, seed=0, time_limit=time_limit)
  spec = env.action_spec()
  action = np.zeros(spec.shape, spec.dtype)
  timestep, steps = env.reset(), 0
  while not timestep.last():
    timestep = env.step(action)
    steps += 1
  env.close()
  return steps


def fit_or_load(dataset, config: config_lib.DynamicsConfig,
                model_dir: Optional[str],
                on_progress: Optional[Callable[[int, int], None]] = None
                ) -> ensemble_lib.AutoregressiveEnsemble:
  """The ensemble saved in `model_dir` for this data and settings, or a new
  fit (saved there when `model_dir` is given)."""
  if model_dir:
    found = saving.load_model_if_matches(model_dir, config, dataset)
    if found is not None:
      return found
  model = training.train_ensemble(dataset, config, on_progress=on_progress)
  if model_dir:
    os.makedirs(os.path.dirname(os.path.abspath(model_dir)), exist_ok=True)
    saving.save_model(model_dir, model, dataset)
  return model.ensemble


def evaluate_snapshots(model: ensemble_lib.AutoregressiveEnsemble,
                       snapshots: Sequence, dataset,
                       config: config_lib.DynamicsConfig, horizon: int,
                       batch_size: int = DEFAULT_ROLLOUT_BATCH,
                       on_progress: Optional[Callable[[int, int], None]] = None
                       ) -> List[rollout.ModelValue]:
  """Each snapshot's ModelValue, `batch_size` policies per rollout graph.

  Args:
    model: the ensemble.
    snapshots: loaded snapshots (`agents.snapshots.load_snapshot`), or any
      objects with a TF `policy_tf`.
    dataset: the dataset whose episodes' initial states are the starts.
    config: num_starts, discount, seed and rollout_noise of the rollouts.
    horizon: steps per rollout (`episode_steps` of the task).
    batch_size: policies per graph.
    on_progress: called with (policies done, policies) after each graph.
  """
  training.check_flat(dataset)
  starts = rollout.start_states(dataset.episodes.initial_observations,
                                config.num_starts)
  out = []
  for i in range(0, len(snapshots), batch_size):
    group = snapshots[i:i + batch_size]
    out += rollout.model_values(model, [s.policy_tf for s in group], starts,
                                horizon, config.discount, seed=config.seed,
                                noise_scale=config.rollout_noise)
    if on_progress is not None:
      on_progress(len(out), len(snapshots))
  return out
