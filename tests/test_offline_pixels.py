"""Pixel datasets: uint8 frames on disk, in memory and in batches.

Frames are written as RL Unplugged bytes features and read back bit for bit
into one uint8 array per key; transitions see them through IndexedFrames
(each frame stored once); batches gather them in the graph. The environments
and generation of the pixel tasks render with EGL.
"""

import ctypes.util
import json
import os
import shutil
import subprocess
import sys
import tempfile

from absl.testing import absltest
import numpy as np
import pytest
import tensorflow as tf
import tree

from offline import dataset as dataset_lib
from offline import environments
from offline import errors
from offline import frames as frames_lib
from offline import rlu_format
from offline import observations
from offline import specs
from offline import tf_dataset

HUMANOID = 'humanoid_corridor'
CAMERA = 'walker/egocentric_camera'
CARTPOLE = 'cartpole_swingup_pixels'
_CAN_RENDER = bool(ctypes.util.find_library('EGL')) and os.environ.get(
    'MUJOCO_GL', 'egl') in ('egl', 'osmesa', 'glfw')


def _episode(rng, task, length):
  """Random observations of the task (uint8 frames), actions, rewards."""
  spec = specs.task_spec(task)
  obs = {}
  for key, shape in spec.observation_shapes.items():
    if key in spec.image_keys:
      obs[key] = rng.integers(0, 256, (length + 1,) + shape, dtype=np.uint8)
    else:
      obs[key] = rng.normal(size=(length + 1,) + shape).astype(np.float32)
  return rlu_format.Episode(
      observations=obs,
      actions=rng.uniform(-1, 1, (length, spec.action_size)).astype(
          np.float32),
      rewards=rng.uniform(0, 1, (length,)).astype(np.float32),
      discounts=np.ones((length,), np.float32))


def _write_by_hand(path, episodes, drop_last_window=False, frame_key=None,
                   frame_bytes=None):
  """Examples written by hand to the DM Locomotion layout (not our writer).

  `frame_key`/`frame_bytes` replace the first frame of that key by a frame
  of another size.
  """
  with tf.io.TFRecordWriter(path, 'GZIP') as writer:
    for ep in episodes:
      steps = ep.num_transitions + 1
      actions = np.concatenate(
          [ep.actions, np.zeros((1, ep.actions.shape[1]), np.float32)])
      rewards = np.append(ep.rewards, 0.)
      discounts = np.append(ep.discounts, 1.)
      step_type = np.array([0] + [1] * (steps - 2) + [2], np.float32)
      for t in range(steps - (1 if drop_last_window else 0)):
        end = min(t + 2, steps)
        feature = {}
        for key, value in ep.observations.items():
          if value.dtype == np.uint8:
            strings = [v.tobytes() for v in value[t:end]]
            if key == frame_key and t == 0:
              strings[0] = frame_bytes
            feature['observation/' + key] = tf.train.Feature(
                bytes_list=tf.train.BytesList(value=strings))
          else:
            feature['observation/' + key] = tf.train.Feature(
                float_list=tf.train.FloatList(value=value[t:end].ravel()))
        for key, value in (('action', actions), ('reward', rewards),
                           ('discount', discounts),
                           ('episodic_reward',
                            np.full(steps, ep.episode_return)),
                           ('step_type', step_type)):
          feature[key] = tf.train.Feature(float_list=tf.train.FloatList(
              value=np.asarray(value[t:end], np.float32).ravel()))
        writer.write(tf.train.Example(features=tf.train.Features(
            feature=feature)).SerializeToString())


class _TempDirTest(absltest.TestCase):

  def tmpdir(self):
    path = tempfile.mkdtemp(prefix='ohs_pixels_')
    self.addCleanup(shutil.rmtree, path, ignore_errors=True)
    return path


