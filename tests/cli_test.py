"""End-to-end tests of train.py, eval.py and render.py as a user runs them."""

import json
import os
import shutil
import subprocess
import sys

import ckpt_util
import jax
import numpy as np
import pytest

from nerfocus_jax import configs

REPO = configs.REPO_DIR
DEBUG_GIN = os.path.join(REPO, 'gin_configs', 'debug.gin')


def run_tool(tool, *args, check=True):
  """Runs python TOOL with args from the repo root; returns the process."""
  env = dict(os.environ, JAX_PLATFORMS='cpu')
  proc = subprocess.run(
    [sys.executable, os.path.join(REPO, tool), *args],
    capture_output=True,
    text=True,
    env=env,
    timeout=600,
    check=False,
  )
  if check and proc.returncode != 0:
    raise AssertionError(f'{tool} failed ({proc.returncode}):\n{proc.stderr}')
  return proc


def common(scene, train_dir, *bindings):
  args = [
    f'--gin_configs={DEBUG_GIN}',
    f'--data_dir={scene}',
    f'--train_dir={train_dir}',
  ]
  return args + [f'--gin_bindings={b}' for b in bindings]


def load_params(train_dir):
  ckpt_dir = os.path.join(train_dir, 'checkpoints')
  steps = sorted(int(s) for s in os.listdir(ckpt_dir) if s.isdigit())
  restored = ckpt_util.restore_on_one_device(
    os.path.join(ckpt_dir, str(steps[-1]), 'default')
  )
  return steps[-1], restored


@pytest.fixture(scope='module')
def trained(tiny_scene, tmp_path_factory):
  """A 20-step run straight through, and one of 10 + resume + 10."""
  root = tmp_path_factory.mktemp('runs')
  straight = str(root / 'straight')
  staged = str(root / 'staged')
  run_tool('train.py', *common(tiny_scene, straight, 'Config.max_steps = 20'))
  run_tool(
    'train.py',
    *common(
      tiny_scene, staged, 'Config.max_steps = 20', 'Config.stop_at_step = 10'
    ),
  )
  resumed = run_tool(
    'train.py', *common(tiny_scene, staged, 'Config.max_steps = 20')
  )
  assert 'resuming from step 10' in resumed.stderr
  return tiny_scene, straight, staged


def test_resume_gives_the_same_parameters(trained):
  _, straight, staged = trained
  step_a, state_a = load_params(straight)
  step_b, state_b = load_params(staged)
  assert step_a == step_b == 20
  leaves_a = jax.tree.leaves(state_a)
  leaves_b = jax.tree.leaves(state_b)
  assert len(leaves_a) == len(leaves_b) > 0
  for a, b in zip(leaves_a, leaves_b, strict=True):
    np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)


def test_train_writes_config_and_events(trained):
  _, straight, _ = trained
  assert (
    'Config.max_steps = 20' in open(os.path.join(straight, 'config.gin')).read()
  )
  assert any(f.startswith('events.out.tfevents') for f in os.listdir(straight))


def test_eval_writes_metrics(trained):
  scene, straight, _ = trained
  proc = run_tool(
    'eval.py',
    *common(scene, straight),
    '--defocus',
    '--units_per_metre=2',
    '--focal_length_mm=50',
  )
  assert 'mean' in proc.stdout and 'focus_distance_m' in proc.stdout
  metrics = json.load(open(os.path.join(straight, 'eval', 'metrics.json')))
  assert metrics['step'] == 20
  assert metrics['num_params'] > 0
  assert np.isfinite(metrics['psnr']) and 0 < metrics['ssim'] <= 1
  assert [r['name'] for r in metrics['per_image']] == ['r_0.png', 'r_1.png']
  # 16-pixel images are below AlexNet LPIPS's 31: scored without it.
  assert metrics['lpips_net'] is None and 'smaller' in metrics['lpips_skipped']
  assert 'lpips' not in metrics['per_image'][0]
  defocus = metrics['defocus']['per_image']
  assert len(defocus) == 2
  assert defocus[0]['aperture'] == pytest.approx(0.1)
  assert defocus[0]['focus_distance'] == pytest.approx(3.0)
  # Photographic (2 units a metre, 50 mm = 0.1 units): 1.5 m and the thin
  # lens's N = f s / ((s - f) A).
  assert defocus[0]['focus_distance_m'] == pytest.approx(1.5)
  assert defocus[0]['fstop'] == pytest.approx(0.1 * 3.0 / (2.9 * 0.1))
  assert metrics['defocus']['focal_length_mm'] == 50.0
  assert os.path.isfile(os.path.join(straight, 'eval', 'step_20', 'r_0.png'))


