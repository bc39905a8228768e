"""A D4PG run resumes mid-run from its checkpoint, bitwise the uninterrupted.

One short run (5 episodes of 100 steps, learning from step 256, a checkpoint
after every episode) is played uninterrupted, and once more through
`make_dataset`, interrupted (KeyboardInterrupt) right after its fourth
episode, so its latest checkpoint holds 3 episodes and 6 learner steps. The
tests resume copies of that interrupted run directory.
"""

import copy
import json
import os
import shutil
import tempfile
from unittest import mock

from absl.testing import absltest
import numpy as np
import pytest
import tensorflow as tf

from offline.generation import assembly
from offline import environments
from offline import errors
from offline.generation import play
from offline.generation import config as generation_config
from offline.generation import runs as generation_runs
from offline.generation import run_cache
from offline.generation import run_checkpoint
from offline.generation import synchronous_d4pg

pytestmark = pytest.mark.heavy  # its fixture generates and interrupts a D4PG run

TASK = 'cartpole_swingup'
CONFIG = generation_config.GenerationConfig(
    task=TASK, episodes=2, runs=1, episodes_per_run=5, time_limit=1., seed=3,
    num_shards=1, min_replay_size=256)
STOP_AFTER = 4  # Episodes played before the interrupt; the checkpoint has 3.


def _in_this_process(config, runs, run_dirs, bar, jobs, checkpoint_seconds):
  """generation_runs.play_runs_in_processes, but here (so mocks apply)."""
  del jobs
  for run in runs:
    generation_runs.play_run(config, run, run_dirs[run], bar,
                             checkpoint_seconds)


class _Bar:
  """Records a progress bar's updates."""

  def __init__(self):
    self.updates = []

  def update(self, n):
    self.updates.append(n)

  def set_postfix(self, **kwargs):
    pass

  def refresh(self):
    pass

  def close(self):
    pass


def _variables(agent):
  """Every variable the agent's tf.train.Checkpoint holds, by name."""
  directory = tempfile.mkdtemp(prefix='ohs_vars_')
  try:
    prefix = tf.train.Checkpoint(**agent.checkpoint_objects()).write(
        os.path.join(directory, 'v'))
    return {name: tf.train.load_variable(prefix, name)
            for name, _ in tf.train.list_variables(prefix)
            if name != '_CHECKPOINTABLE_OBJECT_GRAPH'}
  finally:
    shutil.rmtree(directory)


def _assert_same_state(test, ours, theirs):
  test.assertEqual(sorted(ours), sorted(theirs))
  for key, value in ours.items():
    if isinstance(value, np.ndarray):
      np.testing.assert_array_equal(value, theirs[key], err_msg=key)
      test.assertEqual(value.dtype, theirs[key].dtype, key)
    else:
      test.assertEqual(value, theirs[key], key)


