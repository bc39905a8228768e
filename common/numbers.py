"""Numbers as JSON and SQLite hold them: finite floats, or None."""

import math
import numbers


def is_number(x) -> bool:
  """A finite real number (not a bool): a value a report or a result can use."""
  return (isinstance(x, numbers.Real) and not isinstance(x, bool) and
          math.isfinite(x))


def finite_or_none(x):
  """x (or each of a list) as a float, None where it is not a finite number.

  NaN and infinities become None, which JSON holds and a reader takes as
  "unknown", instead of the non-standard NaN token.
  """
  if isinstance(x, (list, tuple)):
    return [finite_or_none(v) for v in x]
  return float(x) if is_number(x) else None
