"""Behaviour runs that produce a dataset: D4PG (Acme's learner), or random.

The paper's protocol (Appendix F): independent online D4PG runs on the task,
every episode of every whole run saved, so the data mixes poor and good
behaviour. One run here is one `run_episodes` call; it returns every episode
it played. D4PG runs use `offline.generation.synchronous_d4pg`: Acme's D4PG learner and
behaviour policy with a synchronous, seeded replay, so a run is a function of
its seed. Given its run directory, a D4PG run checkpoints itself between
episodes and resumes from its latest checkpoint (`offline.generation.run_checkpoint`),
bitwise the run played uninterrupted; random runs replay from their start.
Pixel tasks (camera frames kept uint8) play 'random' only: no online learner
runs on their pixels on 2 cores, so their generated datasets exercise the
pipeline and are not for results (cartpole_swingup_pixels can instead render
a state dataset's episodes, `offline.generation.rendering`).
`ACME_REFERENCE` ('d4pg_acme', not a dataset behaviour) is Acme's
own single-process agent with Reverb, as generation used before; it is kept
for the benchmark that compares the two (benchmarks/generation_speed.py) and
is not reproducible from run to run.
"""

import time
from typing import Callable, List, Optional

import numpy as np

from offline import environments
from offline import rlu_format
from offline.generation import run_checkpoint
from offline import specs
from offline.generation import synchronous_d4pg

BEHAVIOURS = ('d4pg', 'random')
ACME_REFERENCE = 'd4pg_acme'
# The version of the D4PG run generator: part of a run's cache name, so runs
# made by an earlier generator are never reused for this one's.
D4PG_GENERATOR = 'v2'
# The D4PG settings measured on cartpole_swingup (ARCHITECTURE.md).
D4PG_LAYERS = synchronous_d4pg.LAYERS
D4PG_SIGMA = synchronous_d4pg.SIGMA
D4PG_SAMPLES_PER_INSERT = synchronous_d4pg.SAMPLES_PER_INSERT
D4PG_MIN_REPLAY = synchronous_d4pg.MIN_REPLAY
D4PG_VMIN = synchronous_d4pg.VMIN
D4PG_VMAX = synchronous_d4pg.VMAX
D4PG_ATOMS = synchronous_d4pg.ATOMS


class RandomActor:
  """Uniform random actions in [-1, 1]; learns nothing."""

  def __init__(self, action_size: int, seed: int):
    self._size = action_size
    self._rng = np.random.default_rng(seed)

  def select_action(self, observation):
    del observation
    return self._rng.uniform(-1., 1., size=(self._size,)).astype(np.float32)

  def observe_first(self, timestep):
    pass

  def observe(self, action, next_timestep):
    pass

  def update(self):
    pass


def make_d4pg_agent(environment, seed: int,
                    samples_per_insert: float = D4PG_SAMPLES_PER_INSERT,
                    min_replay_size: Optional[int] = None):
  """The synchronous D4PG agent with the measured settings.

  `samples_per_insert` / 256 (Acme's batch size) is the learner updates per
  environment step: 32 learns cartpole_swingup within 100 episodes; harder
  tasks need more updates per step.
  """
  return synchronous_d4pg.make_agent(environment, seed, samples_per_insert,
                                     min_replay_size)


def make_acme_d4pg_agent(environment, seed: int,
                         samples_per_insert: float = D4PG_SAMPLES_PER_INSERT,
                         min_replay_size: Optional[int] = None):
  """Acme's single-process TF D4PG agent (Reverb replay): the old generator.

  Its learner samples Reverb asynchronously, so its runs differ from one
  process to the next; kept as the reference of benchmarks/generation_speed.py.
  """
  # pylint: disable=g-import-not-at-top
  import acme
  from acme.agents.tf import d4pg
  from acme.tf import utils as tf2_utils
  from acme.utils import loggers
  import sonnet as snt
  import tensorflow as tf
  # pylint: enable=g-import-not-at-top
  tf.random.set_seed(seed)
  env_spec = acme.make_environment_spec(environment)
  policy_network, critic_network = synchronous_d4pg.make_networks(
      env_spec.actions)
  policy_optimizer = snt.optimizers.Adam(synchronous_d4pg.LEARNING_RATE)
  critic_optimizer = snt.optimizers.Adam(synchronous_d4pg.LEARNING_RATE)
  agent = d4pg.D4PG(
      environment_spec=env_spec,
      policy_network=policy_network,
      critic_network=critic_network,
      observation_network=tf2_utils.batch_concat,
      policy_optimizer=policy_optimizer,
      critic_optimizer=critic_optimizer,
      sigma=D4PG_SIGMA,
      samples_per_insert=samples_per_insert,
      min_replay_size=(D4PG_MIN_REPLAY if min_replay_size is None
                       else min_replay_size),
      logger=loggers.NoOpLogger(),
      checkpoint=False)
  # The Adam slots, once the variables exist (see synchronous_d4pg).
  # pylint: disable=protected-access
  policy_optimizer._initialize(policy_network.trainable_variables)
  critic_optimizer._initialize(critic_network.trainable_variables)
  # pylint: enable=protected-access
  return agent


