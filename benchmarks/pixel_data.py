"""Pixel data: memory of a loaded pixel dataset, streaming speed.

A synthetic cartpole_swingup_pixels dataset (64x64x3 uint8 frames, 1000-step
episodes, 10 shards, written by offline.rlu_format as RL Unplugged bytes
features; frames are a cheap moving pattern, not renders: rendering 100k
frames would take 20 minutes here) is measured two ways, each in a fresh
process:

  memory     peak RSS of `offline.dataset.load_dataset` above the process's
             RSS before it (TensorFlow imported), over the raw uint8 bytes of
             the frames (frames x 64 x 64 x 3). Target: at most 1.5.
             Also reported: the same after an in-memory iterator
             (`offline.tf_dataset.make_iterator`) has drawn batches.
  streaming  batches of 256 per second from the shards
             (`offline.tf_dataset.stream_shards`, the path for data larger
             than memory) against the in-memory path
             (`offline.tf_dataset.make_iterator`), and against the update
             rate of a stand-in pixel learner: one Adam step of a conv critic
             (3 conv layers 32-64-64, stride 2, then 256-256 MLP, on uint8
             64x64x3 scaled in graph) at batch 256 on this CPU (agents/ has
             no image encoder yet). Interleaved rounds, median.

Results: benchmarks/results/pixel_memory.json and pixel_streaming.json.
Usage: python benchmarks/pixel_data.py [--quick] [--frames N] [--dataset DIR]
  --quick: 30k frames, short rounds; under 2 minutes (81 s here). Its
  memory ratio is higher (1.25) because the parser's transient buffers
  (about 90 MB) do not shrink with the dataset. Default: 100k frames, the
  target's size (about 6 minutes).
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import result_file  # benchmarks/result_file.py, beside this script

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, _ROOT)

TASK = 'cartpole_swingup_pixels'
BATCH = 256
EPISODE = 1000
RESULTS = os.path.join(_ROOT, 'benchmarks', 'results')


def write_dataset(path: str, frames: int) -> dict:
  """A synthetic pixel dataset of about `frames` frames; returns its facts."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  from offline import dataset_metadata  # pylint: disable=g-import-not-at-top
  from offline import rlu_format  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(0)
  num_episodes = max(1, round(frames / (EPISODE + 1)))
  base = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
  steps = np.arange(EPISODE + 1)
  episodes = []
  for e in range(num_episodes):
    shift = ((steps * 7 + e) % 256).astype(np.uint8)[:, None, None, None]
    episodes.append(rlu_format.Episode(
        observations={'pixels': base[None] + shift},
        actions=rng.uniform(-1, 1, (EPISODE, 1)).astype(np.float32),
        rewards=rng.uniform(0, 1, (EPISODE,)).astype(np.float32),
        discounts=np.ones((EPISODE,), np.float32)))
  start = time.time()
  rlu_format.write_shards(path, episodes, num_shards=10)
  dataset_metadata.write(path, {
      'task': TASK, 'episodes': num_episodes,
      'transitions': num_episodes * EPISODE, 'synthetic': True})
  return {'episodes': num_episodes,
          'frames': num_episodes * (EPISODE + 1),
          'write_seconds': round(time.time() - start, 1)}


def _status_kib(field: str) -> int:
  with open('/proc/self/status') as f:
    for line in f:
      if line.startswith(field + ':'):
        return int(line.split()[1])
  raise KeyError(field)


def _reset_peak() -> bool:
  """Resets VmHWM to the current RSS (Linux >= 4.0); False if refused."""
  try:
    with open('/proc/self/clear_refs', 'w') as f:
      f.write('5')
    return True
  except OSError:
    return False


