"""The measurement scripts behind RESULTS.md: peak memory and the claim checks."""

import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

_SCRIPTS = os.path.join(os.path.dirname(os.path.dirname(__file__)), 'scripts')


def _load(name):
  spec = importlib.util.spec_from_file_location(
      name, os.path.join(_SCRIPTS, f'{name}.py'))
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


def test_peak_memory_counts_every_process_of_the_tree(tmp_path):
  out = tmp_path / 'mem.json'
  # A parent holding 100 MiB starts a child holding 200 MiB: the tree's
  # peak is their sum, more than either process alone.
  child = 'import time; x = bytearray(200 * 2**20); time.sleep(2.5)'
  parent = ('import subprocess, sys; x = bytearray(100 * 2**20); '
            f'subprocess.run([sys.executable, "-c", {child!r}])')
  result = subprocess.run(
      [sys.executable, os.path.join(_SCRIPTS, 'measure_memory.py'),
       f'--out={out}', '--interval=0.2', '--', sys.executable, '-c', parent],
      capture_output=True, check=False)
  assert result.returncode == 0, result.stderr
  record = json.loads(out.read_text())
  assert record['processes_at_peak'] >= 2
  # Bounds from what the two allocate, not from the interpreter's own size:
  # the child holds its 200 MiB, the sum adds the parent's 100 MiB, and a
  # process counted twice would put the sum at 500 MiB or more.
  largest, total = (record['largest_process_rss_mib'],
                    record['rss_sum_at_peak_mib'])
  assert largest >= 200
  assert total >= largest + 100
  assert total < 500
  assert record['returncode'] == 0


def _metric(critic, statistic, algorithm, spearman, over=0.0, regret5=0.0,
            median=0.5):
  return {'critic': critic, 'statistic': statistic, 'algorithm': algorithm,
          'spearman': spearman, 'spearman_ci': [spearman - 0.1, spearman],
          'overestimation': over, 'abs_error': abs(over),
          'normalized_regret_at_k': {'5': regret5},
          'normalized_regret_at_k_ci': {'5': [0.0, regret5]},
          'normalized_median_regret': median}


def test_claim_verdicts_follow_the_numbers():
  tables = _load('results_tables')
  metrics = []
  for algorithm, ope, orl_over, ope_over in [('bc', 0.95, 5.0, -1.0),
                                             ('crr', 0.85, 8.0, 0.5),
                                             ('d4pg', 0.3, 12.0, 3.0)]:
    metrics.append(_metric('ope', 'v_s0', algorithm, ope, ope_over,
                           regret5=0.1))
    metrics.append(_metric('orl', 'v_s0', algorithm, 0.2, orl_over))
  metrics += [_metric('ope', 'v_s0', 'all', 0.7),
              _metric('orl', 'v_s0', 'all', 0.4),
              _metric('orl', 'soft_opc_p50', 'all', 0.1)]
  report = {'metrics': metrics, 'algorithms': ['bc', 'crr', 'd4pg'],
            'policies': []}
  verdicts = [line.split(' | ')[1] for line in tables.claims(report)[2:]]
  # Over-estimation 12 > 8 > 5; FQE shrinks each; 0.7 > 0.4 > 0.1; BC and
  # CRR above D4PG but the best cell is OPE V(s0) of BC, not CRR; only BC
  # above 0.9; regrets 0.1 < half the median regret 0.5.
  assert verdicts == ['yes', 'yes', 'yes', 'no', 'for BC only', 'yes']


