"""common.progress: the CLIs' bars reach their totals, and a fit that stops
early ends whole."""

import io
import time

from common import progress


def _frames(text):
  return [f for f in text.replace('\r', '\n').splitlines() if f.strip()]


def test_bar_follows_done_and_total():
  out = io.StringIO()
  with progress.Bars(file=out) as bars:
    fit = bars.callback('fit', 'update')
    for done in (50, 100, 150):
      fit(done, 150)
  last = _frames(out.getvalue())[-1]
  assert last.startswith('fit: 100%') and '150/150' in last


def test_early_stop_closes_at_what_was_done():
  # A convergence rule stops FQE at 6,000 of its 16,000 updates: the bar
  # ends at 6000/6000, not at 38% of the cap.
  out = io.StringIO()
  with progress.Bars(file=out) as bars:
    bars.callback('FQE', 'update')(6000, 16000)
  frames = _frames(out.getvalue())
  assert frames[0].startswith('FQE:') and '/16000' in frames[0]
  assert frames[-1].startswith('FQE: 100%') and '6000/6000' in frames[-1]


def test_bars_are_separate_and_left_as_they_were_on_error():
  out = io.StringIO()
  try:
    with progress.Bars(file=out) as bars:
      bars.callback('fit', 'update')(10, 10)
      bars.callback('rollouts', 'policy')(1, 4)
      raise RuntimeError('stop')
  except RuntimeError:
    pass
  text = out.getvalue()
  assert 'fit: 100%' in text and '10/10' in text
  assert '1/4' in text and '4/4' not in text


def test_rate_counts_the_work_before_the_first_call():
  # One rollout graph of 2 policies reports once, at its end: the bar is
  # timed from the callback's creation, not from that report.
  out = io.StringIO()
  with progress.Bars(file=out) as bars:
    rollouts = bars.callback('rollouts', 'policy')
    time.sleep(0.5)
    rollouts(2, 2)
  last = _frames(out.getvalue())[-1]
  rate = float(last.split(',')[-1].split('policy/s')[0].strip().rstrip('s'))
  assert rate < 10.0, last  # 2 policies in at least 0.5 s