class GenerationResumeTest(absltest.TestCase):

  @classmethod
  def setUpClass(cls):
    super().setUpClass()
    synchronous_d4pg.configure_tensorflow(threads=1)  # As a run process.
    cls.tmp = tempfile.mkdtemp(prefix='ohs_gen_resume_')
    cls.reference = play.run_episodes(
        TASK, 'd4pg', CONFIG.run_episodes(), seed=CONFIG.run_seed(0),
        time_limit=CONFIG.time_limit, min_replay_size=CONFIG.min_replay_size)
    # The interrupted generation; what the agent and environment were at each
    # save, to compare a restored agent with.
    cls.saved = []
    real_save, real_run = run_checkpoint.save, play.run_episodes

    def recording_save(run_dir, episodes, agent, environment):
      cls.saved.append((len(episodes), copy.deepcopy(agent.get_state()),
                        _variables(agent),
                        environment.task.random.get_state()))
      return real_save(run_dir, episodes, agent, environment)

    def interrupted(*args, on_episode, **kwargs):
      def stop(index, *rest):
        on_episode(index, *rest)
        if index + 1 == STOP_AFTER:
          raise KeyboardInterrupt
      return real_run(*args, on_episode=stop, **kwargs)

    output = os.path.join(cls.tmp, 'interrupted')
    with mock.patch.object(run_checkpoint, 'save', recording_save), \
        mock.patch.object(play, 'run_episodes', interrupted), \
        mock.patch.object(generation_runs, 'play_runs_in_processes',
                          _in_this_process):
      try:
        assembly.make_dataset(CONFIG, output, progress=False,
                              checkpoint_seconds=0)
      except KeyboardInterrupt:
        pass
    cls.interrupted_output = output
    cls.interrupted_run = os.path.join(run_cache.runs_dir(output),
                                       CONFIG.run_name(0))

  @classmethod
  def tearDownClass(cls):
    shutil.rmtree(cls.tmp, ignore_errors=True)
    super().tearDownClass()

  def setUp(self):
    super().setUp()
    self.dir = tempfile.mkdtemp(prefix='ohs_gen_resume_case_')
    self.addCleanup(shutil.rmtree, self.dir, ignore_errors=True)
    self.output = os.path.join(self.dir, 'data')
    self.run_dir = os.path.join(run_cache.runs_dir(self.output),
                                CONFIG.run_name(0))
    shutil.copytree(self.interrupted_run, self.run_dir)

  def _fresh_agent(self):
    environment = environments.make_environment(
        TASK, seed=CONFIG.run_seed(0), time_limit=CONFIG.time_limit)
    agent = play.make_d4pg_agent(
        environment, CONFIG.run_seed(0),
        min_replay_size=CONFIG.min_replay_size)
    return agent, environment

  def test_interrupted_run_holds_its_latest_checkpoint(self):
    self.assertFalse(os.path.exists(self.interrupted_output))
    self.assertFalse(run_cache.is_finished(self.interrupted_run))
    # A checkpoint after each episode but the last, the one after episode 4
    # not reached: 3 episodes, 300 steps, learner steps at 256, 264, ... 296.
    self.assertEqual([s[0] for s in self.saved], [1, 2, 3])
    self.assertEqual(self.saved[-1][2]['num_steps/.ATTRIBUTES/VARIABLE_VALUE'],
                     6)
    self.assertEqual(run_checkpoint.saved_episodes(self.interrupted_run), 3)
    self.assertEqual(sorted(os.listdir(self.interrupted_run)),
                     ['checkpoint-000003', 'checkpoint.json', 'episodes.csv'])
    self.assertEqual(
        sorted(os.listdir(os.path.join(self.interrupted_run,
                                       'checkpoint-000003'))),
        ['agent.data-00000-of-00001', 'agent.index', 'state.npz'])
    with open(os.path.join(self.interrupted_run, 'episodes.csv')) as f:
      self.assertLen(f.read().splitlines(), 1 + STOP_AFTER)

  def test_resumed_generation_plays_the_uninterrupted_episodes(self):
    bar, played, real_run = _Bar(), [], play.run_episodes

    def recording(*args, on_episode, **kwargs):
      return real_run(*args, on_episode=lambda i, *rest: played.append(i) or
                      on_episode(i, *rest), **kwargs)

    with mock.patch.object(generation_runs, 'progress_bar',
                           lambda *a: bar), \
        mock.patch.object(play, 'run_episodes', recording), \
        mock.patch.object(generation_runs, 'play_runs_in_processes',
                          _in_this_process):
      metadata = assembly.make_dataset(CONFIG, self.output,
                                       checkpoint_seconds=0)
    # Episodes 3 and 4 played again; the bar starts at the 3 restored.
    self.assertEqual(played, [3, 4])
    self.assertEqual(bar.updates, [0, 3, 1, 1])
    _, episodes = run_cache.load_run(self.run_dir)
    self.assertLen(episodes, len(self.reference))
    for ours, theirs in zip(episodes, self.reference):  # Bitwise.
      self.assertEqual(ours.observations.keys(), theirs.observations.keys())
      for key, value in ours.observations.items():
        np.testing.assert_array_equal(value, theirs.observations[key])
      for field in ('actions', 'rewards', 'discounts'):
        np.testing.assert_array_equal(getattr(ours, field),
                                      getattr(theirs, field))
        self.assertEqual(getattr(ours, field).dtype, np.float32)
    self.assertEqual(metadata['runs'][0]['episode_returns'],
                     [e.episode_return for e in self.reference])
    # The finished run: its log in order, no checkpoint left.
    self.assertEqual(sorted(os.listdir(self.run_dir)),
                     ['episodes.csv', 'episodes.npz', 'run.json'])
    with open(os.path.join(self.run_dir, 'episodes.csv')) as f:
      lines = f.read().splitlines()
    self.assertEqual([int(line.split(',')[0]) for line in lines[1:]],
                     [0, 1, 2, 3, 4])

  def test_restored_agent_and_environment_are_those_saved(self):
    agent, environment = self._fresh_agent()
    episodes = run_checkpoint.restore(self.run_dir, agent, environment)
    count, state, variables, random_state = self.saved[-1]
    self.assertLen(episodes, count)
    _assert_same_state(self, agent.get_state(), state)
    self.assertEqual(state['replay/size'], 3 * (100 + 4))
    # Networks, targets, both Adams (steps, moments) and the learner's step.
    restored = _variables(agent)
    self.assertEqual(sorted(restored), sorted(variables))
    self.assertGreater(len(restored), 40)
    for name, value in variables.items():
      np.testing.assert_array_equal(restored[name], value, err_msg=name)
    ours = environment.task.random.get_state()
    self.assertEqual(ours[0], random_state[0])
    np.testing.assert_array_equal(ours[1], random_state[1])
    self.assertEqual(ours[2:], random_state[2:])

  def test_an_unreadable_checkpoint_is_refused_naming_its_file(self):
    agent, environment = self._fresh_agent()
    latest = os.path.join(self.run_dir, 'checkpoint-000003')
    pointer = os.path.join(self.run_dir, 'checkpoint.json')
    cases = [
        (os.path.join(latest, 'state.npz'), 'state.npz'),
        (os.path.join(latest, 'agent.data-00000-of-00001'), 'agent'),
        (pointer, 'checkpoint.json'),
    ]
    for damaged, named in cases:
      shutil.copy2(damaged, damaged + '.good')
      with open(damaged, 'r+b') as f:  # Cut short, as by a lost write.
        f.truncate(os.path.getsize(damaged) // 2)
      with self.assertRaises(errors.DatasetError) as raised:
        run_checkpoint.restore(self.run_dir, agent, environment)
      message = str(raised.exception)
      named_path = os.path.join(os.path.dirname(damaged), named)
      self.assertIn(f'Run checkpoint {named_path} cannot be restored',
                    message)
      self.assertIn(f'delete {pointer} to play this run again from its first '
                    'episode', message)
      self.assertNotIn('\n', message)
      os.replace(damaged + '.good', damaged)
    # Restored as it is now whole again; deleting the pointer starts over.
    self.assertLen(run_checkpoint.restore(self.run_dir, agent, environment),
                   3)
    os.remove(pointer)
    self.assertEqual(run_checkpoint.restore(self.run_dir, agent, environment),
                     [])
    self.assertEqual(run_checkpoint.saved_episodes(self.run_dir), 0)

  def test_a_save_cut_short_leaves_the_previous_checkpoint(self):
    # Killed during a save: the temporary directory half written, or the
    # next checkpoint renamed but not yet named by checkpoint.json.
    half = os.path.join(self.run_dir, 'checkpoint.tmp-12345')
    os.makedirs(half)
    with open(os.path.join(half, 'state.npz'), 'wb') as f:
      f.write(b'PK\x03\x04 half')
    shutil.copytree(os.path.join(self.run_dir, 'checkpoint-000003'),
                    os.path.join(self.run_dir, 'checkpoint-000004'))
    with open(os.path.join(self.run_dir, 'checkpoint.json.tmp'), 'w') as f:
      f.write('{"form')
    agent, environment = self._fresh_agent()
    episodes = run_checkpoint.restore(self.run_dir, agent, environment)
    self.assertLen(episodes, 3)
    np.testing.assert_array_equal(episodes[2].actions,
                                  self.reference[2].actions)
    # The next save keeps only itself.
    episodes.append(play.play_episode(environment, agent))
    run_checkpoint.save(self.run_dir, episodes, agent, environment)
    self.assertEqual(sorted(os.listdir(self.run_dir)),
                     ['checkpoint-000004', 'checkpoint.json', 'episodes.csv'])
    with open(os.path.join(self.run_dir, 'checkpoint.json')) as f:
      self.assertEqual(json.load(f), {'format': 1,
                                      'directory': 'checkpoint-000004',
                                      'episodes': 4})
    np.testing.assert_array_equal(episodes[3].actions,
                                  self.reference[3].actions)


if __name__ == '__main__':
  absltest.main()
