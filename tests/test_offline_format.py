"""RL Unplugged format: write then read, reference layout, bad input."""

import contextlib
import gzip
import io
import os
import shutil
import subprocess
import sys
import tempfile

from absl.testing import absltest
from absl.testing import parameterized
import numpy as np
import tensorflow as tf

from offline import dataset as dataset_lib
from offline import errors
from offline import rlu_format
from offline import observations
from offline import specs


def _random_episode(rng, task, length):
  spec = specs.task_spec(task)
  return rlu_format.Episode(
      observations={k: rng.normal(size=(length + 1,) + s).astype(np.float32)
                    for k, s in spec.observation_shapes.items()},
      actions=rng.uniform(-1, 1, (length, spec.action_size)).astype(
          np.float32),
      rewards=rng.uniform(0, 1, (length,)).astype(np.float32),
      discounts=np.ones((length,), np.float32))


def _write_reference_shard(path, task, episodes, drop_last_window=False):
  """Writes Examples by hand, exactly to the reference's layout (not ours)."""
  spec = specs.task_spec(task)
  with tf.io.TFRecordWriter(path, 'GZIP') as writer:
    for ep in episodes:
      steps = ep.num_transitions + 1
      for t in range(steps - (1 if drop_last_window else 0)):
        end = min(t + 2, steps)
        feature = {}
        for key in spec.observation_shapes:
          feature['observation/' + key] = ep.observations[key][t:end]
        actions = np.concatenate(
            [ep.actions, np.zeros((1, spec.action_size), np.float32)])
        rewards = np.append(ep.rewards, 0.)
        discounts = np.append(ep.discounts, 1.)
        step_type = np.array([0] + [1] * (steps - 2) + [2], np.float32)
        feature['action'] = actions[t:end]
        feature['reward'] = rewards[t:end]
        feature['discount'] = discounts[t:end]
        feature['episodic_reward'] = np.full(end - t, ep.episode_return)
        feature['step_type'] = step_type[t:end]
        example = tf.train.Example(features=tf.train.Features(feature={
            k: tf.train.Feature(float_list=tf.train.FloatList(
                value=np.asarray(v, np.float32).ravel()))
            for k, v in feature.items()}))
        writer.write(example.SerializeToString(deterministic=True))


class _TempDirTest(parameterized.TestCase):
  """Temporary directories that work under pytest too (no absl flags)."""

  def tmpdir(self):
    path = tempfile.mkdtemp(prefix='ohs_offline_')
    self.addCleanup(shutil.rmtree, path, ignore_errors=True)
    return path


class RoundTripTest(_TempDirTest):

  def test_writing_shows_a_bar_over_the_episodes_when_asked(self):
    rng = np.random.default_rng(0)
    episodes = [_random_episode(rng, 'cartpole_swingup', n) for n in (4, 6, 5)]
    for progress in (False, True):
      err = io.StringIO()
      with contextlib.redirect_stderr(err):
        rlu_format.write_shards(os.path.join(self.tmpdir(), 'data'), episodes,
                                num_shards=2, progress=progress)
      if progress:
        self.assertIn('writing: 100%', err.getvalue())
        self.assertIn('3/3', err.getvalue())
      else:
        self.assertEqual(err.getvalue(), '')

  def test_write_then_read_gives_back_what_was_written(self):
    rng = np.random.default_rng(0)
    episodes = [_random_episode(rng, 'cartpole_swingup', n) for n in (7, 3, 5)]
    episodes[1].discounts[-1] = 0.  # a true terminal
    out = os.path.join(self.tmpdir(), 'data')
    shards = rlu_format.write_shards(out, episodes, num_shards=2)
    self.assertEqual([os.path.basename(s) for s in shards],
                     ['train-00000-of-00002', 'train-00001-of-00002'])
    self.assertFalse([n for n in os.listdir(os.path.dirname(out))
                      if n.startswith('.')])  # no temporary left behind
    data = dataset_lib.load_dataset(out, 'cartpole_swingup')
    t = data.transitions
    self.assertEqual(t.observation.shape, (15, 5))
    obs = lambda e: observations.flatten_observation(e.observations, batch_dims=1)
    np.testing.assert_array_equal(
        t.observation, np.concatenate([obs(e)[:-1] for e in episodes]))
    np.testing.assert_array_equal(
        t.next_observation, np.concatenate([obs(e)[1:] for e in episodes]))
    np.testing.assert_array_equal(
        t.action, np.concatenate([e.actions for e in episodes]))
    np.testing.assert_array_equal(
        t.reward, np.concatenate([e.rewards for e in episodes]))
    np.testing.assert_array_equal(
        t.discount, np.concatenate([e.discounts for e in episodes]))
    self.assertEqual(t.discount.sum(), 14.)
    ev = data.episodes
    np.testing.assert_array_equal(ev.lengths, [7, 3, 5])
    np.testing.assert_array_equal(ev.transition_episode,
                                  [0] * 7 + [1] * 3 + [2] * 5)
    np.testing.assert_array_equal(ev.initial_observations,
                                  np.stack([obs(e)[0] for e in episodes]))
    np.testing.assert_allclose(ev.returns,
                               [e.episode_return for e in episodes],
                               rtol=1e-6)

  def test_discounted_returns_sum_each_episode_from_its_start(self):
    rng = np.random.default_rng(2)
    episodes = [_random_episode(rng, 'cartpole_swingup', n) for n in (4, 3)]
    episodes[1].discounts[1] = 0.  # terminal at t=1: its t=2 reward is gone
    out = os.path.join(self.tmpdir(), 'data')
    rlu_format.write_shards(out, episodes, num_shards=1)
    data = dataset_lib.load_dataset(out, 'cartpole_swingup')
    r0, r1 = episodes[0].rewards, episodes[1].rewards
    want = [sum(0.9**t * r0[t] for t in range(4)), r1[0] + 0.9 * r1[1]]
    np.testing.assert_allclose(data.discounted_returns(0.9), want, rtol=1e-6)

  def test_existing_output_is_not_overwritten(self):
    rng = np.random.default_rng(1)
    out = self.tmpdir()
    with self.assertRaisesRegex(errors.DatasetError, 'already exists'):
      rlu_format.write_shards(out, [_random_episode(rng, 'cartpole_swingup',
                                                    2)])


