"""Tests for configs.py: every gin file parses; bad values are named."""

import glob
import os
import re

import gin
import pytest

from nerfocus_jax import configs
from nerfocus_jax import models

GIN_FILES = sorted(
  glob.glob(
    os.path.join(configs.REPO_DIR, 'gin_configs', '**', '*.gin'), recursive=True
  )
)


@pytest.mark.parametrize(
  'path', GIN_FILES, ids=lambda p: os.path.relpath(p, configs.REPO_DIR)
)
def test_every_gin_file_parses(path):
  files = [path]
  if os.sep + 'baselines' + os.sep in path or os.sep + 'blur' + os.sep in path:
    files = [configs.DEMO_GIN, path]
  configs.parse_gin(files, [])
  config = configs.load_config()
  assert config.max_steps > 0
  model = models.Model()
  assert model.num_samples


def _includes(path):
  """The files a gin file includes, as repository paths."""
  with open(path) as f:
    found = re.findall(r"^include\s+'([^']+)'", f.read(), re.MULTILINE)
  return [os.path.join(configs.REPO_DIR, p) for p in found]


@pytest.mark.parametrize(
  'path', GIN_FILES, ids=lambda p: os.path.relpath(p, configs.REPO_DIR)
)
def test_configs_are_one_include_deep(path):
  """A config includes only files that include nothing: a reader sees every
  setting of demo.gin in the files it names."""
  for included in _includes(path):
    assert os.path.isfile(included), included
    assert not _includes(included), f'{included} includes more files'


def test_defaults_use_demo():
  configs.parse_gin(None, None)
  config = configs.load_config()
  assert config.data_dir == configs.DEMO_DATA_DIR
  assert gin.query_parameter('Model.num_samples') is not None


@pytest.mark.parametrize(
  'binding, message',
  [
    ('Config.blur_kernel_probs = (0.5, 0.4)', 'sum to 1'),
    ('Config.blur_kernel_probs = (1.0,)', 'has 1 entries'),
    ('Config.blur_kernel_sizes = (1, 4)', 'odd'),
    ('Config.blur_kernel_probs = (1.5, -0.5)', '>= 0'),
    ('Config.blur_kernel_shape = "box"', 'blur_kernel_shape'),
    ('Config.batch_size = 0', 'batch_size'),
    ('Config.near = 7.0', 'near'),
    ('Config.blur_kernel_probs_final = (1.0,)', 'one probability >= 0'),
    ('Config.blur_kernel_probs_final = (0.6, 0.6)', 'final must sum to 1'),
    ('Config.blur_anneal_start = 1.5', 'blur_anneal_start'),
    ('Config.train_data_sharding = "some"', 'train_data_sharding'),
    ('Config.train_subapertures = 0', 'train_subapertures'),
    ('Config.train_subapertures = 4\nConfig.use_ndc = True', 'metric rays'),
    ('Config.render_subapertures = 0', 'render_subapertures'),
    ('Config.blurred_rays = -1', 'blurred_rays must be an integer'),
    ('Config.blurred_rays = 512', 'blurred_rays must be an integer'),
    (
      'Config.blurred_rays = 64\nConfig.blur_kernel_sizes = (3, 1)',
      'needs the sharp kernel first',
    ),
    (
      'Config.blurred_rays = 64\nConfig.blur_kernel_probs_final = (1.0, 0.0)',
      'does not combine with the kernel anneal',
    ),
    (
      'Config.render_subapertures = 4\nConfig.use_ndc = True',
      'render_subapertures > 1 needs metric rays',
    ),
  ],
)
def test_bad_values_are_named(binding, message):
  bindings = [
    'Config.blur_kernel_sizes = (1, 3)',
    'Config.blur_kernel_probs = (0.5, 0.5)',
    binding,
  ]
  configs.parse_gin([configs.DEMO_GIN], bindings)
  with pytest.raises(configs.ConfigError, match=message):
    configs.load_config()


def test_unknown_binding_is_an_error():
  with pytest.raises(
    configs.ConfigError,
    match="'Config' doesn't have a parameter named 'no_such_setting'",
  ):
    configs.parse_gin(None, ['Config.no_such_setting = 3'])


def test_missing_gin_file():
  with pytest.raises(configs.ConfigError, match='not found'):
    configs.parse_gin(['/nonexistent.gin'], None)


def test_load_config_writes_operative_config(tmp_path):
  configs.parse_gin(None, ['Config.max_steps = 7'])
  configs.load_config(save_dir=str(tmp_path))
  text = (tmp_path / 'config.gin').read_text()
  assert 'max_steps = 7' in text


def test_configs_parse_from_any_working_directory(tmp_path, monkeypatch):
  """`python /path/to/repo/train.py` from elsewhere: the repository is on
  sys.path (gin_configs a namespace package there) and the working
  directory holds none of the includes; a user's own gin file there may
  include another beside it."""
  monkeypatch.syspath_prepend(configs.REPO_DIR)
  monkeypatch.chdir(tmp_path)
  (tmp_path / 'steps.gin').write_text('Config.max_steps = 7\n')
  (tmp_path / 'mine.gin').write_text("include 'steps.gin'\n")
  try:
    configs.parse_gin(['gin_configs/llff_demo.gin', 'mine.gin'], None)
    config = configs.load_config()
    assert config.use_ndc and config.max_steps == 7
    assert os.getcwd() == str(tmp_path)
    with pytest.raises(configs.ConfigError, match='not found: nope.gin'):
      configs.parse_gin(['nope.gin'], None)
  finally:
    # Later tests build Configs directly: leave no LLFF bindings behind.
    gin.clear_config()


def test_blurred_rays_without_a_blurred_kernel_split_nothing():
  """Config.blurred_rays with the sharp kernel alone, or the blurred ones at
  probability 0, leaves every ray sharp (no split), so a no-P-training
  overlay needs no setting of its own."""
  for bindings in (
    ['Config.blur_kernel_sizes = (1,)', 'Config.blur_kernel_probs = (1.0,)'],
    ['Config.blur_kernel_probs = (1.0, 0.0)'],
  ):
    configs.parse_gin(
      [configs.DEMO_GIN],
      ['Config.blur_kernel_sizes = (1, 3)', 'Config.blurred_rays = 64']
      + bindings,
    )
    assert not configs.splits_batch(configs.load_config())
  configs.parse_gin(
    [configs.DEMO_GIN],
    [
      'Config.blur_kernel_probs = (0.7, 0.1, 0.1, 0.1)',
      'Config.blurred_rays = 64',
    ],
  )
  assert configs.splits_batch(configs.load_config())
