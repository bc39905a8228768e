"""The whole sweep as one Launchpad program under test_mt, on a tiny grid."""

import json
import os
import shutil
import tempfile

from absl.testing import absltest
import numpy as np
import pytest

from evaluation import policy_actions
from launch import grids
from launch import program as program_lib
from launch import report_policies
from launch import results_store
from offline import dataset as dataset_lib
from tests.sweep_fixtures import run_until_finished
from tests.sweep_fixtures import shared_tiny_dataset


_RENICE_CHILD = '''
import os, threading, time
from launch import nodes
started = threading.Event()
def spin():
  started.set()
  time.sleep(5)
thread = threading.Thread(target=spin, daemon=True)
thread.start()
started.wait()
before = {t: os.getpriority(os.PRIO_PROCESS, int(t))
          for t in os.listdir('/proc/self/task')}
nodes.lower_priority(5)
nodes.lower_priority(30)  # capped at 19
after = {t: os.getpriority(os.PRIO_PROCESS, int(t))
         for t in os.listdir('/proc/self/task')}
later = []
threading.Thread(target=lambda: later.append(
    os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))).start()
time.sleep(0.5)
print(sorted(before.values()), sorted(after.values()), later)
'''


def test_evaluation_workers_lower_every_thread_of_their_process():
  import subprocess  # pylint: disable=g-import-not-at-top
  import sys  # pylint: disable=g-import-not-at-top
  out = subprocess.run(
      [sys.executable, '-c', _RENICE_CHILD], capture_output=True, text=True,
      check=True, cwd=os.path.dirname(os.path.dirname(
          os.path.abspath(__file__)))).stdout.split('] [')
  before = [int(x) for x in out[0].strip('[] \n').split(',')]
  after = [int(x) for x in out[1].strip('[] \n').split(',')]
  later = [int(x) for x in out[2].strip('[] \n').split(',')]
  assert len(before) == len(after) >= 2  # the main thread and another
  assert after == [min(19, b + 35) for b in before]  # every existing thread
  assert later == [after[0]]  # and a thread started afterwards inherits it


def test_program_lowers_evaluation_and_not_learners():
  # Which nodes get the niceness: FQE and actors, never learners.
  tmp = tempfile.mkdtemp(prefix='ohs-test-nice-')
  try:
    dataset = dataset_lib.load_dataset(shared_tiny_dataset(), 'cartpole_swingup')
    config = program_lib.SweepConfig(
        task='cartpole_swingup', dataset_path=dataset.path,
        grid=grids.tiny_grid(), workdir=os.path.join(tmp, 'work'),
        num_learners=2, num_fqe=2, num_actors=1, evaluation_niceness=7)
    program = program_lib.make_program(config, dataset, stop_program=False)
    niceness = {group: [node._kwargs.get('niceness', 0)  # pylint: disable=protected-access
                        for node in program.groups[group]]
                for group in ('learner', 'fqe', 'actor', 'model')}
    assert niceness == {'learner': [0, 0], 'fqe': [7, 7], 'actor': [7],
                        'model': [7]}
  finally:
    shutil.rmtree(tmp, ignore_errors=True)


@pytest.mark.slow
class SweepProgramTest(absltest.TestCase):

  def test_tiny_sweep_end_to_end(self):
    tmp = tempfile.mkdtemp(prefix='ohs-test-sweep-')
    self.addCleanup(shutil.rmtree, tmp, ignore_errors=True)
    dataset = dataset_lib.load_dataset(shared_tiny_dataset(), 'cartpole_swingup')
    grid = grids.tiny_grid()
    config = program_lib.SweepConfig(
        task='cartpole_swingup', dataset_path=dataset.path, grid=grid,
        workdir=os.path.join(tmp, 'work'), fqe_batch_size=4)
    coordinator = run_until_finished(self, config, dataset)

    store = results_store.ResultsStore(
        os.path.join(config.workdir, 'results.sqlite'), readonly=True)
    counts = store.counts()
    self.assertEqual(counts['train'], {'done': len(grid.cells)})
    self.assertEqual(counts['fqe'], {'done': grid.num_policies})
    self.assertEqual(counts['gt'], {'done': grid.num_policies})
    # The screen's best two were fitted again as bootstrap replicates.
    self.assertEqual(counts['fqe_bootstrap'],
                     {'done': grid.bootstrap_candidates})
    policies = [p.to_json() for p in report_policies.from_store(store)]
    self.assertLen(policies, grid.num_policies)
    self.assertEqual({p['algorithm'] for p in policies}, {'bc', 'crr', 'd4pg'})
    for p in policies:
      self.assertEqual(p['gt_episodes'], grid.gt_episodes)
      # 50 steps of rewards in [0, 1]: the discounted return lies in [0, 50).
      self.assertBetween(p['actual_value'], 0.0, 50.0)
      self.assertCountEqual(p['statistics']['orl'],
                            ['v_s0', 'soft_opc', 'avg_q', 'td_err'])
      self.assertContainsSubset(['v_s0', 'soft_opc', 'avg_q', 'td_err',
                                 'fqe_steps', 'converged'],
                                p['statistics']['ope'])
      self.assertTrue(os.path.isdir(os.path.join(p['path'], 'fqe_critic')))
    # The model node fitted one ensemble and rolled out every policy.
    self.assertEqual(counts['model'], {'done': 1})
    self.assertEqual(counts['model_ope'], {'done': grid.num_policies})
    self.assertTrue(os.path.exists(os.path.join(config.workdir, 'model',
                                                'model.json')))
    for p in policies:
      model = p['statistics']['model']
      self.assertLen(model['member_v_s0'], dict(grid.model)['num_members'])
      self.assertAlmostEqual(model['v_s0'], np.mean(model['member_v_s0']),
                             places=4)
      self.assertEqual(model['horizon'], 50)  # 0.5 s of 0.01 s steps
      self.assertBetween(model['v_s0'], 0.0, 50.0)
    # Every task ran exactly once.
    self.assertEqual({t['runs'] for t in store.tasks()}, {1})
    # The coordinator wrote the report at the end.
    paths = coordinator.report_paths()
    self.assertIsNotNone(paths)
    with open(os.path.join(config.workdir, 'report', 'report.json')) as f:
      report = json.load(f)
    self.assertLen(report['policies'], grid.num_policies)
    candidates = [p for p in policies if p['statistics']['ope'].get('v_s0_ci')]
    self.assertLen(candidates, grid.bootstrap_candidates)
    for p in candidates:
      low, high = p['statistics']['ope']['v_s0_ci']
      self.assertLess(low, p['statistics']['ope']['v_s0'])
      self.assertGreater(high, p['statistics']['ope']['v_s0'])
      self.assertEqual(p['statistics']['ope']['num_replicates'],
                       grid.bootstrap_replicates)
    # The FQE nodes measured each policy's distance from the data, as the
    # policy kernel's cache measures it on the same states.
    policy_actions.workdir_actions(
        config.workdir, [p['policy_id'] for p in policies],
        [p['path'] for p in policies], dataset.path, 'cartpole_swingup')
    cached = policy_actions.cached_data_distances(config.workdir)
    for p in policies:
      self.assertAlmostEqual(p['data_distance'], cached[p['policy_id']],
                             places=6)
    # One candidate (of two) is among the near half, the default's pool.
    median = np.median([p['data_distance'] for p in policies])
    self.assertTrue(any(p['data_distance'] <= median for p in candidates))


if __name__ == '__main__':
  absltest.main()
