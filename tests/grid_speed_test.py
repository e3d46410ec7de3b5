"""benchmarks/grid_speed.py's interleaved timing: what it reports."""

import time
import types

from bench_util import load_benchmark
import pytest


@pytest.fixture(scope='module')
def grid_speed():
  return load_benchmark('grid_speed')


def test_configs_are_names_or_overlays_on_the_default_config(grid_speed):
  parsed = grid_speed.parse_configs(
    'grid_multisample_both_passes,nop=gin_configs/baselines/mipnerf.gin',
    'blender',
  )
  assert parsed['grid_multisample_both_passes'] == (
    ['gin_configs/demo.gin', 'gin_configs/fields/grid_multisample.gin'],
    ['Grid.coarse_multisamples = None'],
  )
  assert parsed['nop'] == (
    ['gin_configs/demo.gin', 'gin_configs/baselines/mipnerf.gin'],
    [],
  )
  assert grid_speed.parse_configs('ipe', 'llff')['ipe'] == (
    ['gin_configs/llff_demo_ipe.gin'],
    [],
  )
  with pytest.raises(SystemExit, match='unknown config'):
    grid_speed.parse_configs('nonesuch', 'blender')


def test_interleaved_rounds_alternate_and_give_paired_ratios(
  grid_speed, monkeypatch
):
  order = []

  def fake_build_step(gin_files, bindings, data_dir):
    del bindings, data_dir
    name = gin_files[-1]
    seconds = {'fast.gin': 0.002, 'slow.gin': 0.006}[name]

    def run_step():
      order.append(name)
      time.sleep(seconds)

    holder = {'state': types.SimpleNamespace(params={})}
    model = types.SimpleNamespace(num_samples=(8, 8))
    config = types.SimpleNamespace(batch_size=64)
    return run_step, holder, model, config, None, None

  monkeypatch.setattr(grid_speed, 'build_step', fake_build_step)
  results = grid_speed.interleaved(
    {'a': (['fast.gin'], []), 'b': (['slow.gin'], [])}, 4, 3, 'data'
  )
  # Each step runs once more when built; then rounds of 4 steps alternate.
  timed = order[2:]
  assert timed == (['fast.gin'] * 4 + ['slow.gin'] * 4) * 3
  a, b = results
  assert len(a['step_s_per_round']) == 3
  assert a['step_over_first'] == 1.0
  assert b['step_over_first'] == pytest.approx(3.0, rel=0.35)
  assert b['step_s'] > a['step_s']
