"""Hyperparameter grids as data: a grid is a list of frozen cell configs.

A cell is one learner run (algorithm + hyperparameters); it is snapshotted at several
learner-step counts, and each snapshot is one policy to rank. `paper` is Table 3 of the
paper exactly; `cpu` (the default, about 30 minutes) and `tiny` (tests) scale the same
axes down so they finish on a 2-core machine; `long` trains into the paper's range of
learner steps (2-3 hours a task on 2 cores). A user grid is a JSON file (see `load_grid`).
"""

import dataclasses
import hashlib
import itertools
import json
import os
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple


class GridError(ValueError):
  """A grid name or grid file that cannot be used."""


@dataclasses.dataclass(frozen=True)
class Cell:
  """One learner run of the grid.

  Attributes:
    algorithm: registry name of the offline RL algorithm ('bc', 'crr', 'd4pg', ...).
    hparams: the algorithm's hyperparameters, as sorted (key, value) pairs.
    snapshot_steps: learner-step counts at which the policy is saved.
  """
  algorithm: str
  hparams: Tuple[Tuple[str, Any], ...]
  snapshot_steps: Tuple[int, ...]

  @property
  def hparams_dict(self) -> Dict[str, Any]:
    return dict(self.hparams)

  @property
  def cell_id(self) -> str:
    """A readable, stable id: algorithm, the values, and a short hash."""
    parts = [self.algorithm] + [
        f'{_short(k)}{_fmt(v)}' for k, v in self.hparams]
    digest = hashlib.sha1(json.dumps(
        [self.algorithm, self.hparams, self.snapshot_steps]).encode()
                          ).hexdigest()[:6]
    return '_'.join(parts + [digest])

  def policy_id(self, learner_steps: int) -> str:
    from agents import training  # pylint: disable=g-import-not-at-top
    return training.policy_id_for(self.cell_id, learner_steps)


def _short(key: str) -> str:
  return {'hidden_size': 'h', 'num_blocks': 'b', 'learning_rate': 'lr',
          'beta': 'beta', 'crr_mode': '', 'batch_size': 'bs',
          'target_update_period': 'tu'}.get(key, key)


def _fmt(value: Any) -> str:
  if isinstance(value, float):
    return f'{value:g}'
  return str(value)


@dataclasses.dataclass(frozen=True)
class Grid:
  """A whole grid: its cells and the settings of evaluation that go with it.

  Attributes:
    name: 'paper', 'cpu', 'tiny', 'pixels' or the user file's name.
    cells: the learner runs.
    fqe: FQE settings (keyword arguments of agents.fqe.FQEConfig).
    gt_episodes: ground-truth episodes per policy.
    discount: gamma, shared by the critics and the ground truth.
    time_limit: episode length in seconds for ground truth (None: the task's own).
    bootstrap_candidates: after FQE of every policy (the screen), this many
      policies of highest OPE V(s0) are fitted again with
      `bootstrap_replicates` bootstrap replicates each, for the intervals the
      selection strategies use (0: no second stage).
    bootstrap_replicates: replicates per candidate.
    model: settings of the model-based estimator that differ from its
      defaults (keyword arguments of agents.dynamics.DynamicsConfig; the
      grid's discount and the sweep's seed are added).
  """
  name: str
  cells: Tuple[Cell, ...]
  fqe: Tuple[Tuple[str, Any], ...] = ()
  gt_episodes: int = 100
  discount: float = 0.99
  time_limit: Optional[float] = None
  bootstrap_candidates: int = 0
  bootstrap_replicates: int = 8
  model: Tuple[Tuple[str, Any], ...] = ()

  @property
  def num_policies(self) -> int:
    return sum(len(c.snapshot_steps) for c in self.cells)

  @property
  def fqe_dict(self) -> Dict[str, Any]:
    return dict(self.fqe)

  @property
  def model_dict(self) -> Dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in self.model}

  def to_json(self) -> Dict[str, Any]:
    # `model` only when set, so a workdir of a grid from before it resumes.
    extra = {'model': self.model_dict} if self.model else {}
    return {**extra, 
        'name': self.name,
        'discount': self.discount,
        'gt_episodes': self.gt_episodes,
        'time_limit': self.time_limit,
        'fqe': self.fqe_dict,
        'bootstrap_candidates': self.bootstrap_candidates,
        'bootstrap_replicates': self.bootstrap_replicates,
        'cells': [{'algorithm': c.algorithm, 'hparams': c.hparams_dict,
                   'snapshot_steps': list(c.snapshot_steps)}
                  for c in self.cells],
    }


