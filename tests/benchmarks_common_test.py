"""benchmarks/common.py: the registry of configs, its parser, fingerprints."""

import json
import os
import time

from bench_util import load_benchmark
import gin
import pytest

from nerfocus_jax import configs

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEBUG_GIN = os.path.join(REPO, 'gin_configs', 'debug.gin')


@pytest.fixture(scope='module')
def common():
  return load_benchmark('common')


def write(path, text):
  path.write_text(text)
  return str(path)


@pytest.mark.parametrize('layout', ['blender', 'llff'])
def test_every_config_exists_and_parses_on_both_layouts(common, layout):
  for name, config in common.CONFIGS.items():
    files = config.gin_files(layout)
    for path in files:
      assert os.path.isfile(os.path.join(REPO, path)), (name, path)
    configs.parse_gin(
      [os.path.join(REPO, path) for path in files], list(config.bindings)
    )
    config_ = configs.load_config()
    assert config_.dataset_loader == layout, name
  gin.clear_config()


def test_the_names_say_which_field_and_p_training(common):
  parsed = {}
  for name in ('default', 'ipe', 'mipnerf', 'default_no_ptraining'):
    config = common.CONFIGS[name]
    configs.parse_gin(
      [os.path.join(REPO, p) for p in config.gin_files('blender')], []
    )
    parsed[name] = configs.load_config()
    parsed[name + '_encoding'] = gin.query_parameter('Model.encoding')
  gin.clear_config()
  assert parsed['default_encoding'] == 'grid'
  assert parsed['ipe_encoding'] == parsed['mipnerf_encoding'] == 'ipe'
  assert len(parsed['default'].blur_kernel_sizes) == 4
  assert parsed['mipnerf'].blur_kernel_sizes == (1,)
  assert parsed['default_no_ptraining'].blur_kernel_sizes == (1,)


def test_names_and_overlays_parse_and_unknown_names_list_the_known(common):
  parsed = common.parse_configs('ipe,nop=gin_configs/baselines/mipnerf.gin')
  assert parsed['ipe'] == common.CONFIGS['ipe']
  # NAME=a.gin+b.gin is the default config with the overlays after it.
  assert parsed['nop'] == common.CONFIGS['default_no_ptraining']
  two = common.parse_configs(
    'x=gin_configs/fields/grid_multisample.gin+gin_configs/blur/anneal.gin'
  )['x']
  assert two.gin_files('llff') == [
    'gin_configs/llff_demo.gin',
    'gin_configs/fields/grid_multisample.gin',
    'gin_configs/blur/anneal.gin',
  ]
  with pytest.raises(SystemExit, match="unknown config 'nonesuch'; known: "):
    common.parse_configs('default,nonesuch')
  try:
    common.parse_configs('nonesuch')
  except SystemExit as e:
    assert all(name in str(e) for name in common.CONFIGS)
  with pytest.raises(SystemExit, match='missing.gin not found'):
    common.parse_configs('x=gin_configs/missing.gin')
  assert common.parse_config('mipnerf') == (
    'mipnerf',
    common.CONFIGS['mipnerf'],
  )
  with pytest.raises(SystemExit, match='expected one config'):
    common.parse_config('ipe,mipnerf')


def test_fingerprint_follows_includes_and_ignores_comments(common, tmp_path):
  inner = write(tmp_path / 'inner.gin', 'Config.batch_size = 512\n')
  outer = write(
    tmp_path / 'outer.gin', f"include '{inner}'\nConfig.lr_init = 1.0\n"
  )
  reworded = write(
    tmp_path / 'reworded.gin',
    f"# a new comment\n\ninclude '{inner}'\n  Config.lr_init = 1.0\n",
  )
  base = common.gin_fingerprint([outer])
  assert common.gin_fingerprint([reworded]) == base
  # The same bindings in other files, or as bindings, are the same config.
  flat = write(
    tmp_path / 'flat.gin', 'Config.lr_init = 1.0\nConfig.batch_size = 512\n'
  )
  assert common.gin_fingerprint([flat]) == base
  assert common.gin_fingerprint([inner], ['Config.lr_init = 1.0']) == base
  (tmp_path / 'inner.gin').write_text('Config.batch_size = 256\n')
  assert common.gin_fingerprint([outer]) != base


def test_a_reorganised_config_keeps_its_fingerprint(common):
  demo = common.gin_fingerprint(['gin_configs/demo.gin'])
  parts = ['base/cpu.gin', 'scenes/object.gin', 'fields/grid.gin']
  assert (
    common.gin_fingerprint(
      [f'gin_configs/{p}' for p in parts], ['Config.max_steps = 8300']
    )
    == demo
  )
  fingerprints = {
    common.gin_fingerprint(c.gin_files('blender'), c.bindings)
    for c in common.CONFIGS.values()
  }
  assert len(fingerprints) == len(common.CONFIGS)


def test_metrics_from_before_lpips_are_stale(common, tmp_path):
  eval_dir = tmp_path / 'eval'
  eval_dir.mkdir()
  metrics = {'step': 5, 'psnr': 30.0, 'defocus': {'psnr': 29.0}}
  (eval_dir / 'metrics.json').write_text(json.dumps(metrics))
  assert common.finished_eval(str(tmp_path), 5) is None
  # Scored, or skipped with a reason (lpips_net None): finished.
  for net in ('alex', None):
    (eval_dir / 'metrics.json').write_text(
      json.dumps({**metrics, 'lpips_net': net})
    )
    assert common.finished_eval(str(tmp_path), 5)['psnr'] == 30.0
  assert common.finished_eval(str(tmp_path), 6) is None
  assert common.lpips_scores({**metrics, 'lpips': 0.1}) == {
    'lpips': 0.1,
    'defocus_lpips': None,
  }


def test_time_rounds_times_every_call_each_round(common, capsys):
  """Each round calls every entry repeats times; a sleeping call measures
  its sleep in wall time but almost no CPU time, a busy one both."""
  counts = {'sleep': 0, 'busy': 0}

  def sleep():
    counts['sleep'] += 1
    time.sleep(0.02)

  def busy():
    counts['busy'] += 1
    end = time.process_time() + 0.02
    while time.process_time() < end:
      pass

  wall, cpu = common.time_rounds({'sleep': sleep, 'busy': busy}, 3, 2)
  assert counts == {'sleep': 6, 'busy': 6}
  assert [len(wall['sleep']), len(cpu['busy'])] == [2, 2]
  assert min(wall['sleep']) >= 0.02
  assert max(cpu['sleep']) < 0.005
  assert min(cpu['busy']) * os.cpu_count() >= 0.015
  assert capsys.readouterr().out.count('round ') == 2