class ReferenceLayoutTest(_TempDirTest):

  @parameterized.parameters('cartpole_swingup', 'walker_walk',
                            'finger_turn_hard', 'manipulator_insert_ball')
  def test_reads_hand_built_shards(self, task):
    rng = np.random.default_rng(2)
    episodes = [_random_episode(rng, task, 4), _random_episode(rng, task, 6)]
    root = self.tmpdir()
    # The RL Unplugged layout: {root}/dm_control_suite/{task}/train-*.
    shard_dir = os.path.join(root, 'dm_control_suite', task)
    os.makedirs(shard_dir)
    _write_reference_shard(os.path.join(shard_dir, 'train-00000-of-00002'),
                           task, episodes[:1])
    _write_reference_shard(os.path.join(shard_dir, 'train-00001-of-00002'),
                           task, episodes[1:])
    with open(os.path.join(shard_dir, 'train-00000-of-00002'), 'rb') as f:
      self.assertEqual(f.read(2), b'\x1f\x8b')  # GZIP
    data = dataset_lib.load_dataset(root, task)
    spec = specs.task_spec(task)
    self.assertEqual(data.transitions.observation.shape,
                     (10, spec.observation_size))
    self.assertEqual(data.transitions.action.shape, (10, spec.action_size))
    first = observations.flatten_observation(
        {k: v[0] for k, v in episodes[1].observations.items()})
    np.testing.assert_array_equal(data.episodes.initial_observations[1], first)
    np.testing.assert_array_equal(data.episodes.lengths, [4, 6])
    np.testing.assert_allclose(
        data.episodes.returns, [e.episode_return for e in episodes],
        rtol=1e-6)

  def test_reads_shards_without_the_final_length_one_window(self):
    rng = np.random.default_rng(3)
    episodes = [_random_episode(rng, 'cheetah_run', n) for n in (3, 4)]
    d = self.tmpdir()
    _write_reference_shard(os.path.join(d, 'train-00000-of-00001'),
                           'cheetah_run', episodes, drop_last_window=True)
    data = dataset_lib.load_dataset(d, 'cheetah_run')
    np.testing.assert_array_equal(data.episodes.lengths, [3, 4])
    self.assertEqual(data.summary()['initial_states'], 2)


