"""evaluation.ground_truth and batched_env: returns, seeds, batching, specs."""

import json
import sys
import types

from acme.wrappers import canonical_spec
import dm_env
from dm_env import specs as dm_specs
import numpy as np
import pytest

from evaluation import batched_env
from evaluation import ground_truth
from offline import environments
from offline import observations
from offline import specs

CARTPOLE = 'cartpole_swingup'
SEED = specs.GROUND_TRUTH_SEED_BASE


class _FakeEnvironment(dm_env.Environment):
  """Known rewards: reward_t = the action; episode length set by the seed.

  Observations: {'step': t, 'offset': (seed - SEED) / 10} (so sorted keys put
  'offset' first). Episodes of seed SEED + i last 3 + (i % 2) steps.
  """

  def __init__(self, seed):
    self._offset = (seed - SEED) / 10.0
    self._length = 3 + (seed - SEED) % 2
    self._t = 0

  def _observation(self):
    return {'step': np.float32(self._t),
            'offset': np.full([1], self._offset, np.float32)}

  def reset(self):
    self._t = 0
    return dm_env.restart(self._observation())

  def step(self, action):
    self._t += 1
    reward = float(action[0])
    if self._t == self._length:
      return dm_env.truncation(reward, self._observation())
    return dm_env.transition(reward, self._observation())

  def observation_spec(self):
    return {'step': dm_specs.Array((), np.float32),
            'offset': dm_specs.Array((1,), np.float32)}

  def action_spec(self):
    return dm_specs.BoundedArray((1,), np.float32, -1.0, 1.0)


def _offset_policy(observations):
  """Action = the 'offset' column (the first in sorted key order)."""
  return observations[:, :1]


def _sine_policy(action_size):
  """Deterministic and row-wise (so batch-invariant), and far from zero."""
  return lambda o: np.sin(3.0 * o[:, :action_size] + 0.3)


def _reference_returns(policy_fn, task, seeds, discount, time_limit):
  """The naive loop: one fresh wrapped environment per episode."""
  discounted, undiscounted = [], []
  for seed in seeds:
    env = environments.make_environment(task, seed, time_limit)
    timestep = env.reset()
    g, u, weight = 0.0, 0.0, 1.0
    while not timestep.last():
      obs = observations.flatten_observation(timestep.observation)[None]
      action = np.asarray(policy_fn(obs), np.float32)[0]
      timestep = env.step(action)
      g += weight * float(timestep.reward)
      u += float(timestep.reward)
      weight *= discount
    discounted.append(g)
    undiscounted.append(u)
  return np.array(discounted), np.array(undiscounted)


def test_discounted_return_matches_hand_computation():
  gamma = 0.9
  result = ground_truth.ground_truth_return(
      _offset_policy, 'fake', num_episodes=5, discount=gamma, num_envs=2,
      environment_factory=_FakeEnvironment)
  # Episode i: reward i/10 for 3 + i % 2 steps (float32 rewards).
  rewards = [np.float64(np.float32(i / 10.0)) for i in range(5)]
  lengths = [3, 4, 3, 4, 3]
  want = [r * sum(gamma**t for t in range(n))
          for r, n in zip(rewards, lengths)]
  np.testing.assert_allclose(result.discounted_returns, want, rtol=1e-12)
  np.testing.assert_allclose(result.undiscounted_returns,
                             [r * n for r, n in zip(rewards, lengths)],
                             rtol=1e-12)
  np.testing.assert_array_equal(result.episode_lengths, lengths)
  np.testing.assert_array_equal(result.seeds, SEED + np.arange(5))
  # Episode 1: 0.1 * (1 + 0.9 + 0.81 + 0.729) = 0.3439.
  assert result.discounted_returns[1] == pytest.approx(0.3439, abs=1e-7)
  assert result.mean == pytest.approx(np.mean(want))
  assert result.stderr == pytest.approx(np.std(want, ddof=1) / np.sqrt(5))
  assert result.env_steps == 17
  assert result.num_envs == 2


def test_discount_zero_and_one():
  kwargs = dict(num_episodes=3, environment_factory=_FakeEnvironment)
  zero = ground_truth.ground_truth_return(_offset_policy, 'fake',
                                          discount=0.0, **kwargs)
  one = ground_truth.ground_truth_return(_offset_policy, 'fake',
                                         discount=1.0, **kwargs)
  np.testing.assert_allclose(zero.discounted_returns, [0.0, 0.1, 0.2],
                             rtol=1e-6)
  np.testing.assert_array_equal(one.discounted_returns,
                                one.undiscounted_returns)


def test_same_seed_same_returns_other_seed_other_returns():
  policy = _sine_policy(1)
  run = lambda seed: ground_truth.ground_truth_return(
      policy, CARTPOLE, num_episodes=3, seed=seed, num_envs=2,
      time_limit=0.5)
  a, b, c = run(SEED), run(SEED), run(SEED + 3)
  np.testing.assert_array_equal(a.discounted_returns, b.discounted_returns)
  assert len(set(a.discounted_returns)) == 3  # Episodes differ by seed.
  assert not set(a.discounted_returns) & set(c.discounted_returns)
  np.testing.assert_array_equal(c.seeds, SEED + 3 + np.arange(3))


