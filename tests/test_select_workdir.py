"""ohs-select on a sweep's workdir: export, replay, and live episodes that resume.

The workdir is made by hand from the sweep's parts: BC, CRR and D4PG
snapshots trained by the learner code on a small random dataset (conftest.py's
`trained_snapshots`), results.sqlite with their OPE estimates and stored
ground-truth returns. Live episodes are real dm_control episodes (0.5 s, 50
steps) of those snapshots.
"""

import json
import os
import shutil
import subprocess
import sys
import time

from absl.testing import absltest
import launchpad as lp
import numpy as np
import pytest

from agents import snapshots
from evaluation import policy_actions
from evaluation import policy_kernel
from evaluation.report import records
from launch import report_policies
from launch import results_store
from launch import workdir_report
from launch import select_data
from launch import select_program
from launch import select_report
from offline import dataset as dataset_lib
from offline import specs

pytestmark = pytest.mark.slow  # live programs, real episodes

TASK = 'cartpole_swingup'
ALGORITHMS = ('bc', 'crr', 'd4pg')  # one trained snapshot of each
NUM_POLICIES = len(ALGORITHMS)
GT_EPISODES = 6


@pytest.fixture(scope='module')
def workdir(tmp_path_factory, trained_snapshots):
  root = tmp_path_factory.mktemp('select')
  # conftest.py's shared data and snapshots, read only: the snapshots are
  # copied into this workdir, which the tests write into.
  data = trained_snapshots.data
  work = str(root / 'work')
  store = results_store.ResultsStore(results_store.results_path(
      _mkdir(work)))
  store.init_run({'task': TASK, 'dataset': {'path': data, 'summary': {}},
                  'discount': 0.99, 'time_limit': 0.5, 'grid': {}})
  for i, algorithm in enumerate(ALGORITHMS):
    source = trained_snapshots.paths[algorithm]
    policy_id = os.path.basename(source)
    path = shutil.copytree(source, os.path.join(work, 'policies', policy_id))
    meta = snapshots.load_snapshot_meta(path)
    store.add_policy(policy_id, meta['cell_id'], algorithm, {},
                     meta['learner_steps'], path)
    store.add_statistics(policy_id, 'ope', 100, {
        'v_s0': 10.0 + i, 'avg_q': 10.0 + i, 'td_err': 0.1,
        'soft_opc': {'0.5': {'threshold': 0.5, 'value': 0.5}}})
    returns = [float(5 * i + j) for j in range(GT_EPISODES)]
    store.add_ground_truth(policy_id, {
        'mean': float(np.mean(returns)), 'stderr': 1.0,
        'discounted_returns': returns})
  store.close()
  return work


def _mkdir(path):
  os.makedirs(path, exist_ok=True)
  return path


def _ohs_select(*args):
  env = dict(os.environ, PYTHONPATH=os.getcwd())
  return subprocess.run([sys.executable, '-m', 'launch.select_cli', *args],
                        capture_output=True, text=True, env=env, timeout=300,
                        check=False)


def test_export_writes_the_replay_format_and_caches_the_actions(workdir,
                                                                tmp_path):
  out = str(tmp_path / 'sweep.npz')
  result = _ohs_select(f'--workdir={workdir}', f'--export={out}')
  assert result.returncode == 0, result.stderr
  with np.load(out) as data:
    assert data['returns'].shape == (NUM_POLICIES, GT_EPISODES)
    np.testing.assert_allclose(data['ope'], [10.0, 11.0, 12.0])
    np.testing.assert_allclose(data['returns'][2], [10, 11, 12, 13, 14, 15])
    assert data['actions'].shape == (4 * 40, NUM_POLICIES, 1)  # all states
    actions = data['actions']
  cache = os.path.join(workdir, 'selection', 'actions.npz')
  mtime = os.path.getmtime(cache)
  policies = select_data.workdir_policies(select_data.open_store(workdir))
  np.testing.assert_array_equal(policies.actions(workdir), actions)
  assert os.path.getmtime(cache) == mtime  # computed once per sweep
  # Distinct snapshots act differently on the shared states.
  assert np.abs(actions[:, 0] - actions[:, 2]).mean() > 1e-4


