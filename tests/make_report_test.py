"""benchmarks/make_report.py: sections name their results file and notes."""

from bench_util import load_benchmark
import pytest


@pytest.fixture(scope='module')
def make_report():
  return load_benchmark('make_report')


def _defocused_report(**extra):
  return {
    'command': 'python benchmarks/defocused_training.py',
    'machine': 'x86_64, 2 cores',
    'scene': {
      'data_dir': 'data/x_defocused20',
      'eval_from': 'data/validation/object_1',
      'max_train_coc_px': 20,
      'train_views': 12,
      'aperture_range': [0.01, 0.2],
      'make_command': 'python tools/make_scene.py',
    },
    'base_gin': 'gin_configs/demo_ipe.gin+gin_configs/fields/grid.gin',
    'results': [
      {
        'run': 'lens_aware',
        'data_dir': 'data/x_defocused20',
        'num_params': 10,
        'steps': 5,
        'seconds': 1.0,
        'psnr': 30.0,
        'ssim': 0.9,
        'defocus_psnr': 31.0,
        'defocus_ssim': 0.9,
      }
    ],
    'gaps': {'lens_aware - pinhole (A = 0)': 3.5},
    **extra,
  }


def test_reports_of_one_scene_get_titles_of_their_own(make_report):
  first = make_report.defocused_training_section(
    _defocused_report(), 'defocused_training_object_1_coc20'
  )[0]
  other = make_report.defocused_training_section(
    _defocused_report(), 'defocused_training_object_1_coc20_ms'
  )[0]
  assert first.endswith('20 px variant)')
  assert other != first and other.endswith(
    '; defocused_training_object_1_coc20_ms)'
  )


def test_a_defocused_report_shows_its_notes_and_gaps(make_report):
  lines = make_report.defocused_training_section(
    _defocused_report(notes=['trained from a copy of these gin files']),
    'defocused_training_object_1_coc20_ms',
  )
  assert 'Note: trained from a copy of these gin files' in lines
  assert '- lens_aware - pinhole (A = 0): +3.50 dB' in lines
  assert any('gin_configs/fields/grid.gin' in line for line in lines)


def test_an_unseen_report_says_whose_steps_a_config_trained(make_report):
  own = {'calibrated_as': 'a', 'steps_frac': 1.0}
  legacy = {}  # recorded before --steps_as / --steps_frac: its own steps
  assert (
    make_report._borrowed_steps({'runs': {'a': [own], 'b': [legacy]}}) == []
  )
  borrowed = {'calibrated_as': 'a', 'steps_frac': 0.7}
  assert make_report._borrowed_steps(
    {'runs': {'a': [own], 'c': [borrowed], 'd': [{'calibrated_as': 'a'}]}}
  ) == ['c: the steps of a x 0.7', 'd: the steps of a']
