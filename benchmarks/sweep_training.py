"""Learner speed inside a real sweep against the same learner alone, in one run.

  python benchmarks/sweep_training.py --quick   # 1 learner node, 1 cell of 1.5k steps
  python benchmarks/sweep_training.py           # also 2 learner nodes (2 cells of 20k),
                                                # and evaluation at niceness 0

A local_mp sweep of cartpole_swingup (random-behaviour data, 20 episodes) whose cells
snapshot early, so that FQE and ground truth have work while the learners train. Each
cell's learner updates per second come from its own Acme CSV log (cumulative `steps`
and `walltime` of every `step()` call; the first call, which traces and compiles, is
left out). The same cells are trained alone in this process by
`agents.training.train_cell` on one TF thread (what a learner node gets), on the same
data, and timed the same way; alone, a learner also has the machine's other core for
its tf.data threads.

ours = median in-sweep updates/s over the cells of the sweep with 1 learner, 1 FQE and
1 actor node (the default node counts; evaluation at niceness 19), baseline = median
alone, ratio = ours / baseline (1.0: the sweep costs a learner nothing). The full run
also measures 2 learner, 2 FQE and 2 actor nodes (the paper-size runs' counts: two
learners then share the two cores with each other) and the same sweep with
`evaluation_niceness=0` (every process at one priority, as before). Each cell's wall
time is split into training (the CSV's walltime) and the rest (start-up, dataset
fetch, tracing and XLA compiling, snapshot saves).
"""

import argparse
import csv
import json
import os
import statistics
import sys
import tempfile
import time

import result_file  # benchmarks/result_file.py, beside this script

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# pylint: disable=g-import-not-at-top,wrong-import-position
from agents import training
from launch import grids
from launch import nodes
from launch import program as program_lib
from launch import results_store
from launch import sweep
from offline import dataset as dataset_lib
from offline.generation import cli as make_dataset
from offline import tf_dataset
# pylint: enable=g-import-not-at-top,wrong-import-position

TASK = 'cartpole_swingup'
RESULT = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'results',
                      'sweep_training.json')