def test_eval_defocus_with_subapertures(trained):
  """Config.render_subapertures: the defocus frames average sub-cones."""
  scene, straight, _ = trained
  path = os.path.join(straight, 'eval', 'metrics.json')
  if not os.path.isfile(path):  # Run alone, without test_eval_writes_metrics.
    run_tool('eval.py', *common(scene, straight), '--defocus')
  plain = json.load(open(path))
  proc = run_tool(
    'eval.py',
    *common(scene, straight, 'Config.render_subapertures = 4'),
    '--defocus',
  )
  assert '4 sub-apertures' in proc.stderr
  metrics = json.load(open(path))
  assert metrics['defocus']['subapertures'] == 4
  assert plain['defocus']['subapertures'] == 1
  # No --units_per_metre: scene units only.
  assert 'fstop' not in metrics['defocus']['per_image'][0]
  # A = 0 renders one cone per pixel either way; the defocus frames differ.
  assert metrics['psnr'] == pytest.approx(plain['psnr'], abs=1e-4)
  assert metrics['defocus']['psnr'] != plain['defocus']['psnr']


def test_eval_scores_lpips(trained, tmp_path):
  """LPIPS in the table and metrics.json (VGG, which takes 16 pixels)."""
  scene, straight, _ = trained
  train_dir = str(tmp_path / 'run')
  shutil.copytree(straight, train_dir, ignore=shutil.ignore_patterns('eval'))
  proc = run_tool(
    'eval.py', *common(scene, train_dir), '--defocus', '--lpips_net=vgg'
  )
  assert 'lpips' in proc.stdout
  metrics = json.load(open(os.path.join(train_dir, 'eval', 'metrics.json')))
  assert metrics['lpips_net'] == 'vgg' and metrics['lpips_version'] == '0.1'
  for scores in (metrics, metrics['defocus']):
    values = [r['lpips'] for r in scores['per_image']]
    assert all(0 < v < 2 for v in values)
    assert scores['lpips'] == pytest.approx(np.mean(values))


@pytest.mark.parametrize(
  'args, video',
  [
    (['--mode=focus_sweep', '--num_frames=3'], 'focus_sweep_000.mp4'),
    (
      [
        '--mode=aperture_sweep',
        '--num_frames=3',
        '--focus_pixel=8,8',
        '--pose_index=1',
      ],
      'aperture_sweep_001.mp4',
    ),
    (
      ['--mode=path', '--num_frames=3', '--fstop=2', '--focal_length=0.05'],
      'path.mp4',
    ),
    (
      [
        '--mode=focus_sweep',
        '--num_frames=3',
        '--pose_index=1',
        '--gin_bindings=Config.render_subapertures = 3',
      ],
      'focus_sweep_001.mp4',
    ),
  ],
)
def test_render_writes_video_and_frames(trained, args, video):
  scene, straight, _ = trained
  run_tool('render.py', *common(scene, straight), *args)
  render_dir = os.path.join(straight, 'render')
  assert os.path.getsize(os.path.join(render_dir, video)) > 0
  frames_dir = os.path.join(render_dir, video[: -len('.mp4')])
  assert len([f for f in os.listdir(frames_dir) if f.endswith('.png')]) == 3
  schedule = json.load(open(os.path.join(frames_dir, 'lens.json')))
  assert len(schedule) == 3


def test_render_keyframes(trained, tmp_path):
  scene, straight, _ = trained
  keyframes = tmp_path / 'keys.json'
  keyframes.write_text(
    json.dumps(
      {
        'keyframes': [
          {'test_index': 0, 'aperture': 0.0, 'focus_distance': 3.0},
          {'test_index': 1, 'aperture': 0.2, 'focus_distance': 4.0},
        ]
      }
    )
  )
  run_tool(
    'render.py',
    *common(scene, straight),
    '--mode=path',
    '--num_frames=3',
    f'--keyframes={keyframes}',
  )
  schedule = json.load(
    open(os.path.join(straight, 'render', 'path', 'lens.json'))
  )
  np.testing.assert_allclose(
    [s['aperture'] for s in schedule], [0.0, 0.1, 0.2], atol=1e-6
  )


