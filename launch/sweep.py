"""`ohs-sweep`: the whole sweep as a Launchpad program, with progress and resume.

With no flags it runs the embedded default: cartpole_swingup, the task's default
dataset (made on first use and cached) unless --dataset is given, the `cpu` grid,
and the report at the end. Started again on the same workdir it resumes: finished
tasks are kept, interrupted cells continue from their checkpoints.
Launchpad's own --lp_launch_type (default here: local_mp) picks the launch type.
"""

import collections
import dataclasses
import json
import os
import signal
import sys
import threading
import time
from typing import Any, Dict, List, Optional

from absl import flags

from common import cli
from launch import coordinator as coordinator_lib
from launch import results_store
from launch import workdir_report

_TASK = flags.DEFINE_string('task', 'cartpole_swingup', 'RL Unplugged task name.')
_DATASET = flags.DEFINE_string(
    'dataset', None,
    'Directory of the dataset shards (RL Unplugged format). Default: the '
    "task's default dataset (ohs-make-dataset's defaults: 3 online D4PG runs), "
    'made on first use (about 30 min for cartpole_swingup) and cached in '
    '~/.cache/ohs/datasets/<task> ($OHS_CACHE moves it) for later sweeps.')
_GRID = flags.DEFINE_string(
    'grid', 'cpu', 'Grid: cpu (64 policies at 1k/3k learner steps, about 30 min), '
    'long (24 policies at 50k/100k/150k steps, the paper\'s range, 2-3 h a '
    'task on 2 cores; resumable), long_wide (long\'s steps, 12 policies of '
    'hidden 128 x 2 blocks: what cheetah_run needs to beat its data), paper '
    '(Table 3, 256 policies), tiny (tests), pixels (cartpole_swingup_pixels '
    'at CPU size), or a JSON file (see launch/grids.py).')
_WORKDIR = flags.DEFINE_string(
    'workdir', None, 'Where results, policies, logs and the report go. '
    'Default: ./ohs_workdir/<task>-<grid>.')
_NUM_LEARNERS = flags.DEFINE_integer('num_learners', 1, 'Learner nodes.')
_NUM_FQE = flags.DEFINE_integer('num_fqe', 1, 'FQE evaluator nodes.')
_NUM_ACTORS = flags.DEFINE_integer('num_actors', 1, 'Ground-truth actor nodes.')
_THREADS = flags.DEFINE_integer(
    'threads_per_worker', 1, 'TensorFlow intra-op threads of each worker node.')
_GT_EPISODES = flags.DEFINE_integer(
    'gt_episodes', None, 'Ground-truth episodes per policy (default: the '
    "grid's; 0 skips ground truth, the real-world case).")
_FQE_BATCH = flags.DEFINE_integer(
    'fqe_batch_size', None,
    'Policies fitted at once by one vectorised FQE task (default: '
    f'{coordinator_lib.DEFAULT_FQE_BATCH_SIZE}; '
    f'{coordinator_lib.PIXEL_FQE_BATCH_SIZE} for pixel tasks, whose stacked '
    'critics save nothing, so FQE starts while training runs).')
_LEASE = flags.DEFINE_float(
    'lease_seconds', 120.0,
    'A task whose worker is silent this long is handed to another worker.')
_NETWORK = flags.DEFINE_enum(
    'network', 'auto', ['auto', 'private', 'host'],
    'auto: run every node in a private network namespace (only loopback, '
    'nothing reachable from outside) when the kernel allows it, else say the '
    'run is exposed and go on; private: refuse to start without isolation; '
    'host: listen on all interfaces as Launchpad does (multi-machine launch '
    'types).')
_EVALUATION_NICENESS = flags.DEFINE_integer(
    'evaluation_niceness', 19,
    'How much lower the CPU priority of the FQE and actor processes is than '
    "the learners' (Linux niceness, 0-19; local_mp only): learners train at "
    'their own speed and evaluation takes the cycles they leave. 0 shares '
    'the cores evenly.')
