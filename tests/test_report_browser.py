"""index.html opened in a real headless browser shows the report's content.

A probe script, added to a copy of the page, reads what Chromium rendered
(title, recommended policy, table rows, each figure's decoded image, its laid
out box and how much of it is not white) into the DOM that `--dump-dom`
prints; `_problems` compares that with report.json. Negative controls (a page
missing a figure, with a broken or blank image, cut off half way, or not the
report at all) show that the same check rejects a page that is not right.
"""

import base64
import html
from html import parser as html_parser
import io
import json
import os
import re
import shutil
import subprocess
import tempfile

from absl.testing import absltest
import numpy as np
from PIL import Image
import pytest

from evaluation.report import figures
from evaluation import report
from evaluation.report import demo as report_demo

CHROMIUM = shutil.which('chromium') or '/usr/bin/chromium'
_FLAGS = ('--headless', '--no-sandbox', '--disable-gpu', '--disable-quic',
          '--no-first-run', '--disable-background-networking',
          '--disable-component-update', '--disable-sync')

# After the load event (images decoded), what the page shows, as JSON.
_PROBE = """<script>
window.addEventListener('load', function () {
  function text(selector) {
    var e = document.querySelector(selector);
    return e ? e.textContent.trim() : null;
  }
  function column(id, col) {
    var t = document.getElementById(id);
    if (!t || !t.tBodies.length) { return null; }
    return Array.prototype.map.call(t.tBodies[0].rows, function (row) {
      return row.cells.length > col ? row.cells[col].textContent.trim() : null;
    });
  }
  function ink(img) {
    if (!img.complete || !img.naturalWidth) { return 0; }
    var c = document.createElement('canvas');
    c.width = img.naturalWidth;
    c.height = img.naturalHeight;
    var g = c.getContext('2d');
    g.fillStyle = 'white';  // Transparent (undecoded) pixels count as white.
    g.fillRect(0, 0, c.width, c.height);
    g.drawImage(img, 0, 0);
    var px = g.getImageData(0, 0, c.width, c.height).data, n = 0;
    for (var i = 0; i < px.length; i += 4) {
      if (px[i] + px[i + 1] + px[i + 2] < 720) { n++; }
    }
    return n / (c.width * c.height);
  }
  var seen = {
    title: document.title, h1: text('h1'), pick: text('.card .pick b code'),
    selection_only: text('.card.warn b') === 'Selection only.',
    tables: {
      top_k_table: column('top_k_table', 1),
      picks_table: column('picks_table', 0),
      metrics_table: column('metrics_table', 0),
      policies_table: column('policies_table', 0),
      ranks_table: column('ranks_table', 0)},
    figures: Array.prototype.map.call(
        document.querySelectorAll('.fig'), function (fig) {
      var img = fig.querySelector('img');
      var box = img ? img.getBoundingClientRect() : {width: 0, height: 0};
      return {id: fig.id, natural: img ? [img.naturalWidth,
                                           img.naturalHeight] : null,
              box: [box.width, box.height], ink: img ? ink(img) : 0};
    })};
  var pre = document.createElement('pre');
  pre.id = 'ohs-probe';
  pre.textContent = JSON.stringify(seen);
  document.body.appendChild(pre);
});
</script>"""

# A page that is not the report: it passed the old "2% non-white" check.
_ERROR_PAGE = """<!DOCTYPE html><html><head><title>Error</title></head>
<body style="margin: 0; background: #1e88e5"><h1>500 Internal Server
Error</h1><p>Something went wrong.</p></body></html>"""


def _hex_rgb(colour):
  return np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)])


def _screenshot(html_path, png_path, profile_dir, height=2600):
  subprocess.run(
      [CHROMIUM, *_FLAGS, f'--user-data-dir={profile_dir}',
       f'--screenshot={png_path}', f'--window-size=1280,{height}',
       'file://' + html_path],
      check=True, timeout=120, stdout=subprocess.DEVNULL,
      stderr=subprocess.DEVNULL)
  return np.asarray(Image.open(png_path).convert('RGB')).astype(int)


