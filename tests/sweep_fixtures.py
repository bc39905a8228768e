"""What several test files share: datasets, trained snapshots, a test_mt run."""

import atexit
import os
import shutil
import tempfile
import time
import types
from typing import Mapping, NamedTuple

import launchpad as lp

from launch import program as program_lib
from offline.generation import cli as make_dataset

# Seconds a test_mt sweep may take before the test fails with its counts.
TIMEOUT = 420
# The model-based estimator's settings in a test grid: the tiny grid's (two
# small members, 100 updates), so a test sweep spends seconds on its model.
TINY_MODEL = {'num_members': 2, 'trunk_sizes': [16], 'head_size': 8,
              'max_steps': 100, 'eval_every': 50, 'num_starts': 4}


def tiny_dataset(directory: str) -> str:
  """Random-behaviour cartpole episodes, 50 steps each, in DIRECTORY/dataset."""
  path = os.path.join(directory, 'dataset')
  make_dataset.make_dataset(
      make_dataset.GenerationConfig(task='cartpole_swingup', episodes=4,
                                    runs=1, behaviour='random',
                                    time_limit=0.5, num_shards=2),
      path, progress=False)
  return path


_SHARED = {}


def shared_tiny_dataset() -> str:
  """`tiny_dataset`, built once per test process and removed at its exit.

  Tests read it (a sweep's workdir goes elsewhere); none may write into it.
  conftest.py's `tiny_dataset` fixture is this same dataset.
  """
  if 'path' not in _SHARED:
    directory = tempfile.mkdtemp(prefix='ohs-test-tiny-dataset-')
    atexit.register(shutil.rmtree, directory, ignore_errors=True)
    _SHARED['path'] = tiny_dataset(directory)
  return _SHARED['path']


# One snapshot of each of these, trained by the sweep's learner code
# (`train_cell`) for TRAINED_STEPS updates on TRAINED_EPISODES random 40-step
# episodes; td3_bc is the documented plugin example.
TRAINED_ALGORITHMS = ('bc', 'crr', 'd4pg', 'td3_bc')
TRAINED_EPISODES = 4
TRAINED_LENGTH = 40
TRAINED_STEPS = 20
TRAINED_HPARAMS = dict(hidden_size=16, num_blocks=1, steps_per_call=10,
                       batch_size=32)


class TrainedSnapshots(NamedTuple):
  """What `trained_snapshots` built: read it, never write into it."""
  data: str  # the RL Unplugged shards (cartpole_swingup's spec)
  paths: Mapping[str, str]  # algorithm -> its snapshot directory


def trained_snapshots(directory: str) -> TrainedSnapshots:
  """Random episodes in DIRECTORY/data and a snapshot of each algorithm."""
  # pylint: disable=g-import-not-at-top
  import numpy as np
  from agents import training
  from agents.examples import td3_bc  # pylint: disable=unused-import
  from offline import dataset as dataset_lib
  from offline import rlu_format
  from offline import tf_dataset
  from tests import fake_episodes
  # pylint: enable=g-import-not-at-top
  rng = np.random.default_rng(0)
  data = os.path.join(directory, 'data')
  rlu_format.write_shards(
      data, [fake_episodes.random_episode(rng, TRAINED_LENGTH)
             for _ in range(TRAINED_EPISODES)])
  dataset = dataset_lib.load_dataset(data, 'cartpole_swingup')
  paths = {}
  for algorithm in TRAINED_ALGORITHMS:
    iterator = tf_dataset.make_iterator(dataset, batch_size=32, seed=0)
    ((_, path, steps),) = training.train_cell(
        task='cartpole_swingup', algorithm=algorithm, hparams=TRAINED_HPARAMS,
        snapshot_steps=[TRAINED_STEPS], iterator=iterator,
        cell_id=f'{algorithm}_c',
        cell_dir=os.path.join(directory, 'checkpoints', algorithm),
        policies_dir=os.path.join(directory, 'policies'))
    assert steps == TRAINED_STEPS, (algorithm, steps)
    paths[algorithm] = path
  return TrainedSnapshots(data, types.MappingProxyType(paths))


def shared_trained_snapshots() -> TrainedSnapshots:
  """`trained_snapshots`, built once per test process, removed at its exit.

  conftest.py's `trained_snapshots` fixture is this. Tests read the data and
  the snapshots (loading, FQE, ground truth, copying them); what they write
  (FQE critics, models, workdirs) goes under their own tmp_path.
  """
  if 'trained' not in _SHARED:
    directory = tempfile.mkdtemp(prefix='ohs-test-trained-')
    atexit.register(shutil.rmtree, directory, ignore_errors=True)
    _SHARED['trained'] = trained_snapshots(directory)
  return _SHARED['trained']


def run_until_finished(test_case, config, dataset, timeout=TIMEOUT):
  """Launches the sweep under test_mt and waits for its coordinator's end.

  Returns:
    The coordinator (its handle dereferenced: counts(), report_paths()).
  """
  program = program_lib.make_program(config, dataset, stop_program=False)
  (coordinator_node,) = program.groups['coordinator']
  coordinator_node.disable_run()
  lp.launch(program, launch_type='test_mt', test_case=test_case,
            serialize_py_nodes=False)
  coordinator = coordinator_node.create_handle().dereference()
  deadline = time.time() + timeout
  while not coordinator.is_finished():
    test_case.assertLess(time.time(), deadline, coordinator.counts())
    time.sleep(1.0)
  # Let idle workers receive `done` and return before the test's cleanup
  # stops the coordinator's server.
  time.sleep(3.0)
  return coordinator
