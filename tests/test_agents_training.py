"""Snapshots, the registry and train_cell (the sweep's code path)."""

import csv
import json
import os

import numpy as np
import pytest
import tensorflow as tf
from acme import types

from agents import bc
from agents import networks
from agents import registry
from agents import snapshots
from agents import training
from offline import specs
from offline import tf_dataset

TASK = 'cartpole_swingup'
SPEC = specs.task_spec(TASK)
# Small and fast; jit_compile 'auto' (the default) leaves these short runs
# without XLA, whose compiling costs more than a few steps.
HPARAMS = dict(hidden_size=16, num_blocks=1, steps_per_call=4)


def _transitions(n=512, seed=0):
  rng = np.random.RandomState(seed)
  obs = SPEC.observation_size
  return types.Transition(
      observation=rng.randn(n, obs).astype(np.float32),
      action=rng.uniform(-1, 1, (n, SPEC.action_size)).astype(np.float32),
      reward=rng.rand(n).astype(np.float32),
      discount=np.ones(n, np.float32),
      next_observation=rng.randn(n, obs).astype(np.float32), extras=())


def _iterator(seed=0):
  return tf_dataset.make_iterator(_transitions(), batch_size=32, seed=seed)


@pytest.mark.parametrize('policy_kind,distributional', [
    ('gaussian', True), ('deterministic', True), ('deterministic', False)])
