"""Data throughput: Transition batches of 256 per second, Reverb vs in-process.

On the cartpole_swingup dataset (the cached default one if it exists, else a
random-behaviour dataset of the same shape), batches of 256 Transitions are
drawn three ways, in interleaved rounds (median over rounds), from a Reverb
server in ANOTHER process (a dataset node of a Launchpad program, over
loopback):

  reverb local    offline.reverb_dataset.make_iterator(mode='local'), the
                  default: the whole dataset fetched once from Reverb, then
                  sampled in process (the fetch time is reported apart)
  reverb stream   make_iterator(mode='stream'): every transition a Reverb
                  sample (TrajectoryDataset, batched)
  in-process      offline.tf_dataset.make_iterator from memory (baseline)

ours = reverb local (what learner nodes use), baseline = in-process,
ratio = ours / baseline. `learner_headroom` divides each rate by the fastest
small learner speed in ARCHITECTURE.md (800 steps/s): below 1 the data path
would limit that learner.

Usage: python benchmarks/data_throughput.py [--quick] [--dataset DIR]
Writes benchmarks/results/data_throughput.json.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import result_file  # benchmarks/result_file.py, beside this script

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

# pylint: disable=g-import-not-at-top,wrong-import-position
from offline.generation import assembly
from offline import dataset as dataset_lib
from offline.generation import dataset_cache
from offline.generation import config as generation_config
# pylint: enable=g-import-not-at-top,wrong-import-position

TASK = 'cartpole_swingup'
BATCH = 256
FASTEST_SMALL_LEARNER = 800.  # steps/s, ARCHITECTURE.md
RESULT = os.path.join(_ROOT, 'benchmarks', 'results', 'data_throughput.json')


def serve(path):
  """Child process: a Reverb server holding the dataset, until stdin closes."""
  import reverb  # pylint: disable=g-import-not-at-top
  from offline import reverb_dataset  # pylint: disable=g-import-not-at-top
  data = dataset_lib.load_dataset(path, TASK)
  server = reverb.Server(reverb_dataset.make_tables_fn(data)(), port=None)
  client = reverb.Client(f'localhost:{server.port}')
  start = time.time()
  reverb_dataset.fill(client, data)
  print(f'PORT {server.port} {data.num_transitions} {time.time() - start:.2f}',
        flush=True)
  sys.stdin.read()
  server.stop()


def rate(iterator, seconds):
  """Batches per second drawn from `iterator` over about `seconds`."""
  for _ in range(5):
    next(iterator)
  count, start = 0, time.time()
  while time.time() - start < seconds:
    next(iterator)
    count += 1
  return count / (time.time() - start)


def dataset_path(args, tmp):
  if args.dataset:
    return args.dataset, 'given'
  default = dataset_cache.default_dataset_path(TASK)
  if os.path.isdir(default) and dataset_cache.is_complete(default):
    return default, 'default d4pg dataset'
  episodes = 20 if args.quick else 100
  path = os.path.join(tmp, 'random')
  assembly.make_dataset(generation_config.GenerationConfig(
      task=TASK, episodes=episodes, runs=1, behaviour='random'), path,
                        progress=False)
  return path, f'random behaviour, {episodes} episodes'


def main():
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--quick', action='store_true')
  parser.add_argument('--dataset', default=None)
  parser.add_argument('--rounds', type=int, default=None)
  parser.add_argument('--serve', default=None, help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.serve:
    return serve(args.serve)
  # pylint: disable=g-import-not-at-top
  from offline import reverb_dataset
  from offline import tf_dataset
  # pylint: enable=g-import-not-at-top
  rounds = args.rounds or (3 if args.quick else 5)
  seconds = 2. if args.quick else 5.
  tmp = tempfile.mkdtemp(prefix='ohs_data_throughput_')
  path, source = dataset_path(args, tmp)
  data = dataset_lib.load_dataset(path, TASK)
  child = subprocess.Popen(
      [sys.executable, os.path.abspath(__file__), '--serve', path],
      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
  try:
    line = child.stdout.readline().split()
    port, fill_seconds = int(line[1]), float(line[3])
    address = f'localhost:{port}'
    start = time.time()
    local = reverb_dataset.make_iterator(address, batch_size=BATCH,
                                         mode='local')
    fetch_seconds = time.time() - start
    iterators = {
        'reverb_local': local,
        'reverb_stream': reverb_dataset.make_iterator(
            address, batch_size=BATCH, mode='stream'),
        'in_process': tf_dataset.make_iterator(data, BATCH, seed=0),
    }
    rates = {k: [] for k in iterators}
    for _ in range(rounds):
      for name, iterator in iterators.items():
        rates[name].append(rate(iterator, seconds))
  finally:
    child.stdin.close()
    child.wait(timeout=60)
  median = {k: statistics.median(v) for k, v in rates.items()}
  ours, baseline = median['reverb_local'], median['in_process']
  result = {
      'name': 'data_throughput',
      'metric': 'Transition batches of 256 per second (Reverb server in '
                'another process; ours = fetch once and sample locally)',
      'ours': round(ours, 1),
      'baseline': round(baseline, 1),
      'ratio': round(ours / baseline, 3),
      'unit': 'batches/s',
      'command': 'python benchmarks/data_throughput.py' +
                 (' --quick' if args.quick else ''),
      'samples_per_second': {k: round(v * BATCH) for k, v in median.items()},
      'batches_per_second': {k: round(v, 1) for k, v in median.items()},
      'learner_headroom': {k: round(v / FASTEST_SMALL_LEARNER, 2)
                           for k, v in median.items()},
      'stream_vs_in_process': round(median['reverb_stream'] / baseline, 4),
      'rounds': rounds,
      'seconds_per_measure': seconds,
      'dataset': source,
      'transitions': data.num_transitions,
      'reverb_fill_seconds': fill_seconds,
      'reverb_fetch_whole_seconds': round(fetch_seconds, 2),
      'load_avg_1min': round(os.getloadavg()[0], 2),
  }
  result_file.write(RESULT, result)


if __name__ == '__main__':
  main()
