"""`ohs-make-dataset` is quiet in every process, and --verbose is not.

The console script runs as a user's shell runs it: without the variables the
project's own imports set in this (pytest) process, so the spawned run
processes start as they would for a user.
"""

import os
import re
import shutil
import subprocess
import sys
import tempfile

from absl.testing import absltest
import pytest

# What common.quiet sets in this process when the tests import the project;
# a user's shell has none of them.
_SET_BY_QUIET = ('TF_CPP_MIN_LOG_LEVEL', 'TF2_BEHAVIOR', 'PYTHONWARNINGS',
                 'OHS_VERBOSE', 'TF_ENABLE_ONEDNN_OPTS', 'CUDA_VISIBLE_DEVICES',
                 'GRPC_VERBOSITY', 'MUJOCO_GL')
# A tqdm frame: "<name>:  50%|█████     | 1/2 [00:03<00:03,  3.1s/episode, ...]".
_BAR = re.compile(r'^\S+: +\d+%\|[^|]*\| *\d+/\d+ \[[^\]]*\]$')
_TF_LOG = re.compile(r'^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d+: [IWEF] '
                     r'tensorflow/')


def _users_environment():
  env = dict(os.environ)
  for key in _SET_BY_QUIET:
    env.pop(key, None)
  return env


class MakeDatasetQuietTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    self.tmp = tempfile.mkdtemp(prefix='ohs_quiet_')
    self.addCleanup(shutil.rmtree, self.tmp, ignore_errors=True)

  def _run(self, *flags):
    script = os.path.join(os.path.dirname(sys.executable), 'ohs-make-dataset')
    cmd = [script, f'--output={os.path.join(self.tmp, "data")}',
           '--behaviour=d4pg', '--runs=2', '--jobs=2', '--episodes=2',
           '--episodes_per_run=1', '--time_limit=0.5'] + list(flags)
    result = subprocess.run(cmd, capture_output=True, text=True,
                            env=_users_environment(), cwd=self.tmp,
                            check=False, timeout=300)
    self.assertEqual(result.returncode, 0, result.stderr)
    return result

  @pytest.mark.heavy
  def test_only_the_progress_bar_on_stderr(self):
    result = self._run()
    fragments = [f.strip() for f in re.split(r'[\r\n]', result.stderr)]
    noise = [f for f in fragments if f and not _BAR.match(f)]
    self.assertEqual(noise, [], result.stderr)
    self.assertTrue(any(_BAR.match(f) for f in fragments), result.stderr)
    self.assertIn('"episodes": 2', result.stdout)

  @pytest.mark.heavy
  def test_verbose_shows_tensorflow_and_warnings(self):
    stderr = self._run('--verbose', '--noprogress').stderr
    lines = stderr.splitlines()
    self.assertTrue(any(_TF_LOG.match(line) for line in lines), stderr)
    self.assertIn('DeprecationWarning', stderr)


if __name__ == '__main__':
  absltest.main()
