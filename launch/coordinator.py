"""The coordinator node: hands out tasks, collects results, writes the report.

The report is `launch.workdir_report`'s, written once every task is done.

It is the only writer of WORKDIR/results.sqlite. Workers call it by Courier RPC:
`request` leases tasks, `heartbeat` keeps leases alive, `report_*` deliver
results. Tasks (`launch.task_kinds`): `train` (one grid cell), `fqe` (one
policy: ORL and OPE statistics), `gt` (one policy: ground-truth returns), and on
state tasks `model` (one per sweep: fit the dynamics ensemble of the dataset)
and `model_ope` (one policy: its model-based V(s0), leased only once the model
is fitted). A snapshot's evaluation tasks are added the moment its learner
reports it, so evaluation runs beside training. When the grid asks for it, the
`fqe` stage is a screen: once every policy has its OPE V(s0), the grid's
`bootstrap_candidates` best get a `fqe_bootstrap` task each (FQE again, as
bootstrap replicates, for the interval of each candidate's V(s0)).
"""

import os
import threading
import time
import traceback
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

from absl import logging

from agents import critic_statistics
from agents.fqe import config as fqe_config
from common import critics
from evaluation.report import records
from launch import batches
from launch import grids
from launch import report_policies
from launch import results_store
from launch import task_kinds
from launch import workdir_report

# The one model task of a sweep.
MODEL_TASK_ID = 'model/fit'

# The kinds a worker asking for several tasks gets as one vectorised batch.
_BATCHED = (task_kinds.FQE, task_kinds.BOOTSTRAP, task_kinds.MODEL_OPE)

DEFAULT_FQE_BATCH_SIZE = 16
# Pixel tasks: stacking pixel critics saves nothing (each member runs its own
# convolutions; BENCHMARKS.md, pixel learner throughput), so small batches let
# FQE start while training still runs instead of after it.
PIXEL_FQE_BATCH_SIZE = 4
# A task handed out this many times, its worker dying each time, fails for good.
MAX_TASK_RUNS = 3


def default_fqe_batch_size(task: str) -> int:
  """Policies per vectorised FQE task unless the sweep's config says."""
  from offline import specs  # pylint: disable=g-import-not-at-top
  if specs.task_spec(task).has_images:
    return PIXEL_FQE_BATCH_SIZE
  return DEFAULT_FQE_BATCH_SIZE

def node_log(workdir: str, worker: Optional[str]) -> Optional[str]:
  """The log file of the node a worker ran on: WORKDIR/logs/<group>/<i>."""
  if not worker:
    return None
  return os.path.join(workdir, 'logs', results_store.node_of(worker))


