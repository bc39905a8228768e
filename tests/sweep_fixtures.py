"""What the tests that run a whole sweep share: a tiny dataset, a test_mt run."""

import atexit
import os
import shutil
import tempfile
import time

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
