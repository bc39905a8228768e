"""Quiet logs by default: TensorFlow's CUDA and oneDNN chatter off unless asked for.

Importing any of the project's packages calls `configure()` before TensorFlow loads.
Set OHS_VERBOSE=1 (or pass --verbose to a CLI, which calls `configure(verbose=True)`)
to see everything. The settings travel to child processes in the environment, so a
spawned process that imports the project is as quiet (or as verbose) as its parent.
The same way, every process gets the project's TensorFlow kernel and rendering
defaults (oneDNN on, `MUJOCO_GL`), each unless the environment already sets it.
"""

import logging
import os
import warnings

_VERBOSE_ENV = 'OHS_VERBOSE'
# Warnings never shown unless verbose, whatever filters a library installs later.
_QUIET_CATEGORIES = (DeprecationWarning, PendingDeprecationWarning)

# TF_ENABLE_ONEDNN_OPTS unless the environment sets it (see `configure`).
ONEDNN_DEFAULT = '1'

_state = {'showwarning': None, 'set_pythonwarnings': False}


def default_gl_backend() -> str:
  """'egl' when libEGL can be loaded, else 'disable' (no rendering)."""
  import ctypes.util  # pylint: disable=g-import-not-at-top
  return 'egl' if ctypes.util.find_library('EGL') else 'disable'


def verbose_requested() -> bool:
  return os.environ.get(_VERBOSE_ENV, '').lower() in ('1', 'true', 'yes')


def _quiet_showwarning(message, category, filename, lineno, file=None,
                       line=None):
  """warnings.showwarning that drops deprecation warnings and gym's chatter.

  A filter is not enough: gym's logger (imported by acme.wrappers) installs
  `simplefilter('once', DeprecationWarning)` in front of every other filter, so
  reverb's and tensorflow_probability's distutils DeprecationWarnings printed.
  """
  if issubclass(category, _QUIET_CATEGORIES):
    return
  if (issubclass(category, UserWarning) and
      f'{os.sep}gym{os.sep}' in str(filename)):
    return
  _state['showwarning'](message, category, filename, lineno, file, line)


def _install_warning_filters() -> None:
  warnings.filterwarnings('ignore', category=DeprecationWarning)
  warnings.filterwarnings('ignore', category=PendingDeprecationWarning)
  warnings.filterwarnings('ignore', category=UserWarning, module='gym')
  if _state['showwarning'] is None:
    _state['showwarning'] = warnings.showwarning
    warnings.showwarning = _quiet_showwarning


def _remove_warning_filters() -> None:
  ours = {('ignore', DeprecationWarning), ('ignore', PendingDeprecationWarning),
          ('ignore', UserWarning)}
  warnings.filters[:] = [
      f for f in warnings.filters
      if not ((f[0], f[2]) in ours and
              (f[3] is None or getattr(f[3], 'pattern', '') == 'gym'))]
  if _state['showwarning'] is not None:
    warnings.showwarning = _state['showwarning']
    _state['showwarning'] = None
  if _state['set_pythonwarnings']:
    os.environ.pop('PYTHONWARNINGS', None)
    _state['set_pythonwarnings'] = False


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
  # oneDNN's CPU kernels (TF 2.9's default; TF 2.8 ships them off): pixel
  # learners' convolutions run 2x to 3x faster with them on this machine's
  # CPU (benchmarks/pixel_learner_throughput.py); read once, when TensorFlow is
  # imported, by each process, so it also reaches every worker. Set
  # TF_ENABLE_ONEDNN_OPTS=0 to run TF 2.8's own kernels.
  os.environ.setdefault('TF_ENABLE_ONEDNN_OPTS', ONEDNN_DEFAULT)
  if verbose_requested():
    os.environ['TF_CPP_MIN_LOG_LEVEL'] = '0'
    logging.getLogger('tensorflow').setLevel(logging.INFO)
    _remove_warning_filters()
    return
  # Read by each process's TensorFlow runtime when it starts, so this reaches
  # the Launchpad workers. Set, not defaulted: importing TensorFlow first sets
  # it to '1' itself, which would otherwise be inherited by every worker.
  os.environ['TF_CPP_MIN_LOG_LEVEL'] = '3'
  # No GPU here: stop TensorFlow probing for CUDA libraries.
  os.environ.setdefault('CUDA_VISIBLE_DEVICES', '')
  os.environ.setdefault('GRPC_VERBOSITY', 'ERROR')
  # Pixel tasks render headless through EGL (Debian's libegl1, libegl-mesa0
  # and libgl1-mesa-dri, which the README's set-up installs); without EGL,
  # stop dm_control probing for a display. MUJOCO_GL=osmesa selects OSMesa.
  os.environ.setdefault('MUJOCO_GL', default_gl_backend())
  if 'PYTHONWARNINGS' not in os.environ:
    os.environ['PYTHONWARNINGS'] = 'ignore'
    _state['set_pythonwarnings'] = True
  logging.getLogger('tensorflow').setLevel(logging.ERROR)
  # matplotlib records the deprecation warnings its own style files raise
  # under pyparsing 3 and logs each as a WARNING (style/core.py), past the
  # warning filters: two lines on every report a sweep renders again.
  logging.getLogger('matplotlib').setLevel(logging.ERROR)
  _install_warning_filters()
  try:
    from absl import logging as absl_logging  # pylint: disable=g-import-not-at-top
    absl_logging.set_verbosity(absl_logging.WARNING)
  except ImportError:
    pass
