"""Acme's D4PG, acting and learning in one thread: the same run every time.

Acme's single-process agent (`acme.agents.tf.d4pg.D4PG`) learns from a Reverb
table through a prefetching tf.data pipeline: its learner samples with
Reverb's unseeded uniform sampler, and which transitions are in the table when
it samples depends on thread timing, so two runs with the same seed drift
apart after the first learner steps. This agent keeps Acme's algorithm and
replaces only the plumbing around it:

* the learner is Acme's own `D4PGLearner` (its `_step`, unchanged), fed a
  batch as an argument instead of reading an iterator, and compiled once with
  XLA;
* replay is an in-process FIFO ring buffer sampled uniformly (with
  replacement, as Reverb's `Uniform` selector) by a seeded numpy generator;
* the transitions written to it are Acme's `NStepTransitionAdder`'s: n-step
  returns and discounts, the short transitions at both ends of an episode;
* learner steps follow Acme's `Agent` schedule exactly
  (`acme.agents.agent._calculate_num_learner_steps`): with the default 32
  samples per insert and batch 256, one step every 8 environment steps once
  1000 have been seen;
* the behaviour policy is D4PG's (`D4PGNetworks.make_policy`): the online
  policy, Gaussian noise of scale sigma, clipped to [-1, 1]; the network part
  is compiled once, the noise drawn from a seeded numpy generator.

Everything random is seeded from the run's seed: the network initialisers
(TensorFlow's global seed, eager), the exploration noise and the replay
sampling. With TensorFlow pinned to one thread and op determinism on
(`configure_tensorflow`), a run is a function of its seed on one machine and
software stack.

Between episodes the agent's whole state is what `checkpoint_objects` (the
learner's networks, target networks, Adam states and step counter, for a
`tf.train.Checkpoint`) and `get_state` (the replay's filled part, insert
position, size and sampler, the noise generator, the schedule's and the
learner's counters) return: the n-step accumulator is empty then, and no
TensorFlow op draws random numbers after the initialisers. An agent built
with the same seed and given both back (`offline.generation.run_checkpoint`) acts and
learns bitwise as the one that saved them, so a resumed run is still a
function of its seed.
"""

import copy
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

# The D4PG settings measured on cartpole_swingup (RESULTS.md); the rest are
# Acme's D4PG defaults, unchanged.
LAYERS = (256, 256)
SIGMA = 0.3
SAMPLES_PER_INSERT = 32.0
MIN_REPLAY = 1000
VMIN, VMAX, ATOMS = 0.0, 100.0, 51
BATCH_SIZE = 256
N_STEP = 5
DISCOUNT = 0.99
TARGET_UPDATE_PERIOD = 100
MAX_REPLAY = 1_000_000
LEARNING_RATE = 1e-4


def configure_tensorflow(threads: int = 1) -> bool:
  """Pins TensorFlow to `threads` threads with deterministic ops.

  Must run before TensorFlow executes its first op in the process (a spawned
  run process calls it first thing).

  Args:
    threads: intra- and inter-op threads.

  Returns:
    True when the thread counts were set; False when TensorFlow had already
    started with others (op determinism is still turned on).
  """
  import tensorflow as tf  # pylint: disable=g-import-not-at-top
  pinned = True
  try:
    tf.config.threading.set_intra_op_parallelism_threads(threads)
    tf.config.threading.set_inter_op_parallelism_threads(threads)
  except RuntimeError:  # The runtime is already initialised.
    pinned = (tf.config.threading.get_intra_op_parallelism_threads() ==
              threads and
              tf.config.threading.get_inter_op_parallelism_threads() ==
              threads)
  tf.config.experimental.enable_op_determinism()
  return pinned


