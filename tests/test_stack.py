"""The stack is real: imports, a dm_control task, and Launchpad with Reverb."""

import os
import pathlib
import subprocess
import sys
import tempfile

from absl.testing import absltest
import launchpad as lp
import numpy as np
import pytest

from launch import lp_utils
from launch import smoke
from offline import environments
from offline import observations


class StackTest(absltest.TestCase):

  def test_imports(self):
    import acme  # pylint: disable=g-import-not-at-top
    import dm_control  # pylint: disable=g-import-not-at-top,unused-import
    import sonnet  # pylint: disable=g-import-not-at-top,unused-import
    import tensorflow as tf  # pylint: disable=g-import-not-at-top
    import trfl  # pylint: disable=g-import-not-at-top,unused-import
    self.assertEqual(acme.__version__, '0.4.0')
    self.assertEqual(tf.__version__, '2.8.0')

  @pytest.mark.heavy
  def test_quiet_logs_even_when_tensorflow_is_imported_first(self):
    # TensorFlow sets TF_CPP_MIN_LOG_LEVEL=1 on import; the project's packages
    # must still pass the quiet level on to the processes they start.
    code = ('import os, subprocess, sys; import tensorflow; import offline; '
            'child = subprocess.run([sys.executable, "-c", "import tensorflow '
            'as tf; tf.constant(1.0)"], capture_output=True, text=True); '
            'print(os.environ["TF_CPP_MIN_LOG_LEVEL"]); print(child.stderr)')
    env = {k: v for k, v in os.environ.items()
           if k not in ('TF_CPP_MIN_LOG_LEVEL', 'OHS_VERBOSE')}
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True,
                          text=True, env=env, timeout=300, check=True)
    level, child_stderr = proc.stdout.split('\n', 1)
    self.assertEqual(level, '3')
    self.assertNotIn('libcudart', child_stderr)

  def test_quiet_leaves_matplotlib_s_style_warnings_out(self):
    # matplotlib logs the deprecation warnings of its own style files (under
    # pyparsing 3) as WARNINGs: two lines on every report a finished sweep
    # rendered again, until quiet raised its logger's level.
    code = ('import logging; from common import quiet; quiet.configure(); '
            'from absl import logging as absl_logging; '
            'absl_logging.use_absl_handler(); '
            'logging.getLogger("matplotlib.style.core").warning("In x: y"); '
            'logging.getLogger("launch").warning("kept")')
    env = {k: v for k, v in os.environ.items() if k != 'OHS_VERBOSE'}
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True,
                          text=True, env=env, timeout=120, check=True,
                          cwd=os.path.dirname(os.path.dirname(
                              os.path.abspath(__file__))))
    self.assertNotIn('In x: y', proc.stderr)
    self.assertIn('kept', proc.stderr)  # our own warnings still show

  def test_cartpole_swingup_steps(self):
    env = environments.make_environment('cartpole_swingup', seed=0)
    timestep = env.reset()
    flat = observations.flatten_observation(timestep.observation)
    self.assertEqual(flat.shape, (5,))
    steps, total = 0, 0.0
    while not timestep.last():
      timestep = env.step(np.full((1,), 0.5, np.float32))
      steps += 1
      total += float(timestep.reward)
    self.assertEqual(steps, 1000)
    self.assertEqual(float(timestep.discount), 1.0)  # time limit, not terminal
    self.assertGreater(total, 0.0)

  def test_reverb_and_courier_under_test_mt(self):
    with tempfile.TemporaryDirectory() as tmp:
      result = os.path.join(tmp, 'result.txt')
      program = smoke.make_program(result)
      (worker,) = program.groups['worker']
      worker.disable_run()
      lp.launch(program, launch_type='test_mt', test_case=self)
      values = worker.create_handle().dereference().write_then_read()
      self.assertEqual(values, list(range(smoke.NUM_ITEMS)))
      self.assertEqual(pathlib.Path(result).read_text(), '0,1,2,3,4')

  # Launchpad's stop countdown raises SIGALRM once a second and hands it to
  # the handler it found (pytest-timeout's signal method would fail the test
  # whenever the workers take more than a second to stop, as on a loaded
  # machine), so this test's timeout runs on a thread.
  @pytest.mark.timeout(600, method='thread')
  def test_reverb_and_courier_under_local_mp(self):
    with tempfile.TemporaryDirectory() as tmp:
      result = os.path.join(tmp, 'result.txt')
      program = smoke.make_program(result)
      lp_utils.set_logging_dir(os.path.join(tmp, 'logs'))
      lp.launch(program, launch_type='local_mp',
                terminal='output_to_files').wait()
      log = pathlib.Path(tmp, 'logs', 'worker', '0').read_text()
      self.assertNotIn('libcudart', log)  # quiet logs reach the workers
      self.assertEqual(pathlib.Path(result).read_text(), '0,1,2,3,4')


if __name__ == '__main__':
  absltest.main()
