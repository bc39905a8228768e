"""Generation: subsampled runs, episode view, layout, resume, cache, CLI."""

import collections
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from unittest import mock

from absl.testing import absltest
import numpy as np
import pytest
import tensorflow as tf

from offline.generation import assembly
from offline import dataset as dataset_lib
from offline.generation import dataset_cache
from offline import environments
from offline import errors
from offline.generation import play
from offline.generation import config as generation_config
from offline.generation import runs as generation_runs
from offline.generation import cli as make_dataset
from offline import rlu_format
from offline.generation import run_cache
from offline.generation import run_checkpoint
from offline import observations
from offline.generation import synchronous_d4pg

TASK = 'cartpole_swingup'
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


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


def _in_this_process(config, runs, run_dirs, bar, jobs, checkpoint_seconds):
  """generation_runs.play_runs_in_processes, but here (so mocks apply)."""
  del jobs
  for run in runs:
    generation_runs.play_run(config, run, run_dirs[run], bar,
                             checkpoint_seconds)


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
          kept, observations.flatten_observation(
              {k: v[0] for k, v in episode.observations.items()}))
    # Each initial state is the seeded environment's reset state.
    env = environments.make_environment(TASK, seed=7, time_limit=0.1)
    np.testing.assert_allclose(
        ev.initial_observations[0],
        observations.flatten_observation(env.reset().observation), rtol=1e-6)

  def test_runs_in_parallel_processes_make_the_same_dataset(self):
    serial = assembly.make_dataset(_tiny(), self.out, progress=False)
    parallel = assembly.make_dataset(
        _tiny(), os.path.join(self.tmp, 'parallel'), progress=True, jobs=2)
    np.testing.assert_allclose(parallel['episode_returns'],
                               serial['episode_returns'], rtol=1e-6)
    self.assertEqual([r['seed'] for r in parallel['runs']], [7, 8])

  def test_replay_ratio_names_the_run_and_reaches_the_agent(self):
    # D4PG run names carry the generator's version: runs cached by the old
    # (Reverb) generator are never reused.
    self.assertEqual(_tiny(behaviour='d4pg').run_name(0),
                     'run00-d4pg-v2-seed7-4ep-tl0.1')
    config = _tiny(behaviour='d4pg', samples_per_insert=64.0,
                   min_replay_size=300)
    self.assertEqual(config.run_name(0),
                     'run00-d4pg-v2-seed7-4ep-tl0.1-spi64-mr300')
    # cheetah_run's defaults: longer runs, twice the updates per step.
    self.assertEqual(
        generation_config.GenerationConfig(task='cheetah_run').run_name(2),
        'run02-d4pg-v2-seed2-150ep-spi64')
    with self.assertRaisesRegex(ValueError, 'samples_per_insert'):
      _tiny(samples_per_insert=0.0).validate()
    with self.assertRaisesRegex(ValueError, 'min_replay_size'):
      _tiny(min_replay_size=0).validate()
    seen, real = [], play.run_episodes

    def random_instead(task, behaviour, num_episodes, samples_per_insert,
                       min_replay_size, **kwargs):
      seen.append((behaviour, samples_per_insert, min_replay_size))
      return real(task, 'random', num_episodes, **kwargs)

    with mock.patch.object(play, 'run_episodes', random_instead), \
        mock.patch.object(generation_runs, 'play_runs_in_processes',
                          _in_this_process):
      assembly.make_dataset(config, self.out, progress=False)
    self.assertEqual(seen, [('d4pg', 64.0, 300)] * 2)

  def test_finished_runs_are_reused_after_a_crash(self):
    real = play.run_episodes
    calls = []

    def crash_on_second_run(*args, **kwargs):
      calls.append(kwargs['seed'])
      if len(calls) == 2:
        raise KeyboardInterrupt
      return real(*args, **kwargs)

    with mock.patch.object(play, 'run_episodes', crash_on_second_run):
      with self.assertRaises(KeyboardInterrupt):
        assembly.make_dataset(_tiny(), self.out, progress=False, jobs=1)
    self.assertFalse(os.path.exists(self.out))  # no half dataset
    runs = run_cache.runs_dir(self.out)
    self.assertTrue(run_cache.is_finished(
        os.path.join(runs, _tiny().run_name(0))))
    # The unfinished run's directory holds its log only (random runs are not
    # checkpointed).
    self.assertFalse(run_cache.is_finished(
        os.path.join(runs, _tiny().run_name(1))))
    self.assertEqual(os.listdir(os.path.join(runs, _tiny().run_name(1))),
                     ['episodes.csv'])

    calls.clear()
    with mock.patch.object(play, 'run_episodes',
                           lambda *a, **k: calls.append(k['seed']) or real(
                               *a, **k)):
      assembly.make_dataset(_tiny(), self.out, progress=False, jobs=1)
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
                     ['lock', 'run00-random-seed7-4ep-tl0.1',
                      'run01-random-seed8-4ep-tl0.1'])
    for name in set(os.listdir(runs)) - {'lock'}:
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

  def test_a_second_generation_of_one_output_is_refused(self):
    # One generation holds the output's lock; a second is refused in one
    # sentence naming the holder, and nothing of the output is written.
    with run_cache.locked(self.out):
      with self.assertRaises(errors.DatasetError) as raised:
        assembly.make_dataset(_tiny(), self.out, progress=False)
      message = str(raised.exception)
      self.assertIn(f'{self.out!r} is being generated by process '
                    f'{os.getpid()}', message)
      self.assertIn('choose another --output', message)
      self.assertNotIn('\n', message)
      self.assertFalse(os.path.exists(self.out))
    # A holder killed outright leaves no stale lock: the kernel drops it.
    holder = subprocess.Popen(
        [sys.executable, '-c',
         'import sys, time\n'
         'from offline.generation import run_cache\n'
         'with run_cache.locked(sys.argv[1]):\n'
         '  print("held", flush=True)\n'
         '  time.sleep(60)\n', self.out],
        stdout=subprocess.PIPE, text=True)
    self.assertEqual(holder.stdout.readline().strip(), 'held')
    with self.assertRaises(errors.DatasetError):
      assembly.make_dataset(_tiny(), self.out, progress=False)
    holder.kill()
    holder.wait()
    holder.stdout.close()
    metadata = assembly.make_dataset(_tiny(), self.out, progress=False)
    self.assertEqual(metadata['episodes'], 4)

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
    # A default dataset from the old (Reverb, unreproducible) D4PG generator
    # is not current, so it is made again; random runs always are.
    self.assertTrue(dataset_cache.is_current(path))
    with open(os.path.join(path, 'metadata.json')) as f:
      metadata = json.load(f)
    for run in metadata['runs']:
      run['behaviour'] = 'd4pg'
    with open(os.path.join(path, 'metadata.json'), 'w') as f:
      json.dump(metadata, f)
    self.assertFalse(dataset_cache.is_current(path))
    for run in metadata['runs']:
      run['generator'] = play.D4PG_GENERATOR
    with open(os.path.join(path, 'metadata.json'), 'w') as f:
      json.dump(metadata, f)
    self.assertTrue(dataset_cache.is_current(path))
    del metadata['runs'][0]['generator']
    with open(os.path.join(path, 'metadata.json'), 'w') as f:
      json.dump(metadata, f)
    with mock.patch.dict(os.environ, {'OHS_CACHE': self.tmp}):
      self.assertEqual(dataset_cache.ensure_default_dataset(
          TASK, progress=False, behaviour='random', episodes=2, runs=1,
          time_limit=0.05), path)  # made again, over the stale one
    self.assertTrue(dataset_cache.is_current(path))

  def test_bad_configs_are_refused(self):
    with self.assertRaisesRegex(ValueError, 'ground truth uses seeds'):
      _tiny(seed=999_999).validate()
    with self.assertRaisesRegex(ValueError, 'too few'):
      _tiny(episodes_per_run=1).validate()
    with self.assertRaisesRegex(ValueError, 'ohs-dataset-info --list_tasks'):
      _tiny(task='pong').validate()
    # D4PG runs are long enough to learn by default.
    self.assertEqual(_tiny(behaviour='d4pg',
                           episodes_per_run=None).run_episodes(), 100)

  @pytest.mark.heavy
  def test_d4pg_run_learns_with_acme_schedule(self):
    # 3 x 600 steps: past min_replay_size (1000), so the learner steps too
    # (under TF 2.8 that step fails unless the Adam slots exist beforehand),
    # on Acme's schedule: at step 1000 and every 8 steps after, to 1800.
    seen, agents = [], []
    make = play.make_d4pg_agent
    with mock.patch.object(play, 'make_d4pg_agent',
                           lambda *a, **k: agents.append(make(*a, **k)) or
                           agents[-1]):
      episodes = play.run_episodes(
          TASK, 'd4pg', 3, seed=3, time_limit=6.,
          on_episode=lambda i, r, n, s: seen.append(n))
    self.assertEqual(seen, [600, 600, 600])
    (agent,) = agents
    # pylint: disable=protected-access
    self.assertEqual(int(agent.learner._num_steps.numpy()), 101)
    self.assertEqual(agent.learner._counter.get_counts()['steps'], 101)
    # pylint: enable=protected-access
    # Acme's n-step adder's count: T + n - 1 transitions an episode.
    self.assertEqual(agent.replay_size, 3 * (600 + 4))
    actions = np.concatenate([e.actions for e in episodes])
    self.assertLessEqual(np.abs(actions).max(), 1.)
    self.assertGreater(actions.std(), 0.1)  # exploration noise sigma 0.3

  def test_n_step_transitions_are_those_of_acmes_adder(self):
    # pylint: disable=g-import-not-at-top
    import dm_env
    import reverb
    from acme import specs as acme_specs
    from acme.adders import reverb as adders
    # pylint: enable=g-import-not-at-top
    spec = acme_specs.EnvironmentSpec(
        observations=collections.OrderedDict(
            position=acme_specs.Array((3,), np.float32),
            velocity=acme_specs.Array((2,), np.float32)),
        actions=acme_specs.BoundedArray((1,), np.float32, -1., 1.),
        rewards=acme_specs.Array((), np.float32),
        discounts=acme_specs.BoundedArray((), np.float32, 0., 1.))
    table = reverb.Table(
        'replay', sampler=reverb.selectors.Fifo(),
        remover=reverb.selectors.Fifo(), max_size=1000, max_times_sampled=1,
        rate_limiter=reverb.rate_limiters.MinSize(1),
        signature=adders.NStepTransitionAdder.signature(spec))
    server = reverb.Server([table], port=None)
    self.addCleanup(server.stop)
    client = reverb.Client(f'localhost:{server.port}')
    adder = adders.NStepTransitionAdder(
        client=client, n_step=synchronous_d4pg.N_STEP,
        discount=synchronous_d4pg.DISCOUNT,
        priority_fns={'replay': lambda x: 1.})
    rng = np.random.default_rng(0)

    def observation():
      return collections.OrderedDict(
          position=rng.normal(size=3).astype(np.float32),
          velocity=rng.normal(size=2).astype(np.float32))

    flat = synchronous_d4pg.SynchronousD4PG.flat
    # Longer and shorter than n; ending in a terminal or a time limit; an
    # inner discount below one.
    for length, terminal in ((12, True), (3, False), (5, True), (7, False)):
      obs = observation()
      adder.add_first(dm_env.restart(obs))
      observations, actions, rewards, discounts = [flat(obs)], [], [], []
      for t in range(length):
        action = rng.uniform(-1, 1, (1,)).astype(np.float32)
        obs, reward = observation(), np.float32(rng.uniform())
        if t < length - 1:
          step = dm_env.transition(reward, obs,
                                   np.float32(0.7 if t == 2 else 1.))
        else:
          step = (dm_env.termination if terminal else dm_env.truncation)(
              reward, obs)
          step = step._replace(discount=np.float32(step.discount))
        adder.add(action, step)
        observations.append(flat(obs))
        actions.append(action)
        rewards.append(reward)
        discounts.append(step.discount)
      ours = synchronous_d4pg.transitions_of(observations, actions, rewards,
                                             discounts)
      self.assertLen(ours, length + min(length, synchronous_d4pg.N_STEP) - 1)
      for o, a, r, d, n in ours:
        theirs = next(client.sample(
            'replay', emit_timesteps=False,
            unpack_as_table_signature=True)).data
        np.testing.assert_array_equal(o, flat(theirs.observation))
        np.testing.assert_array_equal(a, theirs.action)
        self.assertEqual(r, theirs.reward)  # bitwise, float32
        self.assertEqual(d, theirs.discount)
        np.testing.assert_array_equal(n, flat(theirs.next_observation))
      self.assertEqual(client.server_info()['replay'].current_size, 0)

  def test_replay_is_fifo_and_sampled_by_its_seed(self):
    def fill(seed):
      replay = synchronous_d4pg.ReplayBuffer(
          4, 2, 1, np.random.SeedSequence(seed))
      for i in range(6):
        replay.add(np.full(2, i), np.full(1, i), i, 1., np.full(2, i + 1))
      return replay
    replay = fill(0)
    self.assertLen(replay, 4)
    observation, _, reward, _, _ = replay.sample(64)
    self.assertEqual(set(reward.tolist()), {2., 3., 4., 5.})  # 0, 1 evicted
    np.testing.assert_array_equal(observation[:, 0], reward)
    np.testing.assert_array_equal(fill(0).sample(64)[2], reward)
    self.assertFalse(np.array_equal(fill(1).sample(64)[2], reward))

  def test_cli_writes_dataset_and_refuses_bad_flags(self):
    env = dict(os.environ, OHS_CACHE=self.tmp)
    cmd = [sys.executable, '-m', 'offline.generation.cli', f'--output={self.out}',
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



def _children(pid):
  kids = []
  for tid in os.listdir(f'/proc/{pid}/task'):
    with open(f'/proc/{pid}/task/{tid}/children') as f:
      kids.extend(int(k) for k in f.read().split())
  return kids


def _cmdline(pid):
  try:
    with open(f'/proc/{pid}/cmdline', 'rb') as f:
      return f.read().decode(errors='replace')
  except OSError:
    return ''


def _alive(pid):
  """True while `pid` runs (a zombie, not yet reaped, has ended)."""
  try:
    with open(f'/proc/{pid}/stat') as f:
      return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
  except OSError:
    return False


def _cli(output, *flags, **popen_kwargs):
  """`ohs-make-dataset` on a tiny D4PG setting that still learns.

  Two runs of 4 episodes of 100 steps, 2 kept from each; learner steps from
  step 256 on (min_replay_size), every 8 steps: 19 updates a run.
  """
  cmd = [sys.executable, '-m', 'offline.generation.cli', f'--output={output}',
         '--behaviour=d4pg', '--runs=2', '--episodes=4', '--episodes_per_run=4',
         '--time_limit=1', '--min_replay_size=256', '--shards=2',
         '--noprogress'] + list(flags)
  # A shell without job control starts background processes with SIGINT
  # ignored, and children inherit that: give the CLI Ctrl-C as a terminal
  # would, however this test process was started.
  popen_kwargs.setdefault('preexec_fn', _default_sigint)
  return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, **popen_kwargs)


