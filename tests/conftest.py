"""Fixtures the test files share, each built once per test run."""

import pytest

from tests import sweep_fixtures


@pytest.fixture(scope='session')
def tiny_dataset() -> str:
  """The tiny random cartpole_swingup dataset (4 episodes of 50 steps, 2
  shards): read it, never write into it."""
  return sweep_fixtures.shared_tiny_dataset()
