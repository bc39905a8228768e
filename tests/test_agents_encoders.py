"""The observation encoder: the one place observations become network inputs."""

import numpy as np
import pytest
import sonnet as snt
import tensorflow as tf

from agents import encoders
from agents import networks
from agents.fqe import stacked
from offline import observations
from offline import specs


def test_flat_observations_pass_unchanged():
  observation = tf.random.normal([4, 5])
  assert encoders.FlatEncoder()(observation) is observation


def test_nested_observations_flatten_like_the_dataset():
  rng = np.random.default_rng(0)
  observation = {'velocity': rng.normal(size=[3, 2]).astype(np.float32),
                 'position': rng.normal(size=[3, 3]).astype(np.float32),
                 'arm_pos': rng.normal(size=[3, 4, 2]).astype(np.float32),
                 'touch': rng.integers(0, 255, [3, 1]).astype(np.uint8)}
  encoded = encoders.make_encoder(specs.task_spec('cartpole_swingup'))(
      {k: tf.constant(v) for k, v in observation.items()})
  assert encoded.dtype == tf.float32
  np.testing.assert_array_equal(
      encoded.numpy(), observations.flatten_observation(observation, batch_dims=1))


def test_repeat_is_sample_major_for_tensors_and_nests():
  observation = tf.reshape(tf.range(6.), [3, 2])
  repeated = encoders.repeat(observation, 2)
  np.testing.assert_array_equal(repeated.numpy(),
                                np.tile(observation.numpy(), [2, 1]))
  nested = encoders.repeat({'a': observation, 'b': observation[:, :1]}, 4)
  assert nested['a'].shape == (12, 2) and nested['b'].shape == (12, 1)
  assert int(encoders.batch_size({'a': observation})) == 3


def test_networks_encode_first():
  support = networks.value_support((0.0, 1.0), 0.9)
  policy, critic = networks.make_task_networks(
      'deterministic', specs.task_spec('cartpole_swingup'), 8, 1, support)
  assert isinstance(policy.encoder, encoders.FlatEncoder)
  assert critic.encoder is not policy.encoder  # One encoder per network.
  obs = tf.random.normal([2, 5])
  act = tf.zeros([2, 1])
  np.testing.assert_allclose(policy(obs).numpy(), policy(obs.numpy()).numpy())
  np.testing.assert_allclose(critic.mean(obs, act).numpy(),
                             critic.mean(obs.numpy(), act).numpy())


class _LearntEncoder(encoders.ObservationEncoder):

  def __init__(self):
    super().__init__(name='learnt_encoder')
    self._linear = snt.Linear(5)

  def __call__(self, observation):
    return self._linear(observation)


def test_stacked_critics_refuse_an_encoder_with_variables():
  support = networks.value_support((0.0, 1.0), 0.9)
  critic = networks.Critic(8, 1, support, encoder=_LearntEncoder())
  networks.create_variables(None, critic, 5, 1)
  with pytest.raises(ValueError, match='has variables'):
    stacked.StackedCritic.from_critics([critic], 8, 1)