def child_memory(path: str) -> None:
  """Fresh process: peak RSS of load_dataset above the baseline, in JSON."""
  # pylint: disable=g-import-not-at-top
  import numpy as np
  import tensorflow as tf  # The baseline includes TensorFlow, as a learner's.
  from offline import dataset as dataset_lib
  from offline import tf_dataset
  # pylint: enable=g-import-not-at-top
  del tf
  before = _status_kib('VmRSS')
  reset = _reset_peak()
  start = time.time()
  data = dataset_lib.load_dataset(path, TASK)
  seconds = time.time() - start
  peak = _status_kib('VmHWM')
  after = _status_kib('VmRSS')
  frames = data.transitions.observation['pixels'].frames
  raw = frames.nbytes
  iterator = tf_dataset.make_iterator(data, BATCH, seed=0)
  for _ in range(20):
    batch = next(iterator)
  assert batch.observation['pixels'].dtype == np.uint8
  with_iterator = _status_kib('VmRSS')
  print(json.dumps({
      'frames': int(frames.shape[0]), 'transitions': data.num_transitions,
      'raw_frame_bytes': int(raw), 'rss_before_kib': before,
      'peak_reset': reset, 'peak_rss_kib': peak, 'rss_after_kib': after,
      'rss_with_in_memory_iterator_kib': with_iterator,
      'load_seconds': round(seconds, 1)}))


def _rate(iterator, seconds: float) -> float:
  for _ in range(3):
    next(iterator)
  count, start = 0, time.time()
  while time.time() - start < seconds:
    next(iterator)
    count += 1
  return count / (time.time() - start)


def _learner_step():
  """A stand-in pixel critic update at batch 256, compiled once."""
  # pylint: disable=g-import-not-at-top
  import sonnet as snt
  import tensorflow as tf
  # pylint: enable=g-import-not-at-top
  torso = snt.Sequential([
      snt.Conv2D(32, 3, stride=2), tf.nn.relu,
      snt.Conv2D(64, 3, stride=2), tf.nn.relu,
      snt.Conv2D(64, 3, stride=2), tf.nn.relu, snt.Flatten(),
      snt.Linear(256), tf.nn.relu, snt.Linear(256), tf.nn.relu,
      snt.Linear(1)])
  optimizer = snt.optimizers.Adam(1e-4)

  @tf.function
  def step(batch):
    with tf.GradientTape() as tape:
      x = tf.cast(batch.observation['pixels'], tf.float32) / 255.
      q = tf.squeeze(torso(x), -1)
      loss = tf.reduce_mean(tf.square(q - batch.reward))
    grads = tape.gradient(loss, torso.trainable_variables)
    optimizer.apply(grads, torso.trainable_variables)
    return loss

  return step


def child_streaming(path: str, rounds: int, seconds: float) -> None:
  """Fresh process: batches/s of both paths and a learner's steps/s."""
  # pylint: disable=g-import-not-at-top
  from offline import dataset as dataset_lib
  from offline import tf_dataset
  # pylint: enable=g-import-not-at-top
  data = dataset_lib.load_dataset(path, TASK)
  iterators = {
      'in_memory': tf_dataset.make_iterator(data, BATCH, seed=0),
      'stream': tf_dataset.make_stream_iterator(path, TASK, BATCH, seed=0),
  }
  step = _learner_step()
  fixed = next(iterators['in_memory'])
  step(fixed)

  def learner():
    while True:
      step(fixed).numpy()
      yield None

  iterators['learner_steps'] = learner()
  rates = {k: [] for k in iterators}
  for _ in range(rounds):
    for name, iterator in iterators.items():
      rates[name].append(_rate(iterator, seconds))
  print(json.dumps({'rates': rates, 'transitions': data.num_transitions}))


def _child(flag: str, path: str, *extra: str) -> dict:
  out = subprocess.run(
      [sys.executable, os.path.abspath(__file__), flag, path, *extra],
      check=True, capture_output=True, text=True)
  return json.loads(out.stdout.strip().splitlines()[-1])


