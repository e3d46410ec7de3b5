"""benchmarks/grid_speed.py's interleaved timing: what it reports."""

import time
import types

from bench_util import load_benchmark
import pytest


@pytest.fixture(scope='module')
def grid_speed():
  return load_benchmark('grid_speed')


def test_configs_are_names_or_overlays_on_the_demo_config(grid_speed):
  parsed = grid_speed.parse_configs('grid_k1,nop=a.gin+b.gin')
  assert parsed['grid_k1'] == grid_speed.CONFIGS['grid_k1']
  assert parsed['nop'] == ([grid_speed.DEMO, 'a.gin', 'b.gin'], [])
  with pytest.raises(SystemExit, match='unknown config'):
    grid_speed.parse_configs('nonesuch')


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
    grid_speed.parse_configs('a=fast.gin,b=slow.gin'), 4, 3, 'data'
  )
  # Each step runs once more when built; then rounds of 4 steps alternate.
  timed = order[2:]
  assert timed == (['fast.gin'] * 4 + ['slow.gin'] * 4) * 3
  a, b = results
  assert len(a['step_s_per_round']) == 3
  assert a['step_over_first'] == 1.0
  assert b['step_over_first'] == pytest.approx(3.0, rel=0.35)
  assert b['step_s'] > a['step_s']
