"""A two-node Launchpad program (Reverb + Courier) that checks the stack end to end.

`python -m launch.smoke` launches it as local_mp with logs in files; the stack
test launches the same program under test_mt and local_mp.
"""

import os
import pathlib
import sys
import tempfile

import launchpad as lp
import numpy as np
import reverb

from launch import lp_utils

TABLE = 'items'
NUM_ITEMS = 5


def make_tables():
  # A queue: each item is sampled once, in insertion order.
  return [reverb.Table.queue(name=TABLE, max_size=100)]


class WriteThenRead:
  """A Courier node that writes items to Reverb, reads them back, records them."""

  def __init__(self, replay: reverb.Client, result_path: str):
    self._replay = replay  # Launchpad hands nodes dereferenced clients.
    self._result_path = result_path

  def write_then_read(self):
    for i in range(NUM_ITEMS):
      self._replay.insert(np.array([i], dtype=np.int64), {TABLE: 1.0})
    values = sorted(int(s[0].data[0][0])
                    for s in self._replay.sample(TABLE, num_samples=NUM_ITEMS))
    pathlib.Path(self._result_path).write_text(','.join(map(str, values)))
    return values

  def run(self):
    self.write_then_read()
    lp.stop()


def make_program(result_path: str) -> lp.Program:
  program = lp.Program('stack_smoke')
  with program.group('replay'):
    replay = program.add_node(lp.ReverbNode(make_tables))
  with program.group('worker'):
    program.add_node(lp.CourierNode(WriteThenRead, replay, result_path))
  return program


def main():
  with tempfile.TemporaryDirectory() as tmp:
    result = os.path.join(tmp, 'result.txt')
    lp_utils.set_logging_dir(os.path.join(tmp, 'logs'))
    lp.launch(make_program(result), launch_type='local_mp',
              terminal='output_to_files').wait()
    got = pathlib.Path(result).read_text() if os.path.exists(result) else ''
  ok = got == ','.join(map(str, range(NUM_ITEMS)))
  print(f'stack check: Reverb + Courier program {"passed" if ok else "FAILED"}'
        f' (items read back: {got or "none"})')
  return 0 if ok else 1


if __name__ == '__main__':
  sys.exit(main())
