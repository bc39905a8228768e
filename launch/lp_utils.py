"""Small helpers around Launchpad 0.5's local launchers."""

import contextlib
import os
from typing import Iterator

from common import quiet


def set_logging_dir(path: str) -> None:
  """Sends local_mp node logs (terminal='output_to_files') to `path/<group>/<i>`.

  Launchpad 0.5 reads LAUNCHPAD_LOGGING_DIR once, when its launcher module is
  imported; this sets both the variable and the value already read.
  """
  # pylint: disable=g-import-not-at-top
  from launchpad.launch.run_locally import launch_local_output_to_files
  os.makedirs(path, exist_ok=True)
  os.environ['LAUNCHPAD_LOGGING_DIR'] = path
  launch_local_output_to_files._LOGGING_DIR = path  # pylint: disable=protected-access


@contextlib.contextmanager
def launcher_messages(log_dir: str) -> Iterator[None]:
  """Sends what Launchpad's launcher prints to `log_dir/launcher`.

  Launchpad prints where each node logs and how it stops them; the terminal
  keeps the command's own output unless --verbose (OHS_VERBOSE=1).
  """
  if quiet.verbose_requested():
    yield
    return
  with open(os.path.join(log_dir, 'launcher'), 'a') as out, (
      contextlib.redirect_stdout(out)):
    yield
