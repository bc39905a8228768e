"""Every consumer of a snapshot, on snapshots written by the training path.

`train_cell` (the sweep's learner code) trains BC, CRR, D4PG and the documented
plugin example (TD3+BC, registered through OHS_ALGORITHMS) on a small dataset in
the RL Unplugged format (conftest.py's `trained_snapshots`, shared); then
`ohs-fqe` runs on each as a user runs it (a console-script subprocess), and
ground truth and the ORL statistics load the same snapshots. A snapshot saved
by hand from fresh networks once hid a crash of `ohs-fqe` on every trained
policy.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from agents import registry
from agents import snapshots
from agents.examples import td3_bc  # pylint: disable=unused-import
from offline import dataset as dataset_lib

pytestmark = pytest.mark.heavy  # trained_snapshots trains every algorithm

TASK = 'cartpole_swingup'
PLUGIN = 'agents.examples.td3_bc'
ALGORITHMS = ('bc', 'crr', 'd4pg', 'td3_bc')


@pytest.fixture(scope='module')
def trained(trained_snapshots):
  """conftest.py's shared snapshots (read-only; outputs go to tmp_path)."""
  assert set(ALGORITHMS) <= set(registry.names())
  assert tuple(trained_snapshots.paths) == ALGORITHMS
  dataset = dataset_lib.load_dataset(trained_snapshots.data, TASK)
  return dict(data=trained_snapshots.data, dataset=dataset,
              paths=trained_snapshots.paths)


def _ohs_fqe(algorithm, *args):
  env = dict(os.environ, PYTHONPATH=os.getcwd())
  # As a user's shell has it: this process imported TensorFlow, which set
  # these two itself.
  env.pop('TF_CPP_MIN_LOG_LEVEL', None)
  env.pop('TF2_BEHAVIOR', None)
  env.pop(registry.ALGORITHMS_ENV, None)
  if algorithm not in ('bc', 'crr', 'd4pg'):
    # A plugin's module imports TensorFlow at its top, before absl's app.run.
    env[registry.ALGORITHMS_ENV] = PLUGIN
  script = os.path.join(os.path.dirname(sys.executable), 'ohs-fqe')
  return subprocess.run([script, *args], capture_output=True, text=True,
                        env=env, timeout=300, check=False)


@pytest.mark.parametrize('algorithm', ALGORITHMS)
def test_ohs_fqe_on_a_trained_snapshot(trained, algorithm, tmp_path):
  path = trained['paths'][algorithm]
  out = tmp_path / 'fqe' / algorithm
  proc = _ohs_fqe(algorithm, f'--task={TASK}', f'--dataset={trained["data"]}',
                  f'--policy={path}', f'--output={out}', '--num_steps=60',
                  '--eval_every=30', '--hidden_size=16', '--batch_size=32')
  assert proc.returncode == 0, proc.stderr[-3000:]
  report = json.loads(proc.stdout)
  values = [report['v_s0'], report['avg_q'], report['td_err']] + [
      p['value'] for p in report['soft_opc'].values()]
  assert np.all(np.isfinite(values)), report
  assert report['fqe_steps'] == 60
  # The saved FQE critic reloads and evaluates the dataset's transitions.
  critic_tf, _ = snapshots.load_critic(str(out / snapshots.FQE_CRITIC_DIR))
  transitions = trained['dataset'].transitions
  q = critic_tf(transitions.observation[:50], transitions.action[:50]).numpy()
  assert q.shape == (50,) and np.all(np.isfinite(q))


def test_ohs_model_ope_on_every_trained_snapshot(trained, tmp_path):
  # One ensemble for all four algorithms' snapshots, kept and then reused.
  model_dir = tmp_path / 'model'
  paths = ','.join(trained['paths'][a] for a in ALGORITHMS)
  args = [f'--task={TASK}', f'--dataset={trained["data"]}',
          f'--policy={paths}', f'--model_dir={model_dir}', '--max_steps=60',
          '--eval_every=30', '--num_members=2', '--num_starts=3',
          '--horizon=40']
  script = os.path.join(os.path.dirname(sys.executable), 'ohs-model-ope')
  env = dict(os.environ, PYTHONPATH=os.getcwd())
  env.pop('TF_CPP_MIN_LOG_LEVEL', None)
  proc = subprocess.run([script, *args], capture_output=True, text=True,
                        env=env, timeout=300, check=False)
  assert proc.returncode == 0, proc.stderr[-3000:]
  # Progress on stderr, stdout left to the JSON: the fit's 60 updates, then
  # the 4 policies' rollouts, each bar whole at the end.
  assert 'model fit: 100%' in proc.stderr and '60/60' in proc.stderr
  assert 'rollouts: 100%' in proc.stderr and '4/4' in proc.stderr
  decoder = json.JSONDecoder()
  text, reports = proc.stdout.strip(), []
  while text:
    report, end = decoder.raw_decode(text)
    reports.append(report)
    text = text[end:].strip()
  assert [r['policy'] for r in reports] == [trained['paths'][a]
                                            for a in ALGORITHMS]
  for report in reports:
    # Rewards in [0, 1] for 40 steps: the value lies in [0, 40) (the data's
    # reward range widened by 10% allows a little below 0).
    assert -4.0 < report['v_s0'] < 44.0, report
    assert len(report['member_v_s0']) == 2
    assert report['horizon'] == 40 and report['num_starts'] == 3
    assert report['model']['steps'] == 60
  saved = json.loads((model_dir / 'model.json').read_text())
  assert saved['fit']['steps'] == 60
  # Run again: the kept model is loaded (same settings and data), and the
  # values are the same to the last digit.
  again = subprocess.run([script, *args], capture_output=True, text=True,
                         env=env, timeout=300, check=False)
  assert again.returncode == 0, again.stderr[-3000:]
  assert again.stdout == proc.stdout


def test_every_consumer_loads_the_trained_snapshots(trained):
  # pylint: disable=g-import-not-at-top
  import tensorflow as tf
  from agents.fqe import policies as fqe_policies
  from evaluation import ground_truth
  from agents import statistics
  # pylint: enable=g-import-not-at-top
  dataset = trained['dataset']
  for algorithm, path in trained['paths'].items():
    snapshot = snapshots.load_snapshot(path)
    assert snapshot.meta['algorithm'] == algorithm
    orl = statistics.compute_statistics(snapshot.critic_fn, snapshot.policy_fn,
                                        dataset, 0.99)
    assert np.isfinite(orl.v_s0), algorithm
    # pi_e inside a new graph, as FQE's iterator path calls it.
    obs = dataset.transitions.observation[:7]
    in_graph = tf.function(
        lambda o: snapshot.critic_tf(o, snapshot.policy_tf(o)))  # pylint: disable=cell-var-from-loop
    np.testing.assert_allclose(
        in_graph(tf.constant(obs)).numpy(),
        snapshot.critic_fn(obs, snapshot.policy_fn(obs)), rtol=1e-5, atol=1e-5)
    evaluated = fqe_policies.as_evaluated_policy(snapshot)
    actions = fqe_policies.policy_actions(evaluated, obs)
    assert actions.shape == (7, 1) and np.all(np.abs(actions) <= 1)
    truth = ground_truth.ground_truth_of_snapshot(
        path, task=TASK, num_episodes=2, discount=0.99, time_limit=0.5)
    assert truth.num_episodes == 2 and np.isfinite(truth.mean), algorithm