class Coordinator:
  """Task table and results of one sweep; a Courier node with a `run()`."""

  def __init__(self,
               workdir: str,
               config: Dict[str, Any],
               lease_seconds: float = 120.0,
               fqe_batch_size: int = DEFAULT_FQE_BATCH_SIZE,
               new_run: bool = False,
               stop_program: bool = True,
               write_report: bool = True,
               report_writer: Optional[Callable[..., Dict[str, str]]] = None,
               clock: Callable[[], float] = time.time,
               dataset_values: Optional[Mapping[str, float]] = None,
               model_config: Optional[Mapping[str, Any]] = None,
               model_batch_size: int = DEFAULT_FQE_BATCH_SIZE):
    """Opens (or resumes) the sweep in `workdir`.

    Args:
      workdir: the sweep's directory (results.sqlite, policies/, checkpoints/...).
      config: the run config (task, dataset, grid as JSON, discount...); a
        workdir holding a different config is refused unless new_run.
      lease_seconds: a task whose worker sends no heartbeat for this long is
        handed out again.
      fqe_batch_size: policies per FQE task batch (vectorised FQE), cut
        from the grid's order (`launch.batches`).
      new_run: discard a different run found in the workdir.
      stop_program: call lp.stop() when everything is done (off in tests).
      write_report: write WORKDIR/report when everything is done.
      report_writer: what writes it (default evaluation.report.write_report;
        tests pass their own).
      clock: seconds since the epoch, for leases (tests pass a fake).
      dataset_values: values of the data the report shows beside the
      policies' (`mean_discounted_return`), kept in results.sqlite's run
      table (not in the config, so older workdirs still resume).
      model_config: the `agents.dynamics.DynamicsConfig` JSON of the
        model-based estimator, None for none (pixel tasks). In the fit
        task's payload, not the run config, so a workdir from before the
        estimator resumes and gets its model tasks.
      model_batch_size: policies per `model_ope` batch.
    """
    os.makedirs(workdir, exist_ok=True)
    self._workdir = workdir
    self._config = config
    self._lease_seconds = lease_seconds
    self._fqe_batch_size = fqe_batch_size
    self._model_config = model_config
    self._model_batch_size = model_batch_size
    self._stop_program = stop_program
    self._write_report = write_report
    self._report_writer = report_writer
    self._store = results_store.ResultsStore(results_store.results_path(workdir),
                                             clock=clock)
    resumed = self._store.init_run(config, new_run=new_run)
    if dataset_values:
      self._store.set_run_value(results_store.DATASET_VALUES,
                                dict(dataset_values))
    released = self._store.release_all_leases()
    if resumed:
      logging.info('Resuming %s: %d interrupted tasks handed out again.',
                   workdir, released)
    external = config.get('policies')
    grid = grids.grid_from_json(config['grid'], config['grid']['name'],
                                allow_empty=bool(external))
    for cell in grid.cells:
      self._store.add_task(
          _train_task_id(cell.cell_id), task_kinds.TRAIN,
          task_kinds.CellPayload(cell.cell_id, cell.algorithm,
                                 cell.hparams_dict,
                                 list(cell.snapshot_steps)).to_json())
    # The order the vectorised batches are cut from (launch/batches.py).
    self._order = batches.grid_order(grid.cells,
                                     (external or {}).get('ids', ()))
    # Policies trained elsewhere (already imported into WORKDIR/policies by
    # ohs-sweep): evaluated from the start, like a snapshot just saved.
    for policy_id in (external or {}).get('ids', ()):
      self._add_policy(policy_id, policy_id, critics.EXTERNAL, {}, 0,
                       os.path.join(workdir, 'policies', policy_id))
    # Worker name -> time of its last call; workers told the sweep is over.
    self._last_contact: Dict[str, float] = {}
    self._released = set()
    self._finished = threading.Event()
    self._finish_lock = threading.Lock()
    self._report_paths: Optional[Dict[str, str]] = None
    # A resumed sweep from before the estimator gets its model tasks.
    queue_model(self._store, workdir, model_config)
    self._queue_bootstrap()  # a resumed sweep whose screen was over
    self._check_finished()

  # RPC methods.

  def join(self, worker: str) -> int:
    """A worker process starts: its node's earlier incarnations are dead.

    A replaced worker (a new process on the same node) joins here, and the
    tasks its dead predecessor held go back to the queue at once instead of
    when their leases expire. Returns how many were handed back.
    """
    self._last_contact[worker] = time.time()
    released = self._store.release_node_leases(results_store.node_of(worker),
                                               keep_worker=worker)
    if released:
      logging.warning('%s joined; %d task(s) of its dead predecessor handed '
                      'out again.', worker, released)
    return released

  def request(self, worker: str, kinds: Sequence[str],
              limit: int = 1,
              peak_rss_mib: Optional[float] = None,
              cpu_seconds: Optional[Mapping[str, float]] = None
              ) -> Dict[str, Any]:
    """Leases up to `limit` tasks of `kinds`; `done` says the sweep is over.

    A worker asking for more than one task gets a vectorised batch: FQE,
    bootstrap and model rollout tasks go out in the fixed batches of
    `launch.batches` (fqe_batch_size or model_batch_size policies, cut from
    the grid's order), each once none of its members can still arrive, so
    a policy is fitted beside the same policies in every run. Bootstrap
    tasks come only after training and the screen, never in the same batch.
    `peak_rss_mib` is the worker process's peak resident memory so far and
    `cpu_seconds` its CPU time so far per task kind (for the report's memory
    and CPU time per stage).
    """
    self._last_contact[worker] = time.time()
    if peak_rss_mib is not None:
      self._store.record_memory(worker, peak_rss_mib)
    if cpu_seconds:
      self._store.record_cpu(worker, cpu_seconds)
    if self._finished.is_set():
      self._released.add(worker)
      return {'tasks': [], 'done': True}
    kinds = list(kinds)
    if task_kinds.MODEL_OPE in kinds:
      kinds = self._model_kinds(kinds)
    single = [k for k in kinds if k not in _BATCHED or limit == 1]
    tasks = []
    if single:
      tasks = self._lease(worker, single, limit)
    for kind in [k for k in kinds if k not in single]:
      if tasks:
        break
      ids = self._next_batch(kind)
      if ids:
        tasks = self._lease(worker, [kind], limit, task_ids=ids[:limit])
    if not tasks:  # a task lease() failed for good may have been the last
      self._check_finished()
    return {'tasks': tasks, 'done': self._finished.is_set() and not tasks}

  def _lease(self, worker: str, kinds: List[str], limit: int,
             task_ids: Optional[List[str]] = None) -> List[Dict[str, Any]]:
    return self._store.lease(kinds, worker, self._lease_seconds, limit=limit,
                             max_runs=MAX_TASK_RUNS,
                             why_failed=self._why_failed, task_ids=task_ids)

  def _next_batch(self, kind: str) -> List[str]:
    """The task ids of the kind's next ready batch (`launch.batches`)."""
    size = (self._model_batch_size if kind == task_kinds.MODEL_OPE else
            self._fqe_batch_size)
    can_still_arrive = None  # the bootstrap's candidates are queued at once
    if kind == task_kinds.BOOTSTRAP:
      # One graph's worth of candidates (each has R replicate critics), so
      # the candidates spread over the FQE nodes instead of one node fitting
      # every graph in turn.
      size = min(size, fqe_config.policies_per_graph(
          _bootstrap_replicates(self._config)))
    else:
      training = {t['task_id'] for t in self._store.tasks(task_kinds.TRAIN)
                  if t['status'] in (results_store.PENDING,
                                     results_store.LEASED)}
      can_still_arrive = lambda key: _train_task_id(key[0]) in training
    return batches.next_batch(self._store.evaluation_tasks(kind), self._order,
                              size, can_still_arrive)

  def heartbeat(self, worker: str, task_ids: Sequence[str],
                peak_rss_mib: Optional[float] = None,
                progress: Optional[Sequence[int]] = None) -> None:
    """Keeps the worker's leases alive; `progress` is (done, total) of its
    tasks (FQE updates), shown by the sweep's progress bars."""
    self._last_contact[worker] = time.time()
    self._store.heartbeat(task_ids, worker, self._lease_seconds)
    if peak_rss_mib is not None:
      self._store.record_memory(worker, peak_rss_mib)
    if progress is not None:
      done, total = progress
      self._store.record_progress(task_ids, worker, done, total)

  def report_snapshot(self, worker: str, task_id: str, policy_id: str,
                      path: str, learner_steps: int) -> None:
    """A learner saved a policy: record it and queue its evaluation."""
    del worker
    task = self._store.task(task_id)
    if task is None:
      raise ValueError(f'Unknown task {task_id!r}.')
    cell = task['payload']
    self._add_policy(policy_id, cell['cell_id'], cell['algorithm'],
                     cell['hparams'], learner_steps, path)

  def _add_policy(self, policy_id: str, cell_id: str, algorithm: str,
                  hparams: Mapping[str, Any], learner_steps: int,
                  path: str) -> None:
    """Records a policy and queues its FQE and ground truth."""
    self._store.add_policy(policy_id, cell_id, algorithm, hparams,
                           learner_steps, path)
    evaluation = task_kinds.PolicyPayload(policy_id, path).to_json()
    self._store.add_task(f'fqe/{policy_id}', task_kinds.FQE, evaluation)
    if self._config.get('gt_episodes', 0) > 0:
      self._store.add_task(f'gt/{policy_id}', task_kinds.GT, evaluation)
    if self._model_config is not None:
      self._store.add_task(f'{task_kinds.MODEL_OPE}/{policy_id}',
                           task_kinds.MODEL_OPE, evaluation)

  def report_statistics(
      self, worker: str, task_id: str, policy_id: str,
      orl: Optional[critic_statistics.CriticStatistics],
      ope_curve: Sequence[critic_statistics.CurvePoint],
      error: Optional[str] = None,
      data_distance: Optional[float] = None) -> None:
    """An FQE worker's ORL statistics and OPE statistics along FQE steps.

    The records are stored as their JSON (`CriticStatistics.to_json`). With
    `error` (FQE diverged) the task is recorded as failed with its cause,
    keeping the statistics recorded before the failure. `data_distance` is
    the snapshot's distance from the data, which the bootstrap candidates
    are chosen by.
    """
    if orl is not None:  # a policy trained elsewhere has no critic, no ORL
      self._store.add_statistics(policy_id, critics.ORL, 0, orl.to_json())
    if data_distance is not None:
      self._store.add_statistics(policy_id, results_store.DATA_SOURCE, 0,
                                 {'distance': float(data_distance)})
    for point in ope_curve:
      self._store.add_statistics(policy_id, critics.OPE, int(point.fqe_steps),
                                 point.statistics.to_json())
    if error is None:
      self.complete(worker, task_id)
    else:
      self.fail(worker, task_id, error)

  def report_model_fit(self, worker: str, task_id: str,
                       summary: Dict[str, Any]) -> None:
    """The model node fitted (or loaded) the dataset's dynamics ensemble."""
    self._store.set_run_value('model_fit', dict(summary))
    self.complete(worker, task_id)

  def report_model_values(
      self, worker: str, task_id: str, policy_id: str,
      statistics: critic_statistics.CriticStatistics) -> None:
    """A policy's model-based V(s0), its members' values and their spread."""
    self._store.add_statistics(policy_id, critics.MODEL, 0,
                               statistics.to_json())
    self.complete(worker, task_id)

  def report_ground_truth(self, worker: str, task_id: str, policy_id: str,
                          result: Dict[str, Any]) -> None:
    self._store.add_ground_truth(policy_id, result)
    self.complete(worker, task_id)

  def report_bootstrap(
      self, worker: str, task_id: str, policy_id: str,
      statistics: Optional[critic_statistics.CriticStatistics],
      error: Optional[str] = None) -> None:
    """A candidate's bootstrap FQE: its replicates' V(s0) and interval
    (None when its fit diverged)."""
    if statistics is not None:
      self._store.add_statistics(policy_id, results_store.BOOTSTRAP_SOURCE,
                                 int(statistics.fqe_steps or 0),
                                 statistics.to_json())
    if error is None:
      self.complete(worker, task_id)
    else:
      self.fail(worker, task_id, error)

  def complete(self, worker: str, task_id: str) -> None:
    del worker
    self._store.complete(task_id)
    self._queue_bootstrap()
    self._check_finished()

  def fail(self, worker: str, task_id: str, error: str) -> None:
    """A task failed for a reason retrying will not fix; record its cause."""
    logging.error('Task %s failed on %s: %s', task_id, worker, error)
    self._store.fail(task_id, error)
    self._queue_bootstrap()
    self._check_finished()

  def counts(self) -> Dict[str, Dict[str, int]]:
    return self._store.counts()

  def is_finished(self) -> bool:
    return self._finished.is_set()

  def report_paths(self) -> Optional[Dict[str, str]]:
    return self._report_paths

  # The node's own thread.

  def run(self) -> None:
    """Logs progress until every task is done, then stops the program.

    Returns at once when the program is being stopped from outside (the
    launcher stopping a run whose node died, Ctrl-C), so the stop is clean.
    """
    import launchpad as lp  # pylint: disable=g-import-not-at-top
    last = None
    while not self._finished.is_set():
      if lp.wait_for_stop(1.0):
        logging.info('The program is stopping; results so far are saved.')
        return
      counts = self._store.counts()
      if counts != last:
        logging.info('progress: %s', counts)
        last = counts
    logging.info('Sweep finished; report: %s', self._report_paths)
    self._wait_for_workers_to_leave()
    if self._stop_program:
      lp.stop()

  # Internals.

  def _model_kinds(self, kinds: List[str]) -> List[str]:
    """The kinds a model worker may lease now.

    Rollouts wait for the fit: until it is done only `model` is leased. A
    fit that failed for good fails every rollout with its cause (they could
    never run).
    """
    fit = self._store.task(MODEL_TASK_ID)
    if fit is not None and fit['status'] == results_store.FAILED:
      for task in self._store.tasks(task_kinds.MODEL_OPE):
        if task['status'] == results_store.PENDING:
          self._store.fail(task['task_id'],
                           f'the dynamics model was not fitted: {fit["error"]}')
    ready = fit is not None and fit['status'] == results_store.DONE
    return kinds if ready else [k for k in kinds if k != task_kinds.MODEL_OPE]

  def _why_failed(self, task: Mapping[str, Any]) -> str:
    log = node_log(self._workdir, task.get('worker'))
    return (f'its worker died each of the {task["runs"]} times it ran the '
            f'task (killed, out of memory or crashed); see {log}')

  def _wait_for_workers_to_leave(self, grace: float = 30.0) -> None:
    """Lets live workers hear `done` and exit before the program is stopped.

    A worker stopped mid-call would wait for this server forever; one that
    returned from run() exits cleanly. Workers silent for a while (dead, or
    idle in another group's long task) are not waited for.
    """
    deadline = time.time() + grace
    while time.time() < deadline:
      recent = {w for w, t in list(self._last_contact.items())
                if time.time() - t < 10.0}
      if recent <= self._released:
        return
      time.sleep(0.5)

  def _queue_bootstrap(self) -> None:
    """Once the FQE screen is over, queues the candidates' bootstrap FQE."""
    if self._store.run_value('bootstrap_rule') == BOOTSTRAP_RULE:
      return
    with self._finish_lock:
      queue_bootstrap(self._store, self._workdir, self._config)

  def _check_finished(self) -> None:
    if self._finished.is_set() or not self._store.all_finished():
      return
    with self._finish_lock:
      # Again under the lock: the screen's last result may have queued the
      # bootstrap (`_queue_bootstrap`, same lock) since the check above.
      if self._finished.is_set() or not self._store.all_finished():
        return
      if self._write_report:
        try:
          self._report_paths = workdir_report.write_workdir_report(
              self._workdir, self._store, writer=self._report_writer)
        except Exception:  # pylint: disable=broad-except
          # The results are safe in the database; `ohs-report` can retry.
          logging.error('Writing the report failed:\n%s',
                        traceback.format_exc())
      self._store.set_run_value('finished', time.time())
      self._finished.set()