_POLICIES = flags.DEFINE_string(
    'policies', None,
    'Evaluate policies trained elsewhere instead of training the grid: a '
    'directory with one subdirectory per policy, each a TensorFlow '
    'SavedModel of a policy network as Acme writes one '
    '(tf.saved_model.save(acme.tf.savers.make_snapshot(network), DIR/<name>))'
    ', called on a batch of the task\'s observations and returning a batch '
    'of actions. The grid then gives FQE, ground truth and the bootstrap '
    'only; there are no ORL statistics (no critic of their own). State '
    'tasks only.')
_NEW_RUN = flags.DEFINE_bool(
    'new_run', False, 'Discard a different run found in the workdir.')
_SEED = flags.DEFINE_integer(
    'seed', 0,
    'Base seed of the learners, FQE and the dynamics model: another seed on '
    'the same grid and dataset draws the grid\'s policies again (part of the '
    'run, so a workdir resumes only with the seed it began with).')
_MODEL_OPE = flags.DEFINE_bool(
    'model_ope', True,
    'Also estimate every policy\'s V(s0) by rolling it out in an ensemble of '
    'autoregressive dynamics models fitted to the dataset (a second '
    'estimator beside FQE, the report\'s "model" critic; one extra node). '
    'State tasks only; --nomodel_ope leaves it out. A finished sweep run '
    'again with it adds the model and its rollouts.')

FLAGS = flags.FLAGS


def default_workdir(task: str, grid: str) -> str:
  name = os.path.splitext(os.path.basename(grid))[0]
  return os.path.join('ohs_workdir', f'{task}-{name}')


# Stages whose workers send how far they are into a task (FQE updates): a
# task runs for minutes, so its bar shows the tasks in hand between counts.
_REPORTS_PROGRESS = ('fqe', 'fqe_bootstrap', 'model')


def running_postfix(running: List[Dict[str, Any]]) -> str:
  """'4 running: 12000/30000, 8000/30000 updates' (one entry per worker)."""
  if not running:
    return ''
  by_worker = {}
  for task in running:
    if task['done'] is not None:
      by_worker.setdefault(task['worker'], (task['done'], task['total']))
  text = f'{len(running)} running'
  if by_worker:
    text += ': ' + ', '.join(
        f'{done}/{total}' for done, total in
        (by_worker[w] for w in sorted(by_worker))) + ' updates'
  return text


def _progress_loop(results: str, totals: Dict[str, int],
                   finished: threading.Event) -> None:
  """tqdm bars per stage on the launcher's terminal, read from results.sqlite."""
  import tqdm  # pylint: disable=g-import-not-at-top
  labels = {'train': 'train cells', 'fqe': 'FQE policies',
            'fqe_bootstrap': 'FQE bootstrap', 'gt': 'ground truth',
            'model': 'model fit', 'model_ope': 'model rollouts'}
  bars = {kind: tqdm.tqdm(total=n, desc=f'{labels[kind]:>13}', position=i,
                          unit='task', dynamic_ncols=True)
          for i, (kind, n) in enumerate(totals.items())}
  store = None
  try:
    while not finished.wait(2.0):
      if store is None:
        if not os.path.exists(results):
          continue
        store = results_store.ResultsStore(results, readonly=True)
      try:
        counts = store.counts()
      except Exception:  # pylint: disable=broad-except
        continue  # the coordinator is creating the schema
      for kind, bar in bars.items():
        done = counts.get(kind, {}).get('done', 0) + counts.get(
            kind, {}).get('failed', 0)
        bar.update(done - bar.n)
        if kind in _REPORTS_PROGRESS:
          bar.set_postfix_str(running_postfix(store.running(kind)),
                              refresh=False)
  finally:
    for bar in bars.values():
      bar.close()


# The live report is rewritten at most this often while the sweep runs.
LIVE_REPORT_SECONDS = 60.0


