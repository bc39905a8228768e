"""Quiet logs by default: TensorFlow's CUDA and oneDNN chatter off unless asked for.

Importing any of the project's packages calls `configure()` before TensorFlow loads.
Set OHS_VERBOSE=1 (or pass --verbose to a CLI, which calls `configure(verbose=True)`)
to see everything.
"""

import logging
import os
import warnings

_VERBOSE_ENV = 'OHS_VERBOSE'


def verbose_requested() -> bool:
  return os.environ.get(_VERBOSE_ENV, '').lower() in ('1', 'true', 'yes')


def configure(verbose: bool = False) -> None:
  """Sets log levels for TensorFlow, absl and friends; idempotent."""
  # TensorFlow sets TF2_BEHAVIOR=1 itself when it is imported; imported first
  # inside absl's app.run (every console script imports it inside main) without
  # it already set, TF 2.8 loses functions from its registry: `Function
  # while_cond_N is not defined` or `Can't find a function ...` when a
  # tf.function runs (tensorflow/tensorflow#55889). Set before any import, it
  # also reaches every worker process.
  os.environ['TF2_BEHAVIOR'] = '1'
  if verbose:
    os.environ[_VERBOSE_ENV] = '1'
  if verbose_requested():
    os.environ['TF_CPP_MIN_LOG_LEVEL'] = '0'
    logging.getLogger('tensorflow').setLevel(logging.INFO)
    return
  # Read by each process's TensorFlow runtime when it starts, so this reaches
  # the Launchpad workers. Set, not defaulted: importing TensorFlow first sets
  # it to '1' itself, which would otherwise be inherited by every worker.
  os.environ['TF_CPP_MIN_LOG_LEVEL'] = '3'
  os.environ.setdefault('TF_ENABLE_ONEDNN_OPTS', '0')
  # No GPU here: stop TensorFlow probing for CUDA libraries.
  os.environ.setdefault('CUDA_VISIBLE_DEVICES', '')
  os.environ.setdefault('GRPC_VERBOSITY', 'ERROR')
  # Nothing here renders: stop dm_control probing for a display.
  os.environ.setdefault('MUJOCO_GL', 'disable')
  os.environ.setdefault('PYTHONWARNINGS', 'ignore')
  logging.getLogger('tensorflow').setLevel(logging.ERROR)
  warnings.filterwarnings('ignore', category=DeprecationWarning)
  warnings.filterwarnings('ignore', category=UserWarning, module='gym')
  try:
    from absl import logging as absl_logging  # pylint: disable=g-import-not-at-top
    absl_logging.set_verbosity(absl_logging.WARNING)
  except ImportError:
    pass
