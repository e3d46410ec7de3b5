"""The library's module map: each module imports only modules above it."""

import ast
import os

import pytest

from nerfocus_jax import configs

# docs/layout.md, in order: a module may import only earlier entries.
MODULE_ORDER = (
  'math',
  'utils',
  'configs',
  'stepfun',
  'lens',
  'lens_units',
  'coord',
  'contraction',
  'cones',
  'render',
  'camera_utils',
  'pose_align',
  'capture_frame',
  'image',
  'lpips',
  'vis',
  'blur',
  'datasets',
  'grid',
  'grid_sizing',
  'learned_focus',
  'exposure',
  'parallel',
  'batching',
  'models',
  'renderer',
  'train_utils',
  'checkpoints',
  'cli',
  'viewer',
  'viewer_app',
)
PACKAGE = os.path.join(configs.REPO_DIR, 'nerfocus_jax')


def _modules():
  """(map name, path) of every module of the package."""
  out = []
  for root, _, files in os.walk(PACKAGE):
    for name in sorted(files):
      if name.endswith('.py') and name != '__init__.py':
        path = os.path.join(root, name)
        inside = os.path.relpath(root, PACKAGE) != '.'
        out.append(('datasets' if inside else name[:-3], path))
  return out


def _imports(path):
  """The nerfocus_jax modules a file imports, by map name."""
  found = set()
  for node in ast.walk(ast.parse(open(path).read())):
    if isinstance(node, ast.ImportFrom) and node.module:
      if node.module == 'nerfocus_jax':
        found.update(alias.name for alias in node.names)
      elif node.module.startswith('nerfocus_jax.'):
        found.add(node.module.split('.')[1])
  return found


def test_every_module_is_on_the_map():
  names = {name for name, _ in _modules()}
  assert names == set(MODULE_ORDER)


@pytest.mark.parametrize('name,path', _modules(), ids=lambda x: str(x))
def test_imports_point_up_the_map(name, path):
  rank = MODULE_ORDER.index(name)
  for imported in _imports(path):
    if imported == name or (name == 'datasets' and imported == 'datasets'):
      continue
    assert imported in MODULE_ORDER, f'{path} imports {imported}'
    assert MODULE_ORDER.index(imported) < rank, (
      f'{os.path.relpath(path, PACKAGE)} imports {imported}, which comes '
      f'after it on the module map'
    )
