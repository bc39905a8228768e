"""Every policy rolled out in every member: the model-based V(s0).

`model_values(model, policies, initial_observations, horizon, discount)`
runs P policies x E members x N start states as one graph: a while loop over
the horizon whose state is [E, P * N, O], each policy acting on its own
rows. Member m steps to its mean prediction; with a `noise_scale` it samples
its transitions with noise drawn from (seed, t) and shared by every policy
(common random numbers: two policies' values differ by their actions, not by
their draws). A policy's value in member m is the
mean over the starts of sum_t gamma^t r_t (times the continuation
probability when the data has terminals); its V(s0) the mean over members,
and the spread over members a sign that it has left the data.
"""

import dataclasses
from typing import Callable, List, Sequence

import numpy as np
import tensorflow as tf

from agents import critic_statistics
from agents.dynamics import ensemble as ensemble_lib


@dataclasses.dataclass(frozen=True)
class ModelValue:
  """One policy's model-based value.

  Attributes:
    v_s0: mean over members of the mean discounted return over the starts.
    member_v_s0: [E] each member's.
    v_s0_std: the members' standard deviation (epistemic spread).
    horizon: rollout steps.
    num_starts: start states.
    rollout_noise: the share of the members' predicted spread sampled.
  """
  v_s0: float
  member_v_s0: List[float]
  v_s0_std: float
  horizon: int
  num_starts: int
  rollout_noise: float = 0.0

  def statistics(self) -> critic_statistics.CriticStatistics:
    """The `model` critic's statistics (its `to_json()` is the row of
    results.sqlite and report.json)."""
    return critic_statistics.CriticStatistics(
        v_s0=self.v_s0, model=critic_statistics.ModelMembers(
            v_s0_std=self.v_s0_std, member_v_s0=list(self.member_v_s0),
            horizon=self.horizon, num_starts=self.num_starts,
            rollout_noise=self.rollout_noise))


def start_states(initial_observations: np.ndarray, num_starts) -> np.ndarray:
  """The episodes' initial states rolled out from: `num_starts` evenly spaced
  over the episodes (all of them when None or when there are fewer)."""
  initial = np.asarray(initial_observations, np.float32)
  if num_starts is None or num_starts >= len(initial):
    return initial
  index = np.linspace(0, len(initial) - 1, int(num_starts)).round().astype(int)
  return initial[index]


def model_values(model: ensemble_lib.AutoregressiveEnsemble,
                 policies: Sequence[Callable[[tf.Tensor], tf.Tensor]],
                 starts: np.ndarray, horizon: int, discount: float,
                 seed: int = 0, noise_scale: float = 0.0) -> List[ModelValue]:
  """Each policy's ModelValue from rollouts of every member.

  Args:
    model: the trained ensemble.
    policies: P TF callables pi_e: [B, O] float32 -> [B, A] (a snapshot's
      `policy_tf`), usable inside a graph.
    starts: [N, O] start states.
    horizon: steps per rollout.
    discount: gamma.
    seed: the rollouts' noise.
    noise_scale: the share of each member's predicted standard deviation
      its transitions sample (`DynamicsConfig.rollout_noise`; 0, the
      default: every member steps to its mean prediction).

  Returns:
    One ModelValue per policy, in order.
  """
  e = model.num_members
  p, (n, o) = len(policies), starts.shape
  d = model.num_targets
  values = _rollout(model, list(policies), tf.constant(starts, tf.float32),
                    tf.constant(int(horizon)), float(discount), int(seed),
                    float(noise_scale), e, p, n, o, d).numpy()  # [E, P]
  out = []
  for i in range(p):
    members = values[:, i].astype(np.float64)
    out.append(ModelValue(
        v_s0=float(members.mean()), member_v_s0=[float(x) for x in members],
        v_s0_std=float(members.std()), horizon=int(horizon), num_starts=n,
        rollout_noise=float(noise_scale)))
  return out


def _rollout(model, policies, starts, horizon, discount, seed, noise_scale, e,
             p, n, o, d):
  """[E, P] mean discounted return over the starts, every member, policy."""

  @tf.function
  def run(starts, horizon):
    state = tf.tile(starts[None, None], [e, p, 1, 1])  # [E, P, N, O]
    state = tf.reshape(state, [e, p * n, o])

    def actions(state):
      per_policy = tf.reshape(state, [e, p, n, o])
      acts = [policies[i](tf.reshape(per_policy[:, i], [e * n, o]))
              for i in range(p)]
      a = tf.stack([tf.reshape(x, [e, n, -1]) for x in acts], 1)
      return tf.reshape(a, [e, p * n, -1])

    def body(t, state, alive, total):
      noise = tf.reshape(tf.tile(_step_noise(seed, t, e, n, d, noise_scale),
                                 [1, p, 1, 1]), [e, p * n, d])
      next_state, reward, continues = model.step(state, actions(state), noise)
      total += alive * tf.pow(discount, tf.cast(t, tf.float32)) * reward
      return t + 1, next_state, alive * continues, total

    zeros = tf.zeros([e, p * n])
    _, _, _, total = tf.while_loop(
        lambda t, *_: t < horizon, body,
        (tf.constant(0), state, tf.ones([e, p * n]), zeros))
    return tf.reduce_mean(tf.reshape(total, [e, p, n]), -1)

  return run(starts, horizon)


def _step_noise(seed, t, e, n, d, noise_scale) -> tf.Tensor:
  """[E, 1, N, D] step t's draws, scaled: the same for every policy."""
  return noise_scale * tf.random.stateless_normal(
      [e, 1, n, d], tf.stack([tf.constant(seed, tf.int64),
                              tf.cast(t, tf.int64)]))


def reward_curve(model: ensemble_lib.AutoregressiveEnsemble,
                 policy: Callable[[tf.Tensor], tf.Tensor], starts: np.ndarray,
                 horizon: int, seed: int = 0,
                 noise_scale: float = 0.0) -> np.ndarray:
  """[horizon, E] each member's mean reward over the starts at every step.

  One policy's rollouts as `model_values` runs them (the same draws for the
  same seed), kept step by step
  rather than discounted and summed (and without the continuation
  probability: the rewards as if no episode ended). Set beside the real
  episodes' rewards it shows where a member's rollouts leave the real
  dynamics (scripts/model_drift.py).
  """
  e, (n, o) = model.num_members, np.shape(starts)
  d = model.num_targets

  @tf.function
  def run(starts):
    state = tf.tile(starts[None], [e, 1, 1])  # [E, N, O]
    rewards = tf.TensorArray(tf.float32, size=int(horizon))
    for t in tf.range(int(horizon)):
      noise = _step_noise(seed, t, e, n, d, noise_scale)[:, 0]
      action = tf.reshape(policy(tf.reshape(state, [e * n, o])), [e, n, -1])
      state, reward, _ = model.step(state, action, noise)
      rewards = rewards.write(t, tf.reduce_mean(reward, 1))
    return rewards.stack()

  return run(tf.constant(starts, tf.float32)).numpy()

