"""What decides a generated dataset's content: `GenerationConfig`, run names.

Two configs that are equal make the same dataset; a run's name
(`run_name`) holds everything that decides that run's episodes, so a cached
run is reused only by a config that would play it the same way.
"""

import dataclasses
from typing import Optional

from offline.generation import play
from offline import specs

MAX_SEED = specs.DATASET_SEED_LIMIT  # Ground truth's seeds are far above.
DEFAULT_EPISODES = 100  # Paper Table 4 for cartpole_swingup.
DEFAULT_RUNS = 3
# A D4PG run on cartpole_swingup learns within about 100 episodes.
DEFAULT_D4PG_EPISODES_PER_RUN = 100
# Tasks where D4PG needs longer runs or more updates per step to learn (so
# that the data spans poor to good behaviour): measured here, RESULTS.md.
TASK_D4PG_DEFAULTS = {
    # At samples_per_insert 32, 70 episodes kept returns near 3 (no running).
    'cheetah_run': {'episodes_per_run': 150, 'samples_per_insert': 64.0},
}


@dataclasses.dataclass(frozen=True)
class GenerationConfig:
  """Everything that decides a generated dataset's content.

  Attributes:
    task: RL Unplugged task name.
    episodes: episodes in the dataset, over all runs.
    runs: independent behaviour runs.
    behaviour: 'd4pg' or 'random'.
    episodes_per_run: episodes each run plays; None for the default (100 for
      d4pg so it learns, just enough for `episodes` for random).
    time_limit: episode length in seconds (None: the task's 1000 steps).
    seed: base seed; run i uses seed + i.
    num_shards: shard files in the dataset.
    samples_per_insert: D4PG's replay ratio; samples_per_insert / 256 learner
      updates per environment step; None for the task's default (32, enough
      for cartpole_swingup, or TASK_D4PG_DEFAULTS).
    min_replay_size: D4PG's environment steps before its first learner step
      (at least the batch size, 256); None for Acme's 1000. Smaller only so
      that short test runs learn.
  """
  task: str
  episodes: int = DEFAULT_EPISODES
  runs: int = DEFAULT_RUNS
  behaviour: str = 'd4pg'
  episodes_per_run: Optional[int] = None
  time_limit: Optional[float] = None
  seed: int = 0
  num_shards: int = 10
  samples_per_insert: Optional[float] = None
  min_replay_size: Optional[int] = None

  def __post_init__(self):
    if self.samples_per_insert is None:
      object.__setattr__(self, 'samples_per_insert', float(
          TASK_D4PG_DEFAULTS.get(self.task, {}).get(
              'samples_per_insert', play.D4PG_SAMPLES_PER_INSERT)))

  def run_episodes(self) -> int:
    """Episodes each run plays (the default when `episodes_per_run` is None)."""
    needed = -(-self.episodes // self.runs)
    if self.episodes_per_run is not None:
      return self.episodes_per_run
    if self.behaviour == 'd4pg':
      return max(needed, TASK_D4PG_DEFAULTS.get(self.task, {}).get(
          'episodes_per_run', DEFAULT_D4PG_EPISODES_PER_RUN))
    return needed

  def run_seed(self, run: int) -> int:
    """The environment and agent seed of run `run`."""
    return self.seed + run

  def run_name(self, run: int) -> str:
    """The cache directory name of run `run`: all that decides its episodes."""
    behaviour = self.behaviour
    if behaviour == 'd4pg':
      behaviour += '-' + play.D4PG_GENERATOR
    name = (f'run{run:02d}-{behaviour}-seed{self.run_seed(run)}-'
            f'{self.run_episodes()}ep')
    if self.time_limit is not None:
      name += f'-tl{self.time_limit:g}'
    if (self.behaviour == 'd4pg' and
        self.samples_per_insert != play.D4PG_SAMPLES_PER_INSERT):
      name += f'-spi{self.samples_per_insert:g}'
    if (self.behaviour == 'd4pg' and self.min_replay_size is not None and
        self.min_replay_size != play.D4PG_MIN_REPLAY):
      name += f'-mr{self.min_replay_size}'
    return name

  def validate(self) -> None:
    """Raises ValueError (naming the flag) for a config that cannot be made."""
    spec = specs.task_spec(self.task)
    if spec.has_images and self.behaviour != 'random':
      raise ValueError(
          f'--behaviour={self.behaviour} cannot play pixel task '
          f'{self.task!r} (D4PG here learns from state); pass '
          '--behaviour=random (a dataset for function, not results), or for '
          'cartpole_swingup_pixels --from_state_dataset=<a cartpole_swingup '
          'dataset>.')
    if self.behaviour not in play.BEHAVIOURS:
      raise ValueError(f'--behaviour={self.behaviour!r} is unknown; use one '
                       f'of {", ".join(play.BEHAVIOURS)}.')
    if self.runs < 1 or self.episodes < self.runs:
      raise ValueError(f'--episodes={self.episodes} and --runs={self.runs}: '
                       'need at least one run and one episode per run.')
    if self.run_episodes() * self.runs < self.episodes:
      raise ValueError(f'--episodes_per_run={self.episodes_per_run} is too '
                       f'few for {self.episodes} episodes over {self.runs} '
                       'runs; raise it.')
    if not 0 <= self.seed or self.seed + self.runs > MAX_SEED:
      raise ValueError(f'--seed={self.seed} must be in [0, '
                       f'{MAX_SEED - self.runs}] (ground truth uses seeds '
                       f'from 1e9 up).')
    if self.time_limit is not None and self.time_limit <= 0:
      raise ValueError(f'--time_limit={self.time_limit} must be positive.')
    if not self.samples_per_insert > 0:
      raise ValueError(f'--samples_per_insert={self.samples_per_insert} must '
                       'be positive.')
    if self.min_replay_size is not None and self.min_replay_size < 1:
      raise ValueError(f'--min_replay_size={self.min_replay_size} must be '
                       'positive.')
