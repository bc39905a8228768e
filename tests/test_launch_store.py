"""Grids and the results store: leases, resume, config checks."""

import json

import pytest

from agents.fqe import bootstrap
from launch import grids
from launch import report_policies
from launch import results_store


def test_paper_grid_is_table_3():
  grid = grids.paper_grid()
  by_algorithm = {}
  for cell in grid.cells:
    n = len(cell.snapshot_steps)
    by_algorithm[cell.algorithm] = by_algorithm.get(cell.algorithm, 0) + n
  assert by_algorithm == {'bc': 64, 'crr': 128, 'd4pg': 64}
  assert grid.num_policies == 256
  assert grid.cells[0].snapshot_steps == (
      50_000, 75_000, 100_000, 125_000, 150_000, 175_000, 200_000, 225_000)
  hidden = {c.hparams_dict['hidden_size'] for c in grid.cells}
  assert hidden == {64, 1024}
  assert grid.fqe_dict['num_steps'] == 250_000


def test_cpu_grid_spans_algorithms_and_betas():
  grid = grids.cpu_grid()
  assert grid.num_policies >= 48
  assert {c.algorithm for c in grid.cells} == {'bc', 'crr', 'd4pg'}
  betas = {c.hparams_dict['beta'] for c in grid.cells if c.algorithm == 'crr'}
  assert betas == {0.1, 10.0}
  ids = [c.cell_id for c in grid.cells]
  assert len(set(ids)) == len(ids)


def test_user_grid_from_axes_and_cells(tmp_path):
  path = tmp_path / 'mine.json'
  path.write_text(json.dumps({
      'algorithms': {'bc': {}, 'crr': {'beta': [1.0, 2.0]}},
      'shared': {'hidden_size': [8, 16]},
      'snapshot_steps': [10, 20], 'gt_episodes': 3}))
  grid = grids.load_grid(str(path))
  assert grid.name == 'mine'
  assert len(grid.cells) == 2 + 4
  assert grid.num_policies == 12
  assert grid.gt_episodes == 3
  again = grids.grid_from_json(grid.to_json(), 'x')
  assert [c.cell_id for c in again.cells] == [c.cell_id for c in grid.cells]


@pytest.mark.parametrize('content, message', [
    ('{not json', 'not valid JSON'),
    ('{"algorithms": {"bc": {}}}', 'snapshot_steps'),
    ('{"cells": []}', 'no cells'),
])
def test_bad_user_grid_is_one_sentence(tmp_path, content, message):
  path = tmp_path / 'bad.json'
  path.write_text(content)
  with pytest.raises(grids.GridError, match=message):
    grids.load_grid(str(path))


def test_unknown_grid_names_the_builtins():
  with pytest.raises(grids.GridError, match='paper, cpu, long, long_wide, tiny, pixels'):
    grids.load_grid('huge')


def test_long_grid_trains_in_the_papers_range_of_learner_steps():
  grid = grids.load_grid('long')
  assert (len(grid.cells), grid.num_policies, grid.gt_episodes) == (8, 24, 100)
  assert {c.algorithm for c in grid.cells} == {'bc', 'crr', 'd4pg'}
  for cell in grid.cells:  # Table 3: range(50k, 250k, 25k)
    assert cell.snapshot_steps == (50_000, 100_000, 150_000)
    assert cell.hparams_dict['learning_rate'] in (1e-3, 1e-5)
    assert 'target_update_period' not in cell.hparams_dict  # the paper's 100


def test_long_wide_grid_is_long_s_schedule_with_wider_networks():
  wide, long = grids.load_grid('long_wide'), grids.load_grid('long')
  assert (len(wide.cells), wide.num_policies) == (4, 12)
  assert {c.algorithm for c in wide.cells} == {'bc', 'crr', 'd4pg'}
  for cell in wide.cells:
    assert cell.snapshot_steps == long.cells[0].snapshot_steps
    assert {k: cell.hparams_dict[k] for k in (
        'hidden_size', 'num_blocks', 'learning_rate')} == {
            'hidden_size': 128, 'num_blocks': 2, 'learning_rate': 1e-3}
  # Everything but the cells as `long`'s: FQE, its bootstrap, ground truth.
  assert {k: v for k, v in wide.to_json().items() if k not in (
      'name', 'cells')} == {k: v for k, v in long.to_json().items() if k not in (
          'name', 'cells')}


