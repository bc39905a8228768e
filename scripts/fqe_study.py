"""Re-fits FQE on a finished sweep's policies with other settings, and scores it.

For research on FQE itself (RESULTS.md's FQE measurements): loads every policy
snapshot of a sweep's workdir, its dataset and its ground truth, runs the
sweep's two FQE stages with the given settings (the screen: every policy,
`--fqe`; then the `--candidates` of highest V(s0) again with `--replicates`
bootstrap replicates, as `launch.coordinator` does), and prints one JSON
object: wall time, steps and convergence, OPE V(s0) Spearman over all and
per algorithm, each selection strategy's normalised regret@1/@5 and the
interval calibration (the same code as the report). The sweep's own results
are not changed.

  python scripts/fqe_study.py --workdir=WD \
      --fqe='{"convergence_tolerance": 0.01, "num_steps": 16000}' \
      --candidates=8 --replicates=8 [--out=FILE.json]

With --stored_screen the sweep's own screen is kept (its stored OPE
statistics, and its data distances) and only the bootstrap stage is fitted
again, on the candidates the sweep recorded: for comparing interval settings
on the same candidates, for example the replicates' own initial weights and
batches against the episode bootstrap alone:

  python scripts/fqe_study.py --workdir=WD --stored_screen \
      --fqe='{"convergence_tolerance": 0.01, "num_steps": 16000, \
              "diverse_replicates": false}'
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# pylint: disable=g-import-not-at-top,wrong-import-position
from common import quiet

quiet.configure()
from agents import fqe
from agents.fqe import bootstrap
from agents import snapshots
from evaluation.report import json_file as report_json
from launch import coordinator
from launch import report_policies
from launch import results_store
from launch import select_data
from offline import dataset as dataset_lib
# pylint: enable=g-import-not-at-top,wrong-import-position


def study(workdir, fqe_settings, max_policies, candidates, replicates,
          stored_screen=False):
  store = results_store.ResultsStore(results_store.results_path(workdir),
                                     readonly=True)
  run = store.run_config()
  policies = [p for p in report_policies.from_store(store)
              if p.actual_value is not None]
  dataset = dataset_lib.load_dataset(run['dataset']['path'], run['task'])
  config = fqe.FQEConfig(**{'discount': run['discount'], **fqe_settings})
  loaded = [snapshots.load_snapshot(p.path) for p in policies]
  start = time.time()
  if stored_screen:
    results = None
    curves = store.fqe_curves()
    policies, _ = select_data.attach_data_distances(
        workdir, policies, run['dataset']['path'], run['task'])
  else:
    results = fqe.vectorized_fitted_q_evaluation(loaded, dataset, config,
                                                 max_policies=max_policies)
    curves = []
    for i, result in enumerate(results):
      ope = {} if result.statistics is None else result.statistics.to_json()
      policy = policies[i] = policies[i].replace(statistics=dict(
          policies[i].statistics, ope=ope))
      curves += [{'policy_id': policy.policy_id, **p.to_json()}
                 for p in result.curve]
  seconds = time.time() - start
  boot_seconds = 0.0
  if candidates:
    index = {p.policy_id: i for i, p in enumerate(policies)}
    recorded = store.run_value('bootstrap_candidates') if stored_screen else None
    if recorded:
      chosen = [index[p] for p in recorded if p in index]
    else:
      chosen = [index[p.policy_id] for p in
                coordinator.bootstrap_candidates(policies, candidates)]
    start = time.time()
    boot = fqe.vectorized_fitted_q_evaluation(
        [loaded[i] for i in chosen], dataset,
        config.replace(num_replicates=replicates), max_policies=max_policies)
    boot_seconds = time.time() - start
    for i, result in zip(chosen, boot):
      stats = dict(policies[i].statistics)
      stats['ope'] = bootstrap.with_bootstrap(
          stats['ope'], {} if result.statistics is None else
          result.statistics.to_json())
      policies[i] = policies[i].replace(statistics=stats)
  report = report_json.build_report(
      {'task': run['task'], 'grid': run.get('grid'),
       'discount': run['discount'], 'dataset': run['dataset']},
      policies, curves)
  spearman = {m['algorithm']: [m['spearman'], m['spearman_ci']]
              for m in report['metrics']
              if m['critic'] == 'ope' and m['statistic'] == 'v_s0'}
  strategies = {s['name']: {
      group: [r['normalized_regret_at_k'].get('1'),
              r['normalized_regret_at_k'].get('5')]
      for group, r in s['regret'].items()}
                for s in report['strategies']}
  steps = [r.fqe_steps for r in results] if results else [
      p.critic_statistics('ope').get('fqe_steps') or 0 for p in policies]
  return {'fqe': fqe_settings, 'policies': len(policies),
          'stored_screen': stored_screen,
          'candidates': len(chosen) if candidates else 0,
          'replicates': replicates,
          'intervals': [
              {'policy_id': policies[i].policy_id,
               'algorithm': policies[i].algorithm,
               'data_distance': policies[i].data_distance,
               'v_s0': policies[i].statistics['ope'].get('v_s0'),
               'v_s0_std': policies[i].statistics['ope'].get('v_s0_std'),
               'v_s0_ci': policies[i].statistics['ope'].get('v_s0_ci'),
               'actual_value': policies[i].actual_value}
              for i in (chosen if candidates else [])],
          'seconds': round(seconds, 1),
          'bootstrap_seconds': round(boot_seconds, 1),
          'fqe_steps': {'min': min(steps), 'max': max(steps),
                        'mean': sum(steps) / len(steps)},
          'converged': (sum(bool(r.converged) for r in results) if results
                        else None),
          'spearman_ope_v_s0': spearman, 'strategies': strategies,
          'calibration': report['calibration'],
          'fqe_rank_correlation': [
              c for c in report['fqe_rank_correlation']
              if c['algorithm'] == 'all']}


def main():
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--workdir', required=True)
  parser.add_argument('--fqe', default='{}', help='FQEConfig settings, JSON.')
  parser.add_argument('--max_policies', type=int, default=16)
  parser.add_argument('--candidates', type=int, default=8)
  parser.add_argument('--replicates', type=int, default=8)
  parser.add_argument('--stored_screen', action='store_true',
                      help='Keep the sweep\'s screen; refit the bootstrap of '
                      'its recorded candidates only.')
  parser.add_argument('--out')
  args = parser.parse_args()
  out = study(args.workdir, json.loads(args.fqe), args.max_policies,
              args.candidates, args.replicates, args.stored_screen)
  text = json.dumps(out, indent=1)
  print(text)
  if args.out:
    with open(args.out, 'w') as f:
      f.write(text)


if __name__ == '__main__':
  main()
