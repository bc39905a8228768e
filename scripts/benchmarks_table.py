"""Prints BENCHMARKS.md's table: one row per benchmark, from benchmarks/results/.

  python scripts/benchmarks_table.py > /tmp/table.md

Each results JSON is what a benchmark's run wrote ({"name", "metric", "ours",
"baseline", "ratio", "unit", "command"}); the table is their latest ratios.
"""

import glob
import json
import os
import sys

RESULTS = os.path.join(os.path.dirname(__file__), '..', 'benchmarks', 'results')


def rows(directory: str = RESULTS):
  """(name, metric, ours, baseline, ratio, unit, command) of every result."""
  for path in sorted(glob.glob(os.path.join(directory, '*.json'))):
    with open(path) as f:
      result = json.load(f)
    yield tuple(result.get(k) for k in
                ('name', 'metric', 'ours', 'baseline', 'ratio', 'unit',
                 'command'))


def _number(value) -> str:
  return f'{value:.4g}' if isinstance(value, (int, float)) else str(value)


def table(directory: str = RESULTS) -> str:
  lines = ['| benchmark | metric | ours | baseline | ratio | command |',
           '| --- | --- | --- | --- | --- | --- |']
  for name, metric, ours, baseline, ratio, unit, command in rows(directory):
    lines.append(f'| `{name}` | {metric} ({unit}) | {_number(ours)} | '
                 f'{_number(baseline)} | {_number(ratio)} | `{command}` |')
  return '\n'.join(lines) + '\n'


if __name__ == '__main__':
  sys.stdout.write(table(sys.argv[1] if len(sys.argv) > 1 else RESULTS))