def test_summary_table_puts_each_task_and_algorithm_on_a_row(tmp_path):
  summary = _load('summary_table')
  def report(task, bc_ope_v, bc_orl_opc_p75):
    return {'task': task, 'algorithms': ['bc'],
            'soft_opc_best_threshold': {'orl': 'soft_opc_p75',
                                        'ope': 'soft_opc_p50'},
            'metrics': [
                _metric('ope', 'v_s0', 'bc', bc_ope_v, regret5=0.25),
                _metric('ope', 'v_s0', 'all', 0.5),
                _metric('orl', 'soft_opc_p50', 'bc', -0.9),
                _metric('orl', 'soft_opc_p75', 'bc', bc_orl_opc_p75,
                        regret5=0.75)]}
  reports = [report('cheetah_run', 0.8, 0.3), report('walker_walk', 0.6, 0.1)]
  lines = summary.markdown(reports, 'spearman')
  # Header, rule, then task x (bc, all).
  assert len(lines) == 2 + 4
  cells = [c.strip() for c in lines[2].strip('|').split('|')]
  columns = [c.strip() for c in lines[0].strip('|').split('|')]
  assert cells[0] == 'cheetah_run / bc'
  # Soft OPC is the critic's best threshold (ORL: p75, not p50's -0.9).
  assert cells[columns.index('ORL Soft OPC')] == '0.30'
  assert cells[columns.index('OPE V(s0)')] == '0.80'
  assert cells[columns.index('OPE avg Q')] == '-'
  walker_all = [c.strip() for c in lines[5].strip('|').split('|')]
  assert walker_all[0] == 'walker_walk / all'
  assert walker_all[columns.index('OPE V(s0)')] == '0.50'
  regret = summary.markdown(reports, 'regret5')
  cells = [c.strip() for c in regret[2].strip('|').split('|')]
  assert cells[columns.index('OPE V(s0)')] == '0.25'
  assert cells[columns.index('ORL Soft OPC')] == '0.75'
  out = tmp_path / 'summary.png'
  summary.figure(reports, str(out))
  assert out.stat().st_size > 10_000


def test_strategies_table_shows_the_picks_regret_over_all_policies():
  tables = _load('results_tables')
  # An old report: the LCB's regret@k over the 8 candidates it scored (0),
  # its pick 0.53 below the best of all policies; a new one adds worst@k
  # and SharpeRatio@k.
  scored = {'n_policies': 8, 'normalized_regret_at_k': {'1': 0.0, '5': 0.0},
            'worst_at_k': {'5': 1.25}, 'sharpe_ratio_at_k': {'5': 3.5}}
  report = {'strategies': [{
      'name': 'lower_confidence_bound', 'recommended': True,
      'pick': {'policy_id': 'd4pg-3000', 'normalized_regret': 0.532},
      'regret': {'all': scored}}]}
  header, _, row = tables.strategies_table(report)
  columns = [c.strip() for c in header.strip('|').split('|')]
  cells = [c.strip() for c in row.strip('|').split('|')]
  assert cells[0] == 'lower_confidence_bound (recommended)'
  assert cells[columns.index('pick nregret')] == '0.53'
  assert cells[columns.index('all nregret@1 / @5')] == '0.00 / 0.00'
  assert cells[columns.index('worst@5')] == '1.25'
  assert cells[columns.index('SharpeRatio@5')] == '3.50'


def test_results_tables_names_a_missing_or_broken_report(tmp_path):
  script = os.path.join(_SCRIPTS, 'results_tables.py')
  broken = tmp_path / 'report.json'
  broken.write_text('{')
  for path, says in [(tmp_path / 'none.json', 'cannot read'),
                     (broken, 'is not JSON')]:
    result = subprocess.run([sys.executable, script, str(path)],
                            capture_output=True, text=True, check=False)
    assert result.returncode == 2
    last = result.stderr.strip().splitlines()[-1]
    assert says in last and str(path) in last, result.stderr


def test_results_tables_show_the_ground_truth_check_and_its_warning():
  tables = _load('results_tables')
  report = {'algorithms': ['bc'], 'policies': [
      {'algorithm': 'bc', 'actual_value': 1.0}],
            'ground_truth_reliability': {
                'episodes_per_half': 50, 'warning': 'W: no ranking.',
                'groups': [{'algorithm': 'bc', 'split_half_spearman': None},
                           {'algorithm': 'all',
                            'split_half_spearman': 0.123}]}}
  lines = tables.spread(report)
  assert len(lines) == 4  # bc, all, the check, its warning
  assert lines[2] == ('- ground truth split-half Spearman (even vs odd '
                      'episodes, 50 each): bc -, all 0.12')
  assert lines[3] == '- **W: no ranking.**'
  del report['ground_truth_reliability']
  assert len(tables.spread(report)) == 2  # older reports: no line