def make_networks(action_spec):
  """D4PG's policy and distributional critic (Acme's TF D4PG example)."""
  # pylint: disable=g-import-not-at-top
  from acme.tf import networks
  import sonnet as snt
  # pylint: enable=g-import-not-at-top
  policy_network = snt.Sequential([
      networks.LayerNormMLP(LAYERS, activate_final=True),
      networks.NearZeroInitializedLinear(int(np.prod(action_spec.shape))),
      networks.TanhToSpec(action_spec),
  ])
  critic_network = snt.Sequential([
      networks.CriticMultiplexer(),
      networks.LayerNormMLP(LAYERS, activate_final=True),
      networks.DiscreteValuedHead(VMIN, VMAX, ATOMS),
  ])
  return policy_network, critic_network


def make_optimizers(policy_network, critic_network):
  """Adam(1e-4) for each, their slots created now (the variables must exist).

  Sonnet 2.0.2's Adam creates its slots on first use; inside the learner's
  tf.function under TF 2.8 that fails ("out of scope"), so create them first.
  """
  import sonnet as snt  # pylint: disable=g-import-not-at-top
  policy_optimizer = snt.optimizers.Adam(LEARNING_RATE)
  critic_optimizer = snt.optimizers.Adam(LEARNING_RATE)
  # pylint: disable=protected-access
  policy_optimizer._initialize(policy_network.trainable_variables)
  critic_optimizer._initialize(critic_network.trainable_variables)
  # pylint: enable=protected-access
  return policy_optimizer, critic_optimizer


class NStepTransitions:
  """The transitions Acme's `NStepTransitionAdder` writes, as numpy arrays.

  For an episode of T steps it yields T + n - 1 transitions: (s_0 -> s_k) for
  k = 1..n, then (s_{k-n} -> s_k) up to k = T, then (s_j -> s_T) for j = T-n+1
  .. T-1. Each carries the n-step return r_t + g d_t r_{t+1} + ... and the
  discount g^(len-1) d_t ... d_{t+len-1} (the learner applies one more g),
  computed in float32 in the adder's order.
  """

  def __init__(self, n_step: int, discount: float):
    self._n = n_step
    self._discount = np.float32(discount)
    self._observations: List[np.ndarray] = []
    self._actions: List[np.ndarray] = []
    self._rewards: List[np.float32] = []
    self._discounts: List[np.float32] = []
    self._first = 0

  def first(self, observation: np.ndarray) -> None:
    """Starts an episode at `observation` (flat float32)."""
    self._observations = [observation]
    self._actions, self._rewards, self._discounts = [], [], []
    self._first = 0

  def step(self, action: np.ndarray, reward, discount,
           observation: np.ndarray, last: bool) -> List[Tuple]:
    """Records one step; returns the transitions it completes.

    Args:
      action: the action taken.
      reward: the reward that followed it.
      discount: the environment's discount that followed it.
      observation: the observation it led to (flat float32).
      last: whether the episode ended with this step.

    Returns:
      (observation, action, reward, discount, next_observation) tuples.
    """
    if len(self._actions) >= self._n:
      self._first += 1
    self._actions.append(action)
    self._rewards.append(np.float32(reward))
    self._discounts.append(np.float32(discount))
    self._observations.append(observation)
    out = [self._transition(self._first, len(self._actions))]
    if last:
      for start in range(self._first + 1, len(self._actions)):
        out.append(self._transition(start, len(self._actions)))
      self._observations, self._actions = [], []
      self._rewards, self._discounts = [], []
    return out

  def _transition(self, start: int, end: int) -> Tuple:
    total_discount = np.float32(self._discounts[start])
    n_step_return = np.float32(self._rewards[start])
    for i in range(start + 1, end):
      total_discount = np.float32(total_discount * self._discount)
      n_step_return = np.float32(n_step_return +
                                 self._rewards[i] * total_discount)
      total_discount = np.float32(total_discount * self._discounts[i])
    return (self._observations[start], self._actions[start], n_step_return,
            total_discount, self._observations[end])

  @property
  def between_episodes(self) -> bool:
    """True after an episode's last step (or before the first episode)."""
    return not self._observations


