"""The critic every FQE fit starts from: its value support and seeded weights.

Every evaluated policy's critic starts from the same weights (seeded by
`FQEConfig.seed`), so a policy's result does not depend on which policies it
is fitted beside.
"""

from typing import List, Optional

import numpy as np
import tensorflow as tf

from agents import encoders
from agents import networks
from agents.fqe import config as config_lib
from offline import specs


def dataset_task_spec(dataset) -> Optional[specs.TaskSpec]:
  """The spec of the dataset's task, None for a task outside the table."""
  try:
    return specs.task_spec(dataset.task)
  except specs.UnknownTaskError:
    return None


def critic_support(dataset, discount: float) -> networks.ValueSupport:
  """The value support: the task's reward range, widened to the data's."""
  reward = np.asarray(dataset.transitions.reward)
  low, high = float(reward.min()), float(reward.max())
  task_spec = dataset_task_spec(dataset)
  if task_spec is not None:
    task_low, task_high = task_spec.reward_range
    low, high = min(low, task_low), max(high, task_high)
  else:
    low = min(low, 0.0)
  return networks.value_support((low, high), discount)


# Seed offset between bootstrap replicates' initial weights and batches
# (`FQEConfig.diverse_replicates`); a prime, so replicates of nearby seeds
# do not share streams.
REPLICATE_SEED_STRIDE = 7919


def replicate_seed(seed: int, replicate: int) -> int:
  """Replicate r's seed: the config's for r = 0 (the screen's fit)."""
  return int(seed) + REPLICATE_SEED_STRIDE * int(replicate)


def make_initial_critics(config: config_lib.FQEConfig,
                         support: networks.ValueSupport,
                         observation_size,
                         action_size: int,
                         task_spec: Optional[specs.TaskSpec] = None
                         ) -> List[networks.Critic]:
  """One initial critic per bootstrap replicate (the same one unless
  `config.diverse_replicates`), replicate r's seeded by `replicate_seed`."""
  first = make_initial_critic(config, support, observation_size, action_size,
                              task_spec)
  if config.num_replicates == 1 or not config.diverse_replicates:
    return [first] * config.num_replicates
  return [first] + [
      make_initial_critic(config.replace(seed=replicate_seed(config.seed, r)),
                          support, observation_size, action_size, task_spec)
      for r in range(1, config.num_replicates)]


def make_initial_critic(config: config_lib.FQEConfig,
                        support: networks.ValueSupport,
                        observation_size,
                        action_size: int,
                        task_spec: Optional[specs.TaskSpec] = None
                        ) -> networks.Critic:
  """The critic every policy's FQE starts from (seeded by config.seed).

  Args:
    config: the FQE settings (size, head, seed).
    support: the value support (`critic_support`).
    observation_size: O of the dataset's flat observations, or the spec
      nest (tf.TensorSpecs) of its nested ones (a pixel task's).
    action_size: A.
    task_spec: the dataset's task, which picks the observation encoder
      (`encoders.make_encoder`) of flat observations; nested ones with
      uint8 images get `encoders.ImageEncoder` from their own spec.

  Returns:
    The critic, variables created.
  """
  tf.random.set_seed(config.seed)
  if encoders.image_shapes(observation_size):
    encoder = encoders.make_encoder(observation_size)
  else:
    encoder = encoders.make_encoder(task_spec)
  critic = networks.Critic(config.hidden_size, config.num_blocks, support,
                           config.distributional, encoder=encoder)
  networks.create_variables(None, critic, observation_size, action_size)
  return critic