def test_lease_expiry_hands_task_out_again(tmp_path):
  now = [1000.0]
  store = results_store.ResultsStore(str(tmp_path / 'r.sqlite'),
                                     clock=lambda: now[0])
  store.init_run({'task': 't'})
  store.add_task('a', 'train', {'x': 1})
  store.add_task('b', 'train', {'x': 2})
  first = store.lease(['train'], 'w1', lease_seconds=10)
  assert [t['task_id'] for t in first] == ['a']
  second = store.lease(['train'], 'w2', lease_seconds=10)
  assert [t['task_id'] for t in second] == ['b']
  assert store.lease(['train'], 'w3', lease_seconds=10) == []
  now[0] += 9.9  # not yet expired
  assert store.lease(['train'], 'w3', lease_seconds=10) == []
  store.heartbeat(['b'], 'w2', lease_seconds=10)
  now[0] += 0.2
  # w1 died: 'a' expired and goes to w3; 'b' was kept alive by its heartbeat.
  third = store.lease(['train'], 'w3', lease_seconds=60, limit=5)
  assert [t['task_id'] for t in third] == ['a']
  assert store.task('a')['runs'] == 2
  store.complete('a')
  store.complete('b')
  assert store.all_finished()
  assert store.counts() == {'train': {'done': 2}}


def test_evaluation_tasks_are_runnable_exactly_when_lease_hands_them_out(
    tmp_path):
  now = [1000.0]
  store = results_store.ResultsStore(str(tmp_path / 'r.sqlite'),
                                     clock=lambda: now[0])
  store.init_run({'task': 't'})
  store.add_policy('p1', 'cell', 'bc', {}, 10, '/p/p1')
  for policy_id in ('p1', 'p2'):  # p2: no policy row (an older workdir's)
    store.add_task(f'fqe/{policy_id}', 'fqe',
                   {'policy_id': policy_id, 'path': f'/p/{policy_id}'})
  places = lambda: [(t['task_id'], t['cell_id'], t['learner_steps'],
                     t['runnable']) for t in store.evaluation_tasks('fqe')]
  assert places() == [('fqe/p1', 'cell', 10, True),
                      ('fqe/p2', 'fqe/p2', 0, True)]
  store.lease(['fqe'], 'w', lease_seconds=10, task_ids=['fqe/p1'])
  assert places()[0][3] is False  # leased, alive
  now[0] += 10.1
  assert places()[0][3] is True  # its lease expired
  assert [t['task_id'] for t in store.lease(
      ['fqe'], 'w2', lease_seconds=10, limit=5,
      task_ids=['fqe/p2', 'fqe/p1'])] == ['fqe/p2', 'fqe/p1']
  store.complete('fqe/p1')
  assert places()[0][3] is False


def test_restart_keeps_done_and_refuses_other_config(tmp_path):
  path = str(tmp_path / 'r.sqlite')
  store = results_store.ResultsStore(path)
  assert not store.init_run({'task': 't', 'grid': 'tiny'})
  store.add_task('a', 'fqe', {})
  store.add_task('b', 'fqe', {})
  store.lease(['fqe'], 'w', 60, limit=2)
  store.complete('a')
  store.close()

  store = results_store.ResultsStore(path)
  assert store.init_run({'task': 't', 'grid': 'tiny'})
  assert store.release_all_leases() == 1
  store.add_task('a', 'fqe', {})  # re-adding a done task keeps it done
  leased = store.lease(['fqe'], 'w2', 60, limit=5)
  assert [t['task_id'] for t in leased] == ['b']
  assert store.task('a')['status'] == 'done'
  assert store.task('a')['runs'] == 1
  with pytest.raises(results_store.WorkdirConfigError, match='--new_run'):
    store.init_run({'task': 'other'})
  assert not store.init_run({'task': 'other'}, new_run=True)
  assert store.tasks() == []


def test_another_run_is_refused_naming_what_differs(tmp_path):
  store = results_store.ResultsStore(str(tmp_path / 'r.sqlite'))
  run = {'task': 't', 'grid': {'name': 'cpu', 'cells': [1, 2]}, 'seed': 0}
  store.init_run(run)
  assert store.init_run(json.loads(json.dumps(run)))  # the same run again
  with pytest.raises(results_store.WorkdirConfigError,
                     match=r'\(it differs in seed\);.*--new_run'):
    store.init_run(dict(run, seed=1))  # `ohs-sweep --seed=1` on it
  with pytest.raises(results_store.WorkdirConfigError,
                     match=r'\(it differs in grid, task\)'):
    store.init_run(dict(run, task='u', grid={'name': 'cpu', 'cells': [1]}))


def test_report_policies_joins_statistics_and_ground_truth(tmp_path):
  store = results_store.ResultsStore(str(tmp_path / 'r.sqlite'))
  store.init_run({})
  store.add_policy('p1', 'c1', 'bc', {'hidden_size': 8}, 10, '/x/p1')
  store.add_policy('p2', 'c1', 'bc', {'hidden_size': 8}, 20, '/x/p2')
  store.add_statistics('p1', 'orl', 0, {'v_s0': 5.0})
  store.add_statistics('p1', 'ope', 100, {'v_s0': 3.0})
  store.add_statistics('p1', 'ope', 200, {'v_s0': 4.0})
  store.add_ground_truth('p1', {'mean': 3.5, 'stderr': 0.1,
                                'discounted_returns': [3.4, 3.6]})
  rows = report_policies.from_store(store)
  assert [r.policy_id for r in rows] == ['p1', 'p2']
  assert rows[0].statistics == {'orl': {'v_s0': 5.0}, 'ope': {'v_s0': 4.0}}
  assert rows[0].actual_value == 3.5 and rows[0].gt_episodes == 2
  assert rows[0].actual_value_halves == [3.4, 3.6]
  assert rows[0].hparams == {'hidden_size': 8} and rows[0].path == '/x/p1'
  assert rows[1].actual_value is None and rows[1].statistics == {}
  assert [c['fqe_steps'] for c in store.fqe_curves()] == [100, 200]
  reader = results_store.ResultsStore(str(tmp_path / 'r.sqlite'),
                                      readonly=True)
  assert len(report_policies.from_store(reader)) == 2


