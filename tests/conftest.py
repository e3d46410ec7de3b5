"""Shared fixtures: a tiny analytic scene and the debug configuration."""

import os
import sys

import gin
import jax
import pytest

sys.path.insert(0, os.path.dirname(__file__))

import scene_fixtures  # noqa: E402

from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import models  # noqa: E402, F401  (registers gin configurables)

DEBUG_GIN = os.path.join(configs.REPO_DIR, 'gin_configs', 'debug.gin')


@pytest.fixture(scope='session', autouse=True)
def compilation_cache(tmp_path_factory):
  """One persistent XLA compilation cache for the session.

  The suite compiles the same debug-model programs many times, in this
  process and in the train.py / eval.py / render.py subprocesses (which
  inherit the environment variable); later compiles load them from the
  cache. Under pytest-xdist (-n) the workers share one. A cache the caller
  already set is kept.
  """
  path = os.environ.get('JAX_COMPILATION_CACHE_DIR')
  if not path:
    if os.environ.get('PYTEST_XDIST_WORKER'):
      # The workers' base folders share this session's parent folder.
      shared = tmp_path_factory.getbasetemp().parent / 'jax_cache'
      shared.mkdir(exist_ok=True)
      path = str(shared)
    else:
      path = str(tmp_path_factory.mktemp('jax_cache'))
    os.environ['JAX_COMPILATION_CACHE_DIR'] = path
  jax.config.update('jax_compilation_cache_dir', path)
  return path


@pytest.fixture(autouse=True)
def clear_gin():
  """Every test starts with no gin bindings.

  A Config built directly (gin-configurable, not through configs.parse_gin)
  would otherwise take whatever an earlier test in the same worker bound,
  so a test's outcome would hang on which tests xdist gave its worker.
  Module fixtures are set up before this runs: a test needing their gin
  state parses it itself.
  """
  gin.clear_config()


@pytest.fixture(scope='session')
def tiny_scene(tmp_path_factory):
  """A 16x16 Blender-layout scene with 12 train and 2 test views."""
  path = tmp_path_factory.mktemp('tiny_scene')
  return scene_fixtures.make_tiny_blender_scene(str(path))


@pytest.fixture
def debug_config(tiny_scene, tmp_path):
  """The debug config on the tiny scene, training into tmp_path."""

  def make(*bindings):
    configs.parse_gin(
      [DEBUG_GIN],
      list(bindings),
      data_dir=tiny_scene,
      train_dir=str(tmp_path / 'run'),
    )
    return configs.load_config()

  return make