def test_data_distances_are_computed_once_per_policy_and_match_by_hand(
    workdir, tmp_path):
  work = str(tmp_path / 'copy')
  shutil.copytree(workdir, work, ignore=shutil.ignore_patterns('selection'))
  store = select_data.open_store(work)
  config = store.run_config()
  policies = [  # the copy's own snapshots
      p.replace(path=os.path.join(work, 'policies', p.policy_id))
      for p in report_policies.from_store(store)]
  first, problem = select_data.attach_data_distances(
      work, policies[:2], config['dataset']['path'], TASK)
  assert problem is None
  cache = os.path.join(work, policy_actions.ACTIONS_FILE)
  with np.load(cache) as data:
    assert data['actions'].shape[1] == 2
  # A mid-sweep report reads the cache only: the third is unknown.
  partial, _ = select_data.attach_data_distances(
      work, policies, config['dataset']['path'], TASK, compute=False)
  assert partial[2].data_distance is None
  assert partial[0].data_distance == first[0].data_distance
  policies, _ = select_data.attach_data_distances(
      work, policies, config['dataset']['path'], TASK)
  with np.load(cache) as data:
    assert data['actions'].shape[1] == 3  # one column added, two kept
  # By hand: the mean distance of pi_e's action from the logged one on the
  # same sample of the dataset's transitions (all 160 here).
  dataset = dataset_lib.load_dataset(config['dataset']['path'], TASK)
  index = policy_kernel.sample_index(len(dataset.transitions.action))
  states = dataset.transitions.observation[index]
  logged = dataset.transitions.action[index]
  for p in policies:
    acts = np.asarray(snapshots.load_snapshot(p.path).policy_fn(states))
    want = np.linalg.norm(acts - logged, axis=-1).mean()
    np.testing.assert_allclose(p.data_distance, want, rtol=1e-5)
  assert len({round(p.data_distance, 6) for p in policies}) == 3


def test_replay_on_the_workdir_prints_one_json_object(workdir):
  result = _ohs_select(f'--workdir={workdir}', '--repetitions=4',
                       '--budget=6', '--subset=0', '--seed=1')
  assert result.returncode == 0, result.stderr
  out = json.loads(result.stdout)
  assert out['budget'] == list(range(7))
  # OPE ranks the policies in their true order: no regret at any budget.
  assert out['strategies']['ope']['mean_regret'] == [0.0] * 7
  assert {'a_ops', 'uniform', 'ope', 'gp_no_kernel'} <= set(
      out['strategies'])


def test_bad_flags_are_one_sentence_and_exit_2(workdir, tmp_path):
  for args, needle in (
      ((), 'exactly one of'),
      ((f'--workdir={tmp_path}',), 'results.sqlite does not exist'),
      ((f'--workdir={workdir}', '--online_episodes=0'), 'at least 1'),
      ((f'--replay={tmp_path}/x.npz',), 'is not a file')):
    result = _ohs_select(*args)
    assert result.returncode == 2, result
    assert needle in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_live_episodes_resume_without_spending_one_twice(workdir):
  policies = select_data.workdir_policies(select_data.open_store(workdir))
  actor = select_program.OnlineActor(TASK, policies.discount,
                                     policies.time_limit)
  calls = []

  def run_episode(i, path, seed):
    calls.append(seed)
    return actor.episode(path, seed)

  config = select_program.LiveConfig(workdir=workdir, online_episodes=3)
  first = select_program.select_online(config, run_episode)
  assert first['episodes'] == 3 and len(calls) == 3
  rows = select_data.open_store(workdir).online_episodes()
  # A crash after these three: the rerun with N = 5 runs two more only.
  config = select_program.LiveConfig(workdir=workdir, online_episodes=5)
  second = select_program.select_online(config, run_episode)
  rows_after = select_data.open_store(workdir).online_episodes()
  assert len(calls) == 5 and second['episodes'] == 5
  assert [r['step'] for r in rows_after] == [0, 1, 2, 3, 4]
  assert [r['seed'] for r in rows_after] == [
      specs.ONLINE_SEED_BASE + s for s in range(5)]
  assert calls == [r['seed'] for r in rows_after]
  assert rows_after[:3] == rows  # the first three are untouched
  # Returns are real 50-step episodes with rewards in [0, 1].
  assert all(0.0 <= r['discounted_return'] < 50.0 for r in rows_after)
  # The same seed and policy give the same return (a deterministic episode).
  row = rows_after[0]
  path = policies.paths[policies.policy_ids.index(row['policy_id'])]
  assert actor.episode(path, row['seed']) == row['discounted_return']
  assert sum(second['episodes_per_policy'].values()) == 5
  assert second['pick'] in policies.policy_ids
  assert second['regret'] >= 0.0
  # Already at N: nothing runs.
  select_program.select_online(config, run_episode)
  assert len(calls) == 5


