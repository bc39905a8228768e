"""Writes a benchmark's result: benchmarks/results/<name>.json, and the terminal.

Every benchmark's JSON has `name`, `metric`, `ours`, `baseline`, `ratio`, `unit`
and `command`, plus its own details (BENCHMARKS.md).
"""

import json
import os
from typing import Any, Mapping


def write(path: str, result: Mapping[str, Any], indent: int = 2) -> None:
  """Saves `result` as JSON at `path` (directories made) and prints it."""
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  with open(path, 'w') as f:
    json.dump(result, f, indent=indent)
  print(json.dumps(result, indent=indent))