def test_summary_table_stars_a_task_whose_ground_truth_does_not_rank(
    tmp_path, capsys):
  summary = _load('summary_table')
  def report(task, warning):
    return {'task': task, 'algorithms': ['bc'], 'metrics': [
        _metric('ope', 'v_s0', 'bc', 0.4), _metric('ope', 'v_s0', 'all', 0.4)],
            'ground_truth_reliability': {'warning': warning, 'groups': [
                {'algorithm': 'all', 'split_half_spearman': -0.004}]}}
  reports = [report('cheetah_run', None), report('finger_turn_hard', 'noise')]
  labels, _ = summary.rows(reports, 'spearman')
  assert labels == ['cheetah_run / bc', 'cheetah_run / all',
                    'finger_turn_hard / bc *', 'finger_turn_hard / all *']
  paths = []
  for r in reports:
    path = tmp_path / f"{r['task']}.json"
    path.write_text(json.dumps(r))
    paths.append(str(path))
  assert summary.main(paths) == 0
  out = capsys.readouterr().out
  assert ('* finger_turn_hard: its ground truth does not rank its policies '
          '(split-half Spearman 0.00)') in out
  assert 'cheetah_run: its ground truth' not in out


def test_benchmarks_table_has_one_row_per_result(tmp_path):
  benchmarks_table = _load('benchmarks_table')
  for name, ratio in (('b_fast', 2.345678), ('a_slow', 0.5)):
    (tmp_path / f'{name}.json').write_text(json.dumps({
        'name': name, 'metric': 'steps/s', 'ours': 10.0,
        'baseline': 10.0 / ratio, 'ratio': ratio, 'unit': 'steps/s',
        'command': f'python benchmarks/{name}.py --quick'}))
  lines = benchmarks_table.table(str(tmp_path)).splitlines()
  assert len(lines) == 4  # header, rule, one row each
  assert lines[2].startswith('| `a_slow` |') and '| 0.5 |' in lines[2]
  assert '| 2.346 |' in lines[3]
  assert '`python benchmarks/b_fast.py --quick`' in lines[3]


def test_benchmarks_md_table_is_the_latest_results():
  benchmarks_table = _load('benchmarks_table')
  with open(os.path.join(_SCRIPTS, '..', 'BENCHMARKS.md')) as f:
    text = f.read()
  assert benchmarks_table.table() in text, (
      'BENCHMARKS.md\'s table is stale: paste the output of '
      'python scripts/benchmarks_table.py')


def test_distance_table_relates_distance_to_over_estimation():
  tables = _load('results_tables')

  def policy(algorithm, distance, ope, actual):
    return {'algorithm': algorithm, 'data_distance': distance,
            'actual_value': actual, 'statistics': {'ope': {'v_s0': ope}}}
  # Over-estimation 0, 1, 4, 9 rises with distance: Spearman 1 over all.
  report = {'policies': [policy('bc', 0.1, 10.0, 10.0),
                         policy('bc', 0.2, 11.0, 10.0),
                         policy('d4pg', 0.8, 14.0, 10.0),
                         policy('d4pg', 0.9, 19.0, 10.0),
                         policy('d4pg', None, 99.0, 10.0)]}
  lines = tables.distance_table(report)
  rows = {r.split('|')[1].strip(): [c.strip() for c in r.split('|')[2:-1]]
          for r in lines[2:]}
  assert rows['bc'] == ['2', '0.150', '0.50', '-']
  assert rows['d4pg'] == ['2', '0.850', '6.50', '-']
  assert rows['all'] == ['4', '0.500', '3.50', '1.00']
  assert 'no policy' in tables.distance_table({'policies': []})[0]


