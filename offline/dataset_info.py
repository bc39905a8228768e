"""`ohs-dataset-info`: validate a dataset, print its summary as one JSON object.

  ohs-dataset-info --dataset=/path/to/shards --task=cartpole_swingup
  ohs-dataset-info --list_tasks     # every task name the tools take
"""

import json
from typing import Sequence

from absl import flags

from common import cli


def define_flags() -> None:
  """Defines the CLI's flags; `run()` calls it, so imports never clash."""
  if 'dataset' in flags.FLAGS:
    return
  flags.DEFINE_string('dataset', None,
                      'Directory of RL Unplugged train-XXXXX-of-YYYYY shards.')
  if 'task' not in flags.FLAGS:
    flags.DEFINE_string('task', 'cartpole_swingup', 'RL Unplugged task name.')
  flags.DEFINE_bool('returns', False, 'Also list every episode return.')
  flags.DEFINE_bool('list_tasks', False,
                    'Print every task name the tools take, one per line: the '
                    'catalogue\'s (RL Unplugged and pixel tasks) and every '
                    'dm_control suite task as domain_task; then exit.')


def main(argv: Sequence[str]) -> int:
  if len(argv) > 1:
    raise ValueError(f'Unexpected arguments {argv[1:]}; use --flags only.')
  f = flags.FLAGS
  if f.list_tasks:
    from offline import specs  # pylint: disable=g-import-not-at-top
    print('\n'.join(specs.all_task_names()))
    return 0
  if not f.dataset:
    raise ValueError('--dataset is required: the directory of the shards.')
  # pylint: disable=g-import-not-at-top
  from offline import dataset as dataset_lib
  dataset = dataset_lib.load_dataset(f.dataset, f.task)
  summary = dataset.summary()
  metadata = summary.pop('metadata')
  summary['generated_by'] = {k: metadata[k] for k in ('config', 'versions')
                             if k in metadata} or None
  if f.returns:
    summary['episode_returns'] = dataset.episodes.returns.tolist()
  print(json.dumps(summary, indent=1))
  return 0


def run():
  define_flags()
  cli.run_main(main)


if __name__ == '__main__':
  run()