class _Case(absltest.TestCase):
  """A TestCase for Launchpad's test_mt cleanup; the test itself is below."""

  __test__ = False  # not a test of its own

  def runTest(self):
    pass


def test_the_live_program_spends_the_budget_through_its_actor_node(workdir):
  case = _Case()
  store = select_data.open_store(workdir)
  before = len(store.online_episodes())
  policies = select_data.workdir_policies(store)
  config = select_program.LiveConfig(workdir=workdir,
                                     online_episodes=before + 2)
  program = select_program.make_program(config, TASK, policies.discount,
                                        policies.time_limit,
                                        stop_program=False)
  try:
    lp.launch(program, launch_type='test_mt', test_case=case,
              serialize_py_nodes=False)
    deadline = time.time() + 300
    while len(store.online_episodes()) < before + 2:
      assert time.time() < deadline, store.online_episodes()
      time.sleep(0.5)
  finally:
    case.doCleanups()
  rows = store.online_episodes()
  assert [r['step'] for r in rows] == list(range(before + 2))


def test_the_report_shows_replay_curves_and_the_live_episodes(workdir,
                                                              monkeypatch):
  actor = select_program.OnlineActor(TASK, 0.99, 0.5)
  select_program.select_online(  # at least one live episode
      select_program.LiveConfig(workdir=workdir, online_episodes=1),
      lambda i, path, seed: actor.episode(path, seed))
  store = select_data.open_store(workdir)
  # Six returns per policy are below the report's minimum: replay is skipped.
  section = select_report.selection_section(workdir, store)
  assert section['replay'] is None
  assert 'at least 10 ground-truth returns' in section['replay_skipped']
  assert section['live']['episodes'] == len(store.online_episodes())
  monkeypatch.setattr(select_report, 'REPORT_MIN_RETURNS', 2)
  monkeypatch.setattr(select_report, 'REPORT_REPETITIONS', 3)
  paths = workdir_report.write_workdir_report(workdir, store)
  with open(paths['report_json']) as f:
    report = json.load(f)
  replay = report['run']['active_selection']['replay']
  assert replay['budget'] == list(range(select_report.REPORT_BUDGET + 1))
  # OPE orders these three policies as their values do: OPE has no regret.
  assert replay['strategies']['ope']['mean_normalized_regret'][-1] == 0.0
  assert {'selection_regret', 'selection_live'} <= set(report['figures'])
  cache = os.path.join(workdir, select_report.REPLAY_CACHE)
  mtime = os.path.getmtime(cache)
  select_report.selection_section(workdir, store)
  assert os.path.getmtime(cache) == mtime  # the same inputs: the cache


def test_the_live_command_runs_local_mp_and_prints_one_json_object(workdir):
  # local_mp: the actor is its own process, Courier calls arrive on server
  # threads (a SavedModel loaded on one once crashed the process).
  store = select_data.open_store(workdir)
  before = len(store.online_episodes())
  result = _ohs_select(f'--workdir={workdir}',
                       f'--online_episodes={before + 2}')
  assert result.returncode == 0, result.stderr
  out = json.loads(result.stdout)
  assert out['episodes'] == before + 2
  assert len(store.online_episodes()) == before + 2


def test_selection_starts_from_the_model_s_estimate():
  """The model's V(s0), not the default's min(OPE, model): a policy FQE
  under-estimates keeps the model's value (so the order the model gives);
  OPE's where the model has no estimate."""
  from launch import select_data  # pylint: disable=g-import-not-at-top

  def policy(ope, model=None):
    statistics = {'ope': {'v_s0': ope}}
    if model is not None:
      statistics['model'] = {'v_s0': model}
    return records.ReportPolicy('p', 'bc', statistics=statistics)

  policies = [policy(30.0, 12.0), policy(10.0, 14.0), policy(8.0)]
  prior = select_data.prior_estimates(policies)
  np.testing.assert_allclose(prior, [12.0, 14.0, 8.0])
  # The default's score would start the episodes at the first policy (12
  # against 10); the prior starts them at the model's highest.
  assert int(np.argmax(prior)) == 1
  # Members that order the policies in reverse of each other (agreement -1):
  # the prior is still their mean.
  members = [[1.0, 3.0], [2.0, 2.0], [3.0, 1.0]]
  disagreeing = [policy(ope, 2.0) for ope in (30.0, 10.0, 8.0)]
  for p, values in zip(disagreeing, members):
    p.statistics['model']['member_v_s0'] = values
  np.testing.assert_allclose(select_data.prior_estimates(disagreeing),
                             [2.0, 2.0, 2.0])