def test_batched_equals_one_at_a_time_and_the_naive_loop():
  policy = _sine_policy(1)
  kwargs = dict(num_episodes=5, time_limit=0.5, discount=0.95)
  batched = ground_truth.ground_truth_return(
      policy, CARTPOLE, num_envs=5, **kwargs)
  refilled = ground_truth.ground_truth_return(
      policy, CARTPOLE, num_envs=2, **kwargs)
  single = ground_truth.ground_truth_return(
      policy, CARTPOLE, num_envs=1, **kwargs)
  for other in (refilled, single):
    np.testing.assert_array_equal(batched.discounted_returns,
                                  other.discounted_returns)
    np.testing.assert_array_equal(batched.undiscounted_returns,
                                  other.undiscounted_returns)
  disc, undisc = _reference_returns(policy, CARTPOLE, batched.seeds, 0.95,
                                    0.5)
  np.testing.assert_array_equal(batched.discounted_returns, disc)
  np.testing.assert_array_equal(batched.undiscounted_returns, undisc)
  np.testing.assert_array_equal(batched.episode_lengths, [50] * 5)
  assert batched.undiscounted_mean > 0.1  # Real rewards, not zeros.


def test_policy_sees_flat_sorted_float32_observations():
  seen = []

  def policy(observations):
    seen.append(observations.copy())
    return np.zeros((len(observations), 1))

  ground_truth.ground_truth_return(policy, CARTPOLE, num_episodes=1,
                                   time_limit=0.1)
  env = environments.make_environment(CARTPOLE, SEED, 0.1)
  first = observations.flatten_observation(env.reset().observation)
  assert seen[0].dtype == np.float32 and seen[0].shape == (1, 5)
  np.testing.assert_array_equal(seen[0][0], first)
  assert len(seen) == 10  # One call per step of the 10-step episode.


def test_batched_action_mapping_is_the_canonical_wrappers():
  # Bounds other than [-1, 1] (every suite task's), so scaling shows.
  spec = dm_specs.BoundedArray((3,), np.float32, [-2.0, 0.0, 0.5],
                               [2.0, 3.0, 0.75])
  actions = np.random.RandomState(0).uniform(-1.5, 1.5, (7, 3)).astype(
      np.float32)
  got = batched_env.CanonicalActions(spec)(actions)
  want = np.stack([canonical_spec._scale_nested_action(a, spec, clip=True)
                   for a in actions])
  assert got.dtype == np.float32
  np.testing.assert_array_equal(got, want)
  assert got[:, 0].min() >= -2.0 and got[:, 2].max() <= 0.75  # Clipped.


def test_wrong_action_size_is_refused():
  with pytest.raises(ground_truth.PolicySpecError,
                     match=r'actions of shape \(2, 3\).*cartpole_swingup'):
    ground_truth.ground_truth_return(
        lambda o: np.zeros((len(o), 3), np.float32), CARTPOLE,
        num_episodes=2, time_limit=0.1)


def test_wrong_observation_size_is_refused():
  weights = np.zeros((17, 1), np.float32)  # A cheetah_run-sized policy.
  with pytest.raises(ground_truth.PolicySpecError) as info:
    ground_truth.ground_truth_return(
        lambda o: o @ weights, CARTPOLE, num_episodes=1, time_limit=0.1)
  message = str(info.value)
  assert 'shape (1, 5)' in message and message.count('. ') == 0
  assert isinstance(info.value, ValueError)


def test_non_finite_actions_are_refused():
  with pytest.raises(ground_truth.NonFiniteActionError, match='non-finite'):
    ground_truth.ground_truth_return(
        lambda o: np.full((len(o), 1), np.nan), CARTPOLE, num_episodes=1,
        time_limit=0.1)


@pytest.mark.parametrize('kwargs, match', [
    (dict(seed=5), 'seed=5'),
    (dict(seed=2**32 - 2), 'largest environment seed'),
    (dict(num_episodes=0), 'num_episodes=0'),
    (dict(num_envs=0), 'num_envs=0'),
    (dict(discount=1.5), 'discount=1.5'),
])
def test_bad_arguments_are_refused(kwargs, match):
  with pytest.raises(ground_truth.GroundTruthError, match=match):
    ground_truth.ground_truth_return(
        _offset_policy, 'fake', environment_factory=_FakeEnvironment,
        **{'num_episodes': 3, **kwargs})


def test_unknown_task_is_refused():
  with pytest.raises(specs.UnknownTaskError, match='cartpole_swingup'):
    ground_truth.ground_truth_return(_offset_policy, 'cartpole_tumble')


