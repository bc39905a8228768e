"""WORKDIR/results.sqlite: run config, tasks with leases, policies, estimates, ground truth.

Only the coordinator writes it (from its Courier threads, serialised by a lock);
`ohs-report` reads it at any time, mid-run included (WAL mode lets readers in while
the coordinator writes). Every write is one transaction, so a crash loses at most the
task in flight, which is leased again. It stores and reads rows only: what the rows
mean for the report (the bootstrap merge, the ground truth's halves) is
`launch.report_policies`'s.
"""

import contextlib
import json
import os
import sqlite3
import threading
import time
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional
from typing import Sequence

from common import critics

PENDING, LEASED, DONE, FAILED = 'pending', 'leased', 'done', 'failed'

RESULTS_FILE = 'results.sqlite'
# The run-table key of the data's own values (the coordinator's
# dataset_values; the report shows them beside the policies').
DATASET_VALUES = 'dataset_values'


# The statistics source of the candidates' bootstrap FQE (launch.coordinator).
BOOTSTRAP_SOURCE = 'ope_bootstrap'
# The statistics source of each policy's distance from the data, measured by
# the FQE node that screens it (`evaluation.policy_kernel.distance_from_data`),
# one row {'distance': d} per policy; report policies carry it as
# `data_distance` (`launch.report_policies`).
DATA_SOURCE = 'data'
def results_path(workdir: str) -> str:
  """WORKDIR/results.sqlite, the one home of the results database's name."""
  return os.path.join(workdir, RESULTS_FILE)


def node_of(worker: str) -> str:
  """The node ('fqe/0') of a worker name ('fqe-0@host:pid')."""
  role, _, index = worker.split('@', 1)[0].rpartition('-')
  return f'{role}/{index}'

_SCHEMA = """
CREATE TABLE IF NOT EXISTS run (
  key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS tasks (
  task_id TEXT PRIMARY KEY, kind TEXT NOT NULL, payload TEXT NOT NULL,
  status TEXT NOT NULL, worker TEXT, lease_expires REAL,
  runs INTEGER NOT NULL DEFAULT 0, error TEXT,
  created REAL NOT NULL, started REAL, finished REAL);
CREATE INDEX IF NOT EXISTS tasks_by_status ON tasks (kind, status);
CREATE TABLE IF NOT EXISTS policies (
  policy_id TEXT PRIMARY KEY, cell_id TEXT NOT NULL, algorithm TEXT NOT NULL,
  hparams TEXT NOT NULL, learner_steps INTEGER NOT NULL, path TEXT NOT NULL,
  created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS statistics (
  policy_id TEXT NOT NULL, source TEXT NOT NULL, fqe_steps INTEGER NOT NULL,
  stats TEXT NOT NULL, PRIMARY KEY (policy_id, source, fqe_steps));
CREATE TABLE IF NOT EXISTS ground_truth (
  policy_id TEXT PRIMARY KEY, mean REAL NOT NULL, stderr REAL,
  episodes INTEGER NOT NULL, result TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS nodes (
  worker TEXT PRIMARY KEY, peak_rss_mib REAL NOT NULL, updated REAL NOT NULL);
CREATE TABLE IF NOT EXISTS node_cpu (
  worker TEXT NOT NULL, kind TEXT NOT NULL, seconds REAL NOT NULL,
  PRIMARY KEY (worker, kind));
CREATE TABLE IF NOT EXISTS progress (
  task_id TEXT PRIMARY KEY, worker TEXT NOT NULL, done INTEGER NOT NULL,
  total INTEGER NOT NULL, updated REAL NOT NULL);
CREATE TABLE IF NOT EXISTS online_episodes (
  step INTEGER PRIMARY KEY, policy_id TEXT NOT NULL, seed INTEGER NOT NULL,
  discounted_return REAL NOT NULL, created REAL NOT NULL);
"""


class WorkdirConfigError(ValueError):
  """The workdir holds a run with a different configuration."""


