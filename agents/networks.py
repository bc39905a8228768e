"""Networks shared by BC, CRR, D4PG and FQE: CRR torso, policies, critics.

What to call:

  torso = networks.make_torso(hidden_size, num_blocks)
  # BC and CRR:
  policy = networks.GaussianPolicy(action_size, hidden_size, num_blocks)
  # D4PG:
  policy = networks.DeterministicPolicy(action_size, hidden_size, num_blocks)
  critic = networks.Critic(hidden_size, num_blocks,
                           networks.value_support(reward_range, discount))
  networks.create_variables(policy, critic, observation_size, action_size)
  # Or both for a task, encoders from its spec, variables created:
  policy, critic = networks.make_task_networks('gaussian', task_spec,
                                               hidden_size, num_blocks, support)

Every policy is an `snt.Module` with `pi_e(observation) -> action [B, A]`, the
evaluation policy (the mode) that ground truth, V(s0) and FQE all use. Every
critic has `__call__(observation, action)` returning its raw output (a
`DiscreteValuedDistribution` when distributional, else the value [B]) and
`mean(observation, action) -> [B]`. Each network applies its observation
encoder (`agents.encoders`, chosen from the task's spec by
`make_task_networks`; `FlatEncoder` by default) to the observation first, so
how an observation becomes a network input is decided there, not here.
Observations are a state task's flat float32 `[B, obs]`
(`offline.observations.flatten_observation`) or a pixel task's dict of uint8 images
[B, H, W, C] and the float32 'state' (`offline.observations.network_observation`);
variables are built from an example of that nest (`create_variables`).
Actions float32 in [-1, 1].
"""

import dataclasses
from typing import Callable, Optional, Sequence, Tuple, Union

from acme.tf import networks as acme_networks
from acme.tf.networks import distributions as acme_distributions
import sonnet as snt
import tensorflow as tf
import tensorflow_probability as tfp

from agents import encoders

tfd = tfp.distributions

NUM_ATOMS = 51

# Gaussian policy heads: initial and smallest standard deviation.
_INIT_SCALE = 0.3
_MIN_SCALE = 1e-3


def make_torso(hidden_size: int, num_blocks: int) -> snt.Module:
  """The CRR torso: a linear layer then `num_blocks` residual blocks.

  Each block is two linear layers (ReLU between) whose output is added to the
  block's input and layer-normalised; this is Acme's
  `LayerNormAndResidualMLP`, the architecture of the CRR paper.

  Args:
    hidden_size: width of every layer.
    num_blocks: number of residual blocks.

  Returns:
    A module mapping [B, D] to [B, hidden_size].
  """
  return acme_networks.LayerNormAndResidualMLP(hidden_size, num_blocks)


@dataclasses.dataclass(frozen=True)
class ValueSupport:
  """Support of the distributional critic: `num_atoms` atoms in [vmin, vmax]."""
  vmin: float
  vmax: float
  num_atoms: int = NUM_ATOMS


def value_support(reward_range: Tuple[float, float],
                  discount: float,
                  margin: float = 0.05,
                  num_atoms: int = NUM_ATOMS) -> ValueSupport:
  """A support that discounted returns of the task cannot leave.

  [r_min / (1 - gamma), r_max / (1 - gamma)] widened on both sides by `margin`
  times its width, so values never saturate the end atoms.

  Args:
    reward_range: (min, max) reward per step (`TaskSpec.reward_range`).
    discount: gamma, in [0, 1).
    margin: fraction of the range added on each side.
    num_atoms: number of atoms.

  Returns:
    The ValueSupport.
  """
  if not 0.0 <= discount < 1.0:
    raise ValueError(f'discount must lie in [0, 1), got {discount}.')
  r_min, r_max = reward_range
  vmin = r_min / (1.0 - discount)
  vmax = r_max / (1.0 - discount)
  width = vmax - vmin
  return ValueSupport(vmin=round(float(vmin - margin * width), 6),
                      vmax=round(float(vmax + margin * width), 6),
                      num_atoms=num_atoms)