def _stored(value) -> np.ndarray:
  """A step's observation as stored: uint8 frames as they are, else flat
  float32."""
  value = np.asarray(value)
  if value.dtype == np.uint8:
    return value
  return np.asarray(value, np.float32).ravel()


def run_episodes(task: str,
                 behaviour: str,
                 num_episodes: int,
                 seed: int,
                 time_limit: Optional[float] = None,
                 on_episode: Optional[Callable[[int, float, int, float],
                                               None]] = None,
                 samples_per_insert: float = D4PG_SAMPLES_PER_INSERT,
                 min_replay_size: Optional[int] = None,
                 checkpoint_dir: Optional[str] = None,
                 checkpoint_seconds: float = run_checkpoint.DEFAULT_SECONDS
                ) -> List[rlu_format.Episode]:
  """Plays one whole behaviour run and returns all its episodes.

  Args:
    task: RL Unplugged task name.
    behaviour: 'd4pg' (learns online while acting), 'random', or
      ACME_REFERENCE (benchmarks only).
    num_episodes: episodes in the run.
    seed: seed of the environment and of the agent (below 1_000_000).
    time_limit: episode length in seconds (None: the task's 1000 steps).
    on_episode: called after each episode played (not after those restored)
      with (index, return, number of transitions, seconds).
    samples_per_insert: D4PG's replay ratio (see `make_d4pg_agent`).
    min_replay_size: D4PG's environment steps before learning (None: 1000).
    checkpoint_dir: for 'd4pg', the run's directory: the run resumes from
      its checkpoint there, if any, and checkpoints itself there after an
      episode once `checkpoint_seconds` have passed since the last save (or
      the start), but not after its last episode. Other behaviours replay
      from their start.
    checkpoint_seconds: seconds of play between checkpoints (0: after every
      episode).

  Returns:
    The episodes in the order played (the restored ones first).
  """
  if behaviour not in BEHAVIOURS + (ACME_REFERENCE,):
    raise ValueError(f'Unknown behaviour {behaviour!r}; use one of '
                     f'{", ".join(BEHAVIOURS)}.')
  spec = specs.task_spec(task)
  if spec.has_images and behaviour != 'random':
    raise ValueError(
        f'--behaviour={behaviour} cannot play pixel task {task!r} (D4PG here '
        'learns from flat state); use --behaviour=random, or for '
        'cartpole_swingup_pixels --from_state_dataset to render a state '
        'dataset\'s episodes.')
  environment = environments.make_environment(task, seed=seed,
                                              time_limit=time_limit)
  if behaviour == 'd4pg':
    agent = make_d4pg_agent(environment, seed, samples_per_insert,
                            min_replay_size)
  elif behaviour == ACME_REFERENCE:
    agent = make_acme_d4pg_agent(environment, seed, samples_per_insert,
                                 min_replay_size)
  else:
    agent = RandomActor(spec.action_size, seed)
  if behaviour != 'd4pg':
    checkpoint_dir = None
  episodes = []
  if checkpoint_dir is not None:
    episodes = run_checkpoint.restore(checkpoint_dir, agent, environment)
  saved = time.time()
  for index in range(len(episodes), num_episodes):
    start = time.time()
    episode = play_episode(environment, agent)
    episodes.append(episode)
    if on_episode is not None:
      on_episode(index, episode.episode_return, episode.num_transitions,
                 time.time() - start)
    if (checkpoint_dir is not None and index + 1 < num_episodes and
        time.time() - saved >= checkpoint_seconds):
      run_checkpoint.save(checkpoint_dir, episodes, agent, environment)
      saved = time.time()
  return episodes


def play_episode(environment, agent) -> rlu_format.Episode:
  """Plays an episode from a reset; the agent observes and learns on the way."""
  timestep = environment.reset()
  agent.observe_first(timestep)
  observations = {k: [_stored(v)] for k, v in timestep.observation.items()}
  actions, rewards, discounts = [], [], []
  while not timestep.last():
    action = np.asarray(agent.select_action(timestep.observation),
                        np.float32)
    timestep = environment.step(action)
    agent.observe(action, next_timestep=timestep)
    agent.update()
    for k, v in timestep.observation.items():
      observations[k].append(_stored(v))
    actions.append(action)
    rewards.append(timestep.reward)
    discounts.append(timestep.discount)
  return rlu_format.Episode(
      observations={k: np.stack(v) for k, v in observations.items()},
      actions=np.clip(np.stack(actions), -1., 1.).astype(np.float32),
      rewards=np.asarray(rewards, np.float32),
      discounts=np.asarray(discounts, np.float32))