def main():
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--quick', action='store_true')
  parser.add_argument('--frames', type=int, default=None)
  parser.add_argument('--dataset', default=None,
                      help='An existing cartpole_swingup_pixels dataset.')
  parser.add_argument('--rounds', type=int, default=None)
  parser.add_argument('--child-memory', default=None, help=argparse.SUPPRESS)
  parser.add_argument('--child-streaming', default=None,
                      help=argparse.SUPPRESS)
  parser.add_argument('--seconds', type=float, default=None,
                      help=argparse.SUPPRESS)
  args = parser.parse_args()
  rounds = args.rounds or (2 if args.quick else 5)
  seconds = args.seconds or (3. if args.quick else 8.)
  if args.child_memory:
    return child_memory(args.child_memory)
  if args.child_streaming:
    return child_streaming(args.child_streaming, rounds, seconds)
  command = 'python benchmarks/pixel_data.py' + (
      ' --quick' if args.quick else '') + (
          f' --frames {args.frames}' if args.frames else '')
  tmp = tempfile.mkdtemp(prefix='ohs_pixel_data_')
  try:
    if args.dataset:
      path, made = args.dataset, {'given': args.dataset}
    else:
      path = os.path.join(tmp, 'pixels')
      made = write_dataset(
          path, args.frames or (30_000 if args.quick else 100_000))
    memory = _child('--child-memory', path)
    stream = _child('--child-streaming', path, '--rounds', str(rounds),
                    '--seconds', str(seconds))
  finally:
    shutil.rmtree(tmp, ignore_errors=True)

  raw = memory['raw_frame_bytes']
  held = (memory['peak_rss_kib'] - memory['rss_before_kib']) * 1024
  result_file.write(os.path.join(RESULTS, 'pixel_memory.json'), {
      'name': 'pixel_memory',
      'metric': 'peak RSS of load_dataset above the process baseline, over '
                'the raw uint8 frame bytes (target <= 1.5)',
      'ours': round(held / 2 ** 20, 1),
      'baseline': round(raw / 2 ** 20, 1),
      'ratio': round(held / raw, 3),
      'unit': 'MiB',
      'command': command,
      'frames': memory['frames'],
      'transitions': memory['transitions'],
      'peak_reset_before_load': memory['peak_reset'],
      'rss_before_load_mib': round(memory['rss_before_kib'] / 1024, 1),
      'peak_rss_mib': round(memory['peak_rss_kib'] / 1024, 1),
      'rss_after_load_over_raw': round(
          (memory['rss_after_kib'] - memory['rss_before_kib']) * 1024 / raw,
          3),
      'rss_with_in_memory_iterator_over_raw': round(
          (memory['rss_with_in_memory_iterator_kib'] -
           memory['rss_before_kib']) * 1024 / raw, 3),
      'load_seconds': memory['load_seconds'],
      'dataset': made,
      'load_avg_1min': round(os.getloadavg()[0], 2),
  })
  median = {k: statistics.median(v) for k, v in stream['rates'].items()}
  result_file.write(os.path.join(RESULTS, 'pixel_streaming.json'), {
      'name': 'pixel_streaming',
      'metric': 'batches of 256 per second streamed from the shards '
                '(stream_shards) vs the in-memory path (make_iterator)',
      'ours': round(median['stream'], 2),
      'baseline': round(median['in_memory'], 2),
      'ratio': round(median['stream'] / median['in_memory'], 3),
      'unit': 'batches/s',
      'command': command,
      'frames_per_second_streamed': round(median['stream'] * BATCH * 2),
      'stand_in_learner_steps_per_second': round(median['learner_steps'], 2),
      'stream_over_learner': round(
          median['stream'] / median['learner_steps'], 2),
      'in_memory_over_learner': round(
          median['in_memory'] / median['learner_steps'], 2),
      'rates': {k: [round(x, 2) for x in v]
                for k, v in stream['rates'].items()},
      'rounds': rounds,
      'seconds_per_measure': seconds,
      'transitions': stream['transitions'],
      'load_avg_1min': round(os.getloadavg()[0], 2),
      'note': 'frames are synthetic (a moving pattern); stream decodes '
              'gzip + tf.Example + decode_raw on the CPUs it shares with '
              'the learner',
  })


if __name__ == '__main__':
  main()
