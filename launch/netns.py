"""Local runs answer on loopback only: a private network namespace by default.

Reverb 0.7 and Courier take no bind address: every server of a local_mp program
listens on all interfaces, unauthenticated. `ohs-sweep` therefore re-executes
itself, before TensorFlow or Launchpad start any thread (a user namespace needs
a single-threaded process), inside `unshare --user --map-root-user --net` with
only loopback up. Every node is a child of that process, so every node is inside:
the dataset server and the Courier servers answer on loopback inside the
namespace and nowhere else. Files (datasets, workdirs) are shared as before.

`--network` chooses: `auto` (the default) isolates when the kernel allows it and
otherwise goes on as before, saying so in one sentence; `private` refuses to
start when isolation is impossible; `host` is the old behaviour (what a
multi-machine launch type needs). Only this module's standard-library imports
run before the re-execution.
"""

import os
import shutil
import subprocess
import sys
from typing import List, Optional, Sequence

MODES = ('auto', 'private', 'host')
DEFAULT_MODE = 'auto'
# Set in the re-executed process: it is already inside its namespace.
INSIDE_ENV = 'OHS_PRIVATE_NETWORK'
_SETUP = 'ip link set lo up && exec "$@"'


def requested_mode(argv: Sequence[str]) -> str:
  """The --network value in `argv` (absl syntax), or the default."""
  mode = DEFAULT_MODE
  args = list(argv[1:])
  for i, arg in enumerate(args):
    if arg.startswith('--network='):
      mode = arg.split('=', 1)[1]
    elif arg == '--network' and i + 1 < len(args):
      mode = args[i + 1]
  return mode


def _launch_type(argv: Sequence[str]) -> str:
  for arg in argv[1:]:
    if arg.startswith('--lp_launch_type='):
      return arg.split('=', 1)[1]
  return 'local_mp'


def isolation_error() -> Optional[str]:
  """Why a private network namespace cannot be made here (None: it can)."""
  for tool in ('unshare', 'ip'):
    if shutil.which(tool) is None:
      return f'{tool!r} is not installed (Debian package util-linux / iproute2)'
  try:
    probe = subprocess.run(
        ['unshare', '--user', '--map-root-user', '--net', 'sh', '-c',
         _SETUP, 'sh', 'true'], capture_output=True, text=True, timeout=20,
        check=False)
  except (OSError, subprocess.TimeoutExpired) as e:
    return f'unshare could not run ({e})'
  if probe.returncode:
    reason = (probe.stderr.strip().splitlines() or ['no reason given'])[-1]
    return f'the kernel refused a user and network namespace ({reason})'
  return None


def is_inside() -> bool:
  """Whether this process already runs in the private namespace."""
  return os.environ.get(INSIDE_ENV) == '1'


def private_command(module: str, argv: Sequence[str]) -> List[str]:
  """The command that runs `python -m module argv[1:]` in a new namespace."""
  return ['unshare', '--user', '--map-root-user', '--net', 'sh', '-c', _SETUP,
          'sh', sys.executable, '-m', module, *argv[1:]]


def isolate_or_explain(module: str, argv: Sequence[str],
                       program: str) -> None:
  """Re-executes this command inside a private network namespace, if asked.

  Returns only when the command is to run here, as it is: inside the
  namespace already, with --network=host, a non-local launch type, or (with
  auto) a kernel that refuses, after one sentence on stderr. Exits with 2 on a
  bad --network value or when --network=private cannot be honoured.

  Args:
    module: the console script's module, run again with `python -m`.
    argv: sys.argv.
    program: the command's name, for messages.
  """
  mode = requested_mode(argv)
  if mode not in MODES:
    print(f'error: --network={mode} is not one of {", ".join(MODES)}; run '
          'with --help to see the flags.', file=sys.stderr)
    sys.exit(2)
  if is_inside() or mode == 'host':
    return
  launch_type = _launch_type(argv)
  if launch_type not in ('local_mp', 'test_mp'):
    if mode == 'private':
      print(f'error: --network=private isolates local runs only, not '
            f'--lp_launch_type={launch_type}; pass --network=host.',
            file=sys.stderr)
      sys.exit(2)
    return
  if any(a.split('=')[0] in ('--help', '-h', '--helpfull', '--helpshort')
         for a in argv[1:]):
    return
  error = isolation_error()
  if error:
    if mode == 'private':
      print(f'error: --network=private cannot be honoured: {error}; run '
            'where user namespaces are allowed, or pass --network=host.',
            file=sys.stderr)
      sys.exit(2)
    print(f'{program}: this run is exposed to the network (its servers listen '
          f'on all interfaces unauthenticated) because {error}; use a '
          'firewall, or pass --network=host to silence this.', file=sys.stderr)
    return
  sys.stdout.flush()
  sys.stderr.flush()
  command = private_command(module, argv)
  os.execvpe(command[0], command, dict(os.environ, **{INSIDE_ENV: '1'}))
