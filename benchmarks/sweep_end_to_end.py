"""End-to-end wall time of a sweep (local_mp), split per stage; 1 vs 2 learner nodes.

  python benchmarks/sweep_end_to_end.py --quick   # tiny grid, small dataset
  python benchmarks/sweep_end_to_end.py           # also the cpu grid on the default
                                                  # cartpole dataset (~1 h)

ours = wall time with 2 learner nodes, baseline = with 1, ratio = baseline / ours
(above 1: the second learner helps on this machine). Stage split: for each task
kind, the summed task time (worker-seconds) and the span from its first start to its
last finish, read from results.sqlite.
"""

import argparse
import os
import sys
import tempfile
import time

import result_file  # benchmarks/result_file.py, beside this script

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# pylint: disable=g-import-not-at-top,wrong-import-position
from launch import grids
from launch import program as program_lib
from launch import results_store
from launch import sweep
from offline.generation import cli as make_dataset
# pylint: enable=g-import-not-at-top,wrong-import-position


def stage_split(workdir: str):
  store = results_store.ResultsStore(results_store.results_path(workdir),
                                     readonly=True)
  out = {}
  for kind in ('train', 'fqe', 'gt'):
    tasks = [t for t in store.tasks(kind) if t['finished'] and t['started']]
    if not tasks:
      continue
    out[kind] = {
        'tasks': len(tasks),
        'task_seconds': round(sum(t['finished'] - t['started'] for t in tasks),
                              1),
        'span_seconds': round(max(t['finished'] for t in tasks) -
                              min(t['started'] for t in tasks), 1),
    }
  return out


def time_sweep(task, dataset, grid, workdir, num_learners, **kwargs):
  config = program_lib.SweepConfig(
      task=task, dataset_path=dataset, grid=grid, workdir=workdir,
      num_learners=num_learners, **kwargs)
  start = time.time()
  outcome = sweep.run_sweep(config)
  seconds = time.time() - start
  if outcome.report is None:
    raise RuntimeError(f'sweep in {workdir} did not finish')
  return {'seconds': round(seconds, 1), 'num_learners': num_learners,
          'policies': grid.num_policies, 'stages': stage_split(workdir)}


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--quick', action='store_true',
                      help='tiny grid only (under ~3 minutes here)')
  parser.add_argument('--dataset', default=None,
                      help='dataset for the cpu grid (default: the cached '
                      'default cartpole_swingup dataset)')
  args = parser.parse_args()
  task = 'cartpole_swingup'
  tmp = tempfile.mkdtemp(prefix='ohs-bench-sweep-')
  small = os.path.join(tmp, 'dataset')
  make_dataset.make_dataset(make_dataset.GenerationConfig(
      task=task, episodes=10, runs=1, behaviour='random', time_limit=2.0),
                            small, progress=False)
  runs = {}
  tiny = grids.tiny_grid()
  for n in (1, 2):
    runs[f'tiny_{n}_learners'] = time_sweep(
        task, small, tiny, os.path.join(tmp, f'tiny{n}'), n)
  if not args.quick:
    dataset = args.dataset or make_dataset.ensure_default_dataset(task)
    cpu = grids.cpu_grid()
    for n in (1, 2):
      runs[f'cpu_{n}_learners'] = time_sweep(
          task, dataset, cpu, os.path.join(tmp, f'cpu{n}'), n)
  key = 'tiny' if args.quick else 'cpu'
  baseline = runs[f'{key}_1_learners']['seconds']
  ours = runs[f'{key}_2_learners']['seconds']
  result = {
      'name': 'sweep_end_to_end',
      'metric': f'end-to-end wall time of the {key} grid, 2 vs 1 learner nodes',
      'ours': ours, 'baseline': baseline,
      'ratio': round(baseline / ours, 3), 'unit': 's',
      'command': 'python benchmarks/sweep_end_to_end.py' + (
          ' --quick' if args.quick else ''),
      'runs': runs,
  }
  out = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'results',
                     'sweep_end_to_end.json')
  result_file.write(out, result, indent=1)


if __name__ == '__main__':
  main()
