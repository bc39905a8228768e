"""Live active selection as one Launchpad program: a selector and an actor.

  results.sqlite --(OPE, snapshots)--> [selector] --(policy, seed)--> [actor]
        ^                                  |  <---- discounted return --+
        +------ online_episodes (step, policy_id, seed, return) -------+

The selector (A-OPS: the GP of evaluation/active/aops.py over the
sweep's policies, the kernel from their actions) chooses a policy, the actor
runs one real dm_control episode of its snapshot (evaluation/ground_truth.py's
batched environment code with one slot) and returns the discounted return,
and the selector records it in results.sqlite's online_episodes table in one
transaction before choosing again.

Resuming: episode i always uses the environment seed ONLINE_SEED_BASE + i,
and the selector's choice depends only on the episodes before it, so a rerun
rebuilds the posterior from the recorded rows and goes on at the first
missing step; an episode is recorded at most once (its step is the table's
key), and one lost in a crash is run again with the same seed. The policy set
is stored with the first episode; a rerun on a workdir whose set changed
(more policies since) refuses unless told to start over.
"""

from concurrent import futures
import dataclasses
import threading
from typing import Any, Callable, Dict, List, Optional

from absl import logging
import launchpad as lp
import numpy as np

from evaluation.active import aops as active_selection
from launch import select_data
from offline import specs

SELECTION_KEY = 'online_selection'
_WORK_STACK_BYTES = 64 * 1024 * 1024

# (policy index, snapshot path, environment seed) -> discounted return.
EpisodeFn = Callable[[int, str, int], float]


@dataclasses.dataclass(frozen=True)
class LiveConfig:
  """What the live program needs.

  Attributes:
    workdir: the sweep's directory.
    online_episodes: N, the total budget (episodes already recorded count).
    ucb_beta: UCB's exploration weight.
    new_selection: discard the recorded online episodes and start over.
  """
  workdir: str
  online_episodes: int
  ucb_beta: float = active_selection.GPConfig().ucb_beta
  new_selection: bool = False


class SelectionMismatchError(ValueError):
  """The workdir's online episodes were spent on another policy set."""


class OnlineActor:
  """Runs one episode of a snapshot in its task's environment on request.

  Courier calls arrive on its server's threads, whose small stacks crash
  TensorFlow's SavedModel parser; the work runs on one thread of its own
  with a normal stack (episodes run one at a time anyway).
  """

  def __init__(self, task: str, discount: float,
               time_limit: Optional[float]):
    self._task = task
    self._discount = discount
    self._time_limit = time_limit
    self._policies: Dict[str, Any] = {}
    previous = threading.stack_size(_WORK_STACK_BYTES)
    try:
      self._executor = futures.ThreadPoolExecutor(max_workers=1)
      self._executor.submit(lambda: None).result()  # the thread, made now
    finally:
      threading.stack_size(previous)

  def episode(self, path: str, seed: int) -> float:
    """The discounted return of one episode of pi_e at `path`, env `seed`."""
    return self._executor.submit(self._episode, path, seed).result()

  def _episode(self, path: str, seed: int) -> float:
    # pylint: disable=g-import-not-at-top
    from agents import snapshots
    from evaluation import ground_truth
    # pylint: enable=g-import-not-at-top
    if path not in self._policies:
      snapshot = snapshots.load_snapshot(path)
      ground_truth.check_snapshot_spec(self._task, snapshot.meta,
                                       what=f'Snapshot {path}')
      self._policies[path] = snapshot.policy_fn
    result = ground_truth.ground_truth_return(
        self._policies[path], self._task, num_episodes=1,
        discount=self._discount, seed=int(seed), num_envs=1,
        time_limit=self._time_limit)
    return float(result.discounted_returns[0])


def online_seed(step: int) -> int:
  return specs.ONLINE_SEED_BASE + int(step)