def make_cells(algorithms: Mapping[str, Mapping[str, Sequence[Any]]],
               shared: Mapping[str, Sequence[Any]],
               snapshot_steps: Sequence[int]) -> Tuple[Cell, ...]:
  """The full product of the shared axes and each algorithm's own axes."""
  cells = []
  for algorithm, own in algorithms.items():
    axes = {**shared, **own}
    keys = sorted(axes)
    for values in itertools.product(*(axes[k] for k in keys)):
      cells.append(Cell(algorithm=algorithm,
                        hparams=tuple(zip(keys, values)),
                        snapshot_steps=tuple(snapshot_steps)))
  return tuple(cells)


def paper_grid() -> Grid:
  """Table 3: 256 policies a task (64 BC, 128 CRR, 64 D4PG)."""
  return Grid(
      name='paper',
      cells=make_cells(
          algorithms={'bc': {}, 'crr': {'beta': (0.1, 10.0)}, 'd4pg': {}},
          shared={'hidden_size': (64, 1024), 'num_blocks': (1, 5),
                  'learning_rate': (1e-3, 1e-5)},
          snapshot_steps=tuple(range(50_000, 250_000, 25_000))),
      fqe=(('hidden_size', 1024), ('num_blocks', 4), ('learning_rate', 1e-4),
           ('num_steps', 250_000)),
      gt_episodes=100)


# FQE of the `cpu` grid: FQEConfig's CPU network, fitted until the
# convergence rule (agents/fqe/convergence.py) accepts each policy, at most
# 16k updates (cheetah_run needed about 9k; RESULTS.md).
CPU_FQE = (('convergence_tolerance', 0.01), ('num_steps', 16_000))


def cpu_grid() -> Grid:
  """The default: Table 3's axes scaled to finish on a 2-core machine.

  64 policies: 32 cells (8 BC, 16 CRR, 8 D4PG) snapshotted twice. Hidden sizes
  32/128 (a 4x ratio; the paper's 64/1024 is 16x), blocks 1/2, 1k and 3k
  learner steps (the paper: 50k-225k).
  Learning rates 1e-3/1e-4 instead of the paper's 1e-3/1e-5: with 75x fewer
  steps, lr 1e-5 leaves the learners' critics at their initial value (the
  middle of the support), which says nothing about ORL critics (RESULTS.md,
  first cartpole run); 1e-4 for 3k steps moves the weights about as far as
  1e-5 for the paper's 25k-225k.
  With so few steps the learners copy their target critic every 10 updates
  instead of 100, so their own (ORL) critics get the 100-300 Bellman backups
  that gamma 0.99 needs (the paper's runs had 500-2250); FQE's CPU default does
  the same.
  Ground truth uses 20 episodes per policy, below the paper's 100, to fit the
  30-minute budget; pass --gt_episodes=100 to match the paper (5x the
  ground-truth time).
  FQE fits every policy until it converges (CPU_FQE), then fits the 8
  policies of highest OPE V(s0) again as 8 bootstrap replicates each (64
  critics, in stacked runs of 16): intervals for every policy (8 replicates
  of all 64) would cost 8x the FQE time, beyond the budget, and the pick is
  made among the top candidates anyway.
  """
  return Grid(
      name='cpu',
      cells=make_cells(
          algorithms={'bc': {}, 'crr': {'beta': (0.1, 10.0)}, 'd4pg': {}},
          shared={'hidden_size': (32, 128), 'num_blocks': (1, 2),
                  'learning_rate': (1e-3, 1e-4),
                  'target_update_period': (10,)},
          snapshot_steps=(1_000, 3_000)),
      fqe=CPU_FQE,
      gt_episodes=20,
      bootstrap_candidates=8,
      bootstrap_replicates=8)