class GaussianPolicy(snt.Module):
  """Stochastic policy of BC and CRR: a diagonal Gaussian, mode in [-1, 1].

  The mean is tanh of a linear head, so the mode (pi_e) is a valid action;
  samples may leave [-1, 1] and are clipped by `sample`.
  """

  def __init__(self, action_size: int, hidden_size: int, num_blocks: int,
               encoder: Optional[encoders.ObservationEncoder] = None,
               name: str = 'gaussian_policy'):
    super().__init__(name=name)
    self.encoder = encoder if encoder is not None else encoders.FlatEncoder()
    self._torso = make_torso(hidden_size, num_blocks)
    self._head = acme_networks.MultivariateNormalDiagHead(
        action_size, init_scale=_INIT_SCALE, min_scale=_MIN_SCALE,
        tanh_mean=True, use_tfd_independent=True)
    self.action_size = action_size

  def __call__(self, observation: tf.Tensor) -> tfd.Distribution:
    """pi(.|s) as a distribution with event shape [A]."""
    return self._head(self._torso(self.encoder(observation)))

  def pi_e(self, observation: tf.Tensor) -> tf.Tensor:
    """The evaluation policy: the mode of pi(.|s), [B, A] in [-1, 1]."""
    return self(observation).mode()

  def sample(self, observation: tf.Tensor, num_samples: int,
             seed: Optional[tf.Tensor] = None) -> tf.Tensor:
    """`num_samples` actions a ~ pi(.|s) clipped to [-1, 1], [N, B, A].

    `seed`: an int [2] tensor makes the draw stateless, a function of the
    seed alone (learners pass one made of the update number, so a resumed
    cell draws what an uninterrupted one would); None draws from TF's
    stateful generator.
    """
    actions = self(observation).sample(num_samples, seed=seed)
    return tf.clip_by_value(actions, -1.0, 1.0)


class DeterministicPolicy(snt.Module):
  """Deterministic policy of D4PG: tanh of a linear head on the torso."""

  def __init__(self, action_size: int, hidden_size: int, num_blocks: int,
               encoder: Optional[encoders.ObservationEncoder] = None,
               name: str = 'deterministic_policy'):
    super().__init__(name=name)
    self.encoder = encoder if encoder is not None else encoders.FlatEncoder()
    self._torso = make_torso(hidden_size, num_blocks)
    self._head = acme_networks.NearZeroInitializedLinear(action_size)
    self.action_size = action_size

  def __call__(self, observation: tf.Tensor) -> tf.Tensor:
    """The action pi(s), [B, A] in [-1, 1]."""
    return tf.tanh(self._head(self._torso(self.encoder(observation))))

  def pi_e(self, observation: tf.Tensor) -> tf.Tensor:
    """The evaluation policy, the policy itself."""
    return self(observation)


Policy = Union[GaussianPolicy, DeterministicPolicy]


def critic_inputs(encoder: encoders.ObservationEncoder, observation,
                  action: tf.Tensor) -> tf.Tensor:
  """A critic's input rows [B, D + A]: the encoded observation, then a."""
  return tf.concat([encoder(observation), tf.cast(action, tf.float32)], -1)


class Critic(snt.Module):
  """Q(s, a): the CRR torso on [s, a] with a distributional or scalar head.

  Distributional (the paper's default): Acme's `DiscreteValuedHead` over the
  support, so `__call__` returns a `DiscreteValuedDistribution`. Scalar (the
  MSE variant of Appendix C): a linear head, `__call__` returns Q [B].
  """

  def __init__(self, hidden_size: int, num_blocks: int,
               support: ValueSupport, distributional: bool = True,
               encoder: Optional[encoders.ObservationEncoder] = None,
               name: str = 'critic'):
    super().__init__(name=name)
    self.distributional = distributional
    self.support = support
    self.encoder = encoder if encoder is not None else encoders.FlatEncoder()
    self._torso = make_torso(hidden_size, num_blocks)
    if distributional:
      self._head = acme_networks.DiscreteValuedHead(
          support.vmin, support.vmax, support.num_atoms)
    else:
      self._head = snt.Linear(1)

  def __call__(self, observation: tf.Tensor, action: tf.Tensor):
    return self.from_features(self.encoder(observation), action)

  def from_features(self, features: tf.Tensor, action: tf.Tensor):
    """The output on already encoded observations [B, D] (`self.encoder`).

    Lets a caller encode a batch once and evaluate many actions on it
    (CRR's advantage, a stochastic target's N samples).
    """
    output = self._head(self._torso(
        tf.concat([features, tf.cast(action, tf.float32)], -1)))
    if self.distributional:
      return output
    return tf.squeeze(output, -1)

  def mean(self, observation: tf.Tensor, action: tf.Tensor) -> tf.Tensor:
    """The expected value Q(s, a), [B]."""
    return output_mean(self(observation, action))

  def logits(self, observation: tf.Tensor, action: tf.Tensor) -> tf.Tensor:
    """The atoms' logits [B, num_atoms] (distributional critics only)."""
    if not self.distributional:
      raise ValueError('logits need a distributional critic; this critic was '
                       'built with distributional=False.')
    return self(observation, action).logits