def test_claims_say_n_a_when_an_algorithm_has_no_ground_truth_yet():
  tables = _load('results_tables')
  metrics = [_metric(c, 'v_s0', a, 0.5, over=1.0)
             for c in ('orl', 'ope') for a in ('bc', 'crr', 'all')]
  lines = tables.claims({'metrics': metrics})
  first = [c.strip() for c in lines[2].strip('|').split('|')]
  assert first[1] == 'n/a (values missing)'  # no D4PG metric
  assert 'D4PG -' in first[2]


def test_interval_coverage_counts_each_interval_and_pools_reports(tmp_path):
  coverage = _load('interval_coverage')

  def policy(actual, ope, ci, model, members):
    ope_stats = {'v_s0': ope, 'confidence': 0.9}
    if ci:
      ope_stats['v_s0_ci'] = ci
    return {'policy_id': f'p{actual}', 'algorithm': 'bc', 'hparams': {},
            'actual_value': actual, 'gt_episodes': 10,
            'statistics': {'ope': ope_stats, 'model': {
                'v_s0': model, 'member_v_s0': members,
                'v_s0_std': float(np.std(members, ddof=1))}}}

  # Members 9 and 11 (sd 1.414): the model's interval is 10 +- t(0.95, 1) *
  # sqrt(1.5) * 1.414 = 10 +- 10.93. A candidate FQE puts at [20, 22] holds
  # 15 in the default's interval [-0.93, 22], not in FQE's; the second one
  # (actual 40) is in neither; the third is no candidate, [-0.93, 20.93].
  one = {'policies': [policy(15.0, 21.0, [20.0, 22.0], 10.0, [9.0, 11.0]),
                      policy(40.0, 21.0, [20.0, 22.0], 10.0, [9.0, 11.0]),
                      policy(5.0, 3.0, None, 10.0, [9.0, 11.0])]}
  two = {'policies': [policy(21.5, 21.0, [20.0, 22.0], 21.0, [21.0, 21.0])]}
  rows = coverage.counts(one['policies'])
  # Without FQE's bootstrap interval the first candidate's is [-0.93, 21]
  # (15 inside), the model's alone [-0.93, 20.93] (15 inside); 40 is in
  # neither.
  assert [r[:2] for r in rows] == [(0, 2), (1, 2), (2, 3), (1, 2), (1, 2)]
  # Two's candidate (actual 21.5) is inside FQE's [20, 22] only: the model's
  # members agree on 21, so FQE's point and the model give [21, 21].
  assert [r[:2] for r in coverage.counts(two['policies'])] == [
      (1, 1), (1, 1), (1, 1), (0, 1), (0, 1)]
  assert rows[1][2] == pytest.approx(2 * (22.0 - (10.0 - 10.934)),
                                     abs=1e-2)
  lines = coverage.table([('one', one), ('two', two)])
  assert lines[2].startswith('| one | 0 of 2 (0%)')
  assert lines[-1].startswith('| **pooled** | **1 of 3 (33%)')
  assert '**2 of 3 (67%)' in lines[-1] and '**3 of 4 (75%)' in lines[-1]


def test_convergence_gain_compares_the_fixed_fit_s_curve_point(tmp_path):
  gain = _load('convergence_gain')
  report = {
      'fqe_rank_correlation': [
          {'fqe_steps': 2000, 'algorithm': 'all', 'statistic': 'v_s0',
           'spearman': 0.1},
          {'fqe_steps': 4000, 'algorithm': 'all', 'statistic': 'v_s0',
           'spearman': 0.25},
          {'fqe_steps': 4000, 'algorithm': 'bc', 'statistic': 'v_s0',
           'spearman': 0.9}],
      'metrics': [
          {'critic': 'ope', 'statistic': 'v_s0', 'algorithm': 'all',
           'spearman': 0.5},
          {'critic': 'orl', 'statistic': 'v_s0', 'algorithm': 'all',
           'spearman': -0.3}],
      'policies': [{'statistics': {'ope': {'fqe_steps': n}}}
                   for n in (4000, 6000, 8000)]}
  assert gain.gain(report) == (0.25, 0.5, 6000.0)
  assert gain.gain(report, steps=3000) == (None, 0.5, 6000.0)
  lines = gain.table([('r', report)])
  assert lines[2] == '| r | 0.25 | 0.50 | +0.25 | 6000 (1.5x) |'
  assert gain.table([('r', report)], 3000)[2] == (
      '| r | n/a | 0.50 | n/a | 6000 (2.0x) |')