class BadInputTest(_TempDirTest):

  def setUp(self):
    super().setUp()
    self.rng = np.random.default_rng(4)
    self.dir = self.tmpdir()
    self.shard = os.path.join(self.dir, 'train-00000-of-00001')

  def _write(self, episodes, task='cartpole_swingup'):
    _write_reference_shard(self.shard, task, episodes)

  def _episode(self, length=5):
    return _random_episode(self.rng, 'cartpole_swingup', length)

  def _assert_error(self, regex, task='cartpole_swingup', path=None):
    with self.assertRaisesRegex(errors.DatasetError, regex):
      dataset_lib.load_dataset(path or self.dir, task)

  def test_missing_directory(self):
    self._assert_error('does not exist', path=os.path.join(self.dir, 'nope'))

  def test_no_shards(self):
    open(os.path.join(self.dir, 'README'), 'w').close()
    self._assert_error('No shards named train-XXXXX-of-YYYYY')

  def test_truncated_shard_is_named(self):
    self._write([self._episode(200)])
    with open(self.shard, 'rb') as f:
      data = f.read()
    with open(self.shard, 'wb') as f:
      f.write(data[:len(data) // 2])
    self._assert_error('train-00000-of-00001.* truncated or corrupt')

  def test_corrupt_shard_is_named(self):
    with gzip.open(self.shard, 'wb') as f:
      f.write(b'this is not a tfrecord at all' * 10)
    self._assert_error('train-00000-of-00001.* truncated or corrupt')

  def test_observation_keys_unlike_the_task(self):
    self._write([self._episode()])
    self._assert_error(r"missing \['height', 'orientations'\]",
                       task='walker_walk')

  def test_observation_shape_unlike_the_task(self):
    episode = self._episode()
    episode.observations['velocity'] = np.zeros((6, 3), np.float32)
    self._write([episode])
    self._assert_error("'observation/velocity' of 3 values per step where "
                       r"task 'cartpole_swingup' has shape \(2,\)")

  def test_nan_reward(self):
    episode = self._episode()
    episode.rewards[2] = np.nan
    self._write([episode])
    self._assert_error("NaN or inf in 'reward'")

  def test_inf_observation(self):
    episode = self._episode()
    episode.observations['position'][3, 1] = np.inf
    self._write([episode])
    self._assert_error("NaN or inf in 'observation/position'")

  def test_empty_dataset(self):
    with tf.io.TFRecordWriter(self.shard, 'GZIP'):
      pass
    self._assert_error('no transitions')

  def test_action_outside_range(self):
    episode = self._episode()
    episode.actions[1, 0] = 1.5
    self._write([episode])
    self._assert_error(r'actions in \[.*1.5\] outside \[-1, 1\]')

  def test_unknown_task_lists_the_known_ones(self):
    self._write([self._episode()])
    with self.assertRaisesRegex(
        specs.UnknownTaskError, r"Unknown task 'cartpole_tumble'; give a task "
        r'of the catalogue \(cartpole_swingup, .*ohs-dataset-info '
        '--list_tasks lists them all'):
      dataset_lib.load_dataset(self.dir, 'cartpole_tumble')

  def test_shuffled_windows_are_refused(self):
    self._write([self._episode(6)])
    records = list(
        tf.data.TFRecordDataset(self.shard, 'GZIP').as_numpy_iterator())
    records[2], records[4] = records[4], records[2]
    with tf.io.TFRecordWriter(self.shard, 'GZIP') as w:
      for r in records:
        w.write(r)
    self._assert_error('does not continue the one before it')

  def test_cli_exits_2_with_one_sentence_and_no_traceback(self):
    self._write([self._episode()])
    result = subprocess.run(
        [sys.executable, '-m', 'offline.dataset_info',
         f'--dataset={self.dir}', '--task=walker_walk'],
        capture_output=True, text=True, check=False, timeout=120)
    self.assertEqual(result.returncode, 2)
    self.assertNotIn('Traceback', result.stderr)
    last = result.stderr.strip().splitlines()[-1]
    self.assertTrue(last.startswith('error: Shard '), last)
    self.assertIn('train-00000-of-00001', last)

  def test_task_list_piped_to_a_reader_that_leaves_is_no_error(self):
    # `ohs-dataset-info --list_tasks | head -1`: the pipe closes early.
    result = subprocess.run(
        f'{sys.executable} -m offline.dataset_info --list_tasks | head -1',
        shell=True, capture_output=True, text=True, check=False, timeout=120)
    self.assertEqual(result.stdout.strip(), 'acrobot_swingup')
    self.assertNotIn('error', result.stderr)
    # Whole, it lists the catalogue and every suite task once.
    names = subprocess.run(
        [sys.executable, '-m', 'offline.dataset_info', '--list_tasks'],
        capture_output=True, text=True, check=True,
        timeout=120).stdout.split()
    self.assertEqual(names, sorted(set(names)))
    self.assertIn('cartpole_swingup_pixels', names)
    self.assertIn('reacher_easy', names)

  def test_console_script_help_lists_its_flags(self):
    script = os.path.join(os.path.dirname(sys.executable), 'ohs-dataset-info')
    if not os.path.exists(script):
      self.skipTest('console scripts are not installed')
    result = subprocess.run([script, '--help'], capture_output=True,
                            text=True, check=False, timeout=60)
    self.assertIn('--dataset: Directory of RL Unplugged', result.stdout)
    self.assertIn('validate a dataset', result.stdout)


if __name__ == '__main__':
  absltest.main()
