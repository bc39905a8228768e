"""ohs-sweep as users run it (local_mp, real processes): crashes, resume, refusals."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from offline import make_dataset

_TASK = 'cartpole_swingup'


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
  path = str(tmp_path_factory.mktemp('data') / 'dataset')
  make_dataset.make_dataset(
      make_dataset.GenerationConfig(task=_TASK, episodes=4, runs=1,
                                    behaviour='random', time_limit=0.5,
                                    num_shards=2),
      path, progress=False)
  return path


def _sweep_command(dataset, workdir, *extra):
  return [sys.executable, '-m', 'launch.sweep', f'--dataset={dataset}',
          f'--workdir={workdir}', '--grid=tiny', '--lease_seconds=8', *extra]


def _start(dataset, workdir, *extra):
  return subprocess.Popen(
      _sweep_command(dataset, workdir, *extra), stdout=subprocess.PIPE,
      stderr=subprocess.STDOUT, text=True, start_new_session=True,
      cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _tasks(workdir):
  path = os.path.join(workdir, 'results.sqlite')
  if not os.path.exists(path):
    return []
  try:
    db = sqlite3.connect(f'file:{path}?mode=ro', uri=True, timeout=5)
    db.row_factory = sqlite3.Row
    rows = [dict(r) for r in db.execute('SELECT * FROM tasks')]
    db.close()
    return rows
  except sqlite3.Error:
    return []


def _wait_for(condition, workdir, timeout=300):
  deadline = time.time() + timeout
  while time.time() < deadline:
    tasks = _tasks(workdir)
    found = condition(tasks)
    if found:
      return found
    time.sleep(0.5)
  raise AssertionError(f'timed out; tasks: {_tasks(workdir)}')


def _finish(proc, timeout=400):
  try:
    out, _ = proc.communicate(timeout=timeout)
  except subprocess.TimeoutExpired:
    os.killpg(proc.pid, signal.SIGKILL)
    out, _ = proc.communicate()
    raise AssertionError(f'sweep did not finish:\n{out[-3000:]}')
  return out


def _report_policy_ids(workdir):
  with open(os.path.join(workdir, 'report', 'report.json')) as f:
    return sorted(p['policy_id'] for p in json.load(f)['policies'])


def _grid_policy_ids():
  from launch import grids  # pylint: disable=g-import-not-at-top
  return sorted(c.policy_id(s) for c, s in grids.policy_rows(grids.tiny_grid()))


@pytest.mark.slow
def test_killed_worker_loses_its_lease_and_the_sweep_completes(dataset,
                                                                 tmp_path):
  workdir = str(tmp_path / 'work')
  proc = _start(dataset, workdir, '--num_learners=2')

  def leased_train(tasks):
    return next((t for t in tasks if t['kind'] == 'train'
                 and t['status'] == 'leased'), None)

  victim = _wait_for(leased_train, workdir)
  pid = int(victim['worker'].rsplit(':', 1)[1])
  os.kill(pid, signal.SIGKILL)
  out = _finish(proc)
  assert proc.returncode == 0, out[-3000:]
  tasks = {t['task_id']: t for t in _tasks(workdir)}
  assert {t['status'] for t in tasks.values()} == {'done'}, out[-3000:]
  assert tasks[victim['task_id']]['runs'] == 2  # handed out again
  assert tasks[victim['task_id']]['worker'] != victim['worker']
  assert _report_policy_ids(workdir) == _grid_policy_ids()
  assert 'died' in out


@pytest.mark.slow
def test_whole_program_killed_and_restarted_redoes_nothing_finished(dataset,
                                                                      tmp_path):
  workdir = str(tmp_path / 'work')
  proc = _start(dataset, workdir)

  def some_done(tasks):
    done = [t for t in tasks if t['status'] == 'done']
    return done if len(done) >= 3 else None

  _wait_for(some_done, workdir)
  os.killpg(proc.pid, signal.SIGKILL)  # the machine "crashes"
  proc.communicate()
  before = {t['task_id']: t for t in _tasks(workdir)}
  done_before = {k for k, t in before.items() if t['status'] == 'done'}
  # A complete snapshot has snapshot.json; FQE later adds files beside it.
  snapshots_before = {
      name: os.path.getmtime(os.path.join(workdir, 'policies', name,
                                          'snapshot.json'))
      for name in os.listdir(os.path.join(workdir, 'policies'))
      if os.path.exists(os.path.join(workdir, 'policies', name,
                                     'snapshot.json'))}

  proc = _start(dataset, workdir)
  out = _finish(proc)
  assert proc.returncode == 0, out[-3000:]
  after = {t['task_id']: t for t in _tasks(workdir)}
  assert {t['status'] for t in after.values()} == {'done'}
  for task_id in done_before:  # no finished task ran again
    assert after[task_id]['runs'] == 1, after[task_id]
  assert snapshots_before
  for name, mtime in snapshots_before.items():  # nor was a snapshot remade
    assert os.path.getmtime(os.path.join(workdir, 'policies', name,
                                         'snapshot.json')) == mtime
  assert _report_policy_ids(workdir) == _grid_policy_ids()


def test_corrupt_dataset_is_refused_before_any_node_starts(dataset, tmp_path):
  broken = tmp_path / 'broken'
  broken.mkdir()
  for name in os.listdir(dataset):
    src = os.path.join(dataset, name)
    if os.path.isfile(src):
      data = open(src, 'rb').read()
      if name.startswith('train-'):
        data = data[:len(data) // 2]  # a truncated shard
      (broken / name).write_bytes(data)
  workdir = tmp_path / 'work'
  proc = subprocess.run(_sweep_command(str(broken), str(workdir)),
                        capture_output=True, text=True, timeout=300)
  assert proc.returncode == 2
  lines = proc.stderr.strip().splitlines()
  assert len(lines) == 1 and lines[0].startswith('error: '), proc.stderr
  assert 'train-' in lines[0]
  assert not (workdir / 'logs').exists()  # no node was started


def test_workdir_of_another_run_is_refused(dataset, tmp_path):
  from launch import results_store  # pylint: disable=g-import-not-at-top
  workdir = tmp_path / 'work'
  workdir.mkdir()
  store = results_store.ResultsStore(str(workdir / 'results.sqlite'))
  store.init_run({'task': 'walker_walk', 'grid': {'name': 'other'}})
  store.close()
  proc = subprocess.run(_sweep_command(dataset, str(workdir)),
                        capture_output=True, text=True, timeout=300)
  assert proc.returncode == 2
  lines = proc.stderr.strip().splitlines()
  assert len(lines) == 1 and '--new_run' in lines[0], proc.stderr
  assert not (workdir / 'logs').exists()


def test_bad_flags_are_one_sentence(tmp_path):
  for flag, message in (('--grid=huge', 'neither a built-in grid'),
                        ('--task=pong', 'Unknown task'),
                        ('--num_learners=0', 'at least one node'),
                        ('--no_such_flag=1', 'no_such_flag')):
    proc = subprocess.run(
        [sys.executable, '-m', 'launch.sweep', flag,
         f'--workdir={tmp_path}/w', f'--dataset={tmp_path}'],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, (flag, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], (flag, proc.stderr)
