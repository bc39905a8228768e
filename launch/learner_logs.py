"""Learner curves for the report, read from the cells' Acme CSV logs."""

import csv
import glob
import math
import os
from typing import Dict, List


def read_learner_curves(workdir: str, max_points: int = 200
                        ) -> Dict[str, List[Dict[str, float]]]:
  """{cell_id: [{"step", "critic_loss", "policy_loss", ...}]} from the CSV logs.

  Cells keep their logs under WORKDIR/checkpoints/<cell_id>/; every numeric column
  of every CSV there is kept, thinned to at most `max_points` rows per cell.
  """
  curves = {}
  root = os.path.join(workdir, 'checkpoints')
  for cell_dir in sorted(glob.glob(os.path.join(root, '*'))):
    rows = []
    for path in sorted(glob.glob(os.path.join(cell_dir, '**', '*.csv'),
                                 recursive=True)):
      with open(path, newline='') as f:
        for row in csv.DictReader(f):
          rows.append(_numeric(row))
    rows = [r for r in rows if 'step' in r or 'steps' in r]
    for r in rows:
      r.setdefault('step', r.get('steps'))
    rows.sort(key=lambda r: r['step'])
    if len(rows) > max_points:
      stride = math.ceil(len(rows) / max_points)
      rows = rows[::stride]
    if rows:
      curves[os.path.basename(cell_dir)] = rows
  return curves


def _numeric(row: Dict[str, str]) -> Dict[str, float]:
  out = {}
  for key, value in row.items():
    try:
      out[key] = float(value)
    except (TypeError, ValueError):
      continue
  return out
