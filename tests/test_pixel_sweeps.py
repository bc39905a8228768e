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
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
from scipy import stats as scipy_stats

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
  # Rewards lie in [0, 1], so a discounted return lies in [0, 1 / (1 - gamma)].
  bound = 1.0 / (1.0 - report['discount'])
  for p in policies:
    assert 0.0 <= p['actual_value'] <= bound, p
    orl, ope = p['statistics']['orl'], p['statistics']['ope']
    assert set(orl) >= {'v_s0', 'soft_opc', 'avg_q', 'td_err'}
    assert ope['fqe_steps'] > 0
    for value in (orl['v_s0'], orl['td_err'], ope['v_s0'], ope['td_err']):
      assert math.isfinite(value), p
    assert orl['td_err'] >= 0.0 and ope['td_err'] >= 0.0  # mean of squares
  # The report's OPE V(s0) Spearman over all policies is scipy's on the
  # report's own numbers.
  [row] = [m for m in report['metrics'] if (m['critic'], m['statistic'],
                                             m['algorithm']) ==
           ('ope', 'v_s0', 'all')]
  expected = scipy_stats.spearmanr(
      [p['statistics']['ope']['v_s0'] for p in policies],
      [p['actual_value'] for p in policies]).correlation
  if math.isnan(expected):  # e.g. every actual value 0 (jaco): no ranking
    assert row['spearman'] is None
  else:
    assert math.isclose(row['spearman'], expected, abs_tol=1e-9)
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
  assert result['fqe_steps'] == 20
  assert math.isfinite(result['v_s0']) and result['td_err'] >= 0.0
  info = json.loads(_cli('ohs-dataset-info', f'--dataset={dataset}',
                         f'--task={task}').stdout)
  # 3 episodes of 0.3 s at cartpole's 0.01 s control step.
  assert info['episodes'] == 3 and info['transitions'] == 3 * 30
  assert info['observation_size'] is None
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


_RESUME_GRID = {
    'algorithms': {'crr': {'beta': [1.0]}},
    'snapshot_steps': [20, 1000],
    'shared': {'hidden_size': [16], 'batch_size': [16]},
    'fqe': {'hidden_size': 16, 'num_steps': 20, 'batch_size': 16},
    'gt_episodes': 1, 'time_limit': 0.2, 'bootstrap_candidates': 0,
}


def _train_task(workdir):
  path = os.path.join(workdir, 'results.sqlite')
  if not os.path.exists(path):
    return None, False
  try:
    db = sqlite3.connect(f'file:{path}?mode=ro', uri=True, timeout=5)
    rows = db.execute('SELECT kind, status, runs FROM tasks').fetchall()
    db.close()
  except sqlite3.Error:
    return None, False
  train = [r for r in rows if r[0] == 'train']
  return (train[0] if train else None), any(r[0] == 'gt' for r in rows)


def test_a_pixel_sweep_killed_inside_a_cell_saves_the_uninterrupted_policy(
    tmp_path):
  task = 'cartpole_swingup_pixels'
  dataset = _make_dataset(task, str(tmp_path / 'dataset'))
  grid = tmp_path / 'grid.json'
  grid.write_text(json.dumps(_RESUME_GRID))
  command = lambda workdir: [
      os.path.join(os.path.dirname(sys.executable), 'ohs-sweep'),
      f'--task={task}', f'--dataset={dataset}', f'--workdir={workdir}',
      f'--grid={grid}']
  straight = str(tmp_path / 'straight')
  _cli('ohs-sweep', *command(straight)[1:])  # exit 0 checked
  workdir = str(tmp_path / 'killed')
  proc = subprocess.Popen(command(workdir), stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL, start_new_session=True,
                          cwd=_ROOT)
  deadline = time.time() + 600
  while time.time() < deadline:  # the first snapshot is saved, the cell goes on
    train, has_gt = _train_task(workdir)
    if train and train[1] == 'leased' and has_gt:
      break
    time.sleep(0.3)
  os.killpg(proc.pid, signal.SIGKILL)  # the machine "crashes" mid-cell
  proc.wait()
  assert not any(n.endswith('-1000')
                 for n in os.listdir(os.path.join(workdir, 'policies')))
  _cli('ohs-sweep', *command(workdir)[1:])
  train, _ = _train_task(workdir)
  assert train[2] == 2  # interrupted once, resumed once
  final = {k: v for k, v in _weights(straight).items()
           if k.split(os.sep)[0].endswith('-1000') and
           k.split(os.sep)[1] in ('policy', 'critic')}
  assert len(final) == 2
  resumed = _weights(workdir)
  assert {k: resumed[k] for k in final} == final
