"""RLDS datasets written by tensorflow_datasets' own builder API.

The same episodes are written twice: as RL Unplugged shards and as an RLDS
dataset in RL Unplugged's TFDS layout (rlu_control_suite: episode_id,
timestamp, steps of observation dict, action [A], scalar reward and
discount, is_first / is_last / is_terminal). Both must load as the same
transitions and episodes, and a dataset that breaks RLDS conventions or
does not fit its task is refused in one sentence.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import tensorflow as tf
import tensorflow_datasets as tfds

from offline import dataset as dataset_lib
from offline import errors
from offline import rlu_format
from tests import sweep_fixtures
import fake_episodes  # tests/fake_episodes.py

TASK = 'cartpole_swingup'
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _rlds_steps(episode: rlu_format.Episode, terminal: bool):
  """An Episode's T + 1 RLDS steps: step t holds o_t, a_t, r_t, d_t."""
  num = episode.num_transitions
  steps = []
  for t in range(num + 1):
    last = t == num
    steps.append({
        'observation': {k: v[t].astype(np.float32)
                        for k, v in episode.observations.items()},
        'action': (np.zeros(1, np.float32) if last else episode.actions[t]),
        'reward': 0.0 if last else float(episode.rewards[t]),
        # The final step's discount is not used; a writer may put anything.
        'discount': 7.0 if last else float(episode.discounts[t]),
        'is_first': t == 0, 'is_last': last,
        'is_terminal': last and terminal})
  return steps


class OhsTestRlds(tfds.core.GeneratorBasedBuilder):
  """rlu_control_suite/cartpole_swingup's features; episodes set by tests."""

  VERSION = tfds.core.Version('1.0.0')
  EPISODES = []  # (episode, terminal, {step key: override})

  def _info(self):
    return tfds.core.DatasetInfo(
        builder=self,
        features=tfds.features.FeaturesDict({
            'episode_id': tf.int64,
            'timestamp': tf.int64,
            'steps': tfds.features.Dataset({
                'action': tfds.features.Tensor(shape=(1,), dtype=tf.float32),
                'discount': tf.float32,
                'is_first': tf.bool,
                'is_last': tf.bool,
                'is_terminal': tf.bool,
                'observation': tfds.features.FeaturesDict({
                    'position': tfds.features.Tensor(shape=(3,),
                                                     dtype=tf.float32),
                    'velocity': tfds.features.Tensor(shape=(2,),
                                                     dtype=tf.float32),
                }),
                'reward': tf.float32,
            }),
        }))

  def _split_generators(self, dl_manager):
    del dl_manager
    return {'train': self._generate_examples()}

  def _generate_examples(self):
    for i, (episode, terminal, broken) in enumerate(self.EPISODES):
      steps = _rlds_steps(episode, terminal)
      for t, fields in broken.items():
        steps[t].update(fields)
      yield i, {'episode_id': i, 'timestamp': 0, 'steps': steps}


def _write_rlds(root, episodes, terminal=(), broken=None):
  OhsTestRlds.EPISODES = [(e, i in terminal, (broken or {}).get(i, {}))
                          for i, e in enumerate(episodes)]
  builder = OhsTestRlds(data_dir=str(root))
  builder.download_and_prepare()
  return builder.data_dir  # .../ohs_test_rlds/1.0.0


def _episodes(seed=0, lengths=(6, 9, 4, 7)):
  rng = np.random.default_rng(seed)
  episodes = [fake_episodes.random_episode(rng, n) for n in lengths]
  for e in episodes:  # float32 as stored
    e.observations = {k: v.astype(np.float32)
                      for k, v in e.observations.items()}
  episodes[2].discounts[-1] = 0.0  # a true terminal
  return episodes


