"""Imports a benchmark script as a module, for tests of its helpers."""

import importlib.util
import os
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCHMARKS = os.path.join(REPO, 'benchmarks')


def load_benchmark(name):
  """benchmarks/NAME.py as a module (benchmarks/ is not a package)."""
  if BENCHMARKS not in sys.path:
    sys.path.insert(0, BENCHMARKS)  # Its own imports (common).
  spec = importlib.util.spec_from_file_location(
    name, os.path.join(BENCHMARKS, f'{name}.py')
  )
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module
