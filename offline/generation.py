"""Behaviour runs that produce a dataset: Acme's TF D4PG, or uniform random.

The paper's protocol (Appendix F): independent online D4PG runs on the task,
every episode of every whole run saved, so the data mixes poor and good
behaviour. One run here is one `run_episodes` call; it returns every episode
it played.
"""

import time
from typing import Callable, List, Optional

import numpy as np

from offline import rlu_format
from offline import specs

BEHAVIOURS = ('d4pg', 'random')
# The D4PG settings measured on cartpole_swingup (ARCHITECTURE.md).
D4PG_LAYERS = (256, 256)
D4PG_SIGMA = 0.3
D4PG_SAMPLES_PER_INSERT = 32.0
D4PG_MIN_REPLAY = 1000
D4PG_VMIN, D4PG_VMAX, D4PG_ATOMS = 0.0, 100.0, 51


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
                    samples_per_insert: float = D4PG_SAMPLES_PER_INSERT):
  """Acme's single-process TF D4PG agent with the measured settings.

  `samples_per_insert` / 256 (Acme's batch size) is the learner updates per
  environment step: 32 learns cartpole_swingup within 100 episodes; harder
  tasks need more updates per step.
  """
  # pylint: disable=g-import-not-at-top
  import acme
  from acme.agents.tf import d4pg
  from acme.tf import networks
  from acme.tf import utils as tf2_utils
  from acme.utils import loggers
  import sonnet as snt
  import tensorflow as tf
  # pylint: enable=g-import-not-at-top
  tf.random.set_seed(seed)
  env_spec = acme.make_environment_spec(environment)
  action_spec = env_spec.actions
  policy_network = snt.Sequential([
      networks.LayerNormMLP(D4PG_LAYERS, activate_final=True),
      networks.NearZeroInitializedLinear(int(np.prod(action_spec.shape))),
      networks.TanhToSpec(action_spec),
  ])
  critic_network = snt.Sequential([
      networks.CriticMultiplexer(),
      networks.LayerNormMLP(D4PG_LAYERS, activate_final=True),
      networks.DiscreteValuedHead(D4PG_VMIN, D4PG_VMAX, D4PG_ATOMS),
  ])
  policy_optimizer = snt.optimizers.Adam(1e-4)
  critic_optimizer = snt.optimizers.Adam(1e-4)
  agent = d4pg.D4PG(
      environment_spec=env_spec,
      policy_network=policy_network,
      critic_network=critic_network,
      observation_network=tf2_utils.batch_concat,
      policy_optimizer=policy_optimizer,
      critic_optimizer=critic_optimizer,
      sigma=D4PG_SIGMA,
      samples_per_insert=samples_per_insert,
      min_replay_size=D4PG_MIN_REPLAY,
      logger=loggers.NoOpLogger(),
      checkpoint=False)
  # Sonnet 2.0.2's Adam creates its slots on first use; inside the learner's
  # tf.function under TF 2.8 that fails ("out of scope"), so create them now.
  # pylint: disable=protected-access
  policy_optimizer._initialize(policy_network.trainable_variables)
  critic_optimizer._initialize(critic_network.trainable_variables)
  # pylint: enable=protected-access
  return agent


def run_episodes(task: str,
                 behaviour: str,
                 num_episodes: int,
                 seed: int,
                 time_limit: Optional[float] = None,
                 on_episode: Optional[Callable[[int, float, int, float],
                                               None]] = None,
                 samples_per_insert: float = D4PG_SAMPLES_PER_INSERT
                ) -> List[rlu_format.Episode]:
  """Plays one whole behaviour run and returns all its episodes.

  Args:
    task: RL Unplugged task name.
    behaviour: 'd4pg' (learns online while acting) or 'random'.
    num_episodes: episodes in the run.
    seed: seed of the environment and of the agent (below 1_000_000).
    time_limit: episode length in seconds (None: the task's 1000 steps).
    on_episode: called after each episode with (index, return, number of
      transitions, seconds).
    samples_per_insert: D4PG's replay ratio (see `make_d4pg_agent`).

  Returns:
    The episodes in the order played.
  """
  if behaviour not in BEHAVIOURS:
    raise ValueError(f'Unknown behaviour {behaviour!r}; use one of '
                     f'{", ".join(BEHAVIOURS)}.')
  environment = specs.make_environment(task, seed=seed, time_limit=time_limit)
  spec = specs.task_spec(task)
  if behaviour == 'd4pg':
    agent = make_d4pg_agent(environment, seed, samples_per_insert)
  else:
    agent = RandomActor(spec.action_size, seed)
  episodes = []
  for index in range(num_episodes):
    start = time.time()
    timestep = environment.reset()
    agent.observe_first(timestep)
    observations = {k: [np.asarray(v, np.float32).ravel()]
                    for k, v in timestep.observation.items()}
    actions, rewards, discounts = [], [], []
    while not timestep.last():
      action = np.asarray(agent.select_action(timestep.observation),
                          np.float32)
      timestep = environment.step(action)
      agent.observe(action, next_timestep=timestep)
      agent.update()
      for k, v in timestep.observation.items():
        observations[k].append(np.asarray(v, np.float32).ravel())
      actions.append(action)
      rewards.append(timestep.reward)
      discounts.append(timestep.discount)
    episode = rlu_format.Episode(
        observations={k: np.stack(v) for k, v in observations.items()},
        actions=np.clip(np.stack(actions), -1., 1.).astype(np.float32),
        rewards=np.asarray(rewards, np.float32),
        discounts=np.asarray(discounts, np.float32))
    episodes.append(episode)
    if on_episode is not None:
      on_episode(index, episode.episode_return, episode.num_transitions,
                 time.time() - start)
  return episodes
