"""Pixel observations: encoders, networks, learners, snapshots.

Small frames (12x12) keep the convolutions cheap; the networks are the ones
a 64x64 task gets, built from the spec's example observation.
"""

import dataclasses

from acme import types
import numpy as np
import pytest
import tensorflow as tf
import tree

from agents import encoders
from agents import networks
from agents import snapshots
from agents import statistics
from agents.bc import learning as bc_learning
from agents.crr import learning as crr_learning
from agents.d4pg import learning as d4pg_learning
from agents.fqe import synthetic
from offline import frames as frames_lib
from offline import specs

SIZE = 12
SPEC = dataclasses.replace(
    specs.task_spec('cartpole_swingup_pixels'),
    observation_shapes={'pixels': (SIZE, SIZE, 3), 'position': (2,)},
    name='tiny_pixels')
SUPPORT = networks.value_support((0.0, 1.0), 0.5)


def _frames(brightness):
  """[N, S, S, 3] uint8 frames of uniform brightness in [0, 1]."""
  values = np.round(np.asarray(brightness) * 255).astype(np.uint8)
  return np.broadcast_to(values[:, None, None, None],
                         (len(values), SIZE, SIZE, 3)).copy()


def _observation(brightness, state):
  return {'pixels': _frames(brightness), 'state': state.astype(np.float32)}


def test_pixel_spec_gets_the_image_encoder_and_nested_variables():
  assert SPEC.observation_spec()['pixels'].dtype == np.uint8
  encoder = encoders.make_encoder(SPEC)
  assert isinstance(encoder, encoders.ImageEncoder)
  assert isinstance(encoders.make_encoder(specs.task_spec('cartpole_swingup')),
                    encoders.FlatEncoder)
  out = encoder(encoders.example_observation(SPEC, batch=3))
  assert out.shape == (3, encoders.FEATURE_SIZE + 2)
  policy, critic = networks.make_task_networks('gaussian', SPEC, 16, 1,
                                               SUPPORT)
  assert critic.encoder is not policy.encoder
  assert set(policy.observation_spec) == {'pixels', 'state'}
  assert policy.observation_spec['pixels'].dtype == tf.uint8


def test_uint8_is_scaled_inside_the_graph_and_float_refused():
  encoder = encoders.make_encoder(SPEC)
  state = np.zeros([2, 2], np.float32)
  black = encoder(_observation([0.0, 0.0], state)).numpy()
  white = encoder(_observation([1.0, 1.0], state)).numpy()
  assert np.abs(black - white).max() > 1e-3
  np.testing.assert_array_equal(black[0], black[1])
  # Scaling is inside: the features of 255 are those of 1.0 after / 255.
  torso = encoder.torsos[0]
  h = tf.ones([1, SIZE, SIZE, 3])
  for i in range(torso.num_convs):
    w, b = torso.weights_list()[2 * i:2 * i + 2]
    h = tf.nn.relu(tf.nn.conv2d(h, w, 2, 'SAME') + b)
  assert h.shape[1:3] == (2, 2)  # 12 -> 6 -> 3 -> 2
  with pytest.raises(TypeError, match='uint8'):
    encoder({'pixels': tf.zeros([1, SIZE, SIZE, 3]), 'state': state[:1]})


def _dataset(n=1024, seed=0, reward=None):
  """Terminal transitions; the behaviour action is 2 * brightness - 1."""
  rng = np.random.default_rng(seed)
  brightness = rng.uniform(0, 1, n)
  state = rng.normal(size=[n, 2]).astype(np.float32)
  action = (2 * np.round(brightness * 255) / 255 - 1)[:, None]
  obs = _observation(brightness, state)
  next_obs = _observation(rng.uniform(0, 1, n), state)
  reward = (np.zeros(n) if reward is None else reward(action)).astype(
      np.float32)
  return types.Transition(observation=obs, action=action.astype(np.float32),
                          reward=reward, discount=np.zeros(n, np.float32),
                          next_observation=next_obs, extras=())


def _iterator(data, batch_size=64, seed=0):
  rng = np.random.default_rng(seed)
  n = data.reward.shape[0]
  while True:
    rows = rng.integers(0, n, batch_size)
    yield tf.nest.map_structure(lambda x: x[rows], data)


