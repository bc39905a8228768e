"""How long a sweep's learners wait for the Reverb-served dataset.

A sweep's dataset loader node fills the Reverb server before any learner can
sample. Its learners sample locally (`reverb_dataset.make_iterator(...,
mode='local')`): they fetch the single WHOLE_TABLE item once. Before, the
loader also inserted every transition as an item of TABLE (what 'stream'
mode samples) and the learners waited for all of them; at the paper's 2M
transitions that is minutes of a core with every learner idle. This times,
on a synthetic cheetah-sized dataset (observation 17, action 6) served by a
Reverb server in this process:

  ours      seconds to serve a local-mode sweep: the whole item only
            (`reverb_dataset.fill(..., transitions=False)`, what the loader
            now does when every reader samples locally)
  baseline  seconds of the former fill: the whole item, then one item per
            transition
  ratio     baseline / ours: how many times sooner the learners can start

and, beside them, what a local-mode learner then does: fetch the whole item
(`fetch_whole`) and draw 200 batches of 256 (`make_iterator`), with the peak
RSS growth of the fetch.

Usage: python benchmarks/reverb_fill.py [--quick] [--transitions N]
  --quick: 200k transitions (under 2 minutes); default 2M.
Writes benchmarks/results/reverb_fill.json.
"""

import argparse
import os
import sys
import time

import result_file  # benchmarks/result_file.py, beside this script

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

# pylint: disable=g-import-not-at-top,wrong-import-position
import dataset_scale  # benchmarks/dataset_scale.py: the synthetic dataset
import reverb

from offline import reverb_dataset
# pylint: enable=g-import-not-at-top,wrong-import-position

RESULT = os.path.join(_ROOT, 'benchmarks', 'results', 'reverb_fill.json')


def fill_seconds(dataset, transitions: bool, learner: bool = False):
  """Seconds to fill a fresh server's tables with `dataset`.

  With `learner`, also (fetch seconds, fetch peak MiB, seconds of 200
  batches) of a local-mode reader.
  """
  server = reverb.Server(
      reverb_dataset.make_tables(dataset.num_transitions, dataset_scale.OBS,
                                 dataset_scale.ACT), port=None)
  try:
    address = f'localhost:{server.port}'
    client = reverb.Client(address)
    start = time.perf_counter()
    reverb_dataset.fill(client, dataset, whole=True, transitions=transitions)
    seconds = time.perf_counter() - start
    if not learner:
      return seconds
    _, fetch_s, fetch_mib = dataset_scale.measure(
        lambda: reverb_dataset.fetch_whole(client))
    iterator = reverb_dataset.make_iterator(
        address, batch_size=256, mode='local',
        num_transitions=dataset.num_transitions)
    next(iterator)
    start = time.perf_counter()
    for _ in range(200):
      next(iterator)
    return seconds, fetch_s, fetch_mib, time.perf_counter() - start
  finally:
    server.stop()


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--quick', action='store_true',
                      help='200k transitions (under 2 minutes).')
  parser.add_argument('--transitions', type=int, default=2_000_000)
  args = parser.parse_args(argv)
  size = 200_000 if args.quick else args.transitions
  dataset = dataset_scale.make_dataset(size)
  ours, fetch_s, fetch_mib, batches_s = fill_seconds(
      dataset, transitions=False, learner=True)
  baseline = fill_seconds(dataset, transitions=True)
  result_file.write(RESULT, {
      'name': 'reverb_fill',
      'metric': (f'seconds until local-mode learners can sample a '
                 f'{dataset.num_transitions:,}-transition dataset from '
                 'Reverb: whole item only vs whole item and every '
                 'transition'),
      'ours': round(ours, 2), 'baseline': round(baseline, 2),
      'ratio': round(baseline / max(ours, 1e-9), 1), 'unit': 's',
      'command': 'python benchmarks/reverb_fill.py' +
                 (' --quick' if args.quick else ''),
      'transitions': int(dataset.num_transitions),
      'learner_fetch_seconds': round(fetch_s, 2),
      'learner_fetch_peak_mib': round(fetch_mib, 1),
      'learner_200_batches_seconds': round(batches_s, 2),
  })
  return 0


if __name__ == '__main__':
  sys.exit(main())