def test_model_agreement_table_matches_a_hand_computation():
  agreement = _load('model_agreement')

  def report(member_values, ope, actual):
    policies = []
    for i, (members, o, a) in enumerate(zip(member_values, ope, actual)):
      policies.append({
          'policy_id': f'p{i}', 'algorithm': 'bc', 'hparams': {},
          'actual_value': a, 'gt_episodes': 10,
          'statistics': {'ope': {'v_s0': o}, 'model': {
              'v_s0': float(np.mean(members)), 'member_v_s0': members,
              'v_s0_std': float(np.std(members, ddof=1))}}})
    return {'policies': policies}

  actual = [1.0, 2.0, 3.0, 4.0]
  ope = [4.0, 1.0, 2.0, 3.0]  # FQE's highest is the worst policy
  # Two members alike (rho 1) and a third reversed (rho -1 with each): the
  # agreement is -1/3; single members rank at 1, 1 and -1. The model's mean
  # (2, 2.33, 2.67, 3) picks the best policy (regret 0); so does the
  # default, min(FQE, model) = (2, 1, 2, 3), which keeps the model whatever
  # its members' agreement. model_mean alone would set it aside and rank by
  # FQE's mean: the worst (regret (4 - 1) / 4).
  split = report([[1.0, 1.0, 4.0], [2.0, 2.0, 3.0], [3.0, 3.0, 2.0],
                  [4.0, 4.0, 1.0]], ope, actual)
  r = agreement.row(split)
  assert r['agreement'] == pytest.approx(-1 / 3)
  assert r['members'] == pytest.approx((-1.0, 1.0))
  assert (r['model_alone'], r['default'], r['usable']) == (0.0, 0.0, True)
  assert r['fqe'] == pytest.approx(-0.2)  # ranks 4,1,2,3 against 1,2,3,4
  # Members that agree: the default is the model.
  alike = report([[1.0, 1.5], [2.0, 2.5], [3.0, 3.5], [4.0, 4.5]], ope,
                 actual)
  assert agreement.row(alike)['agreement'] == pytest.approx(1.0)
  assert agreement.row(alike)['default'] == 0.0
  lines = agreement.table([('split', split), ('alike', alike)])
  assert lines[2] == ('| split | -0.33 | -1.00 to 1.00 | 1.00 | -0.20 | '
                      '0.00 | 0.00 |')
  assert lines[3].startswith('| alike | 1.00 | 1.00 to 1.00 |')


def test_model_drift_blocks_and_default_policies():
  drift = _load('model_drift')
  rewards = np.arange(60, dtype=float)  # a 60-step episode: 3 blocks reached
  assert drift.block_means(rewards) == [9.5, 34.5, 54.5]
  report = {'policies': [{'policy_id': f'p{i}', 'actual_value': v}
                         for i, v in enumerate([3.0, 9.0, 1.0, 5.0, None])]}
  # Best 9 (p1); of the four known, sorted 9, 5, 3, 1, the lower middle
  # (3, p0); worst 1 (p2).
  assert drift.default_policies(report) == ['p1', 'p0', 'p2']
  assert drift.default_policies({'policies': [{'policy_id': 'a'}]}) == ['a']
  lines = drift.table([('p1', 'model, noise 0', 12.345, [0.1, 0.25])])
  assert lines[2] == '| p1 | model, noise 0 | 12.35 | 0.100 / 0.250 |'
