"""Algorithm registry: name -> learner builder and hyperparameter axes.

launch/ and evaluation/ never name an algorithm; they ask this registry.
BC, CRR and D4PG are registered here with the paper's axes (Table 3). A user
adds one with

  registry.register('my_alg', build_my_alg, axes={'hidden_size': (64, 1024)},
                    defaults={'my_weight': 0.5})

where `build_my_alg(task_spec, hparams, iterator, discount, counter, logger,
checkpoint_dir)` returns a learner (usually an `agents.learning.OfflineLearner`
subclass; see docs/extending.md). Sweep workers are fresh processes, so put
the `register` call in a module and name it in the environment variable
OHS_ALGORITHMS (comma-separated module names); every process imports those
modules when it imports this one. Importing this module does not import
TensorFlow; builders import it when called.
"""

import dataclasses
import importlib
import os
from typing import Any, Callable, Dict, List, Mapping, Sequence, Tuple

ALGORITHMS_ENV = 'OHS_ALGORITHMS'
AUTO_JIT_MIN_STEPS = 500

# Learner-building function: (task_spec, hparams, iterator, discount, counter,
# logger, checkpoint_dir) -> learner with step(num_updates), num_steps,
# policy_network, critic_network and save_checkpoint().
Builder = Callable[..., Any]

DEFAULT_BATCH_SIZE = 256

# Settings every algorithm accepts. Axes of the paper's grid (Table 3) are
# hidden_size, num_blocks and learning_rate; the rest are engineering knobs.
COMMON_DEFAULTS: Mapping[str, Any] = {
    'hidden_size': 256,
    'num_blocks': 1,
    'learning_rate': 1e-4,
    'batch_size': DEFAULT_BATCH_SIZE,
    'steps_per_call': 50,
    # True, False or 'auto' (train_cell: XLA when the cell trains at least
    # AUTO_JIT_MIN_STEPS steps; compiling costs seconds, and pays off after a
    # few hundred small-network steps).
    'jit_compile': 'auto',
    'distributional_critic': True,  # False: the MSE critic of Appendix C.
    # Hard target copy every this many updates (the paper's 100). Short CPU
    # runs lower it so the critic gets enough Bellman backups (launch/grids).
    'target_update_period': 100,
}
COMMON_AXES: Mapping[str, Tuple[Any, ...]] = {
    'hidden_size': (64, 1024),
    'num_blocks': (1, 5),
    'learning_rate': (1e-3, 1e-5),
}


class UnknownAlgorithmError(ValueError):
  """An algorithm name that is not registered."""


@dataclasses.dataclass(frozen=True)
class AlgorithmSpec:
  """A registered algorithm.

  Attributes:
    name: registry name, e.g. 'crr'.
    builder: builds networks and learner (see `Builder`).
    axes: hyperparameter name -> the paper's grid values.
    defaults: every accepted hyperparameter -> its default.
  """
  name: str
  builder: Builder
  axes: Mapping[str, Tuple[Any, ...]]
  defaults: Mapping[str, Any]

  def resolve(self, hparams: Mapping[str, Any]) -> Dict[str, Any]:
    """The defaults overridden by `hparams`; unknown names are an error."""
    unknown = sorted(set(hparams) - set(self.defaults))
    if unknown:
      raise ValueError(
          f'Unknown hyperparameter(s) {", ".join(unknown)} for algorithm '
          f'{self.name!r}; known ones are: {", ".join(sorted(self.defaults))}.')
    resolved = dict(self.defaults)
    resolved.update(hparams)
    return resolved


_REGISTRY: Dict[str, AlgorithmSpec] = {}


def register(name: str, builder: Builder,
             axes: Mapping[str, Sequence[Any]] = COMMON_AXES,
             defaults: Mapping[str, Any] = None,
             replace: bool = False) -> AlgorithmSpec:
  """Registers an algorithm.

  Args:
    name: its name in grids, policy ids and reports.
    builder: (task_spec, hparams, iterator, discount, counter, logger,
      checkpoint_dir) -> learner.
    axes: hyperparameter name -> grid values (the paper's, for its grid).
    defaults: extra hyperparameters and defaults beyond COMMON_DEFAULTS.
    replace: allow replacing an existing registration.

  Returns:
    The AlgorithmSpec.
  """
  if name in _REGISTRY and not replace:
    raise ValueError(f'Algorithm {name!r} is already registered; pass '
                     'replace=True to replace it.')
  all_defaults = dict(COMMON_DEFAULTS)
  all_defaults.update(defaults or {})
  for axis in axes:
    if axis not in all_defaults:
      raise ValueError(f'Axis {axis!r} of algorithm {name!r} has no default; '
                       'add it to defaults.')
  spec = AlgorithmSpec(name=name, builder=builder,
                       axes={k: tuple(v) for k, v in axes.items()},
                       defaults=all_defaults)
  _REGISTRY[name] = spec
  return spec


