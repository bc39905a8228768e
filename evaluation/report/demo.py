"""A synthetic sweep to preview the report: `python -m evaluation.report.demo`.

Makes report inputs shaped like a real sweep (BC, CRR, D4PG cells with
snapshots, ORL and OPE statistics, ground truth, FQE and learner curves) with
the paper's qualitative trends: the learners' critics over-estimate, D4PG most,
and FQE re-evaluation is closer to the actual value. OPE statistics carry the
bootstrap keys FQE stores (replicates, their std and 90% interval, FQE steps
and whether FQE converged; D4PG's spread is widest) unless `replicates=0`,
which makes the older statistics without them. Used by the report's tests and
to preview the report without running a sweep.
"""

import itertools
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from evaluation.report import records

# Over-estimation of the learner's critic (ORL) and of FQE (OPE), by algorithm.
_BIAS = {'bc': (8.0, 1.0), 'crr': (15.0, 2.0), 'd4pg': (45.0, 8.0)}
_QUALITY = {'bc': 0.0, 'crr': 10.0, 'd4pg': -5.0}
CONFIDENCE = 0.9
CONVERGED_SHARE = 0.75


def synthetic_sweep(
    algorithms: Sequence[str] = ('bc', 'crr', 'd4pg'),
    cells_per_algorithm: int = 4,
    learner_steps: Sequence[int] = (1000, 2000),
    fqe_steps: Sequence[int] = (250, 500, 1000),
    ground_truth: bool = True,
    replicates: int = 10,
    seed: int = 0) -> Tuple[Dict[str, Any], List[Dict[str, Any]],
                            List[Dict[str, Any]], Dict[str, List[Dict]]]:
  """Returns `(run, policies, fqe_curves, learner_curves)` for write_report.

  Args:
    algorithms: the algorithms, each with its own bias and quality.
    cells_per_algorithm: grid cells per algorithm.
    learner_steps: the snapshot step counts of each cell (one policy each).
    fqe_steps: the FQE step counts of each policy's curve.
    ground_truth: whether policies have actual values.
    replicates: bootstrap replicates of each OPE estimate; 0 leaves out the
      bootstrap and convergence keys (statistics as older runs stored them).
    seed: the seed of every random draw.
  """
  rng = np.random.default_rng(seed)
  thresholds = {'p50': 40.0, 'p75': 60.0, 'p90': 75.0}
  run = {'task': 'cartpole_swingup', 'grid': 'synthetic', 'discount': 0.99,
         'dataset': {'path': '/synthetic/cartpole_swingup',
                     'summary': {'episodes': 30, 'transitions': 30000}}}
  policies, fqe_curves, learner_curves = [], [], {}
  hidden = (64, 256)
  lrs = (1e-3, 1e-4)
  for algorithm in algorithms:
    orl_bias, ope_bias = _BIAS.get(algorithm, (20.0, 4.0))
    quality = _QUALITY.get(algorithm, 0.0)
    cells = list(itertools.islice(itertools.cycle(
        itertools.product(hidden, lrs)), cells_per_algorithm))
    for c, (h, lr) in enumerate(cells):
      cell_id = f'{algorithm}-{c:03d}'
      cell_quality = quality + rng.normal(0, 12)
      learner_curves[cell_id] = [
          {'step': float(s), 'critic_loss': float(
              2.0 * np.exp(-s / 800) + 0.3 + 0.05 * rng.normal()),
           'policy_loss': float(1.5 * np.exp(-s / 600) - 0.5 +
                                0.05 * rng.normal())}
          for s in range(0, max(learner_steps) + 1, 100)]
      for steps in learner_steps:
        actual = float(np.clip(40 + cell_quality + steps / 200 +
                               rng.normal(0, 4), 1, 100))
        orl = actual + orl_bias * (1 + 0.3 * rng.normal()) + rng.normal(0, 6)
        ope = actual + ope_bias * (1 + 0.3 * rng.normal()) + rng.normal(0, 4)
        policy_id = f'{cell_id}-{steps:06d}'
        bootstrap = {}
        if replicates:
          bootstrap = _bootstrap(rng, ope, 0.5 * ope_bias + rng.uniform(1, 4),
                                 replicates)
          ope = bootstrap['v_s0']
          converged = bool(rng.random() < CONVERGED_SHARE)
          cap = max(fqe_steps)
          bootstrap.update(converged=converged, fqe_steps=cap if not converged
                           else int(rng.integers(cap // 2, cap)))
        policies.append(records.ReportPolicy(
            policy_id=policy_id, cell_id=cell_id, algorithm=algorithm,
            hparams={'hidden_size': h, 'learning_rate': lr},
            learner_steps=steps,
            actual_value=actual if ground_truth else None,
            actual_value_stderr=(float(rng.uniform(0.5, 2.0))
                                 if ground_truth else None),
            gt_episodes=20 if ground_truth else 0,
            statistics={
                'orl': _statistics(rng, orl, actual, thresholds, 0.6),
                'ope': dict(_statistics(rng, ope, actual, thresholds, 0.3),
                            **bootstrap),
            }))
        for i, f in enumerate(fqe_steps):
          noise = 20.0 / (i + 1)
          point = _statistics(rng, ope + rng.normal(0, noise), actual,
                              thresholds, 0.3)
          if replicates:
            point.update(_bootstrap(rng, point['v_s0'], noise, replicates))
          fqe_curves.append({'policy_id': policy_id, 'fqe_steps': f,
                             'statistics': point})
  return run, policies, fqe_curves, learner_curves


def _bootstrap(rng, v_s0, spread, replicates):
  """The bootstrap keys of an OPE statistics dict, replicates around v_s0."""
  values = v_s0 + rng.normal(0, spread, replicates)
  tail = 50 * (1 - CONFIDENCE)
  multiple = replicates > 1
  return {
      'v_s0': float(values.mean()),
      'v_s0_std': float(values.std(ddof=1)) if multiple else None,
      'v_s0_ci': ([float(v) for v in np.percentile(values,
                                                   [tail, 100 - tail])]
                  if multiple else None),
      'confidence': CONFIDENCE, 'v_s0_replicates': values.tolist(),
      'num_replicates': replicates}


def _statistics(rng, v_s0, actual, thresholds, noise):
  return {
      'v_s0': float(v_s0),
      'avg_q': float(0.8 * v_s0 + rng.normal(0, 8)),
      'td_err': float(abs(rng.normal(1.0, 0.5)) * (1 + v_s0 / 100)),
      'soft_opc': {
          k: {'threshold': t,
              'value': float(actual / 10 * (1 + noise * rng.normal()) +
                             rng.normal(0, 1 + t / 50))}
          for k, t in thresholds.items()},
  }


def main(argv):
  from absl import flags  # pylint: disable=g-import-not-at-top
  from evaluation import report  # pylint: disable=g-import-not-at-top
  del argv
  run, policies, fqe_curves, curves = synthetic_sweep(
      cells_per_algorithm=flags.FLAGS.cells,
      ground_truth=not flags.FLAGS.no_ground_truth)
  paths = report.write_report(flags.FLAGS.out, run, policies, fqe_curves,
                              curves)
  print(paths['index_html'])
  return 0


def run():
  from absl import flags  # pylint: disable=g-import-not-at-top
  from common import cli  # pylint: disable=g-import-not-at-top
  flags.DEFINE_string('out', 'report_demo', 'Directory to write the report.')
  flags.DEFINE_integer('cells', 6, 'Grid cells per algorithm.')
  flags.DEFINE_bool('no_ground_truth', False,
                    'Leave out actual values (selection-only report).')
  cli.run_main(main)


if __name__ == '__main__':
  run()
