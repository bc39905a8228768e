"""Serving: in-process batches, Reverb tables, a test_mt dataset program."""

import shutil
import tempfile

from absl.testing import absltest
import launchpad as lp
import numpy as np
import reverb

from offline.generation import assembly
from offline import dataset as dataset_lib
from offline import errors
from offline.generation import config as generation_config
from offline import reverb_dataset
from offline import tf_dataset

TASK = 'cartpole_swingup'


def _rows(array):
  return {r.tobytes() for r in np.asarray(array)}


class _DatasetTest(absltest.TestCase):

  @classmethod
  def setUpClass(cls):
    super().setUpClass()
    cls.tmp = tempfile.mkdtemp(prefix='ohs_offline_serving_')
    path = cls.tmp + '/data'
    assembly.make_dataset(
        generation_config.GenerationConfig(
            task=TASK, episodes=3, runs=1, behaviour='random',
            time_limit=0.1, seed=11, num_shards=2), path, progress=False)
    cls.data = dataset_lib.load_dataset(path, TASK)  # 30 transitions

  @classmethod
  def tearDownClass(cls):
    shutil.rmtree(cls.tmp, ignore_errors=True)
    super().tearDownClass()

  def assert_batch_from_dataset(self, batch, batch_size):
    t = self.data.transitions
    self.assertEqual(batch.observation.shape, (batch_size, 5))
    self.assertEqual(batch.action.shape, (batch_size, 1))
    self.assertEqual(batch.reward.shape, (batch_size,))
    self.assertEqual(batch.discount.shape, (batch_size,))
    self.assertEqual(batch.next_observation.shape, (batch_size, 5))
    self.assertEqual(batch.extras, ())
    # Every sampled row is a whole transition of the dataset.
    whole = _rows(np.concatenate(
        [t.observation, t.action, t.reward[:, None], t.next_observation], 1))
    got = np.concatenate([batch.observation.numpy(), batch.action.numpy(),
                          batch.reward.numpy()[:, None],
                          batch.next_observation.numpy()], 1)
    self.assertTrue(_rows(got) <= whole)


class InProcessTest(_DatasetTest):

  def test_batches_are_uniform_samples_of_transitions(self):
    it = tf_dataset.make_iterator(self.data, batch_size=64, seed=0)
    self.assert_batch_from_dataset(next(it), 64)
    index = {r.tobytes(): i
             for i, r in enumerate(self.data.transitions.observation)}
    counts = np.zeros(self.data.num_transitions)
    for _ in range(50):
      for row in next(it).observation.numpy():
        counts[index[row.tobytes()]] += 1
    # 3200 draws over 30 transitions: about 107 each, none far off.
    self.assertEqual(counts.sum(), 3200)
    self.assertGreater(counts.min(), 60)
    self.assertLess(counts.max(), 160)

  def test_same_seed_same_batches(self):
    a = next(tf_dataset.make_iterator(self.data, 16, seed=5)).reward.numpy()
    b = next(tf_dataset.make_iterator(self.data, 16, seed=5)).reward.numpy()
    c = next(tf_dataset.make_iterator(self.data, 16, seed=6)).reward.numpy()
    np.testing.assert_array_equal(a, b)
    self.assertFalse(np.array_equal(a, c))


class ReverbTest(_DatasetTest):

  def test_tables_hold_the_dataset_and_both_modes_serve_it(self):
    server = reverb.Server(reverb_dataset.make_tables_fn(self.data)(),
                           port=None)
    self.addCleanup(server.stop)
    address = f'localhost:{server.port}'
    client = reverb.Client(address)
    self.assertEqual(reverb_dataset.fill(client, self.data), 30)
    info = client.server_info()
    self.assertEqual(info[reverb_dataset.TABLE].current_size, 30)
    self.assertEqual(info[reverb_dataset.TABLE].max_size, 30)
    self.assertEqual(info[reverb_dataset.WHOLE_TABLE].current_size, 1)
    whole = reverb_dataset.fetch_whole(client)
    for name in ('observation', 'action', 'reward', 'discount',
                 'next_observation'):
      np.testing.assert_array_equal(getattr(whole, name),
                                    getattr(self.data.transitions, name))
    for mode in reverb_dataset.MODES:
      it = reverb_dataset.make_iterator(address, batch_size=8, mode=mode,
                                        num_transitions=30)
      for _ in range(3):  # sampling never stalls once inserts have stopped
        self.assert_batch_from_dataset(next(it), 8)

  def test_without_the_whole_item_local_mode_says_to_stream(self):
    server = reverb.Server(reverb_dataset.make_tables_fn(self.data)(),
                           port=None)
    self.addCleanup(server.stop)
    address = f'localhost:{server.port}'
    reverb_dataset.fill(reverb.Client(address), self.data, whole=False)
    with self.assertRaisesRegex(errors.DatasetError, 'use mode="stream"'):
      reverb_dataset.make_iterator(address, mode='local', num_transitions=30)
    it = reverb_dataset.make_iterator(address, batch_size=4, mode='stream',
                                      num_transitions=30)
    self.assert_batch_from_dataset(next(it), 4)

  def test_local_readers_need_only_the_whole_item(self):
    # A sweep of local-mode learners skips the per-transition items: one
    # insert, and a local iterator is served at once; a streaming reader
    # would wait for TABLE and time out.
    server = reverb.Server(reverb_dataset.make_tables_fn(self.data)(),
                           port=None)
    self.addCleanup(server.stop)
    address = f'localhost:{server.port}'
    client = reverb.Client(address)
    self.assertEqual(reverb_dataset.fill(client, self.data, transitions=False),
                     0)
    self.assertEqual(reverb_dataset.table_size(client), 0)
    self.assertEqual(
        reverb_dataset.table_size(client, reverb_dataset.WHOLE_TABLE), 1)
    it = reverb_dataset.make_iterator(address, batch_size=8, mode='local',
                                      num_transitions=30)
    self.assert_batch_from_dataset(next(it), 8)
    with self.assertRaisesRegex(TimeoutError, 'holds 0 of 30'):
      reverb_dataset.wait_until_filled(client, 30, whole=False, timeout=0.5)

  def test_unknown_mode(self):
    with self.assertRaisesRegex(ValueError, "mode 'fast'"):
      reverb_dataset.make_iterator('localhost:1', mode='fast')


class ProgramTest(_DatasetTest):

  def test_reverb_served_dataset_under_test_mt(self):
    # The two dataset nodes as launch/program.py builds them.
    program = lp.Program('offline_dataset')
    with program.group('dataset'):
      replay = program.add_node(
          lp.ReverbNode(reverb_dataset.make_tables_fn(self.data)))
    with program.group('dataset_loader'):
      program.add_node(lp.CourierNode(reverb_dataset.DatasetLoader, replay,
                                      self.data.path, self.data.task))
    lp.launch(program, launch_type='test_mt', test_case=self)
    client = replay.dereference()
    for mode in reverb_dataset.MODES:
      it = reverb_dataset.make_iterator(client.server_address, batch_size=16,
                                        mode=mode, num_transitions=30)
      self.assert_batch_from_dataset(next(it), 16)
    # The loader node filled the table with the whole dataset, once.
    self.assertEqual(reverb_dataset.table_size(client), 30)


if __name__ == '__main__':
  absltest.main()