class ReplayBuffer:
  """A FIFO ring buffer of flat transitions, sampled by a seeded generator.

  Uniform sampling with replacement over the stored transitions, as Reverb's
  `Uniform` selector (and Acme's `Fifo` remover once full).
  """

  FIELDS = ('observation', 'action', 'reward', 'discount', 'next_observation')

  def __init__(self, capacity: int, observation_size: int, action_size: int,
               seed: np.random.SeedSequence):
    self._capacity = capacity
    # np.empty: memory is committed only as the buffer fills.
    self._observation = np.empty((capacity, observation_size), np.float32)
    self._next_observation = np.empty((capacity, observation_size),
                                      np.float32)
    self._action = np.empty((capacity, action_size), np.float32)
    self._reward = np.empty((capacity,), np.float32)
    self._discount = np.empty((capacity,), np.float32)
    self._size = 0
    self._next = 0
    self._rng = np.random.default_rng(seed)

  def __len__(self) -> int:
    return self._size

  def add(self, observation, action, reward, discount, next_observation):
    i = self._next
    self._observation[i] = observation
    self._action[i] = action
    self._reward[i] = reward
    self._discount[i] = discount
    self._next_observation[i] = next_observation
    self._next = (i + 1) % self._capacity
    self._size = min(self._size + 1, self._capacity)

  def sample(self, batch_size: int) -> Tuple[np.ndarray, ...]:
    """(observation, action, reward, discount, next_observation) batches."""
    index = self._rng.integers(0, self._size, size=batch_size)
    return (self._observation[index], self._action[index],
            self._reward[index], self._discount[index],
            self._next_observation[index])

  def get_state(self) -> Dict[str, Any]:
    """The filled part of each array (views), insert position, size, sampler.

    The ring fills from index 0, so the filled part is the first `size` rows.
    """
    state = {name: getattr(self, '_' + name)[:self._size]
             for name in self.FIELDS}
    state.update(size=self._size, next=self._next,
                 rng=self._rng.bit_generator.state)
    return state

  def set_state(self, state: Dict[str, Any]) -> None:
    """Makes this buffer the one whose `get_state` gave `state`."""
    size = int(state['size'])
    if size > self._capacity:
      raise ValueError(f'A replay of {size} transitions does not fit in '
                       f'{self._capacity}.')
    for name in self.FIELDS:
      array = getattr(self, '_' + name)
      if state[name].shape != (size,) + array.shape[1:]:
        raise ValueError(f'Replay {name} of shape {state[name].shape} is not '
                         f'{size} rows of {array.shape[1:]}.')
      array[:size] = state[name]
    self._size, self._next = size, int(state['next'])
    self._rng.bit_generator.state = state['rng']


class _Feed:
  """Stands in for the learner's dataset iterator inside its compiled step.

  Acme's `D4PGLearner._step` calls `next(self._iterator).data`; traced inside
  our tf.function, this returns that function's batch argument.
  """

  def __init__(self):
    self.data = None

  def __iter__(self):
    return self

  def __next__(self):
    return self