class PixelFormatTest(_TempDirTest):

  def test_round_trip_is_bit_for_bit_uint8_and_frames_are_stored_once(self):
    rng = np.random.default_rng(0)
    episodes = [_episode(rng, HUMANOID, n) for n in (7, 3, 5)]
    out = os.path.join(self.tmpdir(), 'data')
    rlu_format.write_shards(out, episodes, num_shards=2)
    data = dataset_lib.load_dataset(out, HUMANOID)
    t = data.transitions
    self.assertEqual(sorted(t.observation), [observations.STATE_KEY, CAMERA])
    obs, nxt = t.observation[CAMERA], t.next_observation[CAMERA]
    self.assertIsInstance(obs, frames_lib.IndexedFrames)
    self.assertEqual(obs.shape, (15, 64, 64, 3))
    self.assertEqual(obs.dtype, np.uint8)
    np.testing.assert_array_equal(
        np.asarray(obs),
        np.concatenate([e.observations[CAMERA][:-1] for e in episodes]))
    np.testing.assert_array_equal(
        np.asarray(nxt),
        np.concatenate([e.observations[CAMERA][1:] for e in episodes]))
    # One frames array: 15 transitions + 3 episodes = 18 frames, once.
    self.assertIs(obs.frames, nxt.frames)
    self.assertIs(obs.frames, data.episodes.initial_observations[CAMERA].frames)
    self.assertEqual(obs.frames.shape, (18, 64, 64, 3))
    self.assertEqual(obs.frames.dtype, np.uint8)
    np.testing.assert_array_equal(
        data.episodes.initial_observations[CAMERA][:],
        np.stack([e.observations[CAMERA][0] for e in episodes]))
    state = lambda e: observations.flatten_observation(
        {k: v for k, v in e.observations.items() if k != CAMERA}, 1)
    self.assertEqual(t.observation[observations.STATE_KEY].dtype, np.float32)
    np.testing.assert_array_equal(
        t.observation[observations.STATE_KEY],
        np.concatenate([state(e)[:-1] for e in episodes]))
    np.testing.assert_array_equal(
        t.next_observation[observations.STATE_KEY],
        np.concatenate([state(e)[1:] for e in episodes]))
    np.testing.assert_array_equal(data.episodes.lengths, [7, 3, 5])
    summary = data.summary()
    self.assertEqual(summary['image_keys'],
                     {CAMERA: {'shape': [64, 64, 3], 'dtype': 'uint8'}})
    self.assertEqual(summary['frames'], 18)
    self.assertEqual(summary['frame_bytes'], 18 * 64 * 64 * 3)
    self.assertEqual(summary['state_size'], 137)
    self.assertIsNone(summary['observation_size'])
    self.assertEqual(summary['initial_states'], 3)
    json.dumps(summary)  # The ohs-dataset-info JSON.

  def test_image_only_task_and_reference_layout_under_its_root(self):
    rng = np.random.default_rng(1)
    episodes = [_episode(rng, CARTPOLE, n) for n in (4, 6)]
    root = self.tmpdir()
    shard_dir = os.path.join(root, 'dm_locomotion', 'humanoid_corridor',
                             'seq2')
    os.makedirs(shard_dir)
    hum = [_episode(rng, HUMANOID, 3)]
    _write_by_hand(os.path.join(shard_dir, 'train-00000-of-00001'), hum)
    data = dataset_lib.load_dataset(root, HUMANOID)  # Found under the root.
    np.testing.assert_array_equal(data.transitions.observation[CAMERA][:],
                                  hum[0].observations[CAMERA][:-1])
    d = self.tmpdir()
    _write_by_hand(os.path.join(d, 'train-00000-of-00001'), episodes)
    data = dataset_lib.load_dataset(d, CARTPOLE)
    self.assertEqual(list(data.transitions.observation), ['pixels'])
    np.testing.assert_array_equal(
        data.transitions.next_observation['pixels'][:],
        np.concatenate([e.observations['pixels'][1:] for e in episodes]))

  def test_shards_without_final_windows_keep_each_last_frame(self):
    rng = np.random.default_rng(2)
    episodes = [_episode(rng, CARTPOLE, n) for n in (3, 4)]
    d = self.tmpdir()
    _write_by_hand(os.path.join(d, 'train-00000-of-00001'), episodes,
                   drop_last_window=True)
    data = dataset_lib.load_dataset(d, CARTPOLE)
    np.testing.assert_array_equal(data.episodes.lengths, [3, 4])
    np.testing.assert_array_equal(
        data.transitions.next_observation['pixels'][:],
        np.concatenate([e.observations['pixels'][1:] for e in episodes]))

  def test_wrong_size_frame_is_one_sentence_naming_shard_and_key(self):
    rng = np.random.default_rng(3)
    d = self.tmpdir()
    shard = os.path.join(d, 'train-00000-of-00001')
    _write_by_hand(shard, [_episode(rng, HUMANOID, 4)], frame_key=CAMERA,
                   frame_bytes=bytes(32 * 32 * 3))
    with self.assertRaises(errors.DatasetError) as raised:
      dataset_lib.load_dataset(d, HUMANOID)
    message = str(raised.exception)
    self.assertEqual(
        message,
        f"Shard {shard!r} has a frame of 3072 bytes (32x32x3?) in "
        "'observation/walker/egocentric_camera' where task "
        "'humanoid_corridor' expects uint8 64x64x3 frames (12288 bytes); "
        "check --task or regenerate that shard at the task's image size.")
    self.assertEqual(message.count('. '), 0)  # One sentence.

  def test_frames_stored_as_floats_are_refused(self):
    rng = np.random.default_rng(4)
    episode = _episode(rng, CARTPOLE, 3)
    episode.observations['pixels'] = episode.observations['pixels'].astype(
        np.float32)
    d = self.tmpdir()
    _write_by_hand(os.path.join(d, 'train-00000-of-00001'), [episode])
    with self.assertRaisesRegex(errors.DatasetError,
                                "stores 'observation/pixels' as float_list"):
      dataset_lib.load_dataset(d, CARTPOLE)

  def test_nan_in_a_float_key_is_still_caught(self):
    rng = np.random.default_rng(5)
    episode = _episode(rng, HUMANOID, 4)
    episode.observations['walker/joints_vel'][2, 7] = np.nan
    d = self.tmpdir()
    _write_by_hand(os.path.join(d, 'train-00000-of-00001'), [episode])
    with self.assertRaisesRegex(
        errors.DatasetError,
        "train-00000-of-00001.*NaN or inf in 'observation/walker/joints_vel'"):
      dataset_lib.load_dataset(d, HUMANOID)

  def test_shuffled_windows_are_refused(self):
    rng = np.random.default_rng(6)
    d = self.tmpdir()
    shard = os.path.join(d, 'train-00000-of-00001')
    _write_by_hand(shard, [_episode(rng, CARTPOLE, 6)])
    records = list(tf.data.TFRecordDataset(shard, 'GZIP').as_numpy_iterator())
    records[2], records[4] = records[4], records[2]
    with tf.io.TFRecordWriter(shard, 'GZIP') as w:
      for r in records:
        w.write(r)
    with self.assertRaisesRegex(errors.DatasetError, 'does not continue'):
      dataset_lib.load_dataset(d, CARTPOLE)


