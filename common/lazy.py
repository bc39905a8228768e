"""Names a package exports, each loaded from its module on first use.

A package whose modules import TensorFlow can still be imported for its
names alone (`ohs-fqe --help` imports no TensorFlow):

  __getattr__, __dir__, __all__ = lazy.exports(__name__, {
      'FQEConfig': 'agents.fqe.config', ...})
"""

import importlib
from typing import Callable, List, Mapping, Tuple


def exports(package: str, table: Mapping[str, str]
            ) -> Tuple[Callable[[str], object], Callable[[], List[str]],
                       List[str]]:
  """(__getattr__, __dir__, __all__) of a package that exports `table`'s
  names, {name: the module that defines it}."""
  names = sorted(table)

  def getattr_(name):
    if name in table:
      return getattr(importlib.import_module(table[name]), name)
    raise AttributeError(f'module {package!r} has no attribute {name!r}')

  return getattr_, lambda: names, names