def test_report_policies_merge_the_bootstrap_into_ope(tmp_path):
  """A candidate's OPE statistics are its screen's with its bootstrap
  replicates merged in (`with_bootstrap`); the rows stay as stored."""
  store = results_store.ResultsStore(str(tmp_path / 'r.sqlite'))
  store.init_run({})
  store.add_policy('p1', 'c1', 'bc', {}, 10, '/x/p1')
  store.add_policy('p2', 'c1', 'bc', {}, 20, '/x/p2')
  screen = {'v_s0': 9.0, 'avg_q': 8.0, 'td_err': 0.5,
            'soft_opc': {'p50': {'threshold': 1.0, 'value': 0.5}}}
  boot = {'v_s0': 8.5, 'avg_q': 7.5, 'td_err': 0.6,
          'soft_opc': {'p50': {'threshold': 1.0, 'value': 0.4}},
          'v_s0_std': 0.5, 'v_s0_ci': [7.7, 9.3], 'confidence': 0.9,
          'v_s0_replicates': [8.0, 9.0], 'num_replicates': 2,
          'fqe_steps': 200, 'converged': True}
  for policy_id in ('p1', 'p2'):
    store.add_statistics(policy_id, 'ope', 200, screen)
  store.add_statistics('p1', results_store.BOOTSTRAP_SOURCE, 200, boot)
  store.add_statistics('p1', results_store.DATA_SOURCE, 0, {'distance': 0.3})
  by_id = {p.policy_id: p for p in report_policies.from_store(store)}
  merged = by_id['p1'].statistics['ope']
  assert merged == bootstrap.with_bootstrap(screen, boot)
  # The closed form: V(s0) stays the screen's, the interval is
  # v_s0 +- z(0.95) * std around it, the replicates' mean kept beside it.
  assert merged['v_s0'] == 9.0 and merged['v_s0_bootstrap_mean'] == 8.5
  assert merged['v_s0_ci'] == pytest.approx([9.0 - 1.6449 * 0.5,
                                             9.0 + 1.6449 * 0.5], abs=1e-3)
  assert set(by_id['p1'].statistics) == {'ope'}
  assert by_id['p1'].data_distance == 0.3
  assert by_id['p2'].statistics == {'ope': screen}
  assert by_id['p2'].data_distance is None
  assert store.latest_statistics()['p1'][results_store.BOOTSTRAP_SOURCE] == (
      boot)


def test_progress_shows_only_the_lease_holder_s_report(tmp_path):
  """FQE workers send (updates, max) with heartbeats; `running` lists each
  leased task with its holder's last report, and forgets a dead worker's."""
  now = [1000.0]
  store = results_store.ResultsStore(str(tmp_path / 'r.sqlite'),
                                     clock=lambda: now[0])
  store.init_run({'task': 't'})
  for task_id in ('fqe/a', 'fqe/b', 'fqe/c'):
    store.add_task(task_id, 'fqe', {})
  store.lease(['fqe'], 'w1', lease_seconds=10, limit=2)  # a, b
  assert store.running('fqe') == [
      {'task_id': 'fqe/a', 'worker': 'w1', 'done': None, 'total': None},
      {'task_id': 'fqe/b', 'worker': 'w1', 'done': None, 'total': None}]
  store.record_progress(['fqe/a', 'fqe/b', 'fqe/c'], 'w1', 3000, 16000)
  store.record_progress(['fqe/a'], 'w2', 9999, 16000)  # not w2's lease
  assert [(t['done'], t['total']) for t in store.running('fqe')] == [
      (3000, 16000), (3000, 16000)]  # c is pending: not running, no row
  now[0] += 11  # w1 died; w2 takes a and b again
  store.lease(['fqe'], 'w2', lease_seconds=10, limit=2)
  running = store.running('fqe')
  assert [(t['task_id'], t['worker'], t['done']) for t in running] == [
      ('fqe/a', 'w2', None), ('fqe/b', 'w2', None)]
  store.record_progress(['fqe/a', 'fqe/b'], 'w2', 500, 16000)
  store.complete('fqe/a')
  assert [(t['task_id'], t['done']) for t in store.running('fqe')] == [
      ('fqe/b', 500)]
  assert store.running('train') == []