def long_grid() -> Grid:
  """Policies trained into the paper's range: 24 policies, 8 cells.

  Table 3's algorithms, betas and learning rates (1e-3, 1e-5), hidden 64
  and 1 block (the paper's smaller sizes: 1024 units or 5 blocks cost
  several times the updates, beyond 2 cores), the paper's target copy every
  100 updates and batch 256, each cell snapshotted at 50k, 100k and 150k
  learner steps (Table 3: 50k-225k). FQE and its bootstrap stage as in the
  `cpu` grid; 100 ground-truth episodes per policy, as the paper.

  Cost with --num_learners=2 --num_fqe=2 --num_actors=2 on cartpole_swingup's
  100k-transition default dataset (RESULTS.md): on the AMD EPYC 2-vCPU
  machine of 2026-12-21, 64 minutes end to end (training 33 minutes at
  280-385 updates/s per learner, then FQE, its bootstrap and 24 x 100
  ground-truth episodes); walker_walk's 800-episode dataset 53 minutes
  (training 30); on a slower one of the same kind the learners ran
  at 85-190 updates/s, about 1.7 hours of training. Datasets of 2M
  transitions cost more in FQE and ground truth, not in training. A sweep
  this long will be interrupted: run the same command again and it
  resumes, keeping every
  finished task and continuing each cell from its last checkpoint (every
  5 minutes and at each snapshot).
  """
  return Grid(
      name='long',
      cells=make_cells(
          algorithms={'bc': {}, 'crr': {'beta': (0.1, 10.0)}, 'd4pg': {}},
          shared={'hidden_size': (64,), 'num_blocks': (1,),
                  'learning_rate': (1e-3, 1e-5)},
          snapshot_steps=(50_000, 100_000, 150_000)),
      fqe=CPU_FQE,
      gt_episodes=100,
      bootstrap_candidates=8,
      bootstrap_replicates=8)


def long_wide_grid() -> Grid:
  """`long`'s schedule with wider networks: 12 policies, 4 cells.

  BC, CRR beta 0.1 and 10, D4PG at hidden 128 with 2 residual blocks and
  learning rate 1e-3, each snapshotted at 50k, 100k and 150k learner steps;
  FQE, its bootstrap stage and 100 ground-truth episodes as in `long`. On
  cheetah_run's 2000-episode dataset `long`'s hidden-64, 1-block policies
  stay below the data (best 23.95 against its mean discounted return 30.03),
  while the `cpu` grid's 128-unit, 2-block networks reached 26.7 after 3k
  steps; every lr-1e-5 policy of `long` was weak on all four of its reports
  (best 13-20 against 19-66 at 1e-3), so this grid spends the learner time
  on the width instead. A learner step costs about twice `long`'s.

  Cost with --num_learners=2 --num_fqe=2 --num_actors=2 on cheetah_run's
  2000 episodes (2M transitions; RESULTS.md), 2026-12-24 on the 2-vCPU
  machine with model refits and tests beside it: 96 minutes end to end,
  peak 15.1 GiB PSS (training 81 minutes at 40-135 updates/s per learner,
  then FQE 8 and its bootstrap 6; ground truth and the model fit beside
  training). Its 12 policies sit in one FQE batch, so FQE starts when the
  last cell has trained.
  """
  return Grid(
      name='long_wide',
      cells=make_cells(
          algorithms={'bc': {}, 'crr': {'beta': (0.1, 10.0)}, 'd4pg': {}},
          shared={'hidden_size': (128,), 'num_blocks': (2,),
                  'learning_rate': (1e-3,)},
          snapshot_steps=(50_000, 100_000, 150_000)),
      fqe=CPU_FQE,
      gt_episodes=100,
      bootstrap_candidates=8,
      bootstrap_replicates=8)


def tiny_grid() -> Grid:
  """For tests: every algorithm, both CRR betas, small networks, short runs."""
  return Grid(
      name='tiny',
      cells=make_cells(
          algorithms={'bc': {}, 'crr': {'beta': (0.1, 10.0)}, 'd4pg': {}},
          shared={'hidden_size': (16,), 'num_blocks': (1,),
                  'learning_rate': (1e-3,), 'batch_size': (32,)},
          snapshot_steps=(20, 40)),
      fqe=(('hidden_size', 16), ('num_blocks', 1), ('num_steps', 200),
           ('batch_size', 32)),
      gt_episodes=2,
      time_limit=0.5,
      bootstrap_candidates=2,
      bootstrap_replicates=2,
      model=(('num_members', 2), ('trunk_sizes', (16,)), ('head_size', 8),
             ('max_steps', 100), ('eval_every', 50), ('num_starts', 4)))


# The pixel critic's ConvTorso learns from scratch, so it needs more updates
# than the state critic's 2k-9k; 8k updates are 800 backups (0.99^800 is
# 0.03%), the cap at which an unconverged fit stops.
PIXEL_FQE_CAP = 8_000


