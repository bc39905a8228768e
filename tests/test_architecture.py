"""The import arrows of docs/architecture.md: one way, and no cycles.

common <- offline <- agents <- evaluation <- launch; function-level imports
count too (they run in the same process sooner or later). And the reason
some imports sit inside functions (docs/contracts.md): the processes that run
no network import no TensorFlow or dm_control.
"""

import ast
import os
import subprocess
import sys

import pytest

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ORDER = ('common', 'offline', 'agents', 'evaluation', 'launch')


def _modules():
  """{dotted module name: path} of every file of the five packages."""
  out = {}
  for package in ORDER:
    for directory, _, files in os.walk(os.path.join(_ROOT, package)):
      for name in files:
        if name.endswith('.py'):
          path = os.path.join(directory, name)
          rel = os.path.relpath(path, _ROOT)[:-3].replace(os.sep, '.')
          out[rel[:-len('.__init__')] if rel.endswith('__init__') else rel] = (
              path)
  return out


def _imports(path, modules):
  """Project modules a file imports (any depth in the file)."""
  found = set()
  for node in ast.walk(ast.parse(open(path).read())):
    names = []
    if isinstance(node, ast.Import):
      names = [a.name for a in node.names]
    elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
      names = [f'{node.module}.{a.name}' for a in node.names] + [node.module]
    for name in names:
      while name and name not in modules:
        name = name.rpartition('.')[0]
      if name and name.split('.')[0] in ORDER:
        found.add(name)
  return found


def _graph():
  modules = _modules()
  return {m: _imports(p, modules) - {m} for m, p in modules.items()}


def test_every_arrow_points_one_way():
  bad = []
  for module, imported in _graph().items():
    rank = ORDER.index(module.split('.')[0])
    for other in imported:
      if ORDER.index(other.split('.')[0]) > rank:
        bad.append(f'{module} imports {other}')
  assert not bad, bad


def test_no_import_cycle_between_files():
  graph = _graph()
  # A package's __init__ importing its own modules is not a cycle of files.
  edges = {m: {o for o in deps if not m.startswith(o + '.')}
           for m, deps in graph.items()}
  state, cycles = {}, []

  def visit(node, stack):
    state[node] = 'open'
    for other in edges.get(node, ()):
      if state.get(other) == 'open':
        cycles.append(stack[stack.index(other):] + [other])
      elif other not in state:
        visit(other, stack + [other])
    state[node] = 'done'

  for module in sorted(edges):
    if module not in state:
      visit(module, [module])
  assert not cycles, cycles


def test_the_checker_sees_function_level_imports(tmp_path):
  path = tmp_path / 'x.py'
  path.write_text('def f():\n  from launch import grids\n')
  assert _imports(str(path), _modules()) == {'launch', 'launch.grids'}


@pytest.mark.parametrize('module', ['launch.coordinator', 'launch.nodes',
                                    'launch.sweep', 'launch.report_cli'])
def test_modules_of_processes_without_networks_load_no_tensorflow(module):
  code = (f'import sys, {module}; '
          'print(sorted(m for m in ("tensorflow", "dm_control") '
          'if m in sys.modules))')
  out = subprocess.run([sys.executable, '-c', code], cwd=_ROOT, check=True,
                       capture_output=True, text=True).stdout
  assert out.strip().splitlines()[-1] == '[]'
