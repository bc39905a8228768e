"""Fits the ensemble to a dataset, early-stopped on held-out episodes.

`train_ensemble(dataset, config)` holds out whole episodes (a held-out
transition's neighbours would otherwise be in the training set), fixes the
normaliser on the rest, and runs Adam on every member at once: member m's
batch of update t is drawn from (seed, m, t) alone, in the graph, so members
see different batches and the fit is the same on every run. Every
`eval_every` updates each member's mean validation log-likelihood is
measured; a member keeps its best weights, and training stops once none has
improved for `patience` checks (or at `max_steps`).
"""

import dataclasses
import time
from typing import Callable, Dict, List, Optional

from absl import logging
import numpy as np
import tensorflow as tf

from agents.dynamics import config as config_lib
from agents.dynamics import ensemble as ensemble_lib

# Held-out transitions the validation log-likelihood is measured on (a fixed
# sample of the held-out episodes' transitions when they have more).
_MAX_VALIDATION = 20000
_EVAL_CHUNK = 8192


class DynamicsDataError(ValueError):
  """A dataset the model cannot be fitted to."""


@dataclasses.dataclass
class TrainedModel:
  """A fitted ensemble and how the fit went.

  Attributes:
    ensemble: the AutoregressiveEnsemble, each member at its best weights.
    config: the settings it was trained with.
    steps: updates run.
    validation_log_likelihood: [E] each member's best mean log-likelihood of
      a held-out transition (nats, the data's own units).
    curve: {"step", "validation_log_likelihood": [E]} at every check.
    train_episodes, validation_episodes: how many of each.
    seconds: wall time of the fit.
  """
  ensemble: ensemble_lib.AutoregressiveEnsemble
  config: config_lib.DynamicsConfig
  steps: int
  validation_log_likelihood: List[float]
  curve: List[Dict[str, object]]
  train_episodes: int
  validation_episodes: int
  seconds: float

  def summary(self) -> Dict[str, object]:
    """What model.json and the report keep of the fit."""
    return {
        'steps': self.steps,
        'validation_log_likelihood': [round(float(x), 4) for x in
                                      self.validation_log_likelihood],
        'mean_validation_log_likelihood': round(float(np.mean(
            self.validation_log_likelihood)), 4),
        'train_episodes': self.train_episodes,
        'validation_episodes': self.validation_episodes,
        'seconds': round(self.seconds, 1),
        'curve': self.curve,
    }


def split_episodes(num_episodes: int, fraction: float,
                   seed: int) -> np.ndarray:
  """[E] bool: the held-out episodes, at least one and never all."""
  if num_episodes < 2:
    raise DynamicsDataError(
        f'the dataset has {num_episodes} episode; the model needs at least 2 '
        'so that one can be held out for early stopping.')
  count = int(np.clip(round(fraction * num_episodes), 1, num_episodes - 1))
  held_out = np.zeros(num_episodes, bool)
  held_out[np.random.default_rng(seed).permutation(num_episodes)[:count]] = True
  return held_out


def check_flat(dataset) -> None:
  """Raises DynamicsDataError unless the observations are one flat vector."""
  observation = dataset.transitions.observation
  if not isinstance(observation, np.ndarray) or observation.ndim != 2:
    raise DynamicsDataError(
        f'{dataset.task} has image observations; the model-based estimator '
        'covers state tasks only (use FQE for pixel tasks).')


