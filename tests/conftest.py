"""Fixtures the test files share, each built once per test run."""

import pytest

from tests import sweep_fixtures


@pytest.fixture(scope='session')
def tiny_dataset() -> str:
  """The tiny random cartpole_swingup dataset (4 episodes of 50 steps, 2
  shards): read it, never write into it."""
  return sweep_fixtures.shared_tiny_dataset()


@pytest.fixture(scope='session')
def trained_snapshots() -> sweep_fixtures.TrainedSnapshots:
  """A snapshot of each of bc, crr, d4pg and td3_bc trained by `train_cell`
  (20 updates) on 4 random cartpole_swingup episodes of 40 steps: read them,
  never write into them (copy them to tmp_path to change anything)."""
  return sweep_fixtures.shared_trained_snapshots()