def queue_model(store: results_store.ResultsStore, workdir: str,
                model_config: Optional[Mapping[str, Any]]) -> int:
  """Queues the model fit and a rollout of every policy that lacks one.

  A workdir from before the model-based estimator (or one whose sweep ran
  without it) gets them when it resumes; a finished one then has work again.
  One whose rollouts ran with other rollout settings (an older default:
  `DynamicsConfig.rollout_noise`) gets every rollout again, from the model
  it keeps. Nothing to do without `model_config`.

  Returns:
    How many tasks were added or queued again.
  """
  from agents.dynamics import config as dynamics_config  # pylint: disable=g-import-not-at-top
  if model_config is None:
    return 0
  added = int(store.add_task(MODEL_TASK_ID, task_kinds.MODEL,
                             task_kinds.ModelPayload(
                                 os.path.join(workdir, 'model'),
                                 dict(model_config)).to_json()))
  held = dynamics_config.DynamicsConfig.from_json(
      store.task(MODEL_TASK_ID)['payload']['config'])
  wanted = dynamics_config.DynamicsConfig.from_json(model_config)
  if held.rollout_json() != wanted.rollout_json():
    logging.info('The model\'s rollout settings changed from %s to %s; every '
                 'policy is rolled out again.', held.rollout_json(),
                 wanted.rollout_json())
    store.requeue(MODEL_TASK_ID, task_kinds.ModelPayload(
        os.path.join(workdir, 'model'),
        held.with_rollouts_of(wanted).to_json()).to_json())
    added += 1
    for task in store.tasks(task_kinds.MODEL_OPE):
      added += store.requeue(task['task_id'])
  for policy in report_policies.from_store(store):
    added += store.add_task(
        f'{task_kinds.MODEL_OPE}/{policy.policy_id}', task_kinds.MODEL_OPE,
        task_kinds.PolicyPayload(policy.policy_id, policy.path).to_json())
  if added and store.run_value('finished') is not None:
    store.set_run_value('finished', None)  # it has work again
  return added


