"""The learners the throughput benchmarks compare, built one way for both.

`learner_throughput.py` (state) and `pixel_learner_throughput.py` (pixels)
time ours against Acme 0.4.0's `D4PGLearner` on the same networks and the
same tf.data batches; this module builds either from those networks.
Imported by the scripts beside it, after they have put the project root on
sys.path.
"""

import collections
import time

import numpy as np

# pylint: disable=g-import-not-at-top
from agents import critic
from agents.bc import learning as bc_learning
from agents.crr import learning as crr_learning
from agents.d4pg import learning as d4pg_learning
# pylint: enable=g-import-not-at-top

# Acme's learners read ReplaySample-like items: the batch under `.data`.
_Sample = collections.namedtuple('_Sample', ['data'])

OURS = {
    'bc': (bc_learning.BCLearner, bc_learning.BCConfig),
    'crr': (crr_learning.CRRLearner, crr_learning.CRRConfig),
    'd4pg': (d4pg_learning.D4PGLearner, d4pg_learning.D4PGConfig),
}


def acme_d4pg(policy, q, dataset):
  """Acme's D4PGLearner on our networks; one update per `step()`."""
  # pylint: disable=g-import-not-at-top
  from acme.agents.tf.d4pg import learning as acme_learning
  from acme.utils import loggers
  # pylint: enable=g-import-not-at-top
  return acme_learning.D4PGLearner(
      policy_network=policy, critic_network=q,
      target_policy_network=critic.make_target(policy),
      target_critic_network=critic.make_target(q),
      discount=0.99, target_update_period=100,
      dataset_iterator=iter(dataset.map(_Sample)),
      logger=loggers.NoOpLogger(), checkpoint=False)


def ours(kind, policy, q, dataset, steps_per_call, jit_compile):
  """Our learner of `kind`; `steps_per_call` updates per `step()`."""
  learner_cls, config_cls = OURS[kind]
  config = config_cls(learning_rate=1e-4, steps_per_call=steps_per_call,
                      jit_compile=jit_compile)
  return learner_cls(policy, q, iter(dataset), config)


def interleaved_rates(learners, rounds, updates):
  """Updates/s of each learner, `rounds` times, the learners taking turns.

  Args:
    learners: key -> (learner, updates per `step()`), already warmed up.
    rounds: how many times each learner is timed.
    updates: about how many updates each timing runs.

  Returns:
    key -> [updates/s of each round].
  """
  rates = collections.defaultdict(list)
  for _ in range(rounds):
    for key, (learner, per_step) in learners.items():
      calls = max(1, updates // per_step)
      start = time.time()
      for _ in range(calls):
        learner.step()
      rates[key].append(calls * per_step / (time.time() - start))
  return rates


def median_table(rates, digits):
  """'HxB' -> {kind: median updates/s, 'd4pg_ratio': ours / Acme's}."""
  table = {}
  for (kind, hidden, blocks), values in rates.items():
    table.setdefault(f'{hidden}x{blocks}', {})[kind] = round(
        float(np.median(values)), digits)
  for name, row in table.items():
    row['d4pg_ratio'] = round(row['d4pg'] / row['acme_d4pg'], 2)
    print(name, row, flush=True)
  return table
