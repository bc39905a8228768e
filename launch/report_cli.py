"""`ohs-report --workdir=DIR`: renders WORKDIR/report from results.sqlite.

Works at any time, mid-run included: the report covers what is finished.
"""

import os

from absl import flags

from common import cli

_WORKDIR = flags.DEFINE_string('workdir', None,
                               'The sweep\'s workdir (holds results.sqlite).')
flags.mark_flag_as_required('workdir')
_STRATEGY = flags.DEFINE_string(
    'strategy', None,
    'Selection strategy of the recommendation: argmax_mean (the paper\'s), '
    'lower_confidence_bound, replicate_quantile, rank_consensus, '
    'near_data_lcb, model_mean, model_lcb or pessimistic_min (default: '
    'evaluation.selection.DEFAULT_STRATEGY, pessimistic_min, near_data_lcb '
    'without model estimates; the README says why).')


def main(argv):
  del argv
  # pylint: disable=g-import-not-at-top
  from evaluation import selection
  from launch import results_store
  from launch import workdir_report
  # pylint: enable=g-import-not-at-top
  if _STRATEGY.value is not None:
    selection.check_strategy(_STRATEGY.value)
  path = results_store.results_path(_WORKDIR.value)
  if not os.path.exists(path):
    raise FileNotFoundError(
        f'{path} does not exist; give the --workdir of a sweep (ohs-sweep '
        'writes results.sqlite there).')
  paths = workdir_report.write_workdir_report(_WORKDIR.value,
                                              strategy=_STRATEGY.value)
  print(paths.get('html', os.path.join(_WORKDIR.value, 'report',
                                       'index.html')))
  return 0


def run():
  cli.run_main(main)


if __name__ == '__main__':
  run()