def pixels_grid() -> Grid:
  """cartpole_swingup_pixels at CPU size: 16 policies.

  8 cells (2 BC, 4 CRR, 2 D4PG: learning rates 1e-3/1e-4, CRR betas
  0.1/10), hidden 64 with one block, snapshotted at the `cpu` grid's 1k and
  3k learner steps, at batch 32. With FQE to convergence a sweep took
  122 minutes on 2 cores with --num_learners=2 --num_fqe=2 (training
  35 minutes, each 4-policy FQE fit 6,000-8,000 updates at about 270 a
  minute; RESULTS.md); with a fixed 2,000 FQE updates it took 32 minutes.
  At batch 64 with 10 ground-truth
  episodes the same grid needed about 97 CPU minutes (training 8 x 4.5,
  FQE 4 x 10, ground truth 16 x 1.2), more than 2 cores give in 45. A pixel
  learner step costs about 8 ConvTorso passes (agents/encoders.py), so its
  cost is about proportional to the batch.
  FQE fits each policy at batch 32 until the convergence rule accepts it
  (as the `cpu` grid's), at least 2,000 and at most PIXEL_FQE_CAP updates,
  no bootstrap stage: a fixed 2,000 updates (200 backups) left the pixel
  critic still falling (mean V(s0) 22.6 at 1,500, 18.8 at 2,000, against
  actual values near 7.5; RESULTS.md). Sweeps of pixel tasks hand FQE out
  4 policies at a time (`coordinator.default_fqe_batch_size`), so with
  --num_fqe=2 it runs beside training. Ground truth: 5 episodes per policy
  of 5 s (500 steps) instead of 10 s: each step renders the camera (10-15
  ms), and with gamma 0.99 the steps after 500 weigh 0.99^500 = 0.7% of the
  discounted return. Measured here: RESULTS.md. The same grid on the state
  task (cartpole_swingup) compares pixels with state on the same episodes
  (RESULTS.md).
  """
  return Grid(
      name='pixels',
      cells=make_cells(
          algorithms={'bc': {}, 'crr': {'beta': (0.1, 10.0)}, 'd4pg': {}},
          shared={'hidden_size': (64,), 'num_blocks': (1,),
                  'learning_rate': (1e-3, 1e-4),
                  'target_update_period': (10,), 'batch_size': (32,)},
          snapshot_steps=(1_000, 3_000)),
      fqe=(('batch_size', 32), ('convergence_tolerance', 0.01),
           ('num_steps', PIXEL_FQE_CAP)),
      gt_episodes=5,
      time_limit=5.0,
      bootstrap_candidates=0)


BUILTIN = {'paper': paper_grid, 'cpu': cpu_grid, 'long': long_grid,
           'long_wide': long_wide_grid, 'tiny': tiny_grid,
           'pixels': pixels_grid}


def load_grid(name_or_path: str) -> Grid:
  """A built-in grid by name, or a user grid from a JSON file.

  The file holds either explicit cells,
    {"cells": [{"algorithm": "bc", "hparams": {...}, "snapshot_steps": [...]}], ...}
  or axes to multiply out,
    {"algorithms": {"bc": {}, "crr": {"beta": [0.1, 10]}},
     "shared": {"hidden_size": [64], ...}, "snapshot_steps": [1000, 2000], ...}
  plus optional "fqe", "gt_episodes", "discount", "time_limit".
  """
  if name_or_path in BUILTIN:
    return check_grid(BUILTIN[name_or_path]())
  if not os.path.exists(name_or_path):
    raise GridError(
        f'Grid {name_or_path!r} is neither a built-in grid '
        f'({", ".join(BUILTIN)}) nor an existing JSON file; give one of those.')
  try:
    with open(name_or_path) as f:
      spec = json.load(f)
  except json.JSONDecodeError as e:
    raise GridError(f'Grid file {name_or_path} is not valid JSON ({e}); '
                    'fix the file.') from None
  return check_grid(grid_from_json(spec, name=os.path.splitext(
      os.path.basename(name_or_path))[0]))


def grid_from_json(spec: Mapping[str, Any], name: str,
                   allow_empty: bool = False) -> Grid:
  """Builds a grid from its JSON form (the inverse of Grid.to_json).

  `allow_empty`: a grid without cells is valid (a sweep of policies trained
  elsewhere, `ohs-sweep --policies`, trains nothing).
  """
  try:
    if 'cells' in spec:
      cells = tuple(
          Cell(algorithm=c['algorithm'],
               hparams=tuple(sorted(c.get('hparams', {}).items())),
               snapshot_steps=tuple(int(s) for s in c['snapshot_steps']))
          for c in spec['cells'])
    else:
      cells = make_cells(spec['algorithms'], spec.get('shared', {}),
                         [int(s) for s in spec['snapshot_steps']])
  except (KeyError, TypeError) as e:
    raise GridError(f'Grid {name!r} lacks or misuses the field {e}; see '
                    'launch/grids.py:load_grid for the format.') from None
  if not cells and not allow_empty:
    raise GridError(f'Grid {name!r} has no cells; add at least one.')
  for cell in cells:
    if not cell.snapshot_steps or min(cell.snapshot_steps) <= 0:
      raise GridError(f'Grid {name!r}: cell {cell.cell_id} needs positive '
                      'snapshot_steps.')
  return Grid(
      name=spec.get('name', name), cells=cells,
      fqe=tuple(sorted(spec.get('fqe', {}).items())),
      gt_episodes=int(spec.get('gt_episodes', 100)),
      discount=float(spec.get('discount', 0.99)),
      time_limit=spec.get('time_limit'),
      bootstrap_candidates=spec.get('bootstrap_candidates', 0),
      bootstrap_replicates=spec.get('bootstrap_replicates', 8),
      model=tuple(sorted((k, tuple(v) if isinstance(v, list) else v)
                         for k, v in spec.get('model', {}).items())))


