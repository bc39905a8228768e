"""`ohs-model-ope`: model-based OPE of saved policy snapshots on a dataset.

  ohs-model-ope --policy=WORKDIR/policies/<id>[,<more>] --dataset=/path/to/shards
                [--task=cartpole_swingup] [--model_dir=DIR] [--num_starts=N ...]

Fits an ensemble of autoregressive dynamics models to the dataset (or loads
the one in --model_dir that was fitted to it with the same settings, as a
sweep keeps it in WORKDIR/model), rolls every policy out in every member from
the dataset's initial states, and prints one JSON object per policy: `v_s0`
(mean over members), `v_s0_std` (their spread: large where the policy leaves
the data), `member_v_s0`, and the fit's validation log-likelihood. It is the
model-based twin of `ohs-fqe`; state tasks only. Progress bars of the fit (updates)
and the rollouts (policies) go to stderr.
"""

import json
from typing import Sequence

from absl import flags

from common import cli
from common import progress

_INT_FIELDS = ('num_members', 'head_size', 'batch_size', 'max_steps',
               'eval_every', 'patience', 'num_starts', 'horizon')
_FLOAT_FIELDS = ('learning_rate', 'discount', 'validation_fraction',
                 'rollout_noise')


def define_flags() -> None:
  """Defines the CLI's flags; `run()` calls it, so imports never clash."""
  if 'model_dir' in flags.FLAGS:
    return
  if 'policy' not in flags.FLAGS:
    flags.DEFINE_string('policy', None,
                        'Policy snapshot directories (WORKDIR/policies/<id>),'
                        ' comma-separated.')
  if 'dataset' not in flags.FLAGS:
    flags.DEFINE_string('dataset', None,
                        'Directory of RL Unplugged train-XXXXX-of-YYYYY '
                        'shards.')
  if 'task' not in flags.FLAGS:
    flags.DEFINE_string('task', None,
                        "RL Unplugged task name (default: the snapshot's).")
  flags.DEFINE_string('model_dir', None,
                      'Where the fitted model is kept and looked for '
                      '(WORKDIR/model of a sweep; default: none, fit anew).')
  for name in _INT_FIELDS:
    flags.DEFINE_integer(name, None,
                         f'DynamicsConfig.{name} (default: the config\'s; '
                         'horizon defaults to the task\'s episode length).')
  for name in _FLOAT_FIELDS:
    flags.DEFINE_float(name, None,
                       f'DynamicsConfig.{name} (default: the config\'s; '
                       "discount defaults to the snapshot's).")
  flags.DEFINE_integer('model_seed', None, 'DynamicsConfig.seed.')


def main(argv: Sequence[str]) -> int:
  if len(argv) > 1:
    raise ValueError(f'Unexpected arguments {argv[1:]}; use --flags only.')
  f = flags.FLAGS
  if not f.policy:
    raise ValueError('--policy is required: one or more snapshot directories '
                     'such as WORKDIR/policies/<id>, comma-separated.')
  if not f.dataset:
    raise ValueError('--dataset is required: the directory of the shards.')
  # pylint: disable=g-import-not-at-top
  from agents import snapshots
  from agents.dynamics import config as config_lib
  from agents.dynamics import evaluate
  from agents.dynamics import saving
  from agents.fqe import errors
  from offline import dataset as dataset_lib
  # pylint: enable=g-import-not-at-top
  paths = [p for p in f.policy.split(',') if p]
  loaded = [snapshots.load_snapshot(p) for p in paths]
  task = f.task or loaded[0].meta.get('task')
  if not task:
    raise ValueError(f'{paths[0]} does not name its task; pass --task.')
  for path, snapshot in zip(paths, loaded):
    if snapshot.meta.get('task') and snapshot.meta['task'] != task:
      raise errors.PolicySpecError(
          f'{path} is a policy for task {snapshot.meta["task"]!r} but the '
          f'dataset is {task!r}; evaluate it on a dataset of its own task.')
  dataset = dataset_lib.load_dataset(f.dataset, task)
  changes = {}
  if 'discount' in loaded[0].meta:
    changes['discount'] = float(loaded[0].meta['discount'])
  for name in _INT_FIELDS + _FLOAT_FIELDS:
    if getattr(f, name) is not None:
      changes[name] = getattr(f, name)
  if f.model_seed is not None:
    changes['seed'] = f.model_seed
  config = config_lib.DynamicsConfig(**changes)
  with progress.Bars() as bars:
    model = evaluate.fit_or_load(
        dataset, config, f.model_dir,
        on_progress=bars.callback('model fit', 'update'))
    horizon = config.horizon or evaluate.episode_steps(task)
    values = evaluate.evaluate_snapshots(
        model, loaded, dataset, config, horizon,
        on_progress=bars.callback('rollouts', 'policy'))
  fit = (saving.load_meta(f.model_dir) or {}).get('fit') if f.model_dir else None
  for path, value in zip(paths, values):
    report = dict(value.statistics().to_json(), policy=path,
                  dataset=dataset.path, task=task, discount=config.discount)
    if fit:
      report['model'] = {'dir': f.model_dir, 'mean_validation_log_likelihood':
                         fit['mean_validation_log_likelihood'],
                         'steps': fit['steps']}
    print(json.dumps(report, indent=1))
  return 0


def run():
  define_flags()
  cli.run_main(main)


if __name__ == '__main__':
  run()