def test_rlds_loads_as_the_same_transitions_as_rl_unplugged(tmp_path):
  episodes = _episodes()
  rlds_dir = _write_rlds(tmp_path / 'tfds', episodes, terminal={2})
  rlu_dir = str(tmp_path / 'rlu')
  rlu_format.write_shards(rlu_dir, episodes, num_shards=2)
  a = dataset_lib.load_dataset(rlds_dir, TASK)
  b = dataset_lib.load_dataset(rlu_dir, TASK)
  assert a.num_transitions == b.num_transitions == 6 + 9 + 4 + 7
  for field in ('observation', 'action', 'reward', 'discount',
                'next_observation'):
    np.testing.assert_array_equal(getattr(a.transitions, field),
                                  getattr(b.transitions, field), err_msg=field)
  np.testing.assert_array_equal(a.episodes.initial_observations,
                                b.episodes.initial_observations)
  np.testing.assert_array_equal(a.episodes.lengths, [6, 9, 4, 7])
  np.testing.assert_allclose(a.episodes.returns,
                             [e.episode_return for e in episodes], rtol=1e-6)
  # The terminal: its last transition's discount is 0, the rest 1.
  assert a.summary()['terminal_transitions'] == 1
  assert a.transitions.discount[6 + 9 + 4 - 1] == 0.0
  np.testing.assert_allclose(a.discounted_returns(0.5),
                             b.discounted_returns(0.5))


@pytest.mark.parametrize('broken, message', [
    ({1: {2: {'is_first': True}}}, 'is_first on its first step only'),
    ({0: {6: {'is_last': False}}}, 'is_last on its last step only'),
    ({3: {1: {'is_terminal': True}}}, 'is_terminal before its last step'),
    ({2: {1: {'reward': float('nan')}}}, "NaN or inf in 'reward'"),
    ({0: {0: {'action': np.array([1.5], np.float32)}}}, 'outside \\[-1, 1\\]'),
])
def test_broken_rlds_is_refused_in_one_sentence(tmp_path, broken, message):
  path = _write_rlds(tmp_path / 'tfds', _episodes(), broken=broken)
  with pytest.raises(errors.DatasetError, match=message) as e:
    dataset_lib.load_dataset(path, TASK)
  assert str(e.value).startswith(f'RLDS dataset {path!r}')
  assert str(e.value).count('. ') == 0  # one sentence


def test_rlds_of_another_task_or_a_pixel_task_is_refused(tmp_path):
  path = _write_rlds(tmp_path / 'tfds', _episodes())
  with pytest.raises(errors.DatasetError, match=r"task 'cheetah_run' has "
                     r"\['position', 'velocity'\]|shape \(8,\)"):
    dataset_lib.load_dataset(path, 'cheetah_run')
  with pytest.raises(errors.DatasetError, match='observation keys'):
    dataset_lib.load_dataset(path, 'walker_walk')
  with pytest.raises(errors.DatasetError, match='RL Unplugged shards only'):
    dataset_lib.load_dataset(path, 'cartpole_swingup_pixels')


@pytest.mark.slow
def test_the_sweep_and_ohs_select_run_on_an_rlds_dataset(tmp_path):
  path = _write_rlds(tmp_path / 'tfds', _episodes(lengths=(40,) * 4))
  work, grid = str(tmp_path / 'work'), tmp_path / 'grid.json'
  grid.write_text(json.dumps({
      'algorithms': {'bc': {}, 'crr': {'beta': [1.0]}},
      'snapshot_steps': [10], 'shared': {'hidden_size': [16],
                                         'batch_size': [16]},
      'fqe': {'hidden_size': 16, 'num_steps': 40, 'batch_size': 16},
      'gt_episodes': 2, 'time_limit': 0.2,
      'bootstrap_candidates': 1, 'bootstrap_replicates': 2,
      'model': sweep_fixtures.TINY_MODEL}))
  bin_dir = os.path.dirname(sys.executable)

  def cli(name, *args):
    done = subprocess.run([os.path.join(bin_dir, name), *args],
                          capture_output=True, text=True, timeout=900,
                          cwd=_ROOT, check=False)
    assert done.returncode == 0, (name, done.stderr[-3000:])
    return done.stdout

  info = json.loads(cli('ohs-dataset-info', f'--dataset={path}',
                        f'--task={TASK}'))
  assert (info['episodes'], info['transitions']) == (4, 160)
  cli('ohs-sweep', f'--task={TASK}', f'--dataset={path}', f'--workdir={work}',
      f'--grid={grid}')
  with open(os.path.join(work, 'report', 'report.json')) as f:
    report = json.load(f)
  assert report['dataset']['summary']['transitions'] == 160
  assert len(report['policies']) == 2
  assert all(np.isfinite(p['statistics']['ope']['v_s0'])
             for p in report['policies'])
  replay = json.loads(cli('ohs-select', f'--workdir={work}',
                          '--repetitions=2', '--budget=2', '--subset=2'))
  assert replay['policies'] == 2 and len(replay['budget']) == 3