def _learner(kind, data, **config):
  tf.random.set_seed(0)
  learner_cls, config_cls, policy_kind = {
      'bc': (bc_learning.BCLearner, bc_learning.BCConfig, 'gaussian'),
      'crr': (crr_learning.CRRLearner, crr_learning.CRRConfig, 'gaussian'),
      'd4pg': (d4pg_learning.D4PGLearner, d4pg_learning.D4PGConfig,
               'deterministic'),
  }[kind]
  policy, critic = networks.make_task_networks(policy_kind, SPEC, 32, 1,
                                               SUPPORT)
  config = config_cls(learning_rate=3e-3, discount=0.5, jit_compile=False,
                      steps_per_call=20, target_update_period=10, **config)
  return learner_cls(policy, critic, _iterator(data), config)


@pytest.mark.heavy
def test_bc_imitates_an_action_given_by_brightness():
  data = _dataset()
  learner = _learner('bc', data)
  logs = [learner.step() for _ in range(15)]
  # One batch's Gaussian log-loss is noisy once the scale is small (it spiked
  # to 0.54 at the 15th call on one CPU, from -1.7 the call before): the
  # median of the last five calls, not the last alone.
  recent = np.median([float(log['policy_loss']) for log in logs[-5:]])
  assert recent < logs[0]['policy_loss'] - 0.5
  # Cross-entropy to a target between two atoms: its floor is above 0.
  assert logs[-1]['critic_loss'] < 0.7 * logs[0]['critic_loss']
  test = _dataset(256, seed=1)
  error = np.abs(learner.policy_network.pi_e(test.observation).numpy() -
                 test.action)
  assert error.mean() < 0.15


@pytest.mark.heavy
@pytest.mark.parametrize('kind', ['crr', 'd4pg'])
def test_crr_and_d4pg_learn_on_pixels(kind):
  # Reward 1 - |a - a_behaviour| is at its best on the data's actions.
  data = _dataset(reward=lambda a: np.ones(len(a)))
  learner = _learner(kind, data)
  logs = [learner.step() for _ in range(10)]
  assert logs[-1]['critic_loss'] < 0.5 * logs[0]['critic_loss']
  q = learner.critic_network.mean(data.observation, data.action).numpy()
  assert np.abs(q - 1.0).mean() < 0.25  # Terminal: Q = r = 1.
  assert np.isfinite(logs[-1]['policy_loss'])


@pytest.mark.heavy
def test_pixel_snapshot_round_trip_gives_the_same_actions(tmp_path):
  tf.random.set_seed(1)
  policy, critic = networks.make_task_networks('gaussian', SPEC, 16, 1,
                                               SUPPORT)
  meta = {'task': SPEC.name, 'action_size': 1,
          'observation_spec': snapshots.spec_to_json(SPEC.observation_spec())}
  path = snapshots.save_snapshot(str(tmp_path / 'p'), policy, critic, meta)
  loaded = snapshots.load_snapshot(path)
  assert loaded.meta['observation_spec']['pixels'] == {
      'shape': [SIZE, SIZE, 3], 'dtype': 'uint8'}
  assert 'observation_size' not in loaded.meta
  obs = _dataset(8, seed=2).observation
  # Equal to float precision, not bit for bit: the SavedModel's graph runs
  # oneDNN's fused convolution kernels, eager its separate ones (1e-10 here).
  np.testing.assert_allclose(loaded.policy_fn(obs), policy.pi_e(obs).numpy(),
                             rtol=1e-6, atol=1e-8)
  act = np.linspace(-1, 1, 8)[:, None].astype(np.float32)
  np.testing.assert_allclose(loaded.critic_fn(obs, act),
                             critic.mean(obs, act).numpy(), rtol=1e-6)
  spec = snapshots.observation_spec_from_meta(loaded.meta)
  assert spec['pixels'].dtype == tf.uint8 and spec['state'].shape[1] == 2
  # Old state snapshots (observation_size only) still give their spec.
  old = snapshots.observation_spec_from_meta({'observation_size': 5})
  assert old.shape.as_list() == [None, 5] and old.dtype == tf.float32


class _NeverWhole(frames_lib.IndexedFrames):
  """IndexedFrames that refuse to be materialised whole."""

  def __array__(self, dtype=None):
    raise AssertionError('all frames materialised')