def _type_error(value: Any, default: Any) -> Optional[str]:
  """Why `value` cannot stand in for a hyperparameter whose default is
  `default` (None: it can). Numbers take numbers (an int where a float is
  expected), flags take true/false, names take strings."""
  if isinstance(default, bool):
    return None if isinstance(value, bool) else 'true or false'
  if isinstance(default, int):
    ok = isinstance(value, int) and not isinstance(value, bool)
    return None if ok else 'an integer'
  if isinstance(default, float):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    return None if ok else 'a number'
  if isinstance(default, str):
    return None if isinstance(value, str) else 'a string'
  return None


def check_grid(grid: Grid) -> Grid:
  """Refuses, in one sentence, a grid the sweep could not run.

  Checked before any node starts: every algorithm is registered (plugins
  through OHS_ALGORITHMS), every hyperparameter is one its algorithm accepts
  and of its default's type (`jit_compile` also takes 'auto'), and the FQE
  settings are FQEConfig fields of the right type and range.

  Returns:
    The grid, unchanged.

  Raises:
    GridError: naming the grid, the cell and the bad setting.
  """
  # pylint: disable=g-import-not-at-top
  from agents import registry
  from agents.fqe import config as fqe_config
  # pylint: enable=g-import-not-at-top
  for cell in grid.cells:
    try:
      spec = registry.get(cell.algorithm)
      resolved = spec.resolve(cell.hparams_dict)
      registry.resolve_jit(resolved['jit_compile'])
    except ValueError as e:
      raise GridError(f'Grid {grid.name!r}: {e}') from None
    for key, value in cell.hparams:
      if key == 'jit_compile':
        continue
      want = _type_error(value, spec.defaults[key])
      if want:
        raise GridError(
            f'Grid {grid.name!r}: {cell.algorithm} hyperparameter {key}='
            f'{value!r} must be {want} (its default is '
            f'{spec.defaults[key]!r}); fix the grid.')
  defaults = fqe_config.FQEConfig()
  fields = {f.name for f in dataclasses.fields(fqe_config.FQEConfig)}
  for key, value in grid.fqe:
    if key not in fields:
      raise GridError(
          f'Grid {grid.name!r}: unknown FQE setting {key!r}; known ones are '
          f'{", ".join(sorted(fields))}.')
    want = _type_error(value, getattr(defaults, key))
    if want:
      raise GridError(f'Grid {grid.name!r}: FQE setting {key}={value!r} must '
                      f'be {want}; fix the grid.')
  try:
    defaults.replace(**grid.fqe_dict)
  except (ValueError, TypeError) as e:
    raise GridError(f'Grid {grid.name!r}: {e}') from None
  from agents.dynamics import config as dynamics_config  # pylint: disable=g-import-not-at-top
  known = {f.name for f in dataclasses.fields(dynamics_config.DynamicsConfig)}
  for key, _ in grid.model:
    if key not in known:
      raise GridError(
          f'Grid {grid.name!r}: unknown model setting {key!r}; known ones '
          f'are {", ".join(sorted(known))}.')
  try:
    dynamics_config.DynamicsConfig(**grid.model_dict)
  except (ValueError, TypeError) as e:
    raise GridError(f'Grid {grid.name!r}: model settings: {e}') from None
  for key, least in (('bootstrap_candidates', 0), ('bootstrap_replicates', 2)):
    value = getattr(grid, key)
    if not isinstance(value, int) or isinstance(value, bool) or value < least:
      raise GridError(f'Grid {grid.name!r}: {key}={value!r} must be an '
                      f'integer of at least {least}; fix the grid.')
  return grid


def policy_rows(grid: Grid) -> List[Tuple[Cell, int]]:
  """Every (cell, learner_steps) pair: the policies the grid produces."""
  return [(c, s) for c in grid.cells for s in c.snapshot_steps]
