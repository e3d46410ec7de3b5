"""benchmarks/speed_against.py: how rounds of two checkouts are summarised."""

from bench_util import load_benchmark
import pytest


@pytest.fixture(scope='module')
def speed_against():
  return load_benchmark('speed_against')


def _result(config, step_s, cpu_step_s):
  return {'config': config, 'step_s': step_s, 'cpu_step_s': cpu_step_s}


def test_speedups_are_medians_of_per_round_ratios(speed_against):
  # Round 2 ran under load on both sides: its ratio still counts alike.
  rounds = [
    {
      'baseline': [_result('old', 0.10, 0.08)],
      'this': [_result('a', 0.08, 0.06), _result('b', 0.05, 0.04)],
    },
    {
      'baseline': [_result('old', 0.20, 0.16)],
      'this': [_result('a', 0.16, 0.12), _result('b', 0.08, 0.08)],
    },
    {
      'baseline': [_result('old', 0.10, 0.08)],
      'this': [_result('a', 0.10, 0.08), _result('b', 0.04, 0.04)],
    },
  ]
  a, b = speed_against.summarise(rounds)
  assert (a['config'], b['config']) == ('a', 'b')
  assert a['speedup_per_round'] == pytest.approx([1.25, 1.25, 1.0])
  assert a['speedup'] == pytest.approx(1.25)
  assert b['speedup'] == pytest.approx(2.5)  # median of 2.0, 2.5, 2.5
  assert b['cpu_speedup'] == pytest.approx(2.0)  # of 2.0, 2.0, 2.0
  assert b['step_s'] == pytest.approx(0.05)
  assert b['baseline_step_s'] == pytest.approx(0.10)
