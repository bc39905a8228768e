"""`ohs-fqe`: Fitted Q Evaluation of one saved policy snapshot on a dataset.

  ohs-fqe --policy=WORKDIR/policies/<id> --dataset=/path/to/shards
          [--task=cartpole_swingup] [--output=DIR] [--num_steps=N ...]

Fits a critic for the snapshot's pi_e with the FQEConfig defaults (or
--paper, or the flags given), prints one JSON object with the statistics
(`v_s0`, `soft_opc`, `avg_q`, `td_err`, plus `fqe_steps` and paths) and
saves the critic as OUTPUT/fqe_critic/ with OUTPUT/fqe.json (OUTPUT defaults
to the snapshot directory). A progress bar of the updates goes to stderr.
"""

import json
from typing import Sequence

from absl import flags

from common import cli
from common import progress

# FQEConfig fields a flag may override (None: keep the config's value).
_INT_FIELDS = ('num_steps', 'hidden_size', 'num_blocks', 'batch_size',
               'target_update_period', 'eval_every', 'seed', 'num_replicates',
               'convergence_window', 'min_steps')
_FLOAT_FIELDS = ('learning_rate', 'discount', 'convergence_tolerance',
                 'residual_tolerance', 'confidence')


def define_flags() -> None:
  """Defines the CLI's flags; `run()` calls it, so imports never clash."""
  if 'policy' in flags.FLAGS:
    return
  flags.DEFINE_string('policy', None,
                      'Policy snapshot directory (WORKDIR/policies/<id>).')
  if 'dataset' not in flags.FLAGS:
    flags.DEFINE_string('dataset', None,
                        'Directory of RL Unplugged train-XXXXX-of-YYYYY '
                        'shards.')
  if 'task' not in flags.FLAGS:
    flags.DEFINE_string('task', None,
                        "RL Unplugged task name (default: the snapshot's).")
  if 'output' not in flags.FLAGS:
    flags.DEFINE_string('output', None,
                        'Where fqe_critic/ and fqe.json go (default: the '
                        'snapshot directory).')
  flags.DEFINE_bool('paper', False,
                    "Start from the paper's FQE settings (FQEConfig.paper())"
                    ' instead of the CPU defaults.')
  for name in _INT_FIELDS:
    flags.DEFINE_integer(f'fqe_{name}' if name == 'seed' else name, None,
                         f'FQEConfig.{name} (default: the config\'s).')
  for name in _FLOAT_FIELDS:
    flags.DEFINE_float(name, None,
                       f'FQEConfig.{name} (default: the config\'s; discount '
                       "defaults to the snapshot's).")
  flags.DEFINE_bool('distributional', None,
                    'Distributional critic (default) or, with '
                    '--nodistributional, the MSE critic of Appendix C.')


def _config(f, snapshot_meta):
  """The FQEConfig from --paper, the flags and the snapshot's discount."""
  # pylint: disable-next=g-import-not-at-top
  from agents.fqe import config as config_lib
  base = config_lib.FQEConfig.paper() if f.paper else config_lib.FQEConfig()
  changes = {}
  if 'discount' in snapshot_meta:
    changes['discount'] = float(snapshot_meta['discount'])
  for name in _INT_FIELDS + _FLOAT_FIELDS + ('distributional',):
    value = getattr(f, f'fqe_{name}' if name == 'seed' else name)
    if value is not None:
      changes[name] = value
  return base.replace(**changes)


def main(argv: Sequence[str]) -> int:
  if len(argv) > 1:
    raise ValueError(f'Unexpected arguments {argv[1:]}; use --flags only.')
  f = flags.FLAGS
  if not f.policy:
    raise ValueError('--policy is required: a snapshot directory such as '
                     'WORKDIR/policies/<id>.')
  if not f.dataset:
    raise ValueError('--dataset is required: the directory of the shards.')
  # pylint: disable=g-import-not-at-top
  from agents import snapshots
  from agents.fqe import errors
  from agents.fqe import run as fqe_run
  from agents.fqe import saving
  from offline import dataset as dataset_lib
  # pylint: enable=g-import-not-at-top
  snapshot = snapshots.load_snapshot(f.policy)
  task = f.task or snapshot.meta.get('task')
  if not task:
    raise ValueError(f'{f.policy} does not name its task; pass --task.')
  if snapshot.meta.get('task') and snapshot.meta['task'] != task:
    raise errors.PolicySpecError(
        f'{f.policy} is a policy for task {snapshot.meta["task"]!r} but '
        f'--task is {task!r}; evaluate it on a dataset of its own task.')
  dataset = dataset_lib.load_dataset(f.dataset, task)
  config = _config(f, snapshot.meta)
  with progress.Bars() as bars:
    result = fqe_run.fitted_q_evaluation(
        snapshot, dataset, config,
        on_check=bars.callback('FQE', 'update'))
  output = f.output or f.policy
  critic_path = saving.save_fqe_critic(result, output)
  report = result.statistics.to_json()
  report.update(fqe_steps=result.fqe_steps, policy=f.policy,
                dataset=dataset.path, task=task, critic=critic_path)
  print(json.dumps(report, indent=1))
  return 0


def run():
  define_flags()
  cli.run_main(main)


if __name__ == '__main__':
  run()