def output_mean(output) -> tf.Tensor:
  """Expected value of a critic output (distribution or [B] tensor)."""
  if isinstance(output, acme_distributions.DiscreteValuedDistribution):
    return output.mean()
  return output


def create_variables(policy: snt.Module, critic: snt.Module,
                     observation, action_size: int) -> None:
  """Builds the variables of a policy and a critic (by one dummy call).

  Args:
    policy: a policy (or None).
    critic: a critic (or None).
    observation: what the networks take: an int O (flat float32 [1, O]
      observations, a state task), or a spec nest (`TaskSpec`,
      `TaskSpec.observation_spec()`, tf.TensorSpecs) whose zeros with a batch
      axis of 1 are the example observation (`encoders.example_observation`).
    action_size: A.

  Each network records the observation it takes as `observation_spec`
  (tf.TensorSpecs [None, ...]), the input signature of its snapshot.
  """
  example = encoders.example_observation(observation)
  action = tf.zeros([1, action_size], tf.float32)
  input_spec = encoders.observation_tensor_spec(example)
  if policy is not None:
    policy.pi_e(example)
    policy.observation_spec = input_spec
  if critic is not None:
    critic(example, action)
    critic.observation_spec = input_spec


def make_networks(
    algorithm_policy: str, observation_size, action_size: int,
    hidden_size: int, num_blocks: int, support: ValueSupport,
    distributional: bool = True,
    make_encoder: Callable[[], encoders.ObservationEncoder] = (
        encoders.FlatEncoder)) -> Tuple[snt.Module, Critic]:
  """A policy ('gaussian' or 'deterministic') and critic, variables created.

  Args:
    algorithm_policy: 'gaussian' (BC, CRR) or 'deterministic' (D4PG).
    observation_size: O of flat observations, or the observation spec nest
      (see `create_variables`) to build the variables from.
    action_size: A.
    hidden_size: width of every layer.
    num_blocks: residual blocks of each torso.
    support: the critic's value support.
    distributional: distributional critic, else the MSE critic.
    make_encoder: makes one observation encoder; each network gets its own.

  Returns:
    (policy, critic).
  """
  if algorithm_policy == 'gaussian':
    policy = GaussianPolicy(action_size, hidden_size, num_blocks,
                            encoder=make_encoder())
  elif algorithm_policy == 'deterministic':
    policy = DeterministicPolicy(action_size, hidden_size, num_blocks,
                                 encoder=make_encoder())
  else:
    raise ValueError(f'Unknown policy kind {algorithm_policy!r}; use '
                     "'gaussian' or 'deterministic'.")
  critic = Critic(hidden_size, num_blocks, support, distributional,
                  encoder=make_encoder())
  create_variables(policy, critic, observation_size, action_size)
  return policy, critic


def make_task_networks(algorithm_policy: str, task_spec, hidden_size: int,
                       num_blocks: int, support: ValueSupport,
                       distributional: bool = True
                       ) -> Tuple[snt.Module, Critic]:
  """`make_networks` for a task (`offline.specs.TaskSpec`): its sizes, and
  observation encoders from its spec (`encoders.make_encoder`)."""
  observation = (task_spec.observation_spec() if task_spec.has_images
                 else task_spec.observation_size)
  return make_networks(
      algorithm_policy, observation, task_spec.action_size,
      hidden_size, num_blocks, support, distributional,
      make_encoder=lambda: encoders.make_encoder(task_spec))


def variables_of(modules: Sequence[snt.Module]):
  """All variables of some modules, in a stable order."""
  return [v for m in modules for v in m.variables]
