"""Progress bars on stderr for the command-line tools' long loops.

  with progress.Bars() as bars:
    fit(..., on_progress=bars.callback('model fit', 'update'))
    evaluate(..., on_progress=bars.callback('rollouts', 'policy'))

An `on_progress(done, total)` callback, the form the fits and rollouts already
take (the sweep's nodes report through the same hook), drives one tqdm bar per
stage; stdout stays free for the tools' JSON.
"""

import sys
import time
from typing import Callable, Dict


class Bars:
  """tqdm bars on stderr, one per description, closed on exit."""

  def __init__(self, file=None):
    self._file = file if file is not None else sys.stderr
    self._bars: Dict[str, object] = {}

  def callback(self, desc: str, unit: str) -> Callable[[int, int], None]:
    """on_progress(done, total) that moves the bar `desc` to `done`.

    The bar appears at the first call (a stage that does not run, such as a
    fit loaded from disk, shows none), timed from now, so its rate counts the
    work before that call too.
    """
    started = time.time()

    def on_progress(done: int, total: int) -> None:
      bar = self._bars.get(desc)
      if bar is None:
        import tqdm  # pylint: disable=g-import-not-at-top
        bar = self._bars[desc] = tqdm.tqdm(
            total=total, unit=unit, desc=desc, file=self._file,
            dynamic_ncols=True)
        bar.start_t = started
      bar.total = total
      bar.update(done - bar.n)

    return on_progress

  def __enter__(self) -> 'Bars':
    return self

  def __exit__(self, exc_type, *unused) -> None:
    for bar in self._bars.values():
      if exc_type is None:
        # Done: a fit that stopped at convergence, below its cap, is whole.
        bar.total = bar.n
        bar.refresh()
      bar.close()
