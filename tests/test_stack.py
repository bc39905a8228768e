"""The stack is real: imports, a dm_control task, and Launchpad with Reverb."""

import os
import pathlib
import tempfile

from absl.testing import absltest
import launchpad as lp
import numpy as np

from launch import lp_utils
from launch import smoke
from offline import specs

class StackTest(absltest.TestCase):

  def test_imports(self):
    import acme  # pylint: disable=g-import-not-at-top
    import dm_control  # pylint: disable=g-import-not-at-top,unused-import
    import sonnet  # pylint: disable=g-import-not-at-top,unused-import
    import tensorflow as tf  # pylint: disable=g-import-not-at-top
    import trfl  # pylint: disable=g-import-not-at-top,unused-import
    self.assertEqual(acme.__version__, '0.4.0')
    self.assertEqual(tf.__version__, '2.8.0')

  def test_cartpole_swingup_steps(self):
    env = specs.make_environment('cartpole_swingup', seed=0)
    timestep = env.reset()
    flat = specs.flatten_observation(timestep.observation)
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