def _dump_dom(html_path, profile_dir):
  return subprocess.run(
      [CHROMIUM, *_FLAGS, f'--user-data-dir={profile_dir}',
       '--window-size=1280,2600', '--dump-dom', 'file://' + html_path],
      check=True, timeout=120, capture_output=True, text=True).stdout


def _probe(page, path, profile_dir):
  """What Chromium renders of `page` (written to `path`), or None."""
  head, body_end, tail = page.rpartition('</body>')
  with open(path, 'w') as f:
    f.write(head + _PROBE + body_end + tail if body_end else page + _PROBE)
  found = re.search(r'<pre id="ohs-probe">(.*?)</pre>',
                    _dump_dom(path, profile_dir), re.S)
  return json.loads(html.unescape(found.group(1))) if found else None


def _problems(seen, rep, out_dir):
  """What the rendered page lacks of the report; [] when it shows it all."""
  if seen is None:
    return ['the page did not load (no probe output)']
  problems = []

  def want(what, got, expected):
    if got != expected:
      problems.append(f'{what}: {got!r}, want {expected!r}')

  tables = seen['tables']
  full = rep['mode'] == 'full'
  ids = [p['policy_id'] for p in rep['policies']]
  rec = rep['recommendation']
  want('title', seen['title'], f'OHS report: {rep["task"]}')
  want('heading', seen['h1'],
       f'Offline hyperparameter selection: {rep["task"]}')
  want('recommended policy', seen['pick'], rec['policy']['policy_id'])
  want('top-k rows', tables['top_k_table'],
       [t['policy_id'] for t in rec['top_k']])
  want('policies rows', tables['policies_table'], ids)
  want('ranks rows', tables['ranks_table'], ids)
  want('metrics rows', len(tables['metrics_table'] or []), len(rep['metrics']))
  want('picks rows', len(tables['picks_table'] or []),
       len(rep['selection']) if full else 0)
  want('selection-only note', seen['selection_only'], not full)
  want('figures', [f['id'] for f in seen['figures']], list(rep['figures']))
  for fig in seen['figures']:
    if fig['id'] not in rep['figures']:
      continue
    size, ink = _png_size_and_ink(
        os.path.join(out_dir, rep['figures'][fig['id']]))
    want(f'{fig["id"]} decoded size', fig['natural'], size)
    if not min(fig['box']) > 0:
      problems.append(f'{fig["id"]} has no size on the page: {fig["box"]}')
    if fig['ink'] < 0.01:
      problems.append(f'{fig["id"]} is blank: {fig["ink"]:.4f} of its '
                      'pixels are not white')
    elif abs(fig['ink'] - ink) > 1e-3:
      problems.append(f'{fig["id"]} is not its PNG: {fig["ink"]:.4f} of its '
                      f'pixels are not white, {ink:.4f} of the file\'s')
  return problems


def _png_size_and_ink(path):
  """A PNG's [width, height] and the probe's non-white share of it."""
  with Image.open(path) as png:
    rgba = png.convert('RGBA')
  white = Image.new('RGBA', rgba.size, 'white')
  pixels = np.asarray(Image.alpha_composite(white, rgba).convert('RGB'))
  return list(rgba.size), float((pixels.astype(int).sum(axis=2) < 720).mean())


