"""Policies trained elsewhere (`ohs-sweep --policies`): import, refusals, sweep."""

import json
import os
import shutil
import subprocess
import sys
import tempfile

from absl.testing import absltest
from acme import specs as acme_specs
from acme.tf import networks as acme_networks
from acme.tf import savers
from acme.tf import utils as tf2_utils
import numpy as np
import pytest
import sonnet as snt
import tensorflow as tf

from agents import external
from agents import snapshots
from common import critics
from evaluation import policy_actions
from launch import grids
from launch import program as program_lib
from launch import report_policies
from launch import results_store
from launch import select_data
from offline import dataset as dataset_lib
from offline import environments
from offline import specs
from tests.sweep_fixtures import run_until_finished
from tests.sweep_fixtures import shared_tiny_dataset

TASK = 'cartpole_swingup'
SIZE = specs.task_spec(TASK).observation_size  # 5: position (3), velocity (2)


def _acme_policy(seed=0, scale=None, action_size=1):
  """An Acme D4PG-style policy network on dm_control's observation dict."""
  tf.random.set_seed(seed)
  env_spec = acme_specs.make_environment_spec(
      environments.make_environment(TASK))
  layers = [tf2_utils.batch_concat,
            acme_networks.LayerNormMLP([16, 16], activate_final=True),
            snt.Linear(action_size)]
  layers.append(tf.tanh if scale is None else (lambda x: scale * x))
  network = snt.Sequential(layers)
  tf2_utils.create_variables(network, [env_spec.observations])
  return network


def _save_acme(network, path):
  tf.saved_model.save(savers.make_snapshot(network), path)
  return path


def _save_flat(path, size=SIZE, action_size=1):
  """A policy on flat [B, size] observations, as ohs's own networks take."""
  linear = snt.Linear(action_size)

  class Flat(tf.Module):

    def __init__(self):
      super().__init__()
      self.linear = linear
      self.__call__ = tf.function(
          lambda o: tf.tanh(self.linear(o)),
          input_signature=[tf.TensorSpec([None, size], tf.float32)])
  module = Flat()
  module.__call__(tf.zeros([1, size]))
  tf.saved_model.save(module, path)
  return path


def _observations(n=64):
  return np.random.default_rng(0).normal(size=[n, SIZE]).astype(np.float32)


class ImportTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    self.tmp = tempfile.mkdtemp(prefix='ohs-test-import-')
    self.addCleanup(shutil.rmtree, self.tmp, ignore_errors=True)

  def test_an_acme_dict_policy_acts_the_same_behind_the_flat_signature(self):
    network = _acme_policy()
    source = _save_acme(network, os.path.join(self.tmp, 'src', 'acme'))
    dest = os.path.join(self.tmp, 'work', 'policies', 'acme')
    meta = external.import_policy(source, TASK, dest, _observations())
    self.assertEqual(meta['algorithm'], critics.EXTERNAL)
    self.assertEqual(meta['source_input'], 'dict')
    snapshot = snapshots.load_snapshot(dest)
    self.assertIsNone(snapshot.critic_fn)
    flat = _observations(10)
    # The task's keys, sorted (position 3, velocity 2), as the data flattens.
    as_dict = {'position': tf.constant(flat[:, :3]),
               'velocity': tf.constant(flat[:, 3:])}
    # Float32 noise only: the two graphs may fuse the layer norm differently.
    np.testing.assert_allclose(snapshot.policy_fn(flat),
                               network(as_dict).numpy(), rtol=1e-5,
                               atol=1e-7)

  def test_a_flat_policy_imports_as_it_is(self):
    source = _save_flat(os.path.join(self.tmp, 'src', 'flat'))
    dest = os.path.join(self.tmp, 'policies', 'flat')
    meta = external.import_policy(source, TASK, dest, _observations())
    self.assertEqual(meta['source_input'], 'flat')
    restored = tf.saved_model.load(source)
    flat = _observations(7)
    np.testing.assert_allclose(
        snapshots.load_snapshot(dest).policy_fn(flat),
        restored(tf.constant(flat)).numpy(), rtol=1e-5, atol=1e-7)

  def test_a_second_import_of_the_same_source_rewrites_nothing(self):
    source = _save_flat(os.path.join(self.tmp, 'src', 'flat'))
    dest = os.path.join(self.tmp, 'policies', 'flat')
    external.import_policy(source, TASK, dest, _observations())
    stamp = os.stat(os.path.join(dest, snapshots.SNAPSHOT_JSON)).st_mtime_ns
    external.import_policy(source, TASK, dest, _observations())
    self.assertEqual(
        os.stat(os.path.join(dest, snapshots.SNAPSHOT_JSON)).st_mtime_ns,
        stamp)

  def _refusal(self, source, match):
    with self.assertRaisesRegex(external.ExternalPolicyError, match) as ctx:
      external.import_policy(source, TASK,
                             os.path.join(self.tmp, 'out', 'p'),
                             _observations())
    message = str(ctx.exception)
    self.assertNotIn('\n', message)
    self.assertIn(source, message)
    self.assertFalse(os.path.exists(os.path.join(self.tmp, 'out', 'p')))

  def test_a_policy_of_another_observation_size_is_refused(self):
    self._refusal(_save_flat(os.path.join(self.tmp, 'seven'), size=7),
                  r'takes observations float32 \[None, 7\] but task '
                  r'cartpole_swingup has')

  def test_a_policy_of_another_action_size_is_refused(self):
    self._refusal(
        _save_acme(_acme_policy(action_size=2), os.path.join(self.tmp, 'a2')),
        r'returns actions of shape \[64, 2\] for 64 observations but task '
        r'cartpole_swingup has actions of size 1')

  def test_actions_outside_the_box_are_refused(self):
    self._refusal(
        _save_acme(_acme_policy(scale=50.0), os.path.join(self.tmp, 'big')),
        r'returns actions up to .* in magnitude but .* lie in \[-1, 1\]')

  def test_a_directory_that_is_no_saved_model_is_refused(self):
    os.makedirs(os.path.join(self.tmp, 'empty', 'p'))
    with self.assertRaisesRegex(external.ExternalPolicyError,
                                'holds no SavedModel directory'):
      external.policy_dirs(os.path.join(self.tmp, 'empty'))
    with self.assertRaisesRegex(external.ExternalPolicyError,
                                'is not a directory'):
      external.policy_dirs(os.path.join(self.tmp, 'missing'))

  def test_a_pixel_task_is_refused(self):
    source = _save_flat(os.path.join(self.tmp, 'flat'))
    with self.assertRaisesRegex(external.ExternalPolicyError,
                                'state tasks only'):
      external.import_policy(source, 'cartpole_swingup_pixels',
                             os.path.join(self.tmp, 'out'), _observations())