def unregister(name: str) -> None:
  """Removes an algorithm (tests and notebooks)."""
  _REGISTRY.pop(name, None)


def get(name: str) -> AlgorithmSpec:
  """The spec of a registered algorithm, or a one-sentence error."""
  try:
    return _REGISTRY[name]
  except KeyError:
    raise UnknownAlgorithmError(
        f'Unknown algorithm {name!r}; registered algorithms are: '
        f'{", ".join(names())}.') from None


def names() -> List[str]:
  """Registered algorithm names, in registration order."""
  return list(_REGISTRY)


# --- Built-in algorithms. ----------------------------------------------------


def resolve_jit(jit_compile, num_steps: int = None,
                has_images: bool = False) -> bool:
  """The jit_compile hparam as a bool.

  'auto': XLA unless the run is short, and never for a pixel task: XLA's CPU
  convolutions (and their gradients) run about 1.7x slower than TensorFlow's
  own kernels here (a 3-conv torso at batch 256, one thread: 0.39 s against
  0.23 s per forward and backward pass), and the convolutions are most of a
  pixel learner's step. An explicit True still compiles.
  """
  if jit_compile == 'auto':
    if has_images:
      return False
    return num_steps is None or num_steps >= AUTO_JIT_MIN_STEPS
  if isinstance(jit_compile, str):
    raise ValueError(f"jit_compile must be true, false or 'auto', got "
                     f'{jit_compile!r}.')
  return bool(jit_compile)


def _networks(policy_kind, task_spec, hparams, discount):
  from agents import networks  # pylint: disable=g-import-not-at-top
  support = networks.value_support(task_spec.reward_range, discount)
  return networks.make_task_networks(
      policy_kind, task_spec, int(hparams['hidden_size']),
      int(hparams['num_blocks']), support,
      distributional=bool(hparams['distributional_critic']))


def _common_config(hparams, discount, task_spec=None) -> Dict[str, Any]:
  return dict(learning_rate=float(hparams['learning_rate']),
              discount=float(discount),
              steps_per_call=int(hparams['steps_per_call']),
              jit_compile=resolve_jit(
                  hparams['jit_compile'],
                  has_images=bool(getattr(task_spec, 'has_images', False))),
              target_update_period=int(hparams['target_update_period']))


def build_bc(task_spec, hparams, iterator, discount, counter, logger,
             checkpoint_dir):
  """BC learner with a Gaussian policy and the shared critic."""
  from agents import bc  # pylint: disable=g-import-not-at-top
  policy, critic_network = _networks('gaussian', task_spec, hparams, discount)
  return bc.BCLearner(policy, critic_network, iterator,
                      bc.BCConfig(**_common_config(hparams, discount,
                                                   task_spec)),
                      counter=counter, logger=logger,
                      checkpoint_dir=checkpoint_dir)


def build_crr(task_spec, hparams, iterator, discount, counter, logger,
              checkpoint_dir):
  """CRR learner (exp or binary weights) with a Gaussian policy."""
  from agents import crr  # pylint: disable=g-import-not-at-top
  policy, critic_network = _networks('gaussian', task_spec, hparams, discount)
  config = crr.CRRConfig(beta=float(hparams['beta']),
                         crr_mode=str(hparams['crr_mode']),
                         **_common_config(hparams, discount, task_spec))
  return crr.CRRLearner(policy, critic_network, iterator, config,
                        counter=counter, logger=logger,
                        checkpoint_dir=checkpoint_dir)


def build_d4pg(task_spec, hparams, iterator, discount, counter, logger,
               checkpoint_dir):
  """Offline D4PG learner with a deterministic tanh policy."""
  from agents import d4pg  # pylint: disable=g-import-not-at-top
  policy, critic_network = _networks('deterministic', task_spec, hparams,
                                     discount)
  return d4pg.D4PGLearner(policy, critic_network, iterator,
                          d4pg.D4PGConfig(**_common_config(hparams, discount,
                                                           task_spec)),
                          counter=counter, logger=logger,
                          checkpoint_dir=checkpoint_dir)


register('bc', build_bc)
register('crr', build_crr,
         axes=dict(COMMON_AXES, beta=(0.1, 10.0)),
         defaults={'beta': 1.0, 'crr_mode': 'exp'})
register('d4pg', build_d4pg)


def load_plugins(modules: str = None) -> None:
  """Imports the modules named in OHS_ALGORITHMS (they call `register`)."""
  modules = os.environ.get(ALGORITHMS_ENV, '') if modules is None else modules
  for module in filter(None, (m.strip() for m in modules.split(','))):
    try:
      importlib.import_module(module)
    except ImportError as e:
      raise ImportError(
          f'{ALGORITHMS_ENV} names module {module!r}, which cannot be '
          f'imported ({e}); fix the variable or the module path.') from e


load_plugins()
