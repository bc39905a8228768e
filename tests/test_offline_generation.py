"""Generation: subsampled runs, episode view, layout, resume, cache, CLI."""

import json
import os
import shutil
import subprocess
import sys
import tempfile
from unittest import mock

from absl.testing import absltest
import numpy as np
import tensorflow as tf

from offline import assembly
from offline import dataset as dataset_lib
from offline import dataset_cache
from offline import generation
from offline import generation_config
from offline import make_dataset
from offline import rlu_format
from offline import run_cache
from offline import specs

TASK = 'cartpole_swingup'


def _tiny(**kwargs):
  config = dict(task=TASK, episodes=4, runs=2, behaviour='random',
                episodes_per_run=4, time_limit=0.1, seed=7, num_shards=3)
  config.update(kwargs)
  return generation_config.GenerationConfig(**config)


def _records(directory):
  """Every shard's Examples in order, as canonical (deterministic) bytes.

  Serialised Examples differ from process to process in the order of their
  features (a protobuf map), so compare them re-serialised deterministically.
  """
  out = []
  for shard in rlu_format.find_shards(directory):
    for record in tf.data.TFRecordDataset(shard, compression_type='GZIP'):
      out.append(tf.train.Example.FromString(record.numpy()).SerializeToString(
          deterministic=True))
  return out


def _without_created(metadata):
  return {k: v for k, v in metadata.items() if k != 'created'}


class GenerationTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    self.tmp = tempfile.mkdtemp(prefix='ohs_offline_gen_')
    self.addCleanup(shutil.rmtree, self.tmp, ignore_errors=True)
    self.out = os.path.join(self.tmp, 'data')

  def test_runs_are_subsampled_evenly_and_episode_view_matches(self):
    metadata = assembly.make_dataset(_tiny(), self.out, progress=False)
    # 4 episodes per run, 2 kept from each: the first and the last.
    self.assertEqual([r['kept_episodes'] for r in metadata['runs']],
                     [[0, 3], [0, 3]])
    self.assertEqual([r['seed'] for r in metadata['runs']], [7, 8])
    self.assertEqual(metadata['versions']['dm-acme'], '0.4.0')
    data = dataset_lib.load_dataset(self.out, TASK)
    ev = data.episodes
    self.assertEqual(ev.num_episodes, 4)
    self.assertEqual(ev.initial_observations.shape, (4, 5))
    np.testing.assert_array_equal(ev.lengths, [10] * 4)  # 0.1 s at 100 Hz
    # Returns are the sums of each episode's rewards.
    sums = np.bincount(ev.transition_episode, weights=data.transitions.reward)
    np.testing.assert_allclose(ev.returns, sums, rtol=1e-6)
    np.testing.assert_allclose(ev.returns, metadata['episode_returns'],
                               rtol=1e-5)
    # The kept episodes are the cached run's episodes 0 and 3.
    run_dir = os.path.join(run_cache.runs_dir(self.out),
                           _tiny().run_name(1))
    _, run_episodes = run_cache.load_run(run_dir)
    self.assertLen(run_episodes, 4)
    for kept, episode in zip(ev.initial_observations[2:],
                             [run_episodes[0], run_episodes[3]]):
      np.testing.assert_array_equal(
          kept, specs.flatten_observation(
              {k: v[0] for k, v in episode.observations.items()}))
    # Each initial state is the seeded environment's reset state.
    env = specs.make_environment(TASK, seed=7, time_limit=0.1)
    np.testing.assert_allclose(
        ev.initial_observations[0],
        specs.flatten_observation(env.reset().observation), rtol=1e-6)

  def test_runs_in_parallel_processes_make_the_same_dataset(self):
    serial = assembly.make_dataset(_tiny(), self.out, progress=False)
    parallel = assembly.make_dataset(
        _tiny(), os.path.join(self.tmp, 'parallel'), progress=True, jobs=2)
    np.testing.assert_allclose(parallel['episode_returns'],
                               serial['episode_returns'], rtol=1e-6)
    self.assertEqual([r['seed'] for r in parallel['runs']], [7, 8])

  def test_replay_ratio_names_the_run_and_reaches_the_agent(self):
    self.assertEqual(_tiny(behaviour='d4pg').run_name(0),
                     'run00-d4pg-seed7-4ep-tl0.1')
    config = _tiny(behaviour='d4pg', samples_per_insert=64.0)
    self.assertEqual(config.run_name(0), 'run00-d4pg-seed7-4ep-tl0.1-spi64')
    # cheetah_run's defaults: longer runs, twice the updates per step.
    self.assertEqual(
        generation_config.GenerationConfig(task='cheetah_run').run_name(2),
        'run02-d4pg-seed2-150ep-spi64')
    with self.assertRaisesRegex(ValueError, 'samples_per_insert'):
      _tiny(samples_per_insert=0.0).validate()
    seen, real = [], generation.run_episodes

    def random_instead(task, behaviour, num_episodes, samples_per_insert,
                       **kwargs):
      seen.append((behaviour, samples_per_insert))
      return real(task, 'random', num_episodes, **kwargs)

    with mock.patch.object(generation, 'run_episodes', random_instead):
      assembly.make_dataset(config, self.out, progress=False)
    self.assertEqual(seen, [('d4pg', 64.0)] * 2)

  def test_finished_runs_are_reused_after_a_crash(self):
    real = generation.run_episodes
    calls = []

    def crash_on_second_run(*args, **kwargs):
      calls.append(kwargs['seed'])
      if len(calls) == 2:
        raise KeyboardInterrupt
      return real(*args, **kwargs)

    with mock.patch.object(generation, 'run_episodes', crash_on_second_run):
      with self.assertRaises(KeyboardInterrupt):
        assembly.make_dataset(_tiny(), self.out, progress=False)
    self.assertFalse(os.path.exists(self.out))  # no half dataset
    finished = os.listdir(run_cache.runs_dir(self.out))
    self.assertIn(_tiny().run_name(0), finished)
    self.assertNotIn(_tiny().run_name(1), finished)

    calls.clear()
    with mock.patch.object(generation, 'run_episodes',
                           lambda *a, **k: calls.append(k['seed']) or real(
                               *a, **k)):
      assembly.make_dataset(_tiny(), self.out, progress=False)
    self.assertEqual(calls, [8])  # only the unfinished run played again
    self.assertEqual(dataset_lib.load_dataset(self.out, TASK)
                     .episodes.num_episodes, 4)
    # The resumed dataset is the one an uninterrupted generation makes.
    fresh = os.path.join(self.tmp, 'fresh')
    assembly.make_dataset(_tiny(), fresh, progress=False)
    self.assertEqual(_records(self.out), _records(fresh))

  def test_layout_and_metadata_are_deterministic(self):
    first = assembly.make_dataset(_tiny(), self.out, progress=False)
    again_dir = os.path.join(self.tmp, 'again')
    again = assembly.make_dataset(_tiny(), again_dir, progress=False)
    # The dataset: three shards and metadata.json; one cached run per run.
    self.assertEqual(sorted(os.listdir(self.out)),
                     ['metadata.json', 'train-00000-of-00003',
                      'train-00001-of-00003', 'train-00002-of-00003'])
    runs = run_cache.runs_dir(self.out)
    self.assertEqual(sorted(os.listdir(runs)),
                     ['run00-random-seed7-4ep-tl0.1',
                      'run01-random-seed8-4ep-tl0.1'])
    for name in os.listdir(runs):
      self.assertEqual(sorted(os.listdir(os.path.join(runs, name))),
                       ['episodes.csv', 'episodes.npz', 'run.json'])
    self.assertEqual(
        list(first),
        ['task', 'format', 'config', 'episodes', 'transitions',
         'episode_returns', 'episode_return_min', 'episode_return_median',
         'episode_return_max', 'runs', 'created', 'versions'])
    self.assertEqual(list(first['runs'][0]),
                     ['run', 'seed', 'task', 'behaviour', 'time_limit',
                      'episode_returns', 'kept_episodes'])
    with open(os.path.join(self.out, 'metadata.json')) as f:
      self.assertEqual(json.load(f), first)
    # The same config makes the same data and metadata (apart from the time).
    self.assertEqual(sorted(os.listdir(again_dir)),
                     sorted(os.listdir(self.out)))
    self.assertEqual(_records(again_dir), _records(self.out))
    self.assertLen(_records(self.out), 4 * 11)  # 10 transitions, 11 windows
    self.assertEqual(_without_created(again), _without_created(first))

  def test_old_names_stay_importable_from_make_dataset(self):
    # launch/, benchmarks/ and tests of other packages import these from here.
    self.assertIs(make_dataset.make_dataset, assembly.make_dataset)
    self.assertIs(make_dataset.GenerationConfig,
                  generation_config.GenerationConfig)
    self.assertIs(make_dataset.default_dataset_path,
                  dataset_cache.default_dataset_path)
    self.assertIs(make_dataset.ensure_default_dataset,
                  dataset_cache.ensure_default_dataset)

  def test_ensure_default_dataset_generates_once(self):
    with mock.patch.dict(os.environ, {'OHS_CACHE': self.tmp}):
      path = dataset_cache.default_dataset_path(TASK)
      self.assertEqual(path, os.path.join(self.tmp, 'datasets', TASK))
      got = dataset_cache.ensure_default_dataset(
          TASK, progress=False, behaviour='random', episodes=2, runs=1,
          time_limit=0.05)
      self.assertEqual(got, path)
      with mock.patch.object(assembly, 'make_dataset') as make:
        self.assertEqual(dataset_cache.ensure_default_dataset(TASK), path)
        make.assert_not_called()
    self.assertEqual(dataset_lib.load_dataset(path, TASK).num_transitions, 10)

  def test_bad_configs_are_refused(self):
    with self.assertRaisesRegex(ValueError, 'ground truth uses seeds'):
      _tiny(seed=999_999).validate()
    with self.assertRaisesRegex(ValueError, 'too few'):
      _tiny(episodes_per_run=1).validate()
    with self.assertRaisesRegex(ValueError, 'known tasks are'):
      _tiny(task='pong').validate()
    # D4PG runs are long enough to learn by default.
    self.assertEqual(_tiny(behaviour='d4pg',
                           episodes_per_run=None).run_episodes(), 100)

  def test_d4pg_run_learns_inside_acme(self):
    # 3 x 600 steps: past min_replay_size (1000), so the learner steps too
    # (under TF 2.8 that step fails unless the Adam slots exist beforehand).
    seen = []
    episodes = generation.run_episodes(
        TASK, 'd4pg', 3, seed=3, time_limit=6.,
        on_episode=lambda i, r, n, s: seen.append(n))
    self.assertEqual(seen, [600, 600, 600])
    actions = np.concatenate([e.actions for e in episodes])
    self.assertLessEqual(np.abs(actions).max(), 1.)
    self.assertGreater(actions.std(), 0.1)  # exploration noise sigma 0.3

  def test_cli_writes_dataset_and_refuses_bad_flags(self):
    env = dict(os.environ, OHS_CACHE=self.tmp)
    cmd = [sys.executable, '-m', 'offline.make_dataset', f'--output={self.out}',
           '--behaviour=random', '--episodes=2', '--runs=1',
           '--time_limit=0.05', '--noprogress']
    result = subprocess.run(cmd, capture_output=True, text=True, env=env,
                            check=False, timeout=120)
    self.assertEqual(result.returncode, 0, result.stderr)
    printed = json.loads(result.stdout.strip().splitlines()[-1])
    self.assertEqual(printed['transitions'], 10)
    result = subprocess.run(cmd + ['--seed=-1'], capture_output=True,
                            text=True, env=env, check=False, timeout=120)
    self.assertEqual(result.returncode, 2)
    self.assertNotIn('Traceback', result.stderr)
    self.assertIn('--seed=-1', result.stderr)


if __name__ == '__main__':
  absltest.main()
