"""Pixel tasks end to end from the command line, as a user runs them.

Each test makes a random-behaviour dataset with `ohs-make-dataset`, runs
`ohs-sweep` on it (local_mp: real processes, a Reverb server, dm_control
rendering the cameras for ground truth) and checks what the sweep wrote.
Each runs a grid of the `tiny` grid's shape, smaller (one cell per
algorithm, 10 updates, one ground-truth episode of 0.2 s) so the four stay
within a few minutes; `--grid=tiny` itself ran in 3 minutes on
cartpole_swingup_pixels (README).
"""

import hashlib
import json
import os
import sqlite3
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_SMALL_GRID = {
    'algorithms': {'bc': {}, 'crr': {'beta': [1.0]}, 'd4pg': {}},
    'snapshot_steps': [10],
    'shared': {'hidden_size': [16], 'batch_size': [16]},
    'fqe': {'hidden_size': 16, 'num_steps': 40, 'batch_size': 16},
    'gt_episodes': 1, 'time_limit': 0.2,
    'bootstrap_candidates': 1, 'bootstrap_replicates': 2,
}


def _cli(name, *args, timeout=900):
  bin_dir = os.path.dirname(sys.executable)
  done = subprocess.run([os.path.join(bin_dir, name), *args],
                        capture_output=True, text=True, timeout=timeout,
                        cwd=_ROOT, check=False)
  assert done.returncode == 0, (name, done.stderr[-3000:])
  return done


def _make_dataset(task, output):
  _cli('ohs-make-dataset', f'--task={task}', '--behaviour=random',
       '--episodes=3', '--runs=1', '--time_limit=0.3', '--shards=2',
       f'--output={output}', '--noprogress')
  return output


def _check_sweep(task, dataset, workdir, grid, num_policies, *flags):
  done = _cli('ohs-sweep', f'--task={task}', f'--dataset={dataset}',
              f'--workdir={workdir}', f'--grid={grid}', *flags)
  assert 'ohs-sweep: finished in' in done.stdout + done.stderr
  db = sqlite3.connect(f'file:{workdir}/results.sqlite?mode=ro', uri=True)
  statuses = dict(db.execute(
      'SELECT kind, group_concat(DISTINCT status) FROM tasks GROUP BY kind'))
  assert statuses == {'train': 'done', 'fqe': 'done', 'gt': 'done',
                      'fqe_bootstrap': 'done'}
  with open(os.path.join(workdir, 'report', 'report.json')) as f:
    report = json.load(f)
  policies = report['policies']
  assert len(policies) == num_policies
  assert {p['algorithm'] for p in policies} == {'bc', 'crr', 'd4pg'}
  for p in policies:
    assert p['actual_value'] >= 0.0  # rewards in [0, 1]
    assert set(p['statistics']['orl']) >= {'v_s0', 'soft_opc', 'avg_q',
                                            'td_err'}
    assert p['statistics']['ope']['fqe_steps'] > 0
  assert report['recommendation']['policy']['policy_id'] in {
      p['policy_id'] for p in policies}
  # Every snapshot takes the task's frames, uint8, as the network sees them.
  # Report paths are relative to the workdir.
  with open(os.path.join(workdir, policies[0]['path'], 'snapshot.json')) as f:
    spec = json.load(f)['observation_spec']
  images = [k for k, v in spec.items() if v['dtype'] == 'uint8']
  assert images and all(len(spec[k]['shape']) == 3 for k in images)
  return policies


def test_tiny_sweep_from_the_cli_on_cartpole_from_pixels(tmp_path):
  task = 'cartpole_swingup_pixels'
  dataset = _make_dataset(task, str(tmp_path / 'dataset'))
  workdir = str(tmp_path / 'work')
  grid = tmp_path / 'grid.json'
  grid.write_text(json.dumps(_SMALL_GRID))
  policies = _check_sweep(task, dataset, workdir, str(grid), num_policies=3)
  # The other console scripts on what the sweep produced: a trained pixel
  # snapshot through ohs-fqe, the pixel dataset through ohs-dataset-info.
  fqe = _cli('ohs-fqe', f'--task={task}', f'--dataset={dataset}',
             f'--policy={os.path.join(workdir, policies[0]["path"])}',
             '--num_steps=20',
             '--batch_size=16', f'--output={tmp_path / "fqe"}')
  result = json.loads(fqe.stdout)
  assert result['fqe_steps'] == 20 and result['v_s0'] == result['v_s0']
  info = json.loads(_cli('ohs-dataset-info', f'--dataset={dataset}',
                         f'--task={task}').stdout)
  assert info['episodes'] == 3 and info['observation_size'] is None
  # The same pixel sweep again, with two learner nodes: byte-identical
  # policy, critic and FQE critic weights, and the same report numbers.
  other = str(tmp_path / 'work2')
  again = _check_sweep(task, dataset, other, str(grid), 3,
                       '--num_learners=2')
  assert _weights(workdir) == _weights(other)
  assert len(_weights(workdir)) == 3 * 3  # policy, critic, fqe_critic each
  values = lambda ps: [(p['policy_id'], p['statistics']['ope']['v_s0'],
                        p['actual_value']) for p in ps]
  assert values(policies) == values(again)


def _weights(workdir):
  """{relative path: sha256} of every saved network's variables."""
  out = {}
  root = os.path.join(workdir, 'policies')
  for base, _, files in os.walk(root):
    for name in files:
      if '.data-' in name:
        path = os.path.join(base, name)
        with open(path, 'rb') as f:
          out[os.path.relpath(path, root)] = hashlib.sha256(
              f.read()).hexdigest()
  return out


@pytest.mark.parametrize(
    'task', ['humanoid_corridor', 'humanoid_gaps', 'jaco_lift_brick'])
def test_small_sweep_from_the_cli_on_each_camera_task(task, tmp_path):
  dataset = _make_dataset(task, str(tmp_path / 'dataset'))
  grid = tmp_path / 'grid.json'
  grid.write_text(json.dumps(_SMALL_GRID))
  _check_sweep(task, dataset, str(tmp_path / 'work'), str(grid),
               num_policies=3)