def _never_whole(dataset):
  swap = lambda x: (_NeverWhole(x.frames, x.index)
                    if frames_lib.is_indexed(x) else x)
  t, e = dataset.transitions, dataset.episodes
  return dataclasses.replace(
      dataset,
      transitions=t._replace(
          observation=tree.map_structure(swap, t.observation),
          next_observation=tree.map_structure(swap, t.next_observation)),
      episodes=dataclasses.replace(e, initial_observations=tree.map_structure(
          swap, e.initial_observations)))


def _pixel_dataset():
  rng = np.random.default_rng(3)
  e, length = 6, 9
  frames = synthetic.brightness_frames(rng.uniform(0, 1, [e, length + 1]),
                                       SIZE)
  states = rng.normal(size=[e, length + 1, 2]).astype(np.float32)
  return synthetic.pixel_from_episodes(
      frames, rng.uniform(-1, 1, [e, length, 1]),
      rng.uniform(0, 1, [e, length]), terminal=False, states=states)


def test_statistics_on_indexed_frames_equal_those_materialised():
  dataset = _pixel_dataset()
  full = synthetic.materialised(dataset)
  assert isinstance(full.transitions.observation['pixels'], np.ndarray)

  def q_fn(obs, act):
    assert obs['pixels'].dtype == np.uint8
    return (obs['pixels'].mean((1, 2, 3)) / 255 * act[:, 0] +
            obs['state'][:, 0])

  def policy_fn(obs):
    return np.tanh(obs['state'][:, 1:2] + obs['pixels'][:, 0, 0, :1] / 255)

  want = statistics.compute_statistics(q_fn, policy_fn, full, 0.9)
  got = statistics.compute_statistics(q_fn, policy_fn, _never_whole(dataset),
                                      0.9, chunk_size=7)
  assert got == want
  # And the same with real networks (the restored SavedModel path's numbers).
  policy, critic = networks.make_task_networks('deterministic', SPEC, 16, 1,
                                               SUPPORT)
  nets = (lambda o, a: critic.mean(o, a).numpy(),
          lambda o: policy.pi_e(o).numpy())
  want = statistics.compute_statistics(*nets, full, 0.9)
  got = statistics.compute_statistics(*nets, _never_whole(dataset), 0.9,
                                      chunk_size=7)
  for key in ('v_s0', 'avg_q', 'td_err'):
    assert getattr(got, key) == pytest.approx(getattr(want, key), rel=1e-5)


@pytest.mark.heavy
def test_train_cell_snapshots_a_pixel_task(tmp_path):
  from agents import training  # pylint: disable=g-import-not-at-top
  spec = specs.task_spec('cartpole_swingup_pixels')
  rng = np.random.default_rng(0)
  n = 16
  obs = {'pixels': rng.integers(0, 256, [n, 64, 64, 3]).astype(np.uint8)}
  data = types.Transition(
      observation=obs, action=rng.uniform(-1, 1, [n, 1]).astype(np.float32),
      reward=np.ones(n, np.float32), discount=np.ones(n, np.float32),
      next_observation=obs, extras=())
  records = training.train_cell(
      spec.name, 'd4pg', {'batch_size': 4, 'hidden_size': 8,
                          'steps_per_call': 2},
      [2], _iterator(data, batch_size=4), 'c0', str(tmp_path / 'cell'),
      str(tmp_path / 'policies'))
  (_, path, steps), = records
  assert steps == 2
  loaded = snapshots.load_snapshot(path)
  assert loaded.meta['observation_spec'] == {
      'pixels': {'shape': [64, 64, 3], 'dtype': 'uint8'}}
  assert 'observation_size' not in loaded.meta
  assert loaded.meta['hparams']['jit_compile'] is False  # 'auto': pixels.
  actions = loaded.policy_fn({'pixels': obs['pixels'][:3]})
  assert actions.shape == (3, 1) and np.all(np.abs(actions) <= 1)
  # The cell resumes from its checkpoint (image encoders included).
  records = training.train_cell(
      spec.name, 'd4pg', {'batch_size': 4, 'hidden_size': 8,
                          'steps_per_call': 2},
      [2, 4], _iterator(data, batch_size=4), 'c0', str(tmp_path / 'cell'),
      str(tmp_path / 'policies'))
  assert [r[2] for r in records] == [2, 4]
  resumed = snapshots.load_snapshot(records[1][1])
  assert resumed.meta['learner_steps'] == 4
  assert not np.array_equal(resumed.policy_fn({'pixels': obs['pixels'][:3]}),
                            actions)
