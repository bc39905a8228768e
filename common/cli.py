"""Shared command-line plumbing: absl flags, --verbose, one-sentence errors.

Every console script of the project is `def run(): cli.run_main(main)`. Errors that
subclass ValueError (or OSError for files) are the user's: they print as one line on
stderr and exit with code 2; with --verbose (or OHS_VERBOSE=1) the traceback follows.
"""

import os
import sys
import traceback
from typing import Callable, Sequence

from absl import app
from absl import flags

from common import quiet

flags.DEFINE_bool('verbose', False,
                  'Show TensorFlow logs and full tracebacks.')

USER_ERRORS = (ValueError, OSError)


def run_main(main: Callable[[Sequence[str]], int]) -> None:
  """Runs `main(argv)` under absl with the project's error handling."""

  def _main(argv):
    if flags.FLAGS.verbose:
      quiet.configure(verbose=True)
    try:
      return main(argv)
    except BrokenPipeError:
      # The reader left (`ohs-dataset-info --list_tasks | head`): not an
      # error; point stdout at /dev/null so the exit's flush stays quiet.
      os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
      return 0
    except USER_ERRORS as e:
      if quiet.verbose_requested():
        traceback.print_exc()
      print(f'error: {e}', file=sys.stderr)
      return 2
    except KeyboardInterrupt:
      print('interrupted', file=sys.stderr)
      return 130

  _show_module_in_help(main.__module__)
  app.run(_main, flags_parser=_parse_flags)


def _show_module_in_help(module_name: str) -> None:
  """Makes --help list the CLI module's flags and print its docstring.

  A console script's __main__ is the setuptools wrapper, which defines no
  flags and has no docstring, so absl's --help would show neither.
  """
  main_name = sys.argv[0]
  for name in (module_name, __name__):
    for flag in flags.FLAGS.get_key_flags_for_module(name):
      flags.FLAGS.register_key_flag_for_module(main_name, flag)
  main_module = sys.modules.get('__main__')
  module = sys.modules.get(module_name)
  if main_module is not None and not main_module.__doc__ and module:
    main_module.__doc__ = (module.__doc__ or '').replace('%', '%%')


def _parse_flags(argv):
  """Like absl's default, but a bad flag is one sentence and exit code 2."""
  try:
    return flags.FLAGS(argv)
  except flags.Error as e:
    print(f'error: {e}; run with --help to see the flags.', file=sys.stderr)
    sys.exit(2)