def select_online(config: LiveConfig, run_episode: EpisodeFn,
                  store=None,
                  should_stop: Callable[[], bool] = lambda: False
                  ) -> Dict[str, Any]:
  """Spends the workdir's online episodes up to `config.online_episodes`.

  Args:
    config: the live run.
    run_episode: (policy index, path, seed) -> discounted return (the actor
      node's `episode`, or a local OnlineActor's).
    store: the workdir's writable ResultsStore (opened here if None).
    should_stop: checked before each episode (the program is stopping).

  Returns:
    `live_summary` of the recorded episodes.

  Raises:
    SelectionMismatchError: the recorded episodes belong to another policy
      set and `config.new_selection` is False.
  """
  store = store or select_data.open_store(config.workdir, readonly=False)
  policies = select_data.workdir_policies(store)
  _check_policy_set(store, policies.policy_ids, config.new_selection)
  strategy = _strategy(config.workdir, policies, config.ucb_beta)
  observations = active_selection.Observations(len(policies.policy_ids))
  index = {p: i for i, p in enumerate(policies.policy_ids)}
  recorded = store.online_episodes()
  for row in recorded:
    observations.add(index[row['policy_id']], row['discounted_return'])
  for step in range(len(recorded), config.online_episodes):
    if should_stop():
      break
    i = strategy.decide(observations).next
    seed = online_seed(step)
    value = run_episode(i, policies.paths[i], seed)
    store.add_online_episode(step, policies.policy_ids[i], seed, value)
    observations.add(i, value)
    logging.info('online episode %d: %s returned %.3f', step,
                 policies.policy_ids[i], value)
  return live_summary(config.workdir, policies, store.online_episodes(),
                      config.ucb_beta)


def live_summary(workdir: str, policies: select_data.WorkdirPolicies,
                 episodes: List[Dict[str, Any]],
                 ucb_beta: float = active_selection.GPConfig().ucb_beta
                 ) -> Dict[str, Any]:
  """The pick after the recorded episodes, where they went, and its regret.

  The regret (best minus the pick's ground-truth value) is there when every
  policy has ground truth.
  """
  ids = policies.policy_ids
  strategy = _strategy(workdir, policies, ucb_beta)
  observations = active_selection.Observations(len(ids))
  for row in episodes:
    observations.add(ids.index(row['policy_id']), row['discounted_return'])
  pick = strategy.decide(observations).pick
  mean, variance = strategy.posterior(observations)
  out = {
      'episodes': len(episodes),
      'pick': ids[pick],
      'posterior_mean': float(mean[pick]),
      'posterior_std': float(np.sqrt(variance[pick])),
      'episodes_per_policy': {
          ids[i]: int(n) for i, n in enumerate(observations.counts) if n},
      'ope_pick': ids[int(np.argmax(policies.ope))],
  }
  values = policies.true_values()
  if values is not None:
    best = float(values.max())
    out['regret'] = best - float(values[pick])
    out['normalized_regret'] = (out['regret'] / abs(best) if best else None)
  return out


def _strategy(workdir: str, policies: select_data.WorkdirPolicies,
              ucb_beta: float) -> active_selection.GPStrategy:
  """A-OPS over the workdir's policies (the kernel from its cached actions)."""
  from evaluation import policy_kernel  # pylint: disable=g-import-not-at-top
  gp = active_selection.GPConfig(ucb_beta=ucb_beta)
  distances = policy_kernel.action_distances(policies.actions(workdir))
  return active_selection.make_strategies(
      policies.ope, distances, gp, (active_selection.A_OPS,))[
          active_selection.A_OPS]


def _check_policy_set(store, policy_ids: List[str], new_selection: bool):
  """Records the policy set; refuses episodes spent on another one."""
  stored = store.run_value(SELECTION_KEY)
  if new_selection:
    store.clear_online_episodes()
  elif (stored is not None and stored != list(policy_ids)
        and store.online_episodes()):
    raise SelectionMismatchError(
        f'The workdir\'s online episodes were spent on {len(stored)} '
        f'policies and it now has {len(policy_ids)} with OPE estimates; '
        'pass --new_selection to discard those episodes and start over.')
  store.set_run_value(SELECTION_KEY, list(policy_ids))


class Selector:
  """The selector node: spends the budget through the actor, then stops."""

  def __init__(self, actor, config: LiveConfig, stop_program: bool = True):
    self._actor = actor
    self._config = config
    self._stop_program = stop_program
    self._summary = None

  def run(self) -> None:
    self._summary = select_online(
        self._config, lambda i, path, seed: self._actor.episode(path, seed),
        should_stop=lambda: lp.wait_for_stop(0.0))
    logging.info('Selection: %s', self._summary)
    if self._stop_program:
      lp.stop()

  def summary(self) -> Optional[Dict[str, Any]]:
    return self._summary


def make_program(config: LiveConfig, task: str, discount: float,
                 time_limit: Optional[float],
                 stop_program: bool = True) -> lp.Program:
  """The live selection program: one selector, one actor."""
  program = lp.Program('ohs_select')
  with program.group('actor'):
    actor = program.add_node(lp.CourierNode(
        OnlineActor, task, discount, time_limit))
  with program.group('selector'):
    program.add_node(lp.CourierNode(Selector, actor, config,
                                    stop_program=stop_program))
  return program
