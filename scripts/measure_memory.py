#!/usr/bin/env python3
"""Runs a command and records the peak memory of its whole process tree.

A Launchpad program is many processes (one per node), so the peak RSS of one
process (`/usr/bin/time -v`) says little. This samples every process below
the command once a second and records the peak of the tree's total PSS
(shared pages split between the processes sharing them: what the tree costs
the machine) and of its total RSS (shared pages counted in every process), plus
the largest single process.

  scripts/measure_memory.py --out=/tmp/mem.json -- ohs-sweep --workdir=/tmp/w

Linux only (reads /proc). Exits with the command's exit status.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Dict, List


def _children(pid: int) -> List[int]:
  kids = []
  task_dir = f'/proc/{pid}/task'
  try:
    for tid in os.listdir(task_dir):
      with open(f'{task_dir}/{tid}/children') as f:
        kids.extend(int(c) for c in f.read().split())
  except OSError:
    pass
  return kids


def tree(pid: int) -> List[int]:
  """pid and all its descendants that are alive now."""
  out, todo = [], [pid]
  while todo:
    p = todo.pop()
    out.append(p)
    todo.extend(_children(p))
  return out


def memory_kib(pid: int) -> Dict[str, int]:
  """{'rss': KiB, 'pss': KiB} of one process, zeros when it is gone."""
  result = {'rss': 0, 'pss': 0}
  try:
    with open(f'/proc/{pid}/smaps_rollup') as f:
      for line in f:
        key, _, rest = line.partition(':')
        if key in ('Rss', 'Pss'):
          result[key.lower()] = int(rest.split()[0])
  except (OSError, ValueError):
    pass
  return result


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(
      description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('--out', required=True, help='JSON file to write.')
  parser.add_argument('--interval', type=float, default=1.0,
                      help='Seconds between samples.')
  parser.add_argument('command', nargs=argparse.REMAINDER,
                      help='The command, after --.')
  args = parser.parse_args(argv)
  command = args.command[1:] if args.command[:1] == ['--'] else args.command
  if not command:
    parser.error('give the command to run after --, e.g. -- ohs-sweep')

  start = time.time()
  proc = subprocess.Popen(command)
  peak = {'pss_kib': 0, 'rss_kib': 0, 'processes': 0, 'at_seconds': 0.0}
  largest = {'rss_kib': 0, 'cmdline': ''}
  try:
    while proc.poll() is None:
      pids = tree(proc.pid)
      per = {p: memory_kib(p) for p in pids}
      pss = sum(m['pss'] for m in per.values())
      rss = sum(m['rss'] for m in per.values())
      if pss > peak['pss_kib']:
        peak = {'pss_kib': pss, 'rss_kib': rss, 'processes': len(pids),
                'at_seconds': round(time.time() - start, 1)}
      for p, m in per.items():
        if m['rss'] > largest['rss_kib']:
          try:
            with open(f'/proc/{p}/cmdline', 'rb') as f:
              cmd = f.read().replace(b'\0', b' ').decode(errors='replace')
          except OSError:
            cmd = ''
          largest = {'rss_kib': m['rss'], 'cmdline': cmd[:300]}
      time.sleep(args.interval)
  except KeyboardInterrupt:
    proc.terminate()
  returncode = proc.wait()
  record = {
      'command': command,
      'returncode': returncode,
      'wall_seconds': round(time.time() - start, 1),
      'peak_tree_pss_mib': round(peak['pss_kib'] / 1024, 1),
      'rss_sum_at_peak_mib': round(peak['rss_kib'] / 1024, 1),
      'processes_at_peak': peak['processes'],
      'peak_at_seconds': peak['at_seconds'],
      'largest_process_rss_mib': round(largest['rss_kib'] / 1024, 1),
      'largest_process': largest['cmdline'],
  }
  with open(args.out, 'w') as f:
    json.dump(record, f, indent=2)
  print(json.dumps(record, indent=2), file=sys.stderr)
  return returncode


if __name__ == '__main__':
  sys.exit(main())