def _live_report_loop(workdir: str, finished: threading.Event,
                      interval: float = LIVE_REPORT_SECONDS) -> None:
  """Rewrites WORKDIR/report, marked partial, as results arrive.

  Runs in the launcher (not the coordinator, which serves the workers): it
  reads results.sqlite, renders when the task counts changed and `interval`
  has passed since the last render, and stops once the coordinator has
  written the final report. A failed render is logged, never fatal.
  """
  from absl import logging  # pylint: disable=g-import-not-at-top
  path = results_store.results_path(workdir)
  last_counts, last_time = None, 0.0
  while not finished.wait(2.0):
    if time.time() - last_time < interval or not os.path.exists(path):
      continue
    store = None
    try:
      store = results_store.ResultsStore(path, readonly=True)
      if store.run_value('finished') is not None:
        return  # the coordinator writes the final report
      counts = store.counts()
      if counts == last_counts or not any(
          c.get(results_store.DONE) for c in counts.values()):
        continue
      workdir_report.write_workdir_report(workdir, store, partial=True)
      last_counts, last_time = counts, time.time()
    except Exception:  # pylint: disable=broad-except
      logging.warning('The live report could not be written; the final one '
                      'will be.', exc_info=True)
      last_time = time.time()
    finally:
      if store is not None:
        store.close()


def _final_report_is_partial(workdir: str) -> bool:
  """Whether report.json is a live (partial) one, e.g. written after the end."""
  try:
    with open(os.path.join(workdir, 'report', 'report.json')) as f:
      return bool(json.load(f).get('run', {}).get('partial'))
  except (OSError, ValueError):
    return True


# Worker groups whose dead processes are replaced; any other node's death
# (coordinator, dataset server, a failed loader) stops the run.
_REPLACEABLE = ('learner', 'fqe', 'actor')
# A node replaced this many times (each process died) stops the run instead.
MAX_RESTARTS_PER_NODE = 3


def how_it_died(code: int) -> str:
  """'killed by SIGKILL (...)' or 'exited with code 1', for one sentence."""
  if code < 0:
    try:
      name = signal.Signals(-code).name
    except ValueError:
      name = f'signal {-code}'
    if -code == signal.SIGKILL:
      return f'was killed by {name} (as the out-of-memory killer does)'
    return f'was killed by {name}'
  return f'exited with code {code}'


def _replace(manager, label: str, proc, log: str) -> None:
  """Starts a new process for the node `proc` ran, appending to its log.

  The new process runs the same command (the node's pickled function), so it
  joins the same coordinator under a new name; the coordinator hands the
  tasks of the dead process out again (`Coordinator.join`).
  """
  # pylint: disable=protected-access
  with manager._mutex:
    if proc in manager._active_workers[label]:
      manager._active_workers[label].remove(proc)
  # pylint: enable=protected-access
  with open(log, 'a') as f:
    f.write(f'\n--- ohs-sweep: the previous process {how_it_died(proc.poll())}'
            '; a new one starts ---\n')
    f.flush()
    manager.process_worker(label, list(proc.args), env=dict(os.environ),
                           stdout=f, stderr=f)


def _supervise(manager, log_dir: str) -> bool:
  """Waits until the coordinator stops the program; replaces dead workers.

  Launchpad's own wait() stops every node when one exits with an error. A
  sweep instead replaces a learner, FQE or actor process that dies (killed,
  out of memory, crashed) with a new one for the same node, up to
  MAX_RESTARTS_PER_NODE times; the coordinator gives its task to the next
  worker that asks. The coordinator's end ends the wait.

  Returns:
    True if the coordinator ended the program, False if a node's death
    stopped it (the reason is printed).
  """
  # Launchpad 0.5 exposes no public view of its processes; read the manager's.
  workers = getattr(manager, '_active_workers', {})
  # The processes already dealt with, held (not their id()s: a dead process
  # dropped from the manager's list is freed, and CPython gives its id to the
  # next object, often the replacement's Popen, whose death would then be
  # skipped and a node that keeps dying would never end the run).
  handled = set()
  restarts = collections.Counter()
  while not manager.wait_for_stop(2.0):
    for label, procs in list(workers.items()):
      for proc in list(procs):
        code = proc.poll() if hasattr(proc, 'poll') else None
        if code is None or proc in handled:
          continue
        handled.add(proc)
        node = label  # local_mp labels a process 'group/index', its log's name
        group = node.split('/')[0]
        log = os.path.join(log_dir, node)
        fatal = group not in _REPLACEABLE and (
            group != 'dataset_loader' or code)
        if not fatal and not code:
          continue  # a worker that finished its work, or the loader
        if fatal or restarts[node] >= MAX_RESTARTS_PER_NODE:
          how = how_it_died(code) if fatal else (
              f'died {restarts[node] + 1} times (the last {how_it_died(code)})')
          print(f'ohs-sweep: the {node} node {how}; its log is {log}; '
                'stopping. Run the same command again to resume (finished '
                'tasks are kept).', file=sys.stderr)
          # Launchpad's stop: SIGTERM to every node each second, then after
          # 10 s SIGKILL to the nodes still running (one busy in a long task,
          # a model fit or rollout) and, by default, to this process too,
          # which would then die before saying why. Spare it.
          manager._kill_main_thread = False  # pylint: disable=protected-access
          manager.stop_and_wait()
          return False
        restarts[node] += 1
        print(f'ohs-sweep: the {node} node {how_it_died(code)}; a new process '
              f'takes its place and its task (log: {log}).', file=sys.stderr)
        _replace(manager, label, proc, log)
  return True