class ResultsStore:
  """The results database of one workdir."""

  def __init__(self, path: str, readonly: bool = False,
               clock: Callable[[], float] = time.time):
    """Opens (or creates) the database.

    Args:
      path: the database file, `results_path(workdir)`.
      readonly: open for reading only (progress bars, `ohs-report`).
      clock: seconds since the epoch; leases expire by it (tests pass a fake).
    """
    self._path = path
    self._clock = clock
    if readonly:
      self._db = sqlite3.connect(f'file:{path}?mode=ro', uri=True,
                                 check_same_thread=False)
    else:
      self._db = sqlite3.connect(path, check_same_thread=False,
                                 isolation_level=None, timeout=30)
      self._db.execute('PRAGMA journal_mode=WAL')
      self._db.execute('PRAGMA synchronous=NORMAL')
      self._db.executescript(_SCHEMA)
    self._db.row_factory = sqlite3.Row
    self._lock = threading.Lock()

  def close(self):
    self._db.close()

  @contextlib.contextmanager
  def _transaction(self):
    with self._lock:
      self._db.execute('BEGIN IMMEDIATE')
      try:
        yield self._db
      except BaseException:
        self._db.execute('ROLLBACK')
        raise
      self._db.execute('COMMIT')

  def _query(self, sql: str, args: Sequence[Any] = ()) -> List[sqlite3.Row]:
    with self._lock:
      return self._db.execute(sql, args).fetchall()

  # Run configuration.

  def init_run(self, config: Mapping[str, Any], new_run: bool = False) -> bool:
    """Records the run's config; returns True if the workdir was already this run.

    Args:
      config: JSON-able description of the run (task, dataset, grid...).
      new_run: discard a different run found in the workdir instead of refusing.

    Raises:
      WorkdirConfigError: the workdir holds a different run and new_run is False.
    """
    if self.check_run(config, new_run):
      return True
    encoded = json.dumps(config, sort_keys=True)
    with self._transaction() as db:
      for table in ('run', 'tasks', 'policies', 'statistics', 'ground_truth',
                    'online_episodes'):
        db.execute(f'DELETE FROM {table}')
      db.execute("INSERT INTO run VALUES ('config', ?)", (encoded,))
      db.execute("INSERT INTO run VALUES ('created', ?)",
                 (json.dumps(self._clock()),))
    return False

  def check_run(self, config: Mapping[str, Any], new_run: bool = False) -> bool:
    """True if the workdir holds this run, False if none (or new_run).

    Raises:
      WorkdirConfigError: the workdir holds a different run and new_run is False.
    """
    rows = self._query("SELECT value FROM run WHERE key='config'")
    if not rows:
      return False
    if rows[0]['value'] == json.dumps(config, sort_keys=True):
      return True
    if new_run:
      return False
    held = json.loads(rows[0]['value'])
    given = json.loads(json.dumps(config))
    differ = sorted(k for k in set(held) | set(given)
                    if held.get(k) != given.get(k))
    raise WorkdirConfigError(
        f'The workdir {os.path.dirname(os.path.abspath(self._path))} holds a '
        f'different run (it differs in {", ".join(differ)}); use another '
        '--workdir, or pass --new_run to discard its results.')

  def run_config(self) -> Optional[Dict[str, Any]]:
    rows = self._query("SELECT value FROM run WHERE key='config'")
    return json.loads(rows[0]['value']) if rows else None

  def set_run_value(self, key: str, value: Any) -> None:
    with self._transaction() as db:
      db.execute('INSERT OR REPLACE INTO run VALUES (?, ?)',
                 (key, json.dumps(value)))

  def run_value(self, key: str, default: Any = None) -> Any:
    rows = self._query('SELECT value FROM run WHERE key=?', (key,))
    return json.loads(rows[0]['value']) if rows else default

  # Tasks and leases.

  def add_task(self, task_id: str, kind: str, payload: Mapping[str, Any]) -> bool:
    """Adds a pending task unless one with this id exists (done ones stay done).

    Returns whether it was added (False: it existed).
    """
    with self._transaction() as db:
      return db.execute(
          'INSERT OR IGNORE INTO tasks (task_id, kind, payload, status, created)'
          ' VALUES (?, ?, ?, ?, ?)',
          (task_id, kind, json.dumps(payload), PENDING,
           self._clock())).rowcount == 1

  def release_all_leases(self) -> int:
    """At a restart every old worker is gone: their tasks become pending."""
    with self._transaction() as db:
      return db.execute(
          'UPDATE tasks SET status=?, worker=NULL, lease_expires=NULL '
          'WHERE status=?', (PENDING, LEASED)).rowcount

  def lease(self, kinds: Iterable[str], worker: str, lease_seconds: float,
            limit: int = 1, max_runs: Optional[int] = None,
            why_failed: Callable[[Mapping[str, Any]], str] = None,
            task_ids: Optional[Sequence[str]] = None
            ) -> List[Dict[str, Any]]:
    """Leases up to `limit` runnable tasks of the given kinds to `worker`.

    With `task_ids`, only those (a batch, `launch.batches`), handed out in
    the order given.

    Runnable: pending, or leased with an expired lease (its worker died). A
    runnable task already handed out `max_runs` times without finishing (each
    time its worker died) fails for good instead, with `why_failed(row)` as
    its cause, so a task that kills every worker cannot loop forever.
    """
    kinds = list(kinds)
    marks = ','.join('?' * len(kinds))
    only, only_args = '', ()
    if task_ids is not None:
      only = f' AND task_id IN ({",".join("?" * len(task_ids))})'
      only_args = tuple(task_ids)
    with self._transaction() as db:
      now = self._clock()
      leased = []
      while len(leased) < limit:
        rows = db.execute(
            f'SELECT * FROM tasks WHERE kind IN ({marks}){only} '
            'AND (status=? OR (status=? AND lease_expires<?)) '
            'ORDER BY created, task_id LIMIT ?',
            (*kinds, *only_args, PENDING, LEASED, now,
             limit - len(leased))).fetchall()
        if not rows:
          break
        for row in rows:
          if max_runs is not None and row['runs'] >= max_runs:
            error = (why_failed(dict(row)) if why_failed else
                     f'its worker died {row["runs"]} times while running it')
            db.execute(
                'UPDATE tasks SET status=?, finished=?, error=?, '
                'lease_expires=NULL WHERE task_id=?',
                (FAILED, now, error, row['task_id']))
            continue
          db.execute(
              'UPDATE tasks SET status=?, worker=?, lease_expires=?, '
              'runs=runs+1, started=? WHERE task_id=?',
              (LEASED, worker, now + lease_seconds, now, row['task_id']))
          leased.append(row)
    if task_ids is not None:
      place = {task_id: i for i, task_id in enumerate(task_ids)}
      leased.sort(key=lambda r: place[r['task_id']])
    return [{'task_id': r['task_id'], 'kind': r['kind'],
             'payload': json.loads(r['payload'])} for r in leased]

  def release_node_leases(self, node: str, keep_worker: str) -> int:
    """Hands back at once the tasks of a node's earlier, dead incarnations.

    A replaced worker process joins under a new name on the same node
    (`node_of`); its predecessor's leases need not wait to expire.
    """
    with self._transaction() as db:
      rows = db.execute('SELECT task_id, worker FROM tasks WHERE status=?',
                        (LEASED,)).fetchall()
      stale = [r['task_id'] for r in rows
               if r['worker'] and r['worker'] != keep_worker
               and node_of(r['worker']) == node]
      for task_id in stale:
        db.execute('UPDATE tasks SET status=?, lease_expires=NULL '
                   'WHERE task_id=?', (PENDING, task_id))
      return len(stale)

  def heartbeat(self, task_ids: Iterable[str], worker: str,
                lease_seconds: float) -> None:
    with self._transaction() as db:
      for task_id in task_ids:
        db.execute(
            'UPDATE tasks SET lease_expires=? WHERE task_id=? AND worker=? '
            'AND status=?', (self._clock() + lease_seconds, task_id, worker,
                             LEASED))

  def record_progress(self, task_ids: Iterable[str], worker: str, done: int,
                      total: int) -> None:
    """How far the worker is into its leased tasks (FQE: updates of total)."""
    with self._transaction() as db:
      for task_id in task_ids:
        db.execute(
            'INSERT OR REPLACE INTO progress SELECT task_id, worker, ?, ?, ? '
            'FROM tasks WHERE task_id=? AND worker=? AND status=?',
            (int(done), int(total), self._clock(), task_id, worker, LEASED))

  def running(self, kind: str) -> List[Dict[str, Any]]:
    """The leased tasks of `kind`: task_id, worker and progress done / total
    (None until the worker holding the lease reports it: a task leased again
    after its worker died does not show the dead worker's progress)."""
    try:
      rows = self._query(
          'SELECT t.task_id, t.worker, p.done, p.total FROM tasks t '
          'LEFT JOIN progress p '
          'ON p.task_id = t.task_id AND p.worker = t.worker '
          'WHERE t.kind=? AND t.status=? ORDER BY t.task_id', (kind, LEASED))
    except sqlite3.OperationalError:  # a database from before the table
      return []
    return [dict(r) for r in rows]

  def record_memory(self, worker: str, peak_rss_mib: float) -> None:
    """Keeps the largest peak resident memory a worker process reported."""
    with self._transaction() as db:
      db.execute(
          'INSERT INTO nodes (worker, peak_rss_mib, updated) VALUES (?, ?, ?) '
          'ON CONFLICT(worker) DO UPDATE SET peak_rss_mib=MAX(peak_rss_mib, '
          'excluded.peak_rss_mib), updated=excluded.updated',
          (worker, float(peak_rss_mib), self._clock()))

  def node_memory(self) -> List[Dict[str, Any]]:
    """Every worker's peak resident memory (MiB), as reported so far.

    Empty for a workdir made before the nodes table existed (read-only).
    """
    try:
      rows = self._query('SELECT worker, peak_rss_mib FROM nodes')
    except sqlite3.OperationalError:
      return []
    return [dict(r) for r in rows]

  def record_cpu(self, worker: str, seconds: Mapping[str, float]) -> None:
    """Keeps a worker process's CPU seconds so far per task kind (totals)."""
    with self._transaction() as db:
      db.executemany(
          'INSERT INTO node_cpu (worker, kind, seconds) VALUES (?, ?, ?) '
          'ON CONFLICT(worker, kind) DO UPDATE SET seconds=MAX(seconds, '
          'excluded.seconds)',
          [(worker, kind, float(v)) for kind, v in seconds.items()])

  def node_cpu(self) -> List[Dict[str, Any]]:
    """Every worker's CPU seconds per task kind (worker, kind, seconds).

    Empty for a workdir made before the table existed (read-only).
    """
    try:
      rows = self._query('SELECT worker, kind, seconds FROM node_cpu')
    except sqlite3.OperationalError:
      return []
    return [dict(r) for r in rows]

  def requeue(self, task_id: str,
              payload: Optional[Mapping[str, Any]] = None) -> bool:
    """Makes a task pending again as if new (its runs and error cleared),
    with `payload` in place of its own when given; False if there is none."""
    with self._transaction() as db:
      if payload is not None:
        db.execute('UPDATE tasks SET payload=? WHERE task_id=?',
                   (json.dumps(payload), task_id))
      return db.execute(
          'UPDATE tasks SET status=?, worker=NULL, lease_expires=NULL, '
          'runs=0, error=NULL, started=NULL, finished=NULL WHERE task_id=?',
          (PENDING, task_id)).rowcount == 1

  def complete(self, task_id: str) -> None:
    with self._transaction() as db:
      db.execute(
          'UPDATE tasks SET status=?, finished=?, lease_expires=NULL '
          'WHERE task_id=?', (DONE, self._clock(), task_id))

  def fail(self, task_id: str, error: str) -> None:
    """Records a failure with its cause; the task is not retried."""
    with self._transaction() as db:
      db.execute(
          'UPDATE tasks SET status=?, finished=?, error=?, lease_expires=NULL '
          'WHERE task_id=?', (FAILED, self._clock(), error, task_id))

  def task(self, task_id: str) -> Optional[Dict[str, Any]]:
    """The task's row, its payload decoded as `lease` hands it out."""
    rows = self._query('SELECT * FROM tasks WHERE task_id=?', (task_id,))
    if not rows:
      return None
    task = dict(rows[0])
    task['payload'] = json.loads(task['payload'])
    return task

  def tasks(self, kind: Optional[str] = None) -> List[Dict[str, Any]]:
    if kind is None:
      rows = self._query('SELECT * FROM tasks ORDER BY created, task_id')
    else:
      rows = self._query(
          'SELECT * FROM tasks WHERE kind=? ORDER BY created, task_id', (kind,))
    return [dict(r) for r in rows]

  def evaluation_tasks(self, kind: str) -> List[Dict[str, Any]]:
    """The kind's per-policy tasks, each with its policy's place in the grid.

    Every row of `tasks(kind)` with its policy's 'cell_id' and
    'learner_steps' added (for `launch.batches`; a task whose policy is not
    recorded gets its own task id and 0), and 'runnable': whether `lease`
    would hand it out now (pending, or leased with an expired lease).
    """
    places = {r['policy_id']: (r['cell_id'], r['learner_steps'])
              for r in self._query(
                  'SELECT policy_id, cell_id, learner_steps FROM policies')}
    now = self._clock()
    out = []
    for task in self.tasks(kind):
      policy_id = json.loads(task['payload']).get('policy_id')
      task['cell_id'], task['learner_steps'] = places.get(
          policy_id, (task['task_id'], 0))
      task['runnable'] = task['status'] == PENDING or (
          task['status'] == LEASED and task['lease_expires'] is not None and
          task['lease_expires'] < now)
      out.append(task)
    return out

  def counts(self) -> Dict[str, Dict[str, int]]:
    """{kind: {status: n}} for progress bars."""
    out: Dict[str, Dict[str, int]] = {}
    for row in self._query(
        'SELECT kind, status, COUNT(*) AS n FROM tasks GROUP BY kind, status'):
      out.setdefault(row['kind'], {})[row['status']] = row['n']
    return out

  def all_finished(self) -> bool:
    rows = self._query('SELECT COUNT(*) AS n FROM tasks WHERE status IN (?, ?)',
                       (PENDING, LEASED))
    return rows[0]['n'] == 0

  # Results.

  def add_policy(self, policy_id: str, cell_id: str, algorithm: str,
                 hparams: Mapping[str, Any], learner_steps: int,
                 path: str) -> None:
    with self._transaction() as db:
      db.execute(
          'INSERT OR REPLACE INTO policies VALUES (?, ?, ?, ?, ?, ?, ?)',
          (policy_id, cell_id, algorithm, json.dumps(hparams, sort_keys=True),
           int(learner_steps), path, self._clock()))

  def add_statistics(self, policy_id: str, source: str, fqe_steps: int,
                     stats: Mapping[str, Any]) -> None:
    """source 'orl' (fqe_steps 0) or 'ope' (one row per recorded FQE step)."""
    with self._transaction() as db:
      db.execute('INSERT OR REPLACE INTO statistics VALUES (?, ?, ?, ?)',
                 (policy_id, source, int(fqe_steps), json.dumps(stats)))

  def add_ground_truth(self, policy_id: str, result: Mapping[str, Any]) -> None:
    with self._transaction() as db:
      db.execute(
          'INSERT OR REPLACE INTO ground_truth VALUES (?, ?, ?, ?, ?)',
          (policy_id, float(result['mean']),
           None if result.get('stderr') is None else float(result['stderr']),
           int(len(result['discounted_returns'])), json.dumps(result)))

  def ground_truth_returns(self) -> Dict[str, List[float]]:
    """{policy_id: its ground-truth episodes' discounted returns}."""
    return {policy_id: row['result']['discounted_returns']
            for policy_id, row in sorted(self.ground_truth().items())}

  def add_online_episode(self, step: int, policy_id: str, seed: int,
                         discounted_return: float) -> bool:
    """Records online episode `step` of `ohs-select`; False if it exists."""
    with self._transaction() as db:
      return db.execute(
          'INSERT OR IGNORE INTO online_episodes VALUES (?, ?, ?, ?, ?)',
          (int(step), policy_id, int(seed), float(discounted_return),
           self._clock())).rowcount == 1

  def online_episodes(self) -> List[Dict[str, Any]]:
    """The online episodes so far, by step ([] in an older, read-only file)."""
    try:
      rows = self._query('SELECT * FROM online_episodes ORDER BY step')
    except sqlite3.OperationalError:  # no such table: opened read-only
      return []
    return [dict(r) for r in rows]

  def clear_online_episodes(self) -> int:
    with self._transaction() as db:
      return db.execute('DELETE FROM online_episodes').rowcount

  def policies(self) -> List[Dict[str, Any]]:
    """Every policy row by id: policy_id, cell_id, algorithm, hparams
    (decoded), learner_steps, path."""
    return [{'policy_id': r['policy_id'], 'cell_id': r['cell_id'],
             'algorithm': r['algorithm'],
             'hparams': json.loads(r['hparams']),
             'learner_steps': r['learner_steps'], 'path': r['path']}
            for r in self._query('SELECT * FROM policies ORDER BY policy_id')]

  def latest_statistics(self) -> Dict[str, Dict[str, Dict[str, Any]]]:
    """{policy_id: {source: statistics}}, each source's row of most FQE steps.

    Sources in name order; every source stored (`critics.CRITICS`,
    BOOTSTRAP_SOURCE, DATA_SOURCE).
    """
    stats: Dict[str, Dict[str, Any]] = {}
    # Ascending FQE steps: the last OPE row of a policy (its final fit) wins.
    for row in self._query(
        'SELECT * FROM statistics ORDER BY policy_id, source, fqe_steps'):
      stats.setdefault(row['policy_id'], {})[row['source']] = json.loads(
          row['stats'])
    return stats

  def ground_truth(self) -> Dict[str, Dict[str, Any]]:
    """{policy_id: its ground-truth row}: mean, stderr, episodes and the
    result as reported (decoded: `discounted_returns`, ...)."""
    return {r['policy_id']: {'mean': r['mean'], 'stderr': r['stderr'],
                             'episodes': r['episodes'],
                             'result': json.loads(r['result'])}
            for r in self._query('SELECT * FROM ground_truth')}

  def fqe_curves(self) -> List[Dict[str, Any]]:
    return [{'policy_id': r['policy_id'], 'fqe_steps': r['fqe_steps'],
             'statistics': json.loads(r['stats'])}
            for r in self._query(
                "SELECT * FROM statistics WHERE source=? "
                'ORDER BY policy_id, fqe_steps', (critics.OPE,))]
