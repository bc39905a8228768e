"""Random cartpole_swingup episodes in the RL Unplugged layout, for tests."""

import numpy as np

from offline import rlu_format


def random_episode(rng: np.random.Generator,
                   length: int = 20) -> rlu_format.Episode:
  """`length` steps of normal observations, uniform actions and rewards."""
  return rlu_format.Episode(
      observations={'position': rng.normal(size=[length + 1, 3]),
                    'velocity': rng.normal(size=[length + 1, 2])},
      actions=rng.uniform(-1, 1, size=[length, 1]).astype(np.float32),
      rewards=rng.uniform(0, 1, size=[length]).astype(np.float32),
      discounts=np.ones([length], np.float32))