def _let_nodes_exit(manager, grace: float = 60.0) -> None:
  """Once the program is stopping, waits for every node's process to exit.

  Launchpad's stop sends the nodes SIGTERM and, 10 s later, SIGKILLs every
  node and this process too, unless its `wait` saw every node exit first: a
  rerun of a finished sweep, whose nodes were still starting (busy, not yet
  listening for the stop) when the coordinator, with nothing to do, stopped
  the program, exited 137 before its last line. That alarm is disarmed
  here; each node's own Launchpad ends a node within its 10 s, and any node
  still alive after `grace` seconds is killed, this process spared.
  """
  # pylint: disable=protected-access
  manager._disable_alarm()
  workers = getattr(manager, '_active_workers', {})
  deadline = time.time() + grace
  while True:
    alive = [(label, p) for label, procs in list(workers.items())
             for p in list(procs) if hasattr(p, 'poll') and p.poll() is None]
    if not alive:
      return
    if time.time() > deadline:
      print('ohs-sweep: ' + ', '.join(sorted({label for label, _ in alive})) +
            f' did not stop within {grace:.0f} s of the stop; killed.',
            file=sys.stderr)
      for _, proc in alive:
        manager._kill_process_tree(proc.pid)
      return
    time.sleep(0.2)
  # pylint: enable=protected-access


def _failed_tasks_summary(store, workdir: str) -> List[str]:
  """One line per task that failed for good: id, cause, the log to read."""
  lines = []
  for task in store.tasks():
    if task['status'] != results_store.FAILED:
      continue
    cause = ' '.join(str(task['error'] or 'no cause recorded').split())
    if len(cause) > 300:
      cause = cause[:297] + '...'
    log = coordinator_lib.node_log(workdir, task['worker'])
    lines.append(f'  {task["task_id"]}: {cause}' +
                 (f' (log: {log})' if log else ''))
  return lines


@dataclasses.dataclass(frozen=True)
class SweepOutcome:
  """How a sweep ended.

  Attributes:
    report: WORKDIR/report/index.html, or None if the run stopped early.
    failed: one line per task that failed for good (id, cause, log).
  """
  report: Optional[str]
  failed: List[str]

  @property
  def exit_code(self) -> int:
    """0: finished with every task done; 1: stopped early or a task failed."""
    return 0 if self.report and not self.failed else 1


# Pixel learners here: about 1.8 updates per second per core at batch 256
# with oneDNN's kernels, ohs's default (BENCHMARKS.md, pixel learner
# throughput; 0.7 with TF 2.8's own), the convolutions being the step.
PIXEL_UPDATES_PER_CORE_SECOND_AT_256 = 1.8
_PIXEL_WARNING_CPU_HOURS = 1.0


def pixel_cost_warning(task: str, grid) -> Optional[str]:
  """A sentence when a pixel task's training alone will take hours, or None.

  Counts each cell's learner updates (its last snapshot), scaled by its batch
  size against batch 256, at the measured pixel learner speed.
  """
  from offline import specs  # pylint: disable=g-import-not-at-top
  if not specs.task_spec(task).has_images:
    return None
  seconds = sum(
      max(c.snapshot_steps) * dict(c.hparams).get('batch_size', 256) / 256.
      for c in grid.cells) / PIXEL_UPDATES_PER_CORE_SECOND_AT_256
  hours = seconds / 3600.
  if hours < _PIXEL_WARNING_CPU_HOURS:
    return None
  return (f'ohs-sweep: {task} learns from camera frames at about '
          f'{PIXEL_UPDATES_PER_CORE_SECOND_AT_256:g} learner updates per '
          f'second per core at batch 256 (BENCHMARKS.md), so '
          f'grid {grid.name}\'s training alone is about {hours:,.0f} CPU '
          f'hours before FQE; --grid=tiny checks the pipeline in minutes.')


