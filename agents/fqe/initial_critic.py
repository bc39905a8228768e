"""The critic every FQE fit starts from: its value support and seeded weights.

Every evaluated policy's critic starts from the same weights (seeded by
`FQEConfig.seed`), so a policy's result does not depend on which policies it
is fitted beside.
"""

import numpy as np
import tensorflow as tf

from agents import networks
from agents.fqe import config as config_lib
from offline import specs


def critic_support(dataset, discount: float) -> networks.ValueSupport:
  """The value support: the task's reward range, widened to the data's."""
  reward = np.asarray(dataset.transitions.reward)
  low, high = float(reward.min()), float(reward.max())
  try:
    task_low, task_high = specs.task_spec(dataset.task).reward_range
    low, high = min(low, task_low), max(high, task_high)
  except specs.UnknownTaskError:
    low = min(low, 0.0)
  return networks.value_support((low, high), discount)


def make_initial_critic(config: config_lib.FQEConfig,
                        support: networks.ValueSupport,
                        observation_size: int,
                        action_size: int) -> networks.Critic:
  """The critic every policy's FQE starts from (seeded by config.seed)."""
  tf.random.set_seed(config.seed)
  critic = networks.Critic(config.hidden_size, config.num_blocks, support,
                           config.distributional)
  networks.create_variables(None, critic, observation_size, action_size)
  return critic