class PixelBatchesTest(_TempDirTest):

  def setUp(self):
    super().setUp()
    rng = np.random.default_rng(7)
    self.episodes = [_episode(rng, HUMANOID, n) for n in (9, 6)]
    self.path = os.path.join(self.tmpdir(), 'data')
    rlu_format.write_shards(self.path, self.episodes, num_shards=2)
    self.data = dataset_lib.load_dataset(self.path, HUMANOID)

  def test_batch_equals_the_numpy_gather_and_is_uint8(self):
    batch = next(tf_dataset.make_iterator(self.data, 32, seed=5))
    indices = tf.random.stateless_uniform(
        [32], tf.constant([5, 0], tf.int64), minval=0,
        maxval=self.data.num_transitions, dtype=tf.int64).numpy()
    t = self.data.transitions
    self.assertEqual(batch.observation[CAMERA].dtype, tf.uint8)
    self.assertEqual(batch.observation[CAMERA].shape, (32, 64, 64, 3))
    for field in ('observation', 'next_observation'):
      got = getattr(batch, field)
      want = tree.map_structure(lambda x: x[indices], getattr(t, field))
      tree.map_structure(np.testing.assert_array_equal,
                         tree.map_structure(np.asarray, got), want)
    np.testing.assert_array_equal(batch.action, t.action[indices])
    np.testing.assert_array_equal(batch.reward, t.reward[indices])
    again = next(tf_dataset.make_iterator(self.data, 32, seed=5))
    np.testing.assert_array_equal(again.observation[CAMERA],
                                  batch.observation[CAMERA])

  def test_stream_from_shards_gives_every_transition_once_per_pass(self):
    ds = tf_dataset.stream_shards(self.path, HUMANOID, batch_size=5, seed=1,
                                  shuffle_buffer=4, repeat=False)
    batches = list(ds)
    self.assertLen(batches, 3)  # 15 transitions, batches of 5.
    rewards = np.concatenate([b.reward.numpy() for b in batches])
    np.testing.assert_array_equal(np.sort(rewards),
                                  np.sort(self.data.transitions.reward))
    # Each streamed transition's frames are the in-memory one's.
    where = {float(r): i for i, r in enumerate(self.data.transitions.reward)}
    b = batches[0]
    self.assertEqual(b.observation[CAMERA].dtype, tf.uint8)
    for j, r in enumerate(b.reward.numpy()):
      i = where[float(r)]
      np.testing.assert_array_equal(
          b.observation[CAMERA][j],
          self.data.transitions.observation[CAMERA][i])
      np.testing.assert_array_equal(
          b.next_observation[CAMERA][j],
          self.data.transitions.next_observation[CAMERA][i])
      np.testing.assert_array_equal(
          b.observation[observations.STATE_KEY][j],
          self.data.transitions.observation[observations.STATE_KEY][i])

  def test_stream_names_the_key_of_a_wrong_size_frame(self):
    rng = np.random.default_rng(11)
    d = self.tmpdir()
    _write_by_hand(os.path.join(d, 'train-00000-of-00001'),
                   [_episode(rng, HUMANOID, 4)], frame_key=CAMERA,
                   frame_bytes=bytes(100))
    with self.assertRaisesRegex(tf.errors.InvalidArgumentError,
                                'egocentric_camera.* is not 64x64x3'):
      list(tf_dataset.stream_shards(d, HUMANOID, 2, repeat=False))

  def test_state_tasks_stream_flat_observations(self):
    rng = np.random.default_rng(8)
    episodes = [_episode(rng, 'cartpole_swingup', 6)]
    path = os.path.join(self.tmpdir(), 'state')
    rlu_format.write_shards(path, episodes)
    (batch,) = list(tf_dataset.stream_shards(
        path, 'cartpole_swingup', batch_size=6, shuffle_buffer=1,
        repeat=False))
    data = dataset_lib.load_dataset(path, 'cartpole_swingup')
    np.testing.assert_array_equal(batch.observation,
                                  data.transitions.observation)
    np.testing.assert_array_equal(batch.next_observation,
                                  data.transitions.next_observation)