class SynchronousD4PG:
  """D4PG that acts and learns in one thread (see the module docstring).

  The `acme.Actor` interface (`select_action`, `observe_first`, `observe`,
  `update`), like `acme.agents.tf.d4pg.D4PG`.
  """

  def __init__(self,
               environment_spec,
               seed: int,
               samples_per_insert: float = SAMPLES_PER_INSERT,
               min_replay_size: int = MIN_REPLAY,
               jit_compile: bool = True):
    """Builds the networks, the learner, the replay and the policy.

    Args:
      environment_spec: the `acme.specs.EnvironmentSpec` of the task (dict
        observations, flattened in sorted key order as `batch_concat` does).
      seed: seeds the initialisers, the exploration noise and the replay.
      samples_per_insert: batch_size / samples_per_insert environment steps
        per learner step.
      min_replay_size: environment steps before the first learner step (at
        least the batch size, as in Acme).
      jit_compile: compile the learner step and the policy with XLA.
    """
    # pylint: disable=g-import-not-at-top
    from acme import types
    from acme.agents import agent as acme_agent
    from acme.agents.tf.d4pg import agent as d4pg_agent
    from acme.agents.tf.d4pg import learning
    from acme.tf import utils as tf2_utils
    from acme.utils import loggers
    import tensorflow as tf
    # pylint: enable=g-import-not-at-top
    tf.random.set_seed(seed)
    noise_seed, replay_seed = np.random.SeedSequence(seed).spawn(2)
    self._noise_rng = np.random.default_rng(noise_seed)
    action_spec = environment_spec.actions
    self._action_shape = action_spec.shape
    self._action_min = np.asarray(action_spec.minimum, np.float32)
    self._action_max = np.asarray(action_spec.maximum, np.float32)

    # As acme.agents.tf.d4pg.D4PG: targets are copies made before either is
    # initialised, then online and target variables are created in order.
    policy_network, critic_network = make_networks(action_spec)
    online = d4pg_agent.D4PGNetworks(
        policy_network=policy_network, critic_network=critic_network,
        observation_network=tf2_utils.batch_concat)
    target = copy.deepcopy(online)
    online.init(environment_spec)
    target.init(environment_spec)
    policy_optimizer, critic_optimizer = make_optimizers(policy_network,
                                                         critic_network)
    self._feed = _Feed()
    self.learner = learning.D4PGLearner(
        policy_network=online.policy_network,
        critic_network=online.critic_network,
        observation_network=online.observation_network,
        target_policy_network=target.policy_network,
        target_critic_network=target.critic_network,
        target_observation_network=target.observation_network,
        policy_optimizer=policy_optimizer,
        critic_optimizer=critic_optimizer,
        clipping=True,
        discount=DISCOUNT,
        target_update_period=TARGET_UPDATE_PERIOD,
        dataset_iterator=self._feed,
        logger=loggers.NoOpLogger(),
        checkpoint=False)

    observation_size = int(sum(
        np.prod(s.shape) for s in environment_spec.observations.values()))
    action_size = int(np.prod(action_spec.shape))
    self._replay = ReplayBuffer(MAX_REPLAY, observation_size, action_size,
                                replay_seed)
    self._transitions = NStepTransitions(N_STEP, DISCOUNT)
    self._batch_size = BATCH_SIZE
    self._min_observations = max(BATCH_SIZE, min_replay_size)
    self._observations_per_step = float(BATCH_SIZE) / samples_per_insert
    self._num_observations = 0
    self._count_steps = acme_agent._calculate_num_learner_steps  # pylint: disable=protected-access
    self._transition_type = types.Transition

    spec = lambda *shape: tf.TensorSpec(shape, tf.float32)
    batch = types.Transition(
        observation=spec(BATCH_SIZE, observation_size),
        action=spec(BATCH_SIZE, action_size),
        reward=spec(BATCH_SIZE), discount=spec(BATCH_SIZE),
        next_observation=spec(BATCH_SIZE, observation_size), extras=())
    learner_step = learning.D4PGLearner._step.python_function  # pylint: disable=protected-access
    feed, learner = self._feed, self.learner

    @tf.function(input_signature=[batch], jit_compile=jit_compile)
    def step(data):
      feed.data = data
      return learner_step(learner)

    self._compiled_step = step
    # Acme's learner.step() calls self._step() and then counts and logs.
    self.learner._step = self._learner_step  # pylint: disable=protected-access

    online_policy = online.policy_network

    @tf.function(input_signature=[spec(1, observation_size)],
                 jit_compile=jit_compile)
    def policy(observation):
      # The observation network is batch_concat: a flat observation is its
      # own embedding.
      return online_policy(observation)[0]

    self._policy = policy.get_concrete_function()

  def _learner_step(self) -> Dict[str, object]:
    return self._compiled_step(self._transition_type(
        *self._replay.sample(self._batch_size), extras=()))

  @staticmethod
  def flat(observation) -> np.ndarray:
    """A dict observation as one float32 vector (sorted keys)."""
    return np.concatenate([np.asarray(observation[k], np.float32).ravel()
                           for k in sorted(observation)])

  def select_action(self, observation) -> np.ndarray:
    import tensorflow as tf  # pylint: disable=g-import-not-at-top
    action = self._policy(tf.constant(self.flat(observation)[None])).numpy()
    noise = np.float32(SIGMA) * self._noise_rng.standard_normal(
        self._action_shape, dtype=np.float32)
    # ClippedGaussian(sigma), then ClipToSpec, as D4PG's behaviour policy.
    action = np.clip(action + noise, np.float32(-1.), np.float32(1.))
    return np.clip(action, self._action_min, self._action_max)

  def observe_first(self, timestep) -> None:
    self._transitions.first(self.flat(timestep.observation))

  def observe(self, action, next_timestep) -> None:
    self._num_observations += 1
    for transition in self._transitions.step(
        np.asarray(action, np.float32), next_timestep.reward,
        next_timestep.discount, self.flat(next_timestep.observation),
        next_timestep.last()):
      self._replay.add(*transition)

  def update(self) -> None:
    for _ in range(self._count_steps(self._num_observations,
                                     self._min_observations,
                                     self._observations_per_step)):
      self.learner.step()

  @property
  def replay_size(self) -> int:
    return len(self._replay)

  def checkpoint_objects(self) -> Dict[str, Any]:
    """The learner's TensorFlow state, for `tf.train.Checkpoint`.

    What Acme's `D4PGLearner` checkpoints (its own `Checkpointer`'s objects)
    but its counter, which `get_state` holds.
    """
    # pylint: disable=protected-access
    learner = self.learner
    return {
        'policy': learner._policy_network,
        'critic': learner._critic_network,
        'observation': learner._observation_network,
        'target_policy': learner._target_policy_network,
        'target_critic': learner._target_critic_network,
        'target_observation': learner._target_observation_network,
        'policy_optimizer': learner._policy_optimizer,
        'critic_optimizer': learner._critic_optimizer,
        'num_steps': learner._num_steps,
    }
    # pylint: enable=protected-access

  def get_state(self) -> Dict[str, Any]:
    """The rest of the agent's state between episodes: flat keys, each an
    array or a JSON value.

    Raises:
      RuntimeError: during an episode (its n-step transitions are pending).
    """
    if not self._transitions.between_episodes:
      raise RuntimeError('The agent can be checkpointed between episodes '
                         'only.')
    state = {'replay/' + k: v for k, v in self._replay.get_state().items()}
    state['noise_rng'] = self._noise_rng.bit_generator.state
    state['num_observations'] = self._num_observations
    counter = self.learner._counter  # pylint: disable=protected-access
    state['learner_counter'] = counter.save()
    return state

  def set_state(self, state: Dict[str, Any]) -> None:
    """Restores what `get_state` returned (the networks are restored apart,
    from `checkpoint_objects`)."""
    self._replay.set_state({k[len('replay/'):]: v for k, v in state.items()
                            if k.startswith('replay/')})
    self._noise_rng.bit_generator.state = state['noise_rng']
    self._num_observations = int(state['num_observations'])
    counter = self.learner._counter  # pylint: disable=protected-access
    counter.restore(state['learner_counter'])


def transitions_of(observations: Sequence[np.ndarray],
                   actions: Sequence[np.ndarray],
                   rewards: Sequence[float], discounts: Sequence[float],
                   n_step: int = N_STEP,
                   discount: float = DISCOUNT) -> List[Tuple]:
  """Every n-step transition of one episode (for tests and checks)."""
  acc = NStepTransitions(n_step, discount)
  acc.first(observations[0])
  out = []
  for t, action in enumerate(actions):
    out.extend(acc.step(action, rewards[t], discounts[t], observations[t + 1],
                        t == len(actions) - 1))
  return out


def make_agent(environment, seed: int,
               samples_per_insert: float = SAMPLES_PER_INSERT,
               min_replay_size: Optional[int] = None,
               jit_compile: bool = True) -> SynchronousD4PG:
  """The agent for `environment` (a dm_env with dict observations)."""
  import acme  # pylint: disable=g-import-not-at-top
  return SynchronousD4PG(
      acme.make_environment_spec(environment), seed, samples_per_insert,
      MIN_REPLAY if min_replay_size is None else min_replay_size, jit_compile)