def test_to_dict_is_json_and_round_trips():
  result = ground_truth.ground_truth_return(
      _offset_policy, 'fake', num_episodes=4, discount=0.9,
      environment_factory=_FakeEnvironment)
  d = json.loads(json.dumps(result.to_dict()))
  assert d['mean'] == pytest.approx(result.mean)
  assert d['seeds'] == [SEED, SEED + 1, SEED + 2, SEED + 3]
  back = ground_truth.GroundTruth.from_dict(d)
  np.testing.assert_array_equal(back.discounted_returns,
                                result.discounted_returns)
  assert back.stderr == pytest.approx(result.stderr)
  single = ground_truth.ground_truth_return(
      _offset_policy, 'fake', num_episodes=1,
      environment_factory=_FakeEnvironment)
  assert single.to_dict()['stderr'] is None  # NaN is not JSON.


def test_progress_counts_episodes():
  calls = []
  ground_truth.ground_truth_return(
      _offset_policy, 'fake', num_episodes=3, num_envs=2,
      environment_factory=_FakeEnvironment,
      progress=lambda done, total: calls.append((done, total)))
  assert calls == [(1, 3), (2, 3), (3, 3)]


class _FakeSnapshot:

  def __init__(self, meta, policy_fn):
    self.meta = meta
    self.policy_fn = policy_fn


@pytest.fixture
def fake_snapshots(monkeypatch):
  """Replaces agents.snapshots with one that serves snapshots from a dict."""
  store = {}
  module = types.ModuleType('agents.snapshots')
  module.load_snapshot = lambda path: store[path]
  monkeypatch.setitem(sys.modules, 'agents.snapshots', module)
  import agents  # pylint: disable=g-import-not-at-top
  monkeypatch.setattr(agents, 'snapshots', module, raising=False)
  return store


def _meta(**overrides):
  meta = dict(task=CARTPOLE, algorithm='bc', hparams={}, learner_steps=10,
              observation_size=5, action_size=1, discount=0.9, cell_id='c0')
  meta.update(overrides)
  return meta


def test_snapshot_uses_its_task_and_discount(fake_snapshots):
  policy = _sine_policy(1)
  fake_snapshots['p/0'] = _FakeSnapshot(_meta(), policy)
  result = ground_truth.ground_truth_of_snapshot(
      'p/0', num_episodes=2, time_limit=0.2)
  direct = ground_truth.ground_truth_return(
      policy, CARTPOLE, num_episodes=2, discount=0.9, time_limit=0.2)
  assert result.task == CARTPOLE and result.discount == 0.9
  np.testing.assert_array_equal(result.discounted_returns,
                                direct.discounted_returns)


def test_snapshot_of_another_task_is_refused(fake_snapshots):
  fake_snapshots['p/1'] = _FakeSnapshot(
      _meta(task='cheetah_run', observation_size=17, action_size=6),
      _sine_policy(6))
  with pytest.raises(ground_truth.PolicySpecError) as info:
    ground_truth.ground_truth_of_snapshot('p/1', task=CARTPOLE,
                                          num_episodes=1)
  message = str(info.value)
  assert message.startswith('Snapshot p/1 takes observations of size 17')
  assert 'task cartpole_swingup has observations of size 5' in message
  assert message.endswith('trained on.') and message.count('. ') == 0


def test_tf_policy_same_seed_same_returns():
  tf = pytest.importorskip('tensorflow')
  snt = pytest.importorskip('sonnet')
  tf.random.set_seed(1)
  net = snt.nets.MLP([16, 1], activation=tf.tanh, activate_final=True)
  pi_e = tf.function(net, input_signature=[tf.TensorSpec([None, 5])])
  policy = lambda o: pi_e(o).numpy()
  run = lambda: ground_truth.ground_truth_return(
      policy, CARTPOLE, num_episodes=5, num_envs=3, time_limit=0.3)
  a, b = run(), run()
  np.testing.assert_array_equal(a.discounted_returns, b.discounted_returns)
  assert a.policy_time_s > 0.0 and a.wall_time_s > a.policy_time_s
  assert np.all(a.discounted_returns > 0.0)


def test_pixel_snapshot_spec_is_checked_leaf_by_leaf():
  pixels = {'pixels': {'shape': [64, 64, 3], 'dtype': 'uint8'}}
  ground_truth.check_snapshot_spec(
      'cartpole_swingup_pixels', {'observation_spec': pixels,
                                  'action_size': 1})
  # A state snapshot of the same physics does not take frames.
  with pytest.raises(ground_truth.PolicySpecError) as info:
    ground_truth.check_snapshot_spec(
        'cartpole_swingup_pixels', _meta(), what='Snapshot p/2')
  assert str(info.value).startswith(
      'Snapshot p/2 takes observations of size 5 and returns actions of size '
      '1, but task cartpole_swingup_pixels has observations {pixels: uint8 '
      '[64, 64, 3]}')
  # Frames of another size are another task.
  small = {'pixels': {'shape': [32, 32, 3], 'dtype': 'uint8'}}
  with pytest.raises(ground_truth.PolicySpecError, match='32, 32, 3'):
    ground_truth.check_snapshot_spec(
        'cartpole_swingup_pixels', {'observation_spec': small,
                                    'action_size': 1})
