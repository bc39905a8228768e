"""FQE's errors for its users: a diverged loss, a policy of another task."""

from typing import Optional

from common import errors


class FQEDivergedError(ValueError):
  """The FQE loss of a policy became NaN or infinite.

  Attributes:
    step: the first FQE step (1-based update count) whose loss was not finite.
    policy_index: the policy's position in the evaluated list.
  """

  def __init__(self, step: int, policy_index: int = 0,
               policy_name: Optional[str] = None):
    self.step = int(step)
    self.policy_index = int(policy_index)
    name = policy_name or f'policy {policy_index}'
    super().__init__(
        f'The FQE loss of {name} became NaN or infinite at FQE step '
        f'{self.step}; lower FQEConfig.learning_rate or check the dataset '
        'rewards.')


# A policy whose observation or action size does not fit the dataset (one
# class for every package that evaluates policies).
PolicySpecError = errors.PolicySpecError