# The rule `bootstrap_candidates` follows, recorded in the run when the
# candidates are queued: a sweep whose candidates an older rule chose (one
# without the name) gets the candidates this rule adds when it resumes.
BOOTSTRAP_RULE = 'near_data_half'


def queue_bootstrap(store: results_store.ResultsStore, workdir: str,
                    config: Mapping[str, Any]) -> int:
  """Queues the bootstrap FQE of the candidates once the FQE screen is over.

  The candidates (`bootstrap_candidates`) are chosen once, recorded in the
  run with the rule's name, and a resumed sweep keeps them; one chosen by an
  older rule keeps its candidates and adds the ones the current rule picks.
  Before the screen is over (training or an `fqe` task still to do), or
  with no bootstrap in the grid, it does nothing.

  Returns:
    How many candidates were added.
  """
  from launch import select_data  # pylint: disable=g-import-not-at-top
  wanted = int(config['grid'].get('bootstrap_candidates', 0))
  if not wanted or store.run_value('bootstrap_rule') == BOOTSTRAP_RULE:
    return 0
  counts = store.counts()
  fqe = counts.get(task_kinds.FQE, {})
  if (not _training_finished(counts) or fqe.get(results_store.PENDING, 0) or
      fqe.get(results_store.LEASED, 0)):
    return 0
  policies = [p for p in report_policies.from_store(store)
              if p.critic_statistics(critics.OPE).get('v_s0') is not None]
  # The screen measured every distance; an older sweep's come from the
  # policy kernel's cache (or its snapshots, once).
  policies, _ = select_data.attach_data_distances(
      workdir, policies, config['dataset'].get('path'), config.get('task'))
  earlier = list(store.run_value('bootstrap_candidates') or [])
  chosen = [p for p in bootstrap_candidates(policies, wanted)
            if p.policy_id not in earlier]
  by_id = {p.policy_id: p for p in policies}
  for policy_id in earlier + [p.policy_id for p in chosen]:
    policy = by_id[policy_id]
    store.add_task(f'{task_kinds.BOOTSTRAP}/{policy_id}', task_kinds.BOOTSTRAP,
                   task_kinds.PolicyPayload(
                       policy_id, policy.path,
                       _bootstrap_replicates(config)).to_json())
  store.set_run_value('bootstrap_candidates',
                      earlier + [p.policy_id for p in chosen])
  store.set_run_value('bootstrap_rule', BOOTSTRAP_RULE)
  if chosen and store.run_value('finished') is not None:
    store.set_run_value('finished', None)  # it has work again
  logging.info('FQE screen done: bootstrap FQE of %d candidates queued.',
               len(chosen))
  return len(chosen)