def run_sweep(config, launch_type: str = 'local_mp') -> SweepOutcome:
  """Validates, launches and waits for a sweep."""
  # pylint: disable=g-import-not-at-top
  import launchpad as lp
  from launch import lp_utils
  from launch import program as program_lib
  from offline import dataset as dataset_lib
  # pylint: enable=g-import-not-at-top
  # Refuse a corrupt dataset or a different run before any node starts.
  dataset = dataset_lib.load_dataset(config.dataset_path, config.task)
  summary = dataset.summary()
  workdir = config.workdir
  # Refuses a policy trained elsewhere that does not fit before any node
  # starts.
  program_lib.import_external_policies(config, dataset)
  os.makedirs(workdir, exist_ok=True)
  results = results_store.results_path(workdir)
  run_config = config.run_config(summary)
  report = os.path.join(workdir, 'report', 'index.html')
  candidates = 0
  if os.path.exists(results):
    store = results_store.ResultsStore(results)
    try:
      same = store.check_run(run_config, config.new_run)
      if (same and store.run_value('finished') is not None and
          store.all_finished()):
        added = coordinator_lib.queue_bootstrap(store, workdir, run_config)
        modelled = coordinator_lib.queue_model(store, workdir,
                                               config.model_config)
        if added:
          print(f'ohs-sweep: finished before, but its bootstrap candidates '
                f'were chosen by an older rule; {added} near the data added '
                '(their bootstrap FQE runs now).')
        if modelled:
          print('ohs-sweep: finished before without the model-based '
                'estimator; its dynamics model and the policies\' rollouts '
                'run now (--nomodel_ope leaves them out).')
        if not (added or modelled):
          # Nothing left to do: no program to start, only the report to
          # render again (from this code: a newer version's report).
          workdir_report.write_workdir_report(workdir, store)
          failed = _failed_tasks_summary(store, workdir)
          print(f'ohs-sweep: finished before (every task done; nothing to '
                f'run); report rendered again: {report}')
          if failed:
            print(f'ohs-sweep: {len(failed)} task(s) failed for good:\n' +
                  '\n'.join(failed), file=sys.stderr)
          return SweepOutcome(report=report, failed=failed)
      # Candidates an older rule chose stay beside the current rule's.
      candidates = len(store.run_value('bootstrap_candidates') or ())
    finally:
      store.close()
  log_dir = os.path.join(workdir, 'logs')
  lp_utils.set_logging_dir(log_dir)
  program = program_lib.make_program(config, dataset)
  gt = run_config['gt_episodes'] > 0
  num_policies = config.num_policies
  totals = {'fqe': num_policies}
  if config.grid.cells:
    totals = {'train': len(config.grid.cells), **totals}
  if config.grid.bootstrap_candidates:
    totals['fqe_bootstrap'] = max(candidates, min(
        config.grid.bootstrap_candidates, num_policies))
  if gt:
    totals['gt'] = num_policies
  if config.model_config is not None:
    totals.update(model=1, model_ope=num_policies)
  what = (f'{num_policies} policies from {config.policies_dir}, grid '
          f'{config.grid.name}\'s evaluation' if config.policies_dir else
          f'grid {config.grid.name} ({len(config.grid.cells)} cells, '
          f'{num_policies} policies)')
  print(f'ohs-sweep: {config.task}, {what}, workdir {workdir}; node logs in '
        f'{log_dir}')
  # Only now, once the workdir is known to be this run's.
  print(f'ohs-sweep: the report will be at {report}; open it any time once '
        'the first results are in: it is rewritten about every minute as more '
        'arrive.')
  warning = pixel_cost_warning(config.task, config.grid)
  if warning:
    print(warning, file=sys.stderr)
  finished = threading.Event()
  bars = threading.Thread(target=_progress_loop,
                          args=(results, totals, finished), daemon=True)
  bars.start()
  live = threading.Thread(target=_live_report_loop, args=(workdir, finished),
                          daemon=True)
  live.start()
  start = time.time()
  # Launchpad's messages go to WORKDIR/logs/launcher unless --verbose, so the
  # terminal shows the bars.
  with lp_utils.launcher_messages(log_dir):
    manager = lp.launch(program, launch_type=launch_type,
                        terminal='output_to_files')
    try:
      _supervise(manager, log_dir)
      _let_nodes_exit(manager)
    finally:
      finished.set()
      bars.join()
      live.join()
  store = results_store.ResultsStore(results, readonly=True)
  done = store.run_value('finished') is not None
  failed = _failed_tasks_summary(store, workdir)
  if done and _final_report_is_partial(workdir):
    # A live render raced the coordinator's final one: render the final again.
    workdir_report.write_workdir_report(workdir, store)
  minutes = (time.time() - start) / 60
  if not done:
    print(f'ohs-sweep: stopped before the end after {minutes:.1f} min; run the '
          'same command again to resume (finished tasks are kept). Node logs: '
          f'{log_dir}', file=sys.stderr)
    return SweepOutcome(report=None, failed=failed)
  print(f'ohs-sweep: finished in {minutes:.1f} min; report: {report}')
  if failed:
    print(f'ohs-sweep: {len(failed)} task(s) failed for good (listed at the '
          'top of the report; the same command retries none of them):\n' +
          '\n'.join(failed), file=sys.stderr)
  return SweepOutcome(report=report, failed=failed)

