"""index.html opened in a real headless browser shows the paper's figures."""

import os
import shutil
import subprocess
import tempfile

from absl.testing import absltest
import numpy as np
from PIL import Image

from evaluation import figures
from evaluation import report
from evaluation import report_demo

CHROMIUM = shutil.which('chromium') or '/usr/bin/chromium'


def _hex_rgb(colour):
  return np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)])


def _screenshot(html_path, png_path, profile_dir, height=2600):
  subprocess.run(
      [CHROMIUM, '--headless', '--no-sandbox', '--disable-gpu',
       '--disable-quic', '--no-first-run', '--disable-background-networking',
       '--disable-component-update', '--disable-sync',
       f'--user-data-dir={profile_dir}', f'--screenshot={png_path}',
       f'--window-size=1280,{height}', 'file://' + html_path],
      check=True, timeout=120, stdout=subprocess.DEVNULL,
      stderr=subprocess.DEVNULL)
  return np.asarray(Image.open(png_path).convert('RGB')).astype(int)


@absltest.skipUnless(os.path.exists(CHROMIUM), 'chromium is not installed')
class BrowserTest(absltest.TestCase):

  def setUp(self):
    super().setUp()
    self.dir = tempfile.mkdtemp(prefix='ohs_browser_')
    self.addCleanup(shutil.rmtree, self.dir, ignore_errors=True)

  def _render(self, ground_truth):
    run, policies, fqe_curves, curves = report_demo.synthetic_sweep(
        cells_per_algorithm=2, ground_truth=ground_truth)
    out = os.path.join(self.dir, 'full' if ground_truth else 'selection')
    paths = report.write_report(out, run, policies, fqe_curves, curves,
                                num_resamples=100)
    return _screenshot(paths['index_html'], os.path.join(out, 'shot.png'),
                       os.path.join(self.dir, 'profile'))

  def test_screenshot_shows_the_figures_in_paper_colours(self):
    pixels = self._render(ground_truth=True)
    self.assertEqual(pixels.shape[:2], (2600, 1280))
    flat = pixels.reshape(-1, 3)
    distinct = len(np.unique(flat[:, 0] * 65536 + flat[:, 1] * 256 +
                             flat[:, 2]))
    self.assertGreater(distinct, 500)  # Text and plots, not a blank page.
    # Below the header, the figures' BC red, CRR green and D4PG blue.
    body = pixels[700:].reshape(-1, 3)
    for algorithm in ('bc', 'crr', 'd4pg'):
      target = _hex_rgb(figures.ALGORITHM_COLOURS[algorithm])
      close = np.abs(body - target).sum(axis=1) < 12
      self.assertGreater(close.sum(), 2000, algorithm)

  def test_selection_only_page_renders(self):
    pixels = self._render(ground_truth=False)
    non_white = (pixels.sum(axis=2) < 740).mean()
    self.assertGreater(non_white, 0.02)


if __name__ == '__main__':
  absltest.main()