def bootstrap_candidates(policies: Sequence[records.ReportPolicy],
                         wanted: int) -> List[records.ReportPolicy]:
  """The `wanted` report policies the bootstrap stage fits again.

  Half of them (rounded up) are the policies of highest OPE V(s0) among
  those near the data (`evaluation.selection.near_data`: at most the median
  distance from the data), the pool the default strategy picks from; the
  rest are the highest OPE V(s0) of the others, for the strategies that
  rank the whole grid. Without distances (none known) they are the `wanted`
  highest. Ties go to the lower policy id; policies without a finite OPE
  V(s0) (FQE diverged or failed) are never candidates.
  """
  from evaluation import selection  # pylint: disable=g-import-not-at-top
  scored = []
  for policy in policies:
    value = policy.critic_statistics(critics.OPE).get('v_s0')
    if value is not None and value == value:  # not NaN
      scored.append((-float(value), policy.policy_id, policy))
  scored.sort(key=lambda t: t[:2])
  ranked = [policy for _, _, policy in scored]
  near = selection.near_data(selection.Estimates.of(
      [-value for value, _, _ in scored],
      data_distance=[p.data_distance for p in ranked]))
  if near.all():  # no distance known: every policy counts as near
    return ranked[:wanted]
  chosen = [p for p, is_near in zip(ranked, near) if is_near][
      :(wanted + 1) // 2]
  ids = {p.policy_id for p in chosen}
  return chosen + [p for p in ranked if p.policy_id not in ids][
      :wanted - len(chosen)]


def _train_task_id(cell_id: str) -> str:
  """The id of the task that trains a grid cell."""
  return f'train/{cell_id}'


def _bootstrap_replicates(config: Mapping[str, Any]) -> int:
  """Replicates per bootstrap candidate: the grid's, else 8."""
  return int(config['grid'].get('bootstrap_replicates', 8))


def _training_finished(counts: Dict[str, Dict[str, int]]) -> bool:
  """No train task is pending or leased, given the store's counts()."""
  train = counts.get(task_kinds.TRAIN, {})
  return not (train.get(results_store.PENDING, 0) or
              train.get(results_store.LEASED, 0))
