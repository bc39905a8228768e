"""A linear system whose policies' values are known exactly, for checking the
model-based estimator.

s' = A s + B a + noise, r = c . s + d . a, and a linear policy a = K s: the
expected state follows E[s_t] = (A + B K)^t s_0 (the noise has mean zero), so
V(s0) = sum_{t < H} gamma^t (c + K^T d) . (A + B K)^t s_0 in closed form. The
behaviour policy is K_b s plus uniform noise, so the data covers the actions
of nearby linear policies.
"""

import dataclasses

import numpy as np

from agents.fqe import synthetic as fqe_synthetic


@dataclasses.dataclass(frozen=True)
class LinearSystem:
  """The system's matrices (3 states, 1 action)."""
  a: np.ndarray = dataclasses.field(default_factory=lambda: np.array(
      [[0.9, 0.1, 0.0], [-0.1, 0.85, 0.05], [0.0, 0.1, 0.8]]))
  b: np.ndarray = dataclasses.field(default_factory=lambda: np.array(
      [[0.0], [0.3], [0.2]]))
  c: np.ndarray = dataclasses.field(default_factory=lambda: np.array(
      [0.5, -0.3, 0.4]))
  d: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.2]))
  behaviour: np.ndarray = dataclasses.field(default_factory=lambda: np.array(
      [[0.2, -0.3, 0.1]]))
  start_mean: np.ndarray = dataclasses.field(default_factory=lambda: np.array(
      [1.0, -0.5, 0.5]))
  start_std: float = 0.3
  noise_std: float = 0.01
  action_noise: float = 0.5

  def dataset(self, num_episodes: int, length: int, seed: int = 0):
    """An OfflineDataset of the behaviour policy's episodes (time-limit ends)."""
    rng = np.random.default_rng(seed)
    o, k = self.a.shape[0], self.b.shape[1]
    obs = np.zeros([num_episodes, length + 1, o])
    act = np.zeros([num_episodes, length, k])
    rew = np.zeros([num_episodes, length])
    obs[:, 0] = rng.normal(self.start_mean, self.start_std, [num_episodes, o])
    for t in range(length):
      a = obs[:, t] @ self.behaviour.T + rng.uniform(
          -self.action_noise, self.action_noise, [num_episodes, k])
      act[:, t] = a
      rew[:, t] = obs[:, t] @ self.c + a @ self.d
      obs[:, t + 1] = (obs[:, t] @ self.a.T + a @ self.b.T +
                       rng.normal(0, self.noise_std, [num_episodes, o]))
    return fqe_synthetic.from_episodes(obs, act.astype(np.float32),
                                       rew.astype(np.float32), terminal=False)

  def value(self, gain: np.ndarray, starts: np.ndarray, horizon: int,
            discount: float) -> float:
    """The exact mean V(s0) over `starts` of the policy a = gain s."""
    m = self.a + self.b @ gain
    w = self.c + gain.T @ self.d
    s = np.asarray(starts, np.float64).T
    total = np.zeros(s.shape[1])
    for t in range(horizon):
      total += discount ** t * (w @ s)
      s = m @ s
    return float(total.mean())
