"""ohs-sweep as users run it (local_mp, real processes): crashes, resume, refusals."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from tests import sweep_fixtures

_TASK = 'cartpole_swingup'


@pytest.fixture(scope='module')
def dataset(tiny_dataset):
  return tiny_dataset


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


# Two cells whose second snapshot is far from the first, FQE and ground truth
# long enough that a kill lands inside a task (the tests check that it did).
_LONG_GRID = {
    'algorithms': {'bc': {}, 'd4pg': {}},
    'shared': {'hidden_size': [16], 'batch_size': [32],
               'learning_rate': [0.001]},
    'snapshot_steps': [20, 1500],
    'fqe': {'hidden_size': 16, 'num_blocks': 1, 'num_steps': 3000,
            'batch_size': 32},
    'gt_episodes': 3, 'time_limit': 4.0, 'model': sweep_fixtures.TINY_MODEL,
}


def _kill_worker_of(task, workdir):
  """SIGKILLs the process that holds `task`; True if it was mid-task."""
  pid = int(task['worker'].rsplit(':', 1)[1])
  os.kill(pid, signal.SIGKILL)
  time.sleep(1.0)  # let any RPC the worker sent before dying land
  now = {t['task_id']: t for t in _tasks(workdir)}[task['task_id']]
  return now['status'] == 'leased' and now['worker'] == task['worker']


@pytest.mark.slow
def test_the_only_worker_of_each_group_killed_is_replaced(dataset, tmp_path):
  grid = tmp_path / 'long.json'
  grid.write_text(json.dumps(_LONG_GRID))
  workdir = str(tmp_path / 'work')
  # One node per group (the default) and a lease far longer than the run:
  # only the replacement of the dead process can finish these tasks.
  proc = _start(dataset, workdir, f'--grid={grid}', '--lease_seconds=3600')
  victims = []

  def leased(kind, after_policy=False):
    def find(tasks):
      if after_policy and not any(t['kind'] == 'gt' for t in tasks):
        return None  # the cell has saved its first snapshot
      return next((t for t in tasks if t['kind'] == kind
                   and t['status'] == 'leased'
                   and t['task_id'] not in {v['task_id'] for v in victims}),
                  None)
    return find

  for kind in ('train', 'gt', 'fqe'):
    task = _wait_for(leased(kind, after_policy=kind == 'train'), workdir)
    assert _kill_worker_of(task, workdir), f'{task["task_id"]} ended first'
    victims.append(task)
  out = _finish(proc)
  assert proc.returncode == 0, out[-3000:]
  tasks = {t['task_id']: t for t in _tasks(workdir)}
  assert {t['status'] for t in tasks.values()} == {'done'}, out[-3000:]
  for victim in victims:  # handed to the new process at once, and finished
    assert tasks[victim['task_id']]['runs'] == 2
    assert tasks[victim['task_id']]['worker'] != victim['worker']
  for node in ('learner/0', 'actor/0', 'fqe/0'):
    assert (f'the {node} node was killed by SIGKILL (as the out-of-memory '
            'killer does); a new process takes its place') in out, out[-3000:]


# One BC cell (its updates sample actions too) whose checkpoint at its first
# snapshot comes long before its last, with little evaluation after it.
_RESUME_GRID = {
    'algorithms': {'bc': {}},
    'shared': {'hidden_size': [16], 'batch_size': [32],
               'learning_rate': [0.001]},
    'snapshot_steps': [20, 3000],
    'fqe': {'hidden_size': 16, 'num_blocks': 1, 'num_steps': 100,
            'batch_size': 32},
    'gt_episodes': 1, 'time_limit': 0.5, 'bootstrap_candidates': 0,
    'model': sweep_fixtures.TINY_MODEL,
}


def _policy_outputs(workdir, policy_id):
  from agents import snapshots  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  states = np.random.default_rng(0).normal(size=(32, 5)).astype(np.float32)
  return snapshots.load_snapshot(
      os.path.join(workdir, 'policies', policy_id)).policy_fn(states)


@pytest.mark.slow
def test_a_sweep_killed_inside_a_cell_saves_the_uninterrupted_policies(
    dataset, tmp_path):
  import numpy as np  # pylint: disable=g-import-not-at-top
  grid = tmp_path / 'resume.json'
  grid.write_text(json.dumps(_RESUME_GRID))
  straight = str(tmp_path / 'straight')
  proc = _start(dataset, straight, f'--grid={grid}')
  out = _finish(proc)
  assert proc.returncode == 0, out[-3000:]

  workdir = str(tmp_path / 'killed')
  proc = _start(dataset, workdir, f'--grid={grid}')

  def first_snapshot_saved(tasks):
    train = [t for t in tasks if t['kind'] == 'train']
    return (train and train[0]['status'] == 'leased' and
            any(t['kind'] == 'gt' for t in tasks))

  _wait_for(first_snapshot_saved, workdir)
  os.killpg(proc.pid, signal.SIGKILL)  # the machine "crashes" mid-cell
  proc.communicate()
  assert not any(name.endswith('-3000') for name in
                 os.listdir(os.path.join(workdir, 'policies')))
  proc = _start(dataset, workdir, f'--grid={grid}')
  out = _finish(proc)
  assert proc.returncode == 0, out[-3000:]
  (train,) = [t for t in _tasks(workdir) if t['kind'] == 'train']
  assert train['runs'] == 2  # it really was interrupted and resumed
  (policy_id,) = [n for n in os.listdir(os.path.join(straight, 'policies'))
                  if n.endswith('-3000')]
  np.testing.assert_array_equal(_policy_outputs(workdir, policy_id),
                                _policy_outputs(straight, policy_id))


@pytest.mark.slow
def test_a_node_that_keeps_dying_ends_the_run_with_a_sentence(dataset,
                                                              tmp_path):
  grid = tmp_path / 'long.json'
  grid.write_text(json.dumps(_LONG_GRID))
  workdir = str(tmp_path / 'work')
  proc = _start(dataset, workdir, f'--grid={grid}', '--lease_seconds=3600')
  from launch import sweep  # pylint: disable=g-import-not-at-top
  killed = set()
  for _ in range(sweep.MAX_RESTARTS_PER_NODE + 1):
    def fresh_learner(tasks):
      return next((t for t in tasks if t['kind'] == 'train' and
                   t['status'] == 'leased' and t['worker'] not in killed),
                  None)
    task = _wait_for(fresh_learner, workdir)
    os.kill(int(task['worker'].rsplit(':', 1)[1]), signal.SIGKILL)
    killed.add(task['worker'])
  start = time.time()
  out = _finish(proc, timeout=120)
  assert time.time() - start < 60, out[-3000:]
  assert proc.returncode == 1, out[-3000:]
  assert (f'the learner/0 node died {sweep.MAX_RESTARTS_PER_NODE + 1} times '
          '(the last was killed by SIGKILL') in out, out[-3000:]
  assert 'logs/learner/0; stopping. Run the same command again to resume' in out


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


@pytest.mark.slow
def test_the_same_command_on_a_finished_sweep_exits_0_with_its_summary(
    dataset, tmp_path):
  # It used to start the program, whose coordinator stopped it at once while
  # its nodes were still starting, and Launchpad SIGKILLed the launcher 10 s
  # later (exit 137). Now nothing starts: the report is rendered again.
  workdir = str(tmp_path / 'work')
  first = _start(dataset, workdir)
  out = _finish(first)
  assert first.returncode == 0, out[-3000:]
  runs = {t['task_id']: t['runs'] for t in _tasks(workdir)}
  again = _start(dataset, workdir)
  out = _finish(again, timeout=120)
  assert again.returncode == 0, out[-3000:]
  assert 'ohs-sweep: finished before' in out, out[-3000:]
  assert {t['task_id']: t['runs'] for t in _tasks(workdir)} == runs
  os.remove(os.path.join(workdir, 'report', 'report.json'))
  again = _start(dataset, workdir)
  _finish(again, timeout=120)
  assert again.returncode == 0
  assert _report_policy_ids(workdir) == _grid_policy_ids()  # rendered again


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
  # Nor does it promise a report it will not write.
  assert 'report will be at' not in proc.stdout, proc.stdout


@pytest.mark.heavy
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


@pytest.mark.parametrize('grid, message', [
    ({'algorithms': {'nope': {}}, 'snapshot_steps': [10]},
     "Unknown algorithm 'nope'; registered algorithms are: bc, crr, d4pg"),
    ({'algorithms': {'bc': {}}, 'shared': {'learning_rate': ['fast']},
      'snapshot_steps': [10]},
     "bc hyperparameter learning_rate='fast' must be a number"),
    ({'algorithms': {'crr': {'hiden_size': [4]}}, 'snapshot_steps': [10]},
     "Unknown hyperparameter(s) hiden_size for algorithm 'crr'"),
    ({'algorithms': {'bc': {}}, 'shared': {'num_blocks': [1.5]},
      'snapshot_steps': [10]}, 'num_blocks=1.5 must be an integer'),
    ({'algorithms': {'bc': {}}, 'snapshot_steps': [10],
      'fqe': {'num_stepz': 5}}, "unknown FQE setting 'num_stepz'"),
])
def test_a_bad_grid_is_refused_before_any_node_starts(dataset, tmp_path, grid,
                                                      message):
  path = tmp_path / 'grid.json'
  path.write_text(json.dumps(grid))
  workdir = tmp_path / 'work'
  proc = subprocess.run(_sweep_command(dataset, str(workdir), f'--grid={path}'),
                        capture_output=True, text=True, timeout=300)
  assert proc.returncode == 2, proc.stderr
  lines = proc.stderr.strip().splitlines()
  assert len(lines) == 1 and message in lines[0], proc.stderr
  assert not workdir.exists()  # nothing launched, nothing written


@pytest.mark.slow
def test_a_failed_task_is_named_at_the_end_and_the_exit_code_says_so(
    dataset, tmp_path):
  grid = tmp_path / 'diverging.json'
  grid.write_text(json.dumps({
      'algorithms': {'bc': {}}, 'snapshot_steps': [20],
      'shared': {'hidden_size': [16], 'batch_size': [32]},
      # FQE with this step size turns the loss into NaN within a few updates.
      'fqe': {'hidden_size': 16, 'num_steps': 200, 'learning_rate': 1e12},
      'gt_episodes': 0, 'model': sweep_fixtures.TINY_MODEL}))
  workdir = str(tmp_path / 'work')
  proc = subprocess.run(_sweep_command(dataset, workdir, f'--grid={grid}'),
                        capture_output=True, text=True, timeout=400)
  assert proc.returncode == 1, proc.stderr[-3000:]
  assert 'ohs-sweep: 1 task(s) failed for good' in proc.stderr
  (line,) = [l for l in proc.stderr.splitlines() if l.startswith('  fqe/')]
  assert 'FQEDivergedError: The FQE loss of' in line and 'NaN' in line
  assert line.endswith(f'(log: {workdir}/logs/fqe/0)'), line
  with open(os.path.join(workdir, 'report', 'report.json')) as f:
    (failed,) = json.load(f)['run']['failed_tasks']
  assert failed['task_id'] == line.split(':')[0].strip()
  # Every other console script on what this sweep wrote, as a user runs it.
  env = dict(os.environ)
  env.pop('TF2_BEHAVIOR', None)
  env.pop('TF_CPP_MIN_LOG_LEVEL', None)
  bin_dir = os.path.dirname(sys.executable)

  def cli(name, *args):
    return subprocess.run([os.path.join(bin_dir, name), *args], env=env,
                          capture_output=True, text=True, timeout=300)

  report = cli('ohs-report', f'--workdir={workdir}')
  assert report.returncode == 0, report.stderr[-2000:]
  assert report.stdout.strip().endswith('report/index.html')
  (policy,) = os.listdir(os.path.join(workdir, 'policies'))
  fqe = cli('ohs-fqe', f'--dataset={dataset}', '--num_steps=50',
            f'--policy={os.path.join(workdir, "policies", policy)}',
            f'--output={tmp_path / "fqe_out"}')
  assert fqe.returncode == 0, fqe.stderr[-2000:]
  assert json.loads(fqe.stdout)['fqe_steps'] == 50
  info = cli('ohs-dataset-info', f'--dataset={dataset}',
             '--task=cartpole_swingup')
  assert info.returncode == 0 and json.loads(info.stdout)['episodes'] == 4
