"""A grid cell's policy depends on the dataset, the grid and the seed only.

Not on which worker trains it, how many there are, or what ran before in the
process (the sweep's learner workers train cell after cell).
"""

from acme import types
import numpy as np
import pytest
import tensorflow as tf

from agents import snapshots
from agents import training
from offline import rlu_format
import fake_episodes  # tests/fake_episodes.py
from offline import dataset as dataset_lib
from offline import tf_dataset

TASK = 'cartpole_swingup'
HPARAMS = dict(hidden_size=16, num_blocks=1, steps_per_call=10, batch_size=32,
               learning_rate=1e-3)


def _train(dataset, algorithm, root, name):
  iterator = tf_dataset.make_iterator(dataset, batch_size=32, seed=0)
  ((_, path, _),) = training.train_cell(
      task=TASK, algorithm=algorithm, hparams=HPARAMS, snapshot_steps=[40],
      iterator=iterator, cell_id=f'{algorithm}_{name}',
      cell_dir=str(root / name), policies_dir=str(root / 'policies'))
  snapshot = snapshots.load_snapshot(path)
  obs = dataset.transitions.observation
  return (snapshot.policy_fn(obs),
          snapshot.critic_fn(obs, dataset.transitions.action))


@pytest.mark.heavy
def test_a_cell_trains_the_same_whatever_ran_before(tmp_path):
  rlu_format.write_shards(str(tmp_path / 'data'),
                          [fake_episodes.random_episode(
                              np.random.default_rng(i), 30) for i in range(4)])
  dataset = dataset_lib.load_dataset(str(tmp_path / 'data'), TASK)
  first = _train(dataset, 'crr', tmp_path, 'alone')
  _train(dataset, 'd4pg', tmp_path, 'other')  # another cell on the same worker
  tf.random.set_seed(1234)  # and whatever it left in TensorFlow's state
  np.random.seed(99)
  again = _train(dataset, 'crr', tmp_path, 'after')
  for a, b in zip(first, again):
    np.testing.assert_array_equal(a, b)


def test_batches_depend_on_the_seed_and_the_step_only():
  transitions = types.Transition(
      observation=np.arange(100, dtype=np.float32)[:, None],
      action=np.zeros([100, 1], np.float32), reward=np.zeros(100, np.float32),
      discount=np.ones(100, np.float32),
      next_observation=np.zeros([100, 1], np.float32), extras=())
  def batches(seed):
    it = tf_dataset.make_iterator(transitions, batch_size=8, seed=seed)
    return np.stack([next(it).observation.numpy()[:, 0] for _ in range(3)])
  tf.random.set_seed(1)
  a = batches(0)
  tf.random.set_seed(2)
  assert np.array_equal(a, batches(0))
  assert not np.array_equal(a, batches(1))
  assert a.min() >= 0 and a.max() <= 99
