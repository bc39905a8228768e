"""index.html opened in a real headless browser shows the paper's figures."""

from html import parser as html_parser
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


def _dump_dom(html_path, profile_dir):
  return subprocess.run(
      [CHROMIUM, '--headless', '--no-sandbox', '--disable-gpu',
       '--disable-quic', '--no-first-run', '--disable-background-networking',
       '--disable-component-update', '--disable-sync',
       f'--user-data-dir={profile_dir}', '--dump-dom', 'file://' + html_path],
      check=True, timeout=120, capture_output=True, text=True).stdout


class _TableCells(html_parser.HTMLParser):
  """The data-v of every body cell of one table, row by row."""

  def __init__(self, table_id):
    super().__init__()
    self._id, self._inside, self._body = table_id, False, False
    self.rows = []

  def handle_starttag(self, tag, attrs):
    attrs = dict(attrs)
    if tag == 'table':
      self._inside = attrs.get('id') == self._id
    elif self._inside and tag == 'tbody':
      self._body = True
    elif self._body and tag == 'tr':
      self.rows.append([])
    elif self._body and tag == 'td':
      self.rows[-1].append(attrs.get('data-v'))

  def handle_endtag(self, tag):
    if tag == 'table':
      self._inside = self._body = False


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

  def test_clicking_a_header_sorts_the_table(self):
    run, policies, _, _ = report_demo.synthetic_sweep(cells_per_algorithm=2)
    paths = report.write_report(os.path.join(self.dir, 'sort'), run,
                                policies, num_resamples=10)
    with open(paths['index_html']) as f:
      page = f.read()
    # Click "actual value" (5th column) of the policies table: ascending,
    # then again: descending.
    clicks = """<script>
var th = document.querySelector('#policies_table th:nth-child(5)');
th.click(); document.body.setAttribute('data-first', th.className);
th.click(); document.body.setAttribute('data-second', th.className);
</script></body>"""
    clicked = os.path.join(self.dir, 'sort', 'clicked.html')
    with open(clicked, 'w') as f:
      f.write(page.replace('</body>', clicks))
    dom = _dump_dom(clicked, os.path.join(self.dir, 'profile'))
    self.assertIn('data-first="asc"', dom)
    self.assertIn('data-second="desc"', dom)
    cells = _TableCells('policies_table')
    cells.feed(dom)
    actual = [float(row[4]) for row in cells.rows]
    self.assertLen(actual, len(policies))
    self.assertEqual(actual, sorted(actual, reverse=True))
    self.assertNotEqual(actual, [p['actual_value'] for p in policies])

  def test_selection_only_page_renders(self):
    pixels = self._render(ground_truth=False)
    non_white = (pixels.sum(axis=2) < 740).mean()
    self.assertGreater(non_white, 0.02)


if __name__ == '__main__':
  absltest.main()
