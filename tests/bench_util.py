"""Helpers for tests of the benchmark scripts: import one, make rotations."""

import importlib.util
import os
import sys

import numpy as np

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


def rotation(axis, degrees):
  """[3, 3] the rotation by degrees about axis (Rodrigues)."""
  axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
  k = np.array(
    [[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]
  )
  theta = np.radians(degrees)
  return np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * k @ k