def test_reloaded_snapshot_matches_live_networks(tmp_path, policy_kind,
                                                 distributional):
  support = networks.value_support((0.0, 1.0), 0.99)
  policy, q = networks.make_networks(policy_kind, SPEC.observation_size,
                                     SPEC.action_size, 16, 1, support,
                                     distributional=distributional)
  meta = {'task': TASK, 'algorithm': 'x', 'hparams': {}, 'learner_steps': 3,
          'observation_size': SPEC.observation_size,
          'action_size': SPEC.action_size, 'discount': 0.99, 'cell_id': 'c'}
  path = str(tmp_path / 'policies' / 'c-3')
  snapshots.save_snapshot(path, policy, q, meta)
  assert sorted(os.listdir(tmp_path / 'policies')) == ['c-3']  # No temp dir.
  loaded = snapshots.load_snapshot(path)
  obs = _transitions(64).observation
  act = np.random.RandomState(1).uniform(-1, 1, (64, 1)).astype(np.float32)
  np.testing.assert_allclose(loaded.policy_fn(obs),
                             policy.pi_e(obs).numpy(), rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(loaded.critic_fn(obs, act),
                             q.mean(obs, act).numpy(), rtol=1e-5, atol=1e-5)
  assert loaded.critic_fn(obs, act).shape == (64,)
  assert loaded.meta['learner_steps'] == 3
  assert loaded.meta['critic_distributional'] == distributional
  if distributional:
    np.testing.assert_allclose(loaded.critic_logits_tf(obs, act).numpy(),
                               q.logits(obs, act).numpy(), rtol=1e-5,
                               atol=1e-5)
  else:
    assert loaded.critic_logits_tf is None

  # The TF callables work inside a graph (as FQE uses them).
  @tf.function
  def q_of_pi(o):
    return loaded.critic_tf(o, loaded.policy_tf(o))

  np.testing.assert_allclose(q_of_pi(obs).numpy(),
                             q.mean(obs, policy.pi_e(obs)).numpy(),
                             rtol=1e-5, atol=1e-5)


def test_load_snapshot_of_incomplete_directory_says_so(tmp_path):
  os.makedirs(tmp_path / 'p' / 'policy')
  with pytest.raises(snapshots.SnapshotError, match='not a complete'):
    snapshots.load_snapshot(str(tmp_path / 'p'))


def test_registry_has_paper_axes_and_clear_errors():
  assert registry.names()[:3] == ['bc', 'crr', 'd4pg']
  crr_spec = registry.get('crr')
  assert crr_spec.axes['beta'] == (0.1, 10.0)
  assert crr_spec.axes['hidden_size'] == (64, 1024)
  assert crr_spec.axes['num_blocks'] == (1, 5)
  assert crr_spec.axes['learning_rate'] == (1e-3, 1e-5)
  resolved = crr_spec.resolve({'beta': 10.0})
  assert (resolved['crr_mode'], resolved['batch_size']) == ('exp', 256)
  assert resolved['beta'] == 10.0
  with pytest.raises(ValueError, match='Unknown hyperparameter'):
    registry.get('bc').resolve({'beta': 1.0})
  with pytest.raises(registry.UnknownAlgorithmError, match='bc, crr, d4pg'):
    registry.get('sac')
  assert resolved['jit_compile'] == 'auto'
  assert registry.resolve_jit('auto', registry.AUTO_JIT_MIN_STEPS) is True
  assert registry.resolve_jit('auto', 40) is False
  assert registry.resolve_jit(False, 10**6) is False
  with pytest.raises(ValueError, match='jit_compile'):
    registry.resolve_jit('yes', 10)


def _read_log(cell_dir):
  with open(training.learner_log_path(cell_dir)) as f:
    return list(csv.DictReader(f))


@pytest.mark.heavy
def test_resumed_cell_continues_its_step_count(tmp_path):
  cell_dir, policies = str(tmp_path / 'cell'), str(tmp_path / 'policies')
  seen = []
  first = training.train_cell(
      TASK, 'd4pg', HPARAMS, [4], _iterator(), 'd4pg-0', cell_dir, policies,
      on_snapshot=lambda *args: seen.append(args))
  assert first == [('d4pg-0-4', os.path.join(policies, 'd4pg-0-4'), 4)]
  mtime = os.path.getmtime(os.path.join(policies, 'd4pg-0-4', 'snapshot.json'))
  # A new process would build the learner again; it restores step 4.
  second = training.train_cell(
      TASK, 'd4pg', HPARAMS, [4, 8], _iterator(1), 'd4pg-0', cell_dir,
      policies, on_snapshot=lambda *args: seen.append(args))
  assert [r[2] for r in second] == [4, 8]
  assert [s[0] for s in seen] == ['d4pg-0-4', 'd4pg-0-4', 'd4pg-0-8']
  # The existing snapshot was kept, not rewritten.
  assert os.path.getmtime(
      os.path.join(policies, 'd4pg-0-4', 'snapshot.json')) == mtime
  steps = [int(row['steps']) for row in _read_log(cell_dir)]
  assert steps == [4, 8]  # 4, then 4 + 4: resumed, not restarted at 0.
  meta = snapshots.load_snapshot(second[-1][1]).meta
  assert meta['learner_steps'] == 8
  assert meta['cell_id'] == 'd4pg-0'
  assert meta['algorithm'] == 'd4pg'
  assert meta['observation_size'] == SPEC.observation_size
  assert meta['hparams']['hidden_size'] == 16
  assert meta['hparams']['jit_compile'] is False  # 'auto' for 8 steps.
  with open(os.path.join(second[-1][1], 'snapshot.json')) as f:
    assert json.load(f)['discount'] == 0.99


def test_batches_from_a_start_step_continue_the_sequence():
  whole = [b.observation.numpy() for _, b in zip(range(7), _iterator())]
  later = tf_dataset.make_iterator(_transitions(), batch_size=32, seed=0,
                                   start_step=4)
  for expected, got in zip(whole[4:], later):
    np.testing.assert_array_equal(got.observation.numpy(), expected)
  assert not np.array_equal(whole[0], whole[4])  # the batches do differ


@pytest.mark.heavy
@pytest.mark.parametrize('algorithm', ['bc', 'crr', 'd4pg'])
def test_interrupted_cell_saves_the_uninterrupted_policy(tmp_path, algorithm):
  # The sweep's learners pass a function of the start step: the resumed
  # cell draws the batches and the sampled actions from its restored step
  # on, as an uninterrupted cell does, not from step 0 again.
  def batches(start_step):
    return tf_dataset.make_iterator(_transitions(), batch_size=32, seed=0,
                                    start_step=start_step)

  policies = str(tmp_path / 'policies')
  states = _transitions(64, seed=3).observation
  ((_, straight, _),) = training.train_cell(
      TASK, algorithm, HPARAMS, [16], batches, 'a', str(tmp_path / 'a'),
      policies)
  # Interrupted at step 8 (as a checkpoint leaves it), then resumed.
  training.train_cell(TASK, algorithm, HPARAMS, [8], batches, 'b',
                      str(tmp_path / 'b'), policies)
  resumed = training.train_cell(TASK, algorithm, HPARAMS, [8, 16], batches,
                                'b', str(tmp_path / 'b'), policies)[-1][1]
  want = snapshots.load_snapshot(straight).policy_fn(states)
  got = snapshots.load_snapshot(resumed).policy_fn(states)
  np.testing.assert_array_equal(got, want)
  # A resume that starts the batches at 0 again trains another policy.
  training.train_cell(TASK, algorithm, HPARAMS, [8], batches, 'c',
                      str(tmp_path / 'c'), policies)
  restarted = training.train_cell(TASK, algorithm, HPARAMS, [8, 16],
                                  batches(0), 'c', str(tmp_path / 'c'),
                                  policies)[-1][1]
  assert not np.array_equal(
      snapshots.load_snapshot(restarted).policy_fn(states), want)


class _HalfBCLearner(bc.BCLearner):
  """A new algorithm for the test: BC with its policy loss scaled."""

  def _policy_update(self, transitions):
    fetches = super()._policy_update(transitions)
    fetches['scaled_loss'] = self._scale * fetches['policy_loss']
    return fetches


def _build_half_bc(task_spec, hparams, iterator, discount, counter, logger,
                   checkpoint_dir):
  support = networks.value_support(task_spec.reward_range, discount)
  policy, q = networks.make_networks(
      'gaussian', task_spec.observation_size, task_spec.action_size,
      hparams['hidden_size'], hparams['num_blocks'], support)
  config = bc.BCConfig(learning_rate=hparams['learning_rate'],
                       discount=discount,
                       steps_per_call=hparams['steps_per_call'],
                       jit_compile=hparams['jit_compile'])
  learner = _HalfBCLearner(policy, q, iterator, config, counter=counter,
                           logger=logger, checkpoint_dir=checkpoint_dir)
  learner._scale = hparams['scale']  # pylint: disable=protected-access
  return learner


def test_registered_algorithm_runs_through_train_cell(tmp_path):
  registry.register('half_bc', _build_half_bc,
                    axes={'scale': (0.5, 1.0)}, defaults={'scale': 0.5})
  try:
    assert 'half_bc' in registry.names()
    records = training.train_cell(
        TASK, 'half_bc', dict(HPARAMS, scale=0.25), [3], _iterator(),
        'half_bc-0', str(tmp_path / 'cell'), str(tmp_path / 'policies'))
  finally:
    registry.unregister('half_bc')
  (policy_id, path, steps), = records
  assert (policy_id, steps) == ('half_bc-0-3', 3)
  loaded = snapshots.load_snapshot(path)
  assert loaded.meta['algorithm'] == 'half_bc'
  assert loaded.meta['hparams']['scale'] == 0.25
  assert loaded.policy_fn(_transitions(8).observation).shape == (8, 1)
  row, = _read_log(str(tmp_path / 'cell'))
  np.testing.assert_allclose(float(row['scaled_loss']),
                             0.25 * float(row['policy_loss']), rtol=1e-5)


def test_plugin_module_registers_the_worked_example(tmp_path):
  with pytest.raises(ImportError, match='OHS_ALGORITHMS'):
    registry.load_plugins('agents.examples.no_such_module')
  # Registered already when another test module imported the example.
  was_registered = 'td3_bc' in registry.names()
  registry.load_plugins('agents.examples.td3_bc')
  try:
    assert registry.get('td3_bc').axes['alpha'] == (1.0, 2.5)
    records = training.train_cell(
        TASK, 'td3_bc', HPARAMS, [4], _iterator(), 'td3_bc-0',
        str(tmp_path / 'cell'), str(tmp_path / 'policies'))
  finally:
    if not was_registered:
      registry.unregister('td3_bc')
  loaded = snapshots.load_snapshot(records[0][1])
  assert loaded.meta['hparams']['alpha'] == 2.5
  row, = _read_log(str(tmp_path / 'cell'))
  assert float(row['bc_loss']) > 0.0
  assert int(row['steps']) == 4


def test_mse_critic_option_reaches_the_snapshot(tmp_path):
  records = training.train_cell(
      TASK, 'bc', dict(HPARAMS, distributional_critic=False), [4],
      _iterator(), 'bc-mse', str(tmp_path / 'cell'),
      str(tmp_path / 'policies'))
  loaded = snapshots.load_snapshot(records[0][1])
  assert loaded.meta['critic_distributional'] is False
  assert loaded.critic_logits_tf is None
  obs = _transitions(4).observation
  assert loaded.critic_fn(obs, loaded.policy_fn(obs)).shape == (4,)