def make_grid(algorithms, max_steps: int, model=()) -> grids.Grid:
  """Cells at hidden 64, 1 block (the long grid's networks), snapshotted
  early and at the end so that evaluation tasks exist while they train;
  `model`: the dynamics model's settings (the defaults when empty)."""
  return grids.Grid(
      name='sweep_training',
      cells=grids.make_cells(
          algorithms={a: {} for a in algorithms},
          shared={'hidden_size': (64,), 'num_blocks': (1,),
                  'learning_rate': (1e-4,)},
          snapshot_steps=(max_steps // 6, max_steps // 2, max_steps)),
      fqe=(('num_steps', 500),), gt_episodes=3, bootstrap_candidates=0,
      model=tuple(model))


def csv_rate(cell_dir: str) -> float:
  """Updates/s of a cell from its Acme CSV log, its first call left out."""
  with open(training.learner_log_path(cell_dir)) as f:
    rows = [(int(r['steps']), float(r['walltime'])) for r in csv.DictReader(f)]
  (s0, t0), (s1, t1) = rows[0], rows[-1]
  return (s1 - s0) / (t1 - t0)


def csv_seconds(cell_dir: str) -> float:
  with open(training.learner_log_path(cell_dir)) as f:
    rows = list(csv.DictReader(f))
  return float(rows[-1]['walltime'])


def in_sweep(dataset: str, grid: grids.Grid, workdir: str, niceness: int,
             nodes_per_group: int):
  config = program_lib.SweepConfig(
      task=TASK, dataset_path=dataset, grid=grid, workdir=workdir,
      num_learners=nodes_per_group, num_fqe=nodes_per_group,
      num_actors=nodes_per_group, evaluation_niceness=niceness)
  start = time.time()
  outcome = sweep.run_sweep(config)
  if outcome.report is None:
    raise RuntimeError(f'the sweep in {workdir} did not finish')
  store = results_store.ResultsStore(results_store.results_path(workdir),
                                     readonly=True)
  cells = {}
  for task in store.tasks('train'):
    cell_id = json.loads(task['payload'])['cell_id']
    cell_dir = os.path.join(workdir, 'checkpoints', cell_id)
    wall = task['finished'] - task['started']
    train = csv_seconds(cell_dir)
    cells[cell_id] = {'updates_per_s': round(csv_rate(cell_dir), 1),
                      'task_seconds': round(wall, 1),
                      'training_seconds': round(train, 1),
                      'other_seconds': round(wall - train, 1)}
  busy = [t for kind in ('fqe', 'gt') for t in store.tasks(kind)
          if t['started'] and t['started'] < max(
              x['finished'] for x in store.tasks('train'))]
  return {'seconds': round(time.time() - start, 1), 'cells': cells,
          'evaluation_tasks_started_during_training': len(busy)}


def alone(dataset: str, grid: grids.Grid, root: str):
  nodes.configure_threads(1)
  data = dataset_lib.load_dataset(dataset, TASK)
  rates = {}
  for cell in grid.cells:
    cell_dir = os.path.join(root, cell.cell_id)

    def batches(start_step, cell=cell):
      return tf_dataset.make_iterator(
          data, int(cell.hparams_dict.get('batch_size', 256)),
          start_step=start_step)

    start = time.time()
    training.train_cell(TASK, cell.algorithm, cell.hparams_dict,
                        cell.snapshot_steps, batches, cell.cell_id, cell_dir,
                        os.path.join(root, 'policies'))
    wall = time.time() - start
    rates[cell.cell_id] = {
        'updates_per_s': round(csv_rate(cell_dir), 1),
        'task_seconds': round(wall, 1),
        'training_seconds': round(csv_seconds(cell_dir), 1),
        'other_seconds': round(wall - csv_seconds(cell_dir), 1)}
  return rates


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--quick', action='store_true',
                      help='1 learner node, 1 cell of 1.5k updates (under 2 '
                           'minutes)')
  args = parser.parse_args()
  tmp = tempfile.mkdtemp(prefix='ohs-bench-sweep-training-')
  dataset = os.path.join(tmp, 'dataset')
  make_dataset.make_dataset(make_dataset.GenerationConfig(
      task=TASK, episodes=20, runs=1, behaviour='random'), dataset,
                            progress=False)
  # --quick: a cell of 1,500 updates and a model fit of 1,000, so the run
  # (two trainings, a sweep's start-up and its evaluation) ends within 2
  # minutes; the model still fits beside the learner, as in every sweep.
  one = (make_grid(['d4pg'], 1_500, model=(('max_steps', 1_000),))
         if args.quick else make_grid(['d4pg'], 20_000))
  baseline = alone(dataset, one, os.path.join(tmp, 'alone'))
  runs = {'1_learner': in_sweep(dataset, one, os.path.join(tmp, 'one'),
                                niceness=19, nodes_per_group=1)}
  if not args.quick:
    two = make_grid(['bc', 'd4pg'], 20_000)
    baseline.update(alone(dataset, make_grid(['bc'], 20_000),
                          os.path.join(tmp, 'alone_bc')))
    runs['2_learners'] = in_sweep(dataset, two, os.path.join(tmp, 'two'),
                                  niceness=19, nodes_per_group=2)
    runs['2_learners_niceness_0'] = in_sweep(
        dataset, two, os.path.join(tmp, 'even'), niceness=0,
        nodes_per_group=2)

  def ratio_of(run):
    return {c: round(v['updates_per_s'] / baseline[c]['updates_per_s'], 3)
            for c, v in run['cells'].items()}

  ours = statistics.median(
      v['updates_per_s'] for v in runs['1_learner']['cells'].values())
  base = statistics.median(baseline[c]['updates_per_s']
                           for c in runs['1_learner']['cells'])
  result = {
      'name': 'sweep_training',
      'metric': 'learner updates/s of a cell inside a local_mp sweep (1 '
                'learner, 1 FQE, 1 actor node; evaluation at niceness 19) / '
                'the same cell trained alone on one TF thread',
      'ours': round(ours, 1), 'baseline': round(base, 1),
      'ratio': round(ours / base, 3), 'unit': 'updates/s',
      'command': 'python benchmarks/sweep_training.py' + (
          ' --quick' if args.quick else ''),
      'alone': baseline,
      'per_cell_ratio': {k: ratio_of(v) for k, v in runs.items()},
      'runs': runs,
      'cpus': os.cpu_count(),
  }
  result_file.write(RESULT, result, indent=1)


if __name__ == '__main__':
  main()