class PixelReverbTest(_TempDirTest):

  def test_tables_serve_the_nest_in_both_modes_and_whole_keeps_frames_once(
      self):
    import reverb  # pylint: disable=g-import-not-at-top
    from offline import reverb_dataset  # pylint: disable=g-import-not-at-top
    rng = np.random.default_rng(10)
    path = os.path.join(self.tmpdir(), 'data')
    rlu_format.write_shards(path, [_episode(rng, HUMANOID, n) for n in (9, 6)],
                            num_shards=2)
    data = dataset_lib.load_dataset(path, HUMANOID)
    t = data.transitions
    server = reverb.Server(reverb_dataset.make_tables_fn(data)(), port=None)
    self.addCleanup(server.stop)
    address = f'localhost:{server.port}'
    client = reverb.Client(address)
    self.assertEqual(reverb_dataset.fill(client, data), 15)
    info = client.server_info()
    self.assertEqual(info[reverb_dataset.TABLE].current_size, 15)
    self.assertEqual(info[reverb_dataset.WHOLE_TABLE].current_size, 1)
    whole = reverb_dataset.fetch_whole(client)
    self.assertIs(whole.observation[CAMERA].frames,
                  whole.next_observation[CAMERA].frames)
    self.assertEqual(whole.observation[CAMERA].frames.shape, (17, 64, 64, 3))
    for field in ('observation', 'next_observation'):
      tree.map_structure(np.testing.assert_array_equal,
                         tree.map_structure(np.asarray, getattr(whole, field)),
                         tree.map_structure(np.asarray, getattr(t, field)))
    row = {float(r): i for i, r in enumerate(t.reward)}
    for mode in reverb_dataset.MODES:
      batch = next(reverb_dataset.make_iterator(
          address, batch_size=8, mode=mode, num_transitions=15))
      self.assertEqual(batch.observation[CAMERA].dtype, tf.uint8, mode)
      self.assertEqual(batch.observation[CAMERA].shape, (8, 64, 64, 3))
      for j, r in enumerate(batch.reward.numpy()):
        i = row[float(r)]
        for field in ('observation', 'next_observation'):
          for key in (CAMERA, observations.STATE_KEY):
            np.testing.assert_array_equal(
                getattr(batch, field)[key][j], getattr(t, field)[key][i],
                f'{mode} {field} {key}')
        np.testing.assert_array_equal(batch.action[j], t.action[i])