@pytest.mark.slow
class ExternalSweepTest(absltest.TestCase):

  def test_a_sweep_of_policies_trained_elsewhere(self):
    """FQE, ground truth, distances and the bootstrap of three imported
    policies, no training, no ORL; a second run imports and redoes nothing."""
    tmp = tempfile.mkdtemp(prefix='ohs-test-external-')
    self.addCleanup(shutil.rmtree, tmp, ignore_errors=True)
    dataset = dataset_lib.load_dataset(shared_tiny_dataset(), TASK)
    policies = os.path.join(tmp, 'mine')
    for seed in range(2):
      _save_acme(_acme_policy(seed=seed), os.path.join(policies, f'acme{seed}'))
    _save_flat(os.path.join(policies, 'flat'))
    config = program_lib.SweepConfig(
        task=TASK, dataset_path=dataset.path, grid=grids.tiny_grid(),
        workdir=os.path.join(tmp, 'work'), fqe_batch_size=4,
        policies_dir=policies)
    self.assertEqual(config.grid.cells, ())
    self.assertEqual(config.num_policies, 3)
    program_lib.import_external_policies(config, dataset)
    program = program_lib.make_program(config, dataset, stop_program=False)
    self.assertNotIn('learner', program.groups)
    self.assertNotIn('dataset', program.groups)
    run_until_finished(self, config, dataset)
    store = results_store.ResultsStore(
        os.path.join(config.workdir, 'results.sqlite'), readonly=True)
    counts = store.counts()
    self.assertNotIn('train', counts)
    self.assertEqual(counts['fqe'], {'done': 3})
    self.assertEqual(counts['gt'], {'done': 3})
    self.assertEqual(counts['fqe_bootstrap'], {'done': 2})
    # The dynamics model rolls out policies trained elsewhere as any others.
    self.assertEqual(counts['model_ope'], {'done': 3})
    policies_out = [p.to_json() for p in report_policies.from_store(store)]
    self.assertEqual([p['policy_id'] for p in policies_out],
                     ['acme0', 'acme1', 'flat'])
    for p in policies_out:
      self.assertEqual(p['algorithm'], critics.EXTERNAL)
      self.assertNotIn('orl', p['statistics'])
      self.assertIn('v_s0', p['statistics']['ope'])
      self.assertLen(p['statistics']['model']['member_v_s0'], 2)
      self.assertBetween(p['actual_value'], 0.0, 50.0)
      self.assertGreater(p['data_distance'], 0.0)
    with open(os.path.join(config.workdir, 'report', 'report.json')) as f:
      report = json.load(f)
    self.assertLen(report['policies'], 3)
    self.assertEqual({m['critic'] for m in report['metrics']},
                     {'ope', 'model'})
    self.assertEqual({m['algorithm'] for m in report['metrics']},
                     {critics.EXTERNAL, 'all'})
    # A resumed run finds the same policies and the same run.
    self.assertTrue(store.check_run(config.run_config(dataset.summary())))
    # Active selection reads the imported snapshots as any others: their
    # actions on the sweep's states, whose distance from the logged actions
    # is the one the FQE nodes measured.
    chosen = select_data.workdir_policies(store)
    replay = select_data.replay_policy_set(config.workdir, chosen)
    self.assertEqual(replay.actions.shape[1:], (3, 1))
    cached = policy_actions.cached_data_distances(config.workdir)
    for p in policies_out:
      self.assertAlmostEqual(cached[p['policy_id']], p['data_distance'],
                             places=6)


@pytest.mark.heavy
def test_ohs_sweep_refuses_a_misfit_policy_before_launch(tmp_path):
  """Exit code 2 and one sentence naming the policy; nothing launched."""
  dataset = shared_tiny_dataset()
  policies = tmp_path / 'mine'
  bad = _save_flat(str(policies / 'seven'), size=7)
  result = subprocess.run(
      [sys.executable, '-m', 'launch.sweep', '--task', TASK,
       f'--dataset={dataset}', f'--policies={policies}', '--grid=tiny',
       f'--workdir={tmp_path / "work"}', '--network=host'],
      capture_output=True, text=True, timeout=300, check=False)
  assert result.returncode == 2, result.stderr[-2000:]
  last = result.stderr.strip().splitlines()[-1]
  assert bad in last and 'takes observations float32 [None, 7]' in last
  assert not (tmp_path / 'work' / 'results.sqlite').exists()


if __name__ == '__main__':
  absltest.main()