def test_render_photographic_lens(trained):
  scene, straight, _ = trained
  proc = run_tool(
    'render.py',
    *common(scene, straight),
    '--mode=focus_sweep',
    '--num_frames=3',
    '--fstop=2',
    '--units_per_metre=0.5',
    '--focus_min_m=6',
    '--focus_max_m=10',
  )
  with open(os.path.join(scene, 'transforms_test.json')) as f:
    angle_x = json.load(f)['camera_angle_x']
  # The default focal length: the field of view at a 36 mm sensor width.
  focal_mm = 36.0 * 0.5 / np.tan(0.5 * angle_x)
  assert f'photographic lens: {focal_mm:.4g} mm' in proc.stderr
  schedule = json.load(
    open(os.path.join(straight, 'render', 'focus_sweep_000', 'lens.json'))
  )
  focus = np.array([s['focus_distance'] for s in schedule])
  np.testing.assert_allclose(focus, [3.0, 4.0, 5.0], rtol=1e-6)
  np.testing.assert_allclose(
    [s['focus_distance_m'] for s in schedule], [6.0, 8.0, 10.0], rtol=1e-6
  )
  np.testing.assert_allclose([s['fstop'] for s in schedule], 2.0, rtol=1e-6)
  np.testing.assert_allclose(
    [s['focal_length_mm'] for s in schedule], focal_mm, rtol=1e-6
  )
  # The thin lens's aperture, f / N * s / (s - f), in scene units.
  focal = focal_mm / 1000 * 0.5
  np.testing.assert_allclose(
    [s['aperture'] for s in schedule],
    focal / 2 * focus / (focus - focal),
    rtol=1e-6,
  )


@pytest.mark.parametrize(
  'tool, extra, message',
  [
    ('train.py', ['--data_dir=/no/such/scene'], '/no/such/scene'),
    ('train.py', ['--gin_bindings=Config.no_such = 1'], 'no_such'),
    (
      'train.py',
      ['--gin_bindings=Config.blur_kernel_probs = (0.9, 0.2)'],
      'blur_kernel_probs',
    ),
    ('render.py', ['--focus_pixel=99,3'], 'outside'),
    ('render.py', ['--aperture=-1'], '--aperture'),
    (
      'render.py',
      ['--fstop=2'],
      '--fstop without --focal_length is in photographic units and needs '
      "the scene's scale: give --units_per_metre",
    ),
    (
      'render.py',
      ['--focus_min=1', '--focus_min_m=1', '--units_per_metre=1'],
      'give --focus_min (scene units) or --focus_min_m (metres), not both',
    ),
    ('eval.py', ['--train_dir=/tmp/nerfocus_no_such_run'], 'no checkpoint'),
    (
      'train.py',
      ['--gin_bindings=MLP.net_width = 24'],
      'incompatible config: MLP.net_width is 16 there but 24 now',
    ),
  ],
)
def test_user_errors_are_one_line(trained, tool, extra, message):
  scene, straight, _ = trained
  proc = run_tool(tool, *common(scene, straight), *extra, check=False)
  assert proc.returncode != 0
  lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
  assert 'Traceback' not in proc.stderr
  assert message in lines[-1], proc.stderr


def test_init_from_starts_at_another_runs_parameters(trained, tmp_path):
  scene, straight, _ = trained
  proc = run_tool(
    'train.py',
    *common(
      scene,
      str(tmp_path / 'warm'),
      'Config.max_steps = 1',
      f'Config.init_from = {straight!r}',
      'Config.blur_kernel_probs = (1.0, 0.0)',
    ),
  )
  assert f'initialised parameters from {straight} (step 20)' in proc.stderr
  step, warm = load_params(str(tmp_path / 'warm'))
  _, source = load_params(straight)
  assert step == 1
  # One Adam step (lr 5e-3) from the source, not a random initialisation.
  for a, b in zip(
    jax.tree.leaves(warm['params']),
    jax.tree.leaves(source['params']),
    strict=True,
  ):
    np.testing.assert_allclose(a, b, atol=2e-2)


def test_nonfinite_steps_stop_training(tiny_scene, tmp_path):
  """A divergent run (lr 1e30) stops after N bad steps, naming the step."""
  proc = run_tool(
    'train.py',
    *common(
      tiny_scene,
      str(tmp_path / 'nan'),
      'Config.lr_init = 1e30',
      'Config.lr_final = 1e30',
      'Config.max_nonfinite_steps = 3',
    ),
    check=False,
  )
  assert proc.returncode != 0
  last = proc.stderr.strip().splitlines()[-1]
  assert '3 consecutive non-finite steps, the last at step' in last


def test_cpu_host_is_split_into_devices(tiny_scene, tmp_path):
  env = dict(os.environ, JAX_PLATFORMS='cpu')
  env.pop('XLA_FLAGS', None)
  expected = {'0': 2 if (os.cpu_count() or 1) >= 2 else 1}
  for count, devices in expected.items():
    proc = subprocess.run(
      [sys.executable, os.path.join(REPO, 'train.py')]
      + common(
        tiny_scene,
        str(tmp_path / count),
        'Config.max_steps = 2',
        'Config.batch_size = 96',
        f'Config.cpu_devices = {count}',
      ),
      capture_output=True,
      text=True,
      env=env,
      timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert f'of 96 rays on {devices} device(s)' in proc.stderr