def _default_sigint():
  signal.signal(signal.SIGINT, signal.SIG_DFL)


def _finish(process, timeout=600):
  out, err = process.communicate(timeout=timeout)
  return process.returncode, out, err


def _shard_bytes(directory):
  return [open(p, 'rb').read() for p in rlu_format.find_shards(directory)]


@pytest.mark.slow
class DeterministicD4PGTest(absltest.TestCase):
  """The same command and seed make the same bytes, whatever --jobs."""

  @classmethod
  def setUpClass(cls):
    super().setUpClass()
    cls.tmp = tempfile.mkdtemp(prefix='ohs_offline_det_')
    cls.dirs = {name: os.path.join(cls.tmp, name)
                for name in ('jobs1', 'jobs2', 'again', 'seed4')}
    # Side by side where the cores allow; each run has its own process.
    processes = {
        'jobs1': _cli(cls.dirs['jobs1'], '--seed=3', '--jobs=1'),
        'jobs2': _cli(cls.dirs['jobs2'], '--seed=3', '--jobs=2'),
    }
    cls.results = {k: _finish(p) for k, p in processes.items()}
    processes = {
        'again': _cli(cls.dirs['again'], '--seed=3'),
        'seed4': _cli(cls.dirs['seed4'], '--seed=4'),
    }
    cls.results.update({k: _finish(p) for k, p in processes.items()})

  @classmethod
  def tearDownClass(cls):
    shutil.rmtree(cls.tmp, ignore_errors=True)
    super().tearDownClass()

  def _metadata(self, name):
    code, _, err = self.results[name]
    self.assertEqual(code, 0, err)
    with open(os.path.join(self.dirs[name], 'metadata.json')) as f:
      return json.load(f)

  def test_same_seed_twice_gives_identical_bytes_and_returns(self):
    first, again = self._metadata('jobs1'), self._metadata('again')
    self.assertEqual(again['episode_returns'], first['episode_returns'])
    for a, b in zip(first['runs'], again['runs']):
      self.assertEqual(a['episode_returns'], b['episode_returns'])
      self.assertEqual(a['generator'], play.D4PG_GENERATOR)
    self.assertEqual(_shard_bytes(self.dirs['again']),
                     _shard_bytes(self.dirs['jobs1']))
    # Each run's last episode (kept) follows learner steps (from step 256).
    self.assertEqual(first['runs'][0]['kept_episodes'], [0, 3])

  def test_jobs_do_not_change_the_dataset(self):
    self.assertEqual(self._metadata('jobs2')['episode_returns'],
                     self._metadata('jobs1')['episode_returns'])
    self.assertEqual(_shard_bytes(self.dirs['jobs2']),
                     _shard_bytes(self.dirs['jobs1']))

  def test_another_seed_gives_other_returns(self):
    first, other = self._metadata('jobs1'), self._metadata('seed4')
    self.assertEqual([r['seed'] for r in other['runs']], [4, 5])
    # Run 1 of seed 3 and run 0 of seed 4 share seed 4: the same run.
    self.assertEqual(other['runs'][0]['episode_returns'],
                     first['runs'][1]['episode_returns'])
    self.assertNotEqual(other['runs'][1]['episode_returns'],
                        first['runs'][0]['episode_returns'])
    self.assertNotEqual(other['episode_returns'], first['episode_returns'])

  def test_resume_after_an_interrupt_gives_the_same_dataset(self):
    output = os.path.join(self.tmp, 'resumed')
    runs = run_cache.runs_dir(output)
    config = generation_config.GenerationConfig(
        task=TASK, episodes=4, runs=2, episodes_per_run=4, time_limit=1.,
        seed=3, num_shards=2, min_replay_size=256)
    first_run = os.path.join(runs, config.run_name(0))
    second_run = os.path.join(runs, config.run_name(1))
    process = _cli(output, '--seed=3', '--jobs=1')
    # Interrupt (Ctrl-C) once the first run is cached and the second started.
    deadline = time.time() + 300
    while not os.path.exists(os.path.join(second_run,
                                          generation_runs.LOG_FILE)):
      self.assertIsNone(process.poll(), 'finished before the interrupt')
      self.assertLess(time.time(), deadline)
      time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    code, _, err = _finish(process)
    self.assertEqual(code, 130, err)
    self.assertFalse(os.path.exists(output))  # no half dataset
    self.assertTrue(run_cache.is_finished(first_run))
    self.assertFalse(run_cache.is_finished(second_run))
    code, _, err = _finish(_cli(output, '--seed=3', '--jobs=1'))
    self.assertEqual(code, 0, err)
    self.assertEqual(_shard_bytes(output), _shard_bytes(self.dirs['jobs1']))
    self.assertEqual(sorted(os.listdir(second_run)),
                     ['episodes.csv', 'episodes.npz', 'run.json'])

  def test_a_pool_with_more_runs_than_jobs_ends(self):
    # 3 runs on 2 processes (the default on 2 cores): the pool starts the
    # third run's process, and idle ones after it, from its worker-handler
    # thread. A parent-death signal tied to that thread (PR_SET_PDEATHSIG)
    # killed an idle worker holding the task queue's lock when the thread
    # ended in Pool.terminate, and the generation hung after its last run.
    script = textwrap.dedent("""
        import time
        from offline.generation import runs as generation_runs
        with generation_runs.run_pool(2) as pool:
          pending = [pool.apply_async(time.sleep, (4,)) for _ in range(3)]
          while not all(p.ready() for p in pending):
            time.sleep(0.2)
        print('ended')
        """)
    process = subprocess.Popen([sys.executable, '-c', script], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
    try:
      out, err = process.communicate(timeout=240)
    except subprocess.TimeoutExpired:
      os.killpg(process.pid, signal.SIGKILL)  # The pool's workers too.
      process.communicate()
      self.fail('the pool did not end 240 s after its 3 runs were started')
    self.assertEqual(process.returncode, 0, err[-2000:])
    self.assertIn('ended', out)

  def test_run_processes_die_with_the_command(self):
    # SIGKILL of the command alone (not its process group): its run
    # processes must not play on beside the next generation of the output.
    # Runs of 1000 episodes (minutes), so a run process that outlived the
    # command would still be playing when the test looks.
    output = os.path.join(self.tmp, 'orphans')
    first_run = os.path.join(run_cache.runs_dir(output),
                             generation_config.GenerationConfig(
                                 task=TASK, episodes=4, runs=2,
                                 episodes_per_run=1000, time_limit=1., seed=3,
                                 num_shards=2, min_replay_size=256
                             ).run_name(0))
    process = _cli(output, '--seed=3', '--jobs=2', '--checkpoint_seconds=0',
                   '--episodes_per_run=1000')
    deadline = time.time() + 300
    while generation_runs._episodes_logged(first_run)[0] < 1:
      self.assertIsNone(process.poll(), 'finished before the kill')
      self.assertLess(time.time(), deadline)
      time.sleep(0.05)
    workers = [pid for pid in _children(process.pid)
               if 'resource_tracker' not in _cmdline(pid)]
    self.assertLen(workers, 2)
    process.kill()
    process.wait()  # Not communicate(): a surviving child holds its pipes.
    process.stdout.close()
    process.stderr.close()
    deadline = time.time() + 30
    while any(_alive(pid) for pid in workers):
      self.assertLess(time.time(), deadline, 'a run process outlived it')
      time.sleep(0.1)

  def test_a_run_killed_mid_run_resumes_within_it_to_the_same_bytes(self):
    # SIGKILL of the command and its run process, as the end of a session:
    # the first run resumes from its latest checkpoint (one after every
    # episode here), not from its start.
    output = os.path.join(self.tmp, 'killed')
    config = generation_config.GenerationConfig(
        task=TASK, episodes=4, runs=2, episodes_per_run=4, time_limit=1.,
        seed=3, num_shards=2, min_replay_size=256)
    first_run = os.path.join(run_cache.runs_dir(output), config.run_name(0))
    log = os.path.join(first_run, generation_runs.LOG_FILE)
    process = _cli(output, '--seed=3', '--jobs=1', '--checkpoint_seconds=0',
                   start_new_session=True)
    deadline = time.time() + 300
    while run_checkpoint.saved_episodes(first_run) < 2:
      self.assertIsNone(process.poll(), 'finished before the kill')
      self.assertLess(time.time(), deadline)
      time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)
    code, _, err = _finish(process)
    self.assertEqual(code, -signal.SIGKILL, err)
    self.assertFalse(run_cache.is_finished(first_run))
    saved = run_checkpoint.saved_episodes(first_run)
    self.assertIn(saved, (2, 3))  # 3 if it saved again before it died.
    with open(log) as f:
      restored_lines = f.read().splitlines()[:1 + saved]
    code, _, err = _finish(_cli(output, '--seed=3', '--jobs=1'))
    self.assertEqual(code, 0, err)
    self.assertEqual(_shard_bytes(output), _shard_bytes(self.dirs['jobs1']))
    # The restored episodes were not played again: their log lines (and
    # their first play's seconds) are kept, the rest follow in order.
    with open(log) as f:
      lines = f.read().splitlines()
    self.assertEqual(lines[:1 + saved], restored_lines)
    self.assertEqual([int(line.split(',')[0]) for line in lines[1:]],
                     [0, 1, 2, 3])
    self.assertEqual(sorted(os.listdir(first_run)),
                     ['episodes.csv', 'episodes.npz', 'run.json'])


if __name__ == '__main__':
  absltest.main()
