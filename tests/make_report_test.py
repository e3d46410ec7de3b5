"""benchmarks/make_report.py: sections name their results file and notes."""

import fnmatch
import glob
import os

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


def _section(make_report, report, path):
  """The lines make_report writes for a results file at path."""
  for section in make_report.SECTIONS:
    if fnmatch.fnmatch(path, section.files):
      full = os.path.join(make_report.common.RESULTS, path)
      return make_report.render(section, report, full)
  raise AssertionError(f'no section renders {path}')


def test_reports_of_one_scene_get_titles_of_their_own(make_report):
  first = _section(
    make_report,
    _defocused_report(),
    'defocused_training/defocused_training_object_1_coc20.json',
  )[0]
  other = _section(
    make_report,
    _defocused_report(),
    'defocused_training/defocused_training_object_1_coc20_ms.json',
  )[0]
  assert first.endswith('20 px variant)')
  assert other != first and other.endswith(
    '; defocused_training_object_1_coc20_ms)'
  )


def test_a_defocused_report_shows_its_notes_and_gaps(make_report):
  lines = _section(
    make_report,
    _defocused_report(notes=['trained from a copy of these gin files']),
    'defocused_training/defocused_training_object_1_coc20_ms.json',
  )
  assert 'Note: trained from a copy of these gin files' in lines
  assert '- lens_aware - pinhole (A = 0): +3.50 dB' in lines
  assert any('gin_configs/fields/grid.gin' in line for line in lines)
  figure = (
    '![defocused training](benchmarks/results/defocused_training/'
    'defocused_training_object_1_coc20_ms.png)'
  )
  assert figure in lines


def test_old_names_are_shown_renamed_and_say_so(make_report):
  report = _defocused_report(
    notes=[
      "lens_aware_sub4_b128 ran with 'pinhole_nop' and pinhole_nop's "
      'steps (--runs=lens_aware_sub4_b128, runs/lens_aware_nop.gin)'
    ],
    gaps={'lens_aware_sub4_b128_minus_pinhole_nop_db': 1.0},
  )
  report['results'][0]['run'] = 'lens_aware_sub4_b128'
  lines = _section(
    make_report, report, 'defocused_training/defocused_training_x.json'
  )
  text = '\n'.join(lines)
  assert '| lens_aware_4subapertures_batch128 |' in text
  assert (
    '- lens_aware_4subapertures_batch128_minus_pinhole_no_ptraining_db: '
    '+1.00 dB' in lines
  )
  # Prose is renamed; a command's --flag=value and a path stay as recorded.
  assert (
    "Note: lens_aware_4subapertures_batch128 ran with 'pinhole_no_ptraining' "
    "and pinhole_no_ptraining's steps (--runs=lens_aware_sub4_b128, "
    'runs/lens_aware_nop.gin)' in lines
  )
  legend = [line for line in lines if line.startswith('Renamed since')]
  assert len(legend) == 1 and 'pinhole_nop -> pinhole_no_ptraining' in legend[0]
  # The command is as it ran.
  assert '    python benchmarks/defocused_training.py' in lines


def test_a_possessive_of_a_renamed_name_reads_right(make_report):
  names = make_report.Names('unseen_scenes_900')
  assert names.text("grid_means' steps, 'grid_means' and grid_means's") == (
    "default's steps, 'default' and default's"
  )


def test_lpips_is_shown_where_a_run_has_it(make_report):
  report = _defocused_report()
  report['results'].append(
    {
      **report['results'][0],
      'run': 'pinhole',
      'lpips': 0.12345,
      'defocus_lpips': 0.2,
    }
  )
  lines = _section(
    make_report, report, 'defocused_training/defocused_training_x.json'
  )
  rows = [line for line in lines if line.startswith('| lens_aware |')]
  assert rows[0].endswith('| 0.9000 | - | 31.00 | 0.9000 | - |')
  rows = [line for line in lines if line.startswith('| pinhole |')]
  assert rows[0].endswith('| 0.9000 | 0.1235 | 31.00 | 0.9000 | 0.2000 |')


def test_every_results_file_has_a_section(make_report):
  results = make_report.common.RESULTS
  rendered = {
    path
    for section in make_report.SECTIONS
    for path in glob.glob(os.path.join(results, section.files))
  }
  json_files = set(glob.glob(os.path.join(results, '*', '*.json')))
  # viewer_latency has no section of its own (README quotes it).
  unrendered = {os.path.relpath(p, results) for p in json_files - rendered}
  assert unrendered <= {'viewer_latency/viewer_latency.json'}
  assert not glob.glob(os.path.join(results, '*.json'))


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


def test_the_exposure_report_shows_every_run(make_report):
  scores = {'psnr': 30.0, 'ssim': 0.9, 'lpips': 0.05, 'psnr_colour_fit': 31.0}
  report = {
    'commands': ['python tools/vary_exposure.py', 'python train.py'],
    'machine': 'x86_64, 2 cores',
    'notes': ['scored uncorrected'],
    'results': [
      {
        'name': name,
        'data_dir': '/tmp/x',
        'num_params_model': 1000,
        'num_params_corrections': extra,
        'a0': scores,
        'defocus': {**scores, 'psnr': 29.0},
      }
      for name, extra in (('varied_default', 0), ('varied_exposure', 204))
    ],
  }
  lines = _section(make_report, report, 'exposure/exposure.json')
  assert 'Note: scored uncorrected' in lines
  rows = [line for line in lines if line.startswith('| varied_')]
  assert len(rows) == 2
  assert '1,000 (+ 204) | 30.00 | 0.9000 | 0.0500 | 31.00 | 29.00' in rows[1]