@absltest.skipUnless(_CAN_RENDER, 'needs an OpenGL backend (libEGL)')
class PixelEnvironmentTest(_TempDirTest):

  def _check_environment(self, task):
    spec = specs.task_spec(task)
    env = environments.make_environment(task, seed=1, time_limit=0.1)
    self.assertEqual(env.action_spec().shape, (spec.action_size,))
    np.testing.assert_array_equal(env.action_spec().minimum, -1.)
    np.testing.assert_array_equal(env.action_spec().maximum, 1.)
    timestep = env.reset()
    steps = 0
    while not timestep.last():
      timestep = env.step(np.full([spec.action_size], 0.5, np.float32))
      steps += 1
    self.assertEqual(sorted(timestep.observation), list(spec.observation_keys))
    for key, value in timestep.observation.items():
      self.assertEqual(value.shape, spec.observation_shapes[key], key)
      self.assertEqual(value.dtype,
                       np.uint8 if key in spec.image_keys else np.float32,
                       key)
    for key in spec.image_keys:
      self.assertGreater(timestep.observation[key].std(), 1.0, key)  # drawn
    return steps

  def test_humanoid_environments(self):
    self.assertGreaterEqual(self._check_environment('humanoid_corridor'), 3)
    self._check_environment('humanoid_gaps')

  def test_jaco_environment(self):
    self.assertGreaterEqual(self._check_environment('jaco_lift_brick'), 2)

  def test_cartpole_pixels_environment(self):
    self._check_environment(CARTPOLE)

  @pytest.mark.heavy
  def test_rendered_states_equal_the_live_environment_frames(self):
    from offline.generation import rendering  # pylint: disable=g-import-not-at-top
    rng = np.random.default_rng(9)
    actions = rng.uniform(-1, 1, (100, 1)).astype(np.float32)
    position, velocity, live = rendering.live_frames(3, actions,
                                                     time_limit=1.0)
    rendered = rendering.CartpoleRenderer().render(position, velocity)
    self.assertEqual(rendered.shape, live.shape)
    diff = np.abs(rendered.astype(int) - live.astype(int))
    same = np.all(diff.reshape(len(diff), -1) == 0, axis=1)
    # float32 states: a pole edge on a pixel boundary may flip one level.
    self.assertGreaterEqual(same.mean(), 0.95)
    self.assertLessEqual(diff.max(), 2)

  def test_no_render_clean_up_error_at_exit(self):
    code = ('from offline import environments\n'
            'env = environments.make_environment("humanoid_corridor", 0, 0.06)\n'
            'env.reset()\n')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True,
                            text=True, check=False, timeout=120,
                            cwd=os.path.dirname(os.path.dirname(__file__)))
    self.assertEqual(result.returncode, 0, result.stderr)
    self.assertNotIn('cannot schedule new futures', result.stderr)
    self.assertNotIn('Exception ignored', result.stderr)