def _png_data(path):
  with open(path, 'rb') as f:
    return base64.b64encode(f.read()).decode('ascii')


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
    self.profile = os.path.join(self.dir, 'profile')

  def _render(self, ground_truth):
    """(paths, report.json, index.html) of a rendered demo report."""
    run, policies, fqe_curves, curves = report_demo.synthetic_sweep(
        cells_per_algorithm=2, ground_truth=ground_truth)
    out = os.path.join(self.dir, 'full' if ground_truth else 'selection')
    paths = report.write_report(out, run, policies, fqe_curves, curves,
                                num_resamples=100)
    with open(paths['report_json']) as f:
      rep = json.load(f)
    with open(paths['index_html']) as f:
      page = f.read()
    return paths, rep, page

  def _check(self, page, rep, paths, name='probe.html'):
    out = os.path.dirname(paths['index_html'])
    seen = _probe(page, os.path.join(out, name), self.profile)
    return _problems(seen, rep, out)

  @pytest.mark.heavy
  def test_full_page_shows_the_report(self):
    paths, rep, page = self._render(ground_truth=True)
    self.assertEqual(rep['mode'], 'full')
    self.assertLen(rep['figures'], 11)
    self.assertEqual(self._check(page, rep, paths), [])

  def test_selection_only_page_shows_the_report(self):
    paths, rep, page = self._render(ground_truth=False)
    self.assertEqual(rep['mode'], 'selection_only')
    self.assertEqual(list(rep['figures']),
                     ['top_policies', 'orl_vs_ope', 'learner_curves'])
    self.assertEqual(self._check(page, rep, paths), [])

  @pytest.mark.heavy
  def test_the_check_rejects_pages_that_are_not_right(self):
    paths, rep, page = self._render(ground_truth=True)
    missing, n = re.subn(
        r'<div class="fig" id="rank_correlation".*?</div>\n</div>\n', '',
        page, flags=re.S)
    self.assertEqual(n, 1)
    regret = _png_data(paths['regret_at_5'])
    with Image.open(paths['abs_error']) as png:
      white = io.BytesIO()
      Image.new('RGB', png.size, 'white').save(white, format='PNG')
    blank = page.replace(_png_data(paths['abs_error']),
                         base64.b64encode(white.getvalue()).decode('ascii'))
    controls = {  # name: (page, the problem the check must name first).
        'missing_figure': (missing, 'figures: '),
        'broken_image': (page.replace(regret, 'AAAA' + regret[:200]),
                         'regret_at_5 decoded size: [0, 0]'),
        'half_image': (page.replace(regret, regret[:len(regret) // 2]),
                       'regret_at_5 is not its PNG'),
        'blank_image': (blank, 'abs_error is blank'),
        'cut_off': (page[:page.index('<h2>Policies</h2>')],
                    'policies rows: None'),
        'error_page': (_ERROR_PAGE, 'title: '),
    }
    for name, (bad, expected) in controls.items():
      problems = self._check(bad, rep, paths, name=f'{name}.html')
      self.assertTrue(problems and problems[0].startswith(expected),
                      f'{name}: {problems}')
    # The error page has colour enough for the old check (2% non-white).
    error = os.path.join(self.dir, 'error.html')
    with open(error, 'w') as f:
      f.write(_ERROR_PAGE)
    pixels = _screenshot(error, os.path.join(self.dir, 'error.png'),
                         self.profile)
    self.assertGreater((pixels.sum(axis=2) < 740).mean(), 0.02)

  @pytest.mark.heavy
  def test_screenshot_shows_the_figures_in_paper_colours(self):
    paths, _, _ = self._render(ground_truth=True)
    # Tall enough to reach the figures below the strategies table.
    pixels = _screenshot(paths['index_html'],
                         os.path.join(self.dir, 'shot.png'), self.profile,
                         height=3400)
    self.assertEqual(pixels.shape[:2], (3400, 1280))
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

  @pytest.mark.heavy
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
    dom = _dump_dom(clicked, self.profile)
    self.assertIn('data-first="asc"', dom)
    self.assertIn('data-second="desc"', dom)
    cells = _TableCells('policies_table')
    cells.feed(dom)
    actual = [float(row[4]) for row in cells.rows]
    self.assertLen(actual, len(policies))
    self.assertEqual(actual, sorted(actual, reverse=True))
    self.assertNotEqual(actual, [p.actual_value for p in policies])


if __name__ == '__main__':
  absltest.main()
