"""A synthetic policy set where the kernel should help: a check of the selector.

Policies lie on a latent line u in [0, 1]; the true value is a smooth bump of
u, the actions on S states are a smooth function of u (so action distance
tracks |u_i - u_j|), each policy's returns scatter around its value, and the
OPE estimate is the value plus an offset (OPE over-estimates) plus noise that
is itself smooth in u (neighbours share their OPE error, as policies of one
algorithm do). Nothing here is a result about real policies; it checks that
replay, the GP and its kernel behave as they should where the assumptions
hold.
"""

import numpy as np

from evaluation.active import replay as selection_replay


def synthetic_policy_set(num_policies: int = 64, num_returns: int = 100,
                         num_states: int = 200, action_size: int = 2,
                         return_std: float = 20.0, ope_error: float = 30.0,
                         seed: int = 0) -> selection_replay.PolicySet:
  """P policies with values in [0, 100] and OPE errors of `ope_error` scale.

  Args:
    num_policies: P.
    num_returns: M returns per policy.
    num_states: S states of the actions.
    action_size: A.
    return_std: standard deviation of one return around the value.
    ope_error: scale of the OPE error (smooth in the latent) and its noise.
    seed: numpy seed.

  Returns:
    A `selection_replay.PolicySet`.
  """
  rng = np.random.default_rng(seed)
  latent = np.sort(rng.uniform(0.0, 1.0, num_policies))
  value = 100.0 * np.exp(-((latent - 0.7) / 0.25) ** 2)
  returns = value[:, None] + return_std * rng.standard_normal(
      (num_policies, num_returns))
  phase = rng.uniform(0, 2 * np.pi, (num_states, 1, action_size))
  actions = np.tanh(np.sin(3.0 * latent[None, :, None] + phase) +
                    0.05 * rng.standard_normal(
                        (num_states, num_policies, action_size)))
  smooth_error = ope_error * np.sin(7.0 * latent + rng.uniform(0, 2 * np.pi))
  ope = (value + 20.0 + smooth_error +
         0.5 * ope_error * rng.standard_normal(num_policies))
  return selection_replay.make_policy_set(
      returns, ope, actions.astype(np.float32),
      [f'synthetic_{i:03d}' for i in range(num_policies)])