@absltest.skipUnless(_CAN_RENDER, 'needs an OpenGL backend (libEGL)')
class PixelGenerationTest(_TempDirTest):

  def _make(self, task, time_limit, episodes=2):
    from offline.generation import assembly  # pylint: disable=g-import-not-at-top
    from offline.generation import config as generation_config  # pylint: disable=g-import-not-at-top
    out = os.path.join(self.tmpdir(), task)
    config = generation_config.GenerationConfig(
        task=task, episodes=episodes, runs=1, behaviour='random',
        time_limit=time_limit, num_shards=2)
    assembly.make_dataset(config, out, progress=False)
    data = dataset_lib.load_dataset(out, task)
    spec = specs.task_spec(task)
    for key in spec.image_keys:
      frames = data.transitions.observation[key]
      self.assertEqual(frames.dtype, np.uint8)
      self.assertEqual(frames.frames.shape[0],
                       data.num_transitions + episodes)
      self.assertGreater(frames.frames.std(), 1.0)
    self.assertEqual(data.episodes.num_episodes, episodes)
    return data

  def test_cartpole_pixels_random_dataset(self):
    data = self._make(CARTPOLE, 0.3)
    self.assertEqual(data.num_transitions, 2 * 30)

  def test_humanoid_random_dataset(self):
    data = self._make('humanoid_gaps', 0.15)  # 30 ms control steps.
    self.assertGreaterEqual(data.num_transitions, 2 * 4)

  def test_jaco_random_dataset(self):
    data = self._make('jaco_lift_brick', 0.13)  # 40 ms control steps.
    self.assertGreaterEqual(data.num_transitions, 2 * 3)

  @pytest.mark.heavy
  def test_cli_makes_a_pixel_dataset_quietly_and_info_describes_it(self):
    script = os.path.join(os.path.dirname(sys.executable), 'ohs-make-dataset')
    if not os.path.exists(script):
      self.skipTest('console scripts are not installed')
    help_text = subprocess.run([script, '--help'], capture_output=True,
                               text=True, check=False, timeout=120).stdout
    self.assertIn('FOR FUNCTION, NOT FOR RESULTS', help_text)
    self.assertIn('--from_state_dataset', help_text)
    out = os.path.join(self.tmpdir(), 'cli')
    result = subprocess.run(
        [script, f'--task={CARTPOLE}', '--behaviour=random', '--episodes=2',
         '--runs=1', '--time_limit=0.2', '--shards=1', f'--output={out}',
         '--progress=false'], capture_output=True, text=True, check=False,
        timeout=300)
    self.assertEqual(result.returncode, 0, result.stderr)
    self.assertEqual(result.stderr, '')  # No exit-time clean-up errors.
    self.assertEqual(json.loads(result.stdout)['transitions'], 2 * 20)
    info = subprocess.run(
        [sys.executable, '-m', 'offline.dataset_info', f'--dataset={out}',
         f'--task={CARTPOLE}'], capture_output=True, text=True, check=False,
        timeout=120)
    self.assertEqual(info.returncode, 0, info.stderr)
    summary = json.loads(info.stdout)
    self.assertEqual(summary['image_keys'],
                     {'pixels': {'shape': [64, 64, 3], 'dtype': 'uint8'}})
    self.assertEqual(summary['frames'], 2 * 21)
    refused = subprocess.run(
        [script, f'--task={CARTPOLE}', f'--output={out}-d4pg'],
        capture_output=True, text=True, check=False, timeout=120)
    self.assertEqual(refused.returncode, 2)
    self.assertIn('--behaviour=d4pg cannot play pixel task',
                  refused.stderr.strip().splitlines()[-1])

  def test_d4pg_on_pixels_is_refused_in_one_sentence(self):
    from offline.generation import config as generation_config  # pylint: disable=g-import-not-at-top
    with self.assertRaisesRegex(ValueError, '--behaviour=d4pg cannot play'):
      generation_config.GenerationConfig(task=CARTPOLE).validate()

  @pytest.mark.heavy
  def test_rendered_from_a_state_dataset_has_its_transitions(self):
    from offline.generation import assembly  # pylint: disable=g-import-not-at-top
    from offline.generation import config as generation_config  # pylint: disable=g-import-not-at-top
    from offline.generation import rendering  # pylint: disable=g-import-not-at-top
    state_path = os.path.join(self.tmpdir(), 'state')
    assembly.make_dataset(generation_config.GenerationConfig(
        task='cartpole_swingup', episodes=2, runs=1, behaviour='random',
        time_limit=0.4, num_shards=1), state_path, progress=False)
    out = os.path.join(self.tmpdir(), 'pixels')
    # An interrupted render resumes: a cached episode is not rendered again.
    real_render = rendering.CartpoleRenderer.render
    calls = []

    def render_then_stop(renderer, position, velocity):
      calls.append(len(position))
      if len(calls) == 2:
        raise KeyboardInterrupt
      return real_render(renderer, position, velocity)

    rendering.CartpoleRenderer.render = render_then_stop
    try:
      with self.assertRaises(KeyboardInterrupt):
        rendering.render_state_dataset(state_path, out, num_shards=2)
    finally:
      rendering.CartpoleRenderer.render = real_render
    self.assertFalse(os.path.exists(out))
    self.assertTrue(os.path.exists(out + '.render/episode-000000.npy'))
    resumed = []
    rendering.CartpoleRenderer.render = (
        lambda r, p, v: resumed.append(len(p)) or real_render(r, p, v))
    try:
      metadata = rendering.render_state_dataset(state_path, out, num_shards=2)
    finally:
      rendering.CartpoleRenderer.render = real_render
    self.assertLen(resumed, 1)  # Only the second episode was rendered again.
    self.assertFalse(os.path.exists(out + '.render'))
    self.assertEqual(metadata['rendered_from']['path'],
                     os.path.abspath(state_path))
    state = dataset_lib.load_dataset(state_path, 'cartpole_swingup')
    pixels = dataset_lib.load_dataset(out, CARTPOLE)
    for field in ('action', 'reward', 'discount'):
      np.testing.assert_array_equal(getattr(pixels.transitions, field),
                                    getattr(state.transitions, field))
    np.testing.assert_array_equal(pixels.episodes.lengths,
                                  state.episodes.lengths)
    # The live pixel env with the run's seed and actions sees these frames.
    info = json.load(open(os.path.join(state_path, 'metadata.json')))
    seed = info['runs'][0]['seed']
    length = int(state.episodes.lengths[0])
    _, _, live = rendering.live_frames(
        seed, state.transitions.action[:length], time_limit=0.4)
    got = pixels.transitions.observation['pixels'][:length]
    diff = np.abs(got.astype(int) - live[:length].astype(int))
    self.assertLessEqual(diff.max(), 2)


if __name__ == '__main__':
  absltest.main()