def main(argv):
  del argv
  # pylint: disable=g-import-not-at-top
  from launch import grids
  from launch import program as program_lib
  from offline import specs
  # pylint: enable=g-import-not-at-top
  specs.task_spec(_TASK.value)
  grid = grids.load_grid(_GRID.value)
  workdir = _WORKDIR.value or default_workdir(
      _TASK.value, os.path.normpath(_POLICIES.value or _GRID.value))
  dataset = _DATASET.value
  if dataset is None:
    from offline.generation import cli as make_dataset  # pylint: disable=g-import-not-at-top
    print(f'ohs-sweep: no --dataset given; using the default {_TASK.value} '
          f'dataset at {make_dataset.default_dataset_path(_TASK.value)} (made '
          'now if missing).')
    dataset = make_dataset.ensure_default_dataset(_TASK.value)
  launch_type = (FLAGS.lp_launch_type if FLAGS['lp_launch_type'].present
                 else 'local_mp')
  config = program_lib.SweepConfig(
      task=_TASK.value, dataset_path=dataset, grid=grid, workdir=workdir,
      num_learners=_NUM_LEARNERS.value, num_fqe=_NUM_FQE.value,
      num_actors=_NUM_ACTORS.value, threads_per_worker=_THREADS.value,
      gt_episodes=_GT_EPISODES.value, lease_seconds=_LEASE.value,
      fqe_batch_size=_FQE_BATCH.value, new_run=_NEW_RUN.value,
      policies_dir=_POLICIES.value, model_ope=_MODEL_OPE.value,
      seed=_SEED.value, evaluation_niceness=(_EVALUATION_NICENESS.value
                           if launch_type == 'local_mp' else 0))
  if not 0 <= _EVALUATION_NICENESS.value <= 19:
    raise ValueError(f'--evaluation_niceness={_EVALUATION_NICENESS.value}: '
                     'give a niceness from 0 to 19.')
  for name, value in (('num_learners', config.num_learners),
                      ('num_fqe', config.num_fqe),
                      ('num_actors', config.num_actors)):
    if value < 1:
      raise ValueError(f'--{name}={value}: each worker group needs at least '
                       'one node.')
  return run_sweep(config, launch_type).exit_code


def run():
  # Before anything starts a thread: re-executes the command in a private
  # network namespace (launch/netns.py).
  from launch import netns  # pylint: disable=g-import-not-at-top
  netns.isolate_or_explain('launch.sweep', sys.argv, 'ohs-sweep')
  import launchpad  # pylint: disable=g-import-not-at-top,unused-import
  cli.run_main(main)


if __name__ == '__main__':
  run()
