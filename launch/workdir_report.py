"""WORKDIR/report from results.sqlite (the coordinator's and `ohs-report`'s).

`write_workdir_report` reads a sweep's run config, tasks, policies and curves
from its store, makes them shareable (paths relative to the workdir, the
cached dataset as `$OHS_CACHE/...`), adds the stages' times and the active
selection section, and hands them to `evaluation.report.write_report`.
"""

import os
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

from evaluation import report
from launch import learner_logs
from launch import report_policies
from launch import results_store
from launch import select_data
from launch import select_report
from launch import task_kinds
from offline.generation import dataset_cache


def stage_times(tasks: Sequence[Mapping[str, Any]],
                node_memory: Sequence[Mapping[str, Any]] = (),
                node_cpu: Sequence[Mapping[str, Any]] = ()
                ) -> List[Dict[str, Any]]:
  """Per task kind: how many finished, the span, the mean task time, memory.

  The span runs from the kind's first start to its last finish (stages
  overlap: FQE and ground truth of a snapshot start as soon as it exists).
  Times are those of each task's last run, so a resumed run counts the
  finished tasks of earlier runs with their own times. `peak_rss_mib` is the
  largest peak resident memory of one process of the stage's role (the
  stage's workers report theirs; None when none did, and under test_mt,
  where every node is a thread of one process, it is that process's).
  `cpu_minutes` is the CPU time the stage's tasks took in their worker
  processes, summed over workers and runs (`ResultsStore.node_cpu`; None
  when none was reported, or when workers shared a process, as under
  test_mt, where a process's CPU time is every node's).
  """
  peaks = {}
  for node in node_memory:
    role = results_store.node_of(node['worker']).split('/')[0]
    peaks[role] = max(peaks.get(role, 0.0), float(node['peak_rss_mib']))
  cpu = _cpu_seconds_per_kind(node_cpu)
  out = []
  for kind in task_kinds.KINDS:
    done = [t for t in tasks if t['kind'] == kind and t['started'] is not None
            and t['finished'] is not None]
    if not done:
      continue
    first = min(t['started'] for t in done)
    last = max(t['finished'] for t in done)
    out.append({
        'kind': kind, 'stage': task_kinds.STAGE_NAMES[kind], 'tasks': len(done),
        'span_minutes': round((last - first) / 60, 2),
        'mean_task_seconds': round(
            sum(t['finished'] - t['started'] for t in done) / len(done), 1),
        'first_start': first, 'last_finish': last,
        'peak_rss_mib': (round(peaks[task_kinds.STAGE_ROLES[kind]], 1)
                         if task_kinds.STAGE_ROLES[kind] in peaks else None),
        'cpu_minutes': (round(cpu[kind] / 60, 2) if kind in cpu else None)})
  return out


def _cpu_seconds_per_kind(node_cpu: Sequence[Mapping[str, Any]]
                          ) -> Dict[str, float]:
  """CPU seconds per task kind over every worker; {} if workers shared a pid.

  A worker is named role-index@host:pid; two workers of one process (the
  threads of test_mt) would each count the whole process's time.
  """
  processes = {}
  for row in node_cpu:
    processes.setdefault(row['worker'].rsplit('@', 1)[-1], set()).add(
        results_store.node_of(row['worker']))
  if any(len(nodes) > 1 for nodes in processes.values()):
    return {}
  out = {}
  for row in node_cpu:
    out[row['kind']] = out.get(row['kind'], 0.0) + float(row['seconds'])
  return out


def dataset_display_path(path: Optional[str], workdir: str) -> Optional[str]:
  """How a report names the dataset: never an absolute path of this machine.

  The task's cached default dataset reads `$OHS_CACHE/datasets/<task>`; any
  other dataset, its path relative to the workdir.
  """
  if not path:
    return path
  path = os.path.abspath(path)
  cache = os.path.abspath(dataset_cache.cache_root())
  if os.path.commonpath([path, cache]) == cache:
    return os.path.join('$OHS_CACHE', os.path.relpath(path, cache))
  return os.path.relpath(path, os.path.abspath(workdir))


def display_paths(value: Any, workdir: str) -> Any:
  """`value` (JSON) with every absolute path in it as `dataset_display_path`."""
  if isinstance(value, str):
    return dataset_display_path(value, workdir) if os.path.isabs(value) else (
        value)
  if isinstance(value, Mapping):
    return {k: display_paths(v, workdir) for k, v in value.items()}
  if isinstance(value, (list, tuple)):
    return [display_paths(v, workdir) for v in value]
  return value


def write_workdir_report(
    workdir: str,
    store: Optional[results_store.ResultsStore] = None,
    writer: Optional[Callable[..., Dict[str, str]]] = None,
    partial: bool = False,
    strategy: Optional[str] = None) -> Dict[str, str]:
  """Renders WORKDIR/report from results.sqlite (what `ohs-report` does).

  Args:
    workdir: the sweep's directory.
    store: its results store (opened read-only if None).
    writer: the report writer (evaluation.report.write_report if None).
    partial: the sweep is still running: the page says so, with its progress.
    strategy: the selection strategy the recommendation uses (None: the
      default, `evaluation.selection.DEFAULT_STRATEGY`).
  """
  if writer is None:
    writer = report.write_report
  if store is None:
    store = results_store.ResultsStore(results_store.results_path(workdir),
                                       readonly=True)
  config = store.run_config() or {}
  tasks = store.tasks()
  # Every path in the dataset's block (its summary, and the metadata a
  # rendered dataset keeps of the state dataset it came from) as the report
  # names paths: never absolute.
  dataset = display_paths(dict(config.get('dataset') or {}), workdir)
  if dataset:
    dataset.update(store.run_value(results_store.DATASET_VALUES) or {})
  run = {
      'task': config.get('task'),
      'grid': config.get('grid', {}).get('name'),
      'discount': config.get('discount'),
      'dataset': dataset or None,
      'workdir': os.path.basename(os.path.abspath(workdir)),
      'failed_tasks': [
          {'task_id': t['task_id'], 'error': t['error']}
          for t in tasks if t['status'] == results_store.FAILED],
      'stages': stage_times(tasks, store.node_memory(), store.node_cpu()),
  }
  fit = store.run_value('model_fit')
  if fit:  # the dynamics model's fit, without its curve (model.json has it)
    run['model_fit'] = {k: v for k, v in dict(fit).items() if k != 'curve'}
  if partial:
    run['partial'] = {
        'tasks': len(tasks),
        'finished': sum(t['status'] in (results_store.DONE,
                                        results_store.FAILED) for t in tasks)}
  run['active_selection'] = select_report.selection_section(workdir, store,
                                                           partial)
  extra = {} if strategy is None else {'strategy': strategy}
  policies, problem = select_data.attach_data_distances(
      workdir, report_policies.from_store(store),
      config.get('dataset', {}).get('path'), config.get('task'),
      compute=not partial)
  if problem:
    run['data_distance_skipped'] = problem
  # A report is shared: paths inside the workdir.
  policies = [p.replace(path=os.path.relpath(os.path.abspath(p.path),
                                             os.path.abspath(workdir)))
              if p.path else p for p in policies]
  return writer(os.path.join(workdir, 'report'), run, policies,
                fqe_curves=store.fqe_curves(),
                learner_curves=learner_logs.read_learner_curves(workdir),
                **extra)