def train_ensemble(dataset, config: config_lib.DynamicsConfig,
                   on_progress: Optional[Callable[[int, int], None]] = None
                   ) -> TrainedModel:
  """Fits an AutoregressiveEnsemble to `dataset` (an OfflineDataset).

  Args:
    dataset: a state task's dataset (flat observations).
    config: the settings.
    on_progress: called with (updates done, max_steps) after every call.

  Returns:
    The TrainedModel.

  Raises:
    DynamicsDataError: pixel observations, fewer than two episodes.
  """
  check_flat(dataset)
  start = time.time()
  t = dataset.transitions
  observation = np.asarray(t.observation, np.float32)
  next_observation = np.asarray(t.next_observation, np.float32)
  action = np.asarray(t.action, np.float32)
  reward = np.asarray(t.reward, np.float32).reshape(-1)
  discount = np.asarray(t.discount, np.float32).reshape(-1)
  held_out = split_episodes(dataset.episodes.num_episodes,
                            config.validation_fraction, config.seed)
  validation = held_out[np.asarray(dataset.episodes.transition_episode)]
  train = ~validation
  normaliser = ensemble_lib.Normaliser.of(
      observation[train], next_observation[train], reward[train],
      config.state_margin)
  terminal = (discount == 0).astype(np.float32)
  model = ensemble_lib.AutoregressiveEnsemble(
      observation.shape[1], action.shape[1], config.num_members,
      config.trunk_sizes, config.head_size, config.seed, normaliser,
      has_terminals=bool(terminal[train].any()))

  def normalised(rows):
    y = ensemble_lib.targets(observation[rows], next_observation[rows],
                             reward[rows])
    return ((y - normaliser.target_mean) / normaliser.target_std).astype(
        np.float32)

  train_rows = np.flatnonzero(train)
  data = [tf.constant(x) for x in (observation[train_rows],
                                   action[train_rows], normalised(train_rows),
                                   terminal[train_rows])]
  size = len(train_rows)
  val_rows = np.flatnonzero(validation)
  if len(val_rows) > _MAX_VALIDATION:
    val_rows = np.sort(np.random.default_rng(config.seed).choice(
        val_rows, _MAX_VALIDATION, replace=False))
  val = [observation[val_rows], action[val_rows], normalised(val_rows),
         terminal[val_rows]]
  optimizer = tf.optimizers.Adam(tf.keras.optimizers.schedules.CosineDecay(
      config.learning_rate, config.max_steps,
      alpha=config.final_learning_rate_fraction))
  weights = model.weights
  e, b = config.num_members, config.batch_size

  def loss_fn(obs, act, y, term):
    loss = -tf.reduce_mean(model.log_prob(obs, act, y), -1)  # [E]
    if model.has_terminals:
      logits = model.terminal_logit(model.features(obs, act))
      loss += tf.reduce_mean(tf.nn.sigmoid_cross_entropy_with_logits(
          labels=term, logits=logits), -1)
    return loss

  step_counter = tf.Variable(0, dtype=tf.int64, trainable=False)

  @tf.function(jit_compile=True)
  def train_calls(num):
    for _ in tf.range(num):
      seeds = tf.stack([tf.cast(config.seed, tf.int64) + 7919, step_counter])
      index = tf.random.stateless_uniform([e, b], seeds, 0, size, tf.int64)
      batch = [tf.gather(x, index) for x in data]
      with tf.GradientTape() as tape:
        loss = tf.reduce_sum(loss_fn(*batch))
      optimizer.apply_gradients(zip(tape.gradient(loss, weights), weights))
      step_counter.assign_add(1)

  @tf.function
  def validation_nll(obs, act, y, term):
    tiled = [tf.tile(x[None], [e] + [1] * x.shape.rank)
             for x in (obs, act, y, term)]
    return loss_fn(*tiled) * tf.cast(tf.shape(obs)[0], tf.float32)

  def validation_ll() -> np.ndarray:
    total = np.zeros(e)
    for i in range(0, len(val[0]), _EVAL_CHUNK):
      total += validation_nll(*[tf.constant(x[i:i + _EVAL_CHUNK])
                                for x in val]).numpy()
    # Per transition, in the data's units (the targets were scaled by std).
    return (-total / len(val[0]) -
            float(np.sum(np.log(normaliser.target_std))))

  best = validation_ll()
  best_weights = [v.numpy() for v in weights]
  curve = [{'step': 0, 'validation_log_likelihood': _rounded(best)}]
  since_improved = 0
  steps = 0
  while steps < config.max_steps and since_improved < config.patience:
    todo = config.eval_every
    while todo > 0:
      num = min(config.steps_per_call, todo, config.max_steps - steps)
      if num <= 0:
        break
      train_calls(tf.constant(num))
      steps += num
      todo -= num
      if on_progress is not None:
        on_progress(steps, config.max_steps)
    current = validation_ll()
    if not np.all(np.isfinite(current)):
      raise FloatingPointError(
          f'the model\'s validation log-likelihood became {current} at '
          f'update {steps}; lower the learning rate.')
    curve.append({'step': steps, 'validation_log_likelihood':
                  _rounded(current)})
    improved = current > best
    if improved.any():
      for i, v in enumerate(weights):
        value = v.numpy()
        best_weights[i][improved] = value[improved]
      best = np.where(improved, current, best)
      since_improved = 0
    else:
      since_improved += 1
  for v, value in zip(weights, best_weights):
    v.assign(value)
  logging.info('Dynamics ensemble: %d updates, validation log-likelihood %s',
               steps, _rounded(best))
  return TrainedModel(
      ensemble=model, config=config, steps=steps,
      validation_log_likelihood=[float(x) for x in best], curve=curve,
      train_episodes=int((~held_out).sum()),
      validation_episodes=int(held_out.sum()), seconds=time.time() - start)


def _rounded(values) -> List[float]:
  return [round(float(x), 4) for x in values]
