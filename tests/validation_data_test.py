"""Checks the shipped validation set of unseen scenes (data/validation/).

The scenes come from tools/make_validation_set.py; these checks need no
Blender: the recorded content must be what the content seed (and the spec
options of the scene's flags) draws today, the loaders must read every
scene with its defocus ground truth, and the ground truth must have the
circles of confusion and the path-tracing agreement the validation set
promises. splits.json must put every scene in one split, with the kinds
the images show, and each split must cover the kinds users' scenes have.
"""

import argparse
import json
import os
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from nerfocus_jax import configs
from nerfocus_jax import datasets

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VALIDATION_DIR = os.path.join(REPO, 'data', 'validation')
sys.path.insert(0, os.path.join(REPO, 'tools'))

import make_validation_set  # noqa: E402
import scene_spec  # noqa: E402

SCENES = sorted(make_validation_set.SCENES)
FIRST_FOUR = ('object_1', 'object_2', 'forward_3', 'forward_4')
NEW = [n for n in SCENES if n not in FIRST_FOUR]
MAX_VALIDATION_BYTES = 30 * 2**20


def _info(name):
  with open(os.path.join(VALIDATION_DIR, name, 'scene_info.json')) as f:
    return json.load(f)


def _config(name):
  layout = make_validation_set.SCENES[name][0]
  data_dir = os.path.join(VALIDATION_DIR, name)
  if layout == 'blender':
    info = _info(name)
    if info.get('bounded', True):
      return configs.Config(dataset_loader='blender', data_dir=data_dir)
    # Unbounded (walk-around): the bounds its scene_info.json recommends.
    return configs.Config(
      dataset_loader='blender',
      data_dir=data_dir,
      near=info['near'],
      far=info['far'],
    )
  return configs.Config(
    dataset_loader='llff', data_dir=data_dir, white_bkgd=False, use_ndc=True
  )


def _parse_flags(name):
  layout, _, extra = make_validation_set.SCENES[name]
  parser = argparse.ArgumentParser()
  parser.add_argument('--width', type=int, default=None)
  parser.add_argument('--height', type=int, default=None)
  parser.add_argument(
    '--defocus_samples', type=int, default=make_validation_set.DEFOCUS_SAMPLES
  )
  scene_spec.add_option_flags(parser)
  args, _ = parser.parse_known_args(extra)
  return layout, args


def _flags(name):
  """Width, height and spec options of a scene's make_scene.py flags."""
  layout, args = _parse_flags(name)
  width = args.width or (128 if layout == 'blender' else 160)
  height = args.height or (width if layout == 'blender' else width * 3 // 4)
  return width, height, scene_spec.options_from_args(args)


WALKAROUND = [n for n in SCENES if _flags(n)[2].get('walkaround')]


def _composited(path, white=True):
  image = iio.imread(path).astype(np.float64) / 255.0
  if image.shape[-1] == 3:
    return image, np.ones(image.shape[:2], bool)
  alpha = image[..., 3:]
  rgb = image[..., :3] * alpha + (1.0 - alpha) * float(white)
  return rgb, alpha[..., 0] > 0


def _test_images(name):
  data_dir = os.path.join(VALIDATION_DIR, name)
  if make_validation_set.SCENES[name][0] == 'blender':
    folder = os.path.join(data_dir, 'test')
  else:
    with open(os.path.join(data_dir, 'defocus.json')) as f:
      poses = sorted({e['pose_index'] for e in json.load(f)})
    folder = os.path.join(data_dir, 'images')
    return [os.path.join(folder, f'image{i:03d}.png') for i in poses]
  return [os.path.join(folder, f) for f in sorted(os.listdir(folder))]


def test_the_first_four_scenes_are_kept_as_they_were():
  scenes = make_validation_set.SCENES
  splits = ['--num_train=60', '--num_val=2', '--num_test=6']
  assert scenes['object_1'] == ('blender', 1, splits)
  assert scenes['object_2'] == ('blender', 2, splits)
  assert scenes['forward_3'] == ('llff', 3, ['--width=128'])
  assert scenes['forward_4'] == ('llff', 4, ['--width=128'])
  for name in FIRST_FOUR:
    info = _info(name)
    assert info['width'] == 128 and 'options' not in info['content']
    assert 'height' not in info or info['height'] == 96


def test_the_set_has_object_and_forward_scenes_of_their_own_seeds():
  assert len(SCENES) >= 10 and len(NEW) >= 6
  layouts = [make_validation_set.SCENES[n][0] for n in SCENES]
  assert layouts.count('blender') >= 4 and layouts.count('llff') >= 4
  seeds = [make_validation_set.SCENES[n][1] for n in SCENES]
  assert 0 not in seeds and len(set(seeds)) == len(seeds)
  for name in SCENES:
    prefix = (
      'object'
      if make_validation_set.SCENES[name][0] == 'blender'
      else 'forward'
    )
    if name in WALKAROUND:
      prefix = 'walkaround'
    assert name == f'{prefix}_{make_validation_set.SCENES[name][1]}'


@pytest.mark.parametrize('name', SCENES)
def test_recorded_content_is_what_the_seed_draws(name):
  info = _info(name)
  layout, seed, _ = make_validation_set.SCENES[name]
  assert info['layout'] == layout and info['scene_seed'] == seed
  assert info['samples'] == make_validation_set.SAMPLES
  # A scene may take fewer thin-lens samples (its flags say), never more.
  defocus_samples = _parse_flags(name)[1].defocus_samples
  assert info['defocus_samples'] == defocus_samples
  assert defocus_samples <= make_validation_set.DEFOCUS_SAMPLES
  width, height, options = _flags(name)
  assert info['width'] == width
  assert info.get('height', width) == height
  drawn = scene_spec.draw_scene(layout, seed, width, options)
  assert json.loads(json.dumps(drawn)) == info['content']
  assert info['content'].get('options', {}) == options


@pytest.mark.parametrize('name', SCENES)
def test_images_have_the_recorded_size(name):
  info = _info(name)
  width, height = info['width'], info.get('height', info['width'])
  data_dir = os.path.join(VALIDATION_DIR, name)
  folders = ['train', 'val', 'test', 'test_defocus']
  if info['layout'] == 'llff':
    folders = ['images', 'images_defocus']
  for folder in folders:
    for file in os.listdir(os.path.join(data_dir, folder)):
      image = iio.imread(os.path.join(data_dir, folder, file))
      assert image.shape[:2] == (height, width), (folder, file)
      assert image.dtype == np.uint8


@pytest.mark.parametrize('name', SCENES)
def test_scene_loads_with_defocus_truth_and_depth(name):
  config = _config(name)
  test = datasets.load_dataset('test', config)
  defocus = datasets.load_defocus(config)
  assert defocus is not None
  poses = np.unique(defocus.pose_indices)
  assert len(poses) >= 3
  assert len(defocus.names) == 3 * len(poses)
  assert np.all(np.isfinite(test.images)) and test.images.shape[0] >= 3
  data_dir = config.data_dir
  max_coc = []
  for m in range(len(defocus.names)):
    if make_validation_set.SCENES[name][0] == 'blender':
      depth = test.depths[defocus.pose_indices[m]]
    else:
      path = os.path.join(
        data_dir, 'depth', f'image{defocus.pose_indices[m]:03d}.npy'
      )
      depth = np.load(path)
    z = depth[np.isfinite(depth) & (depth > 0)]
    assert z.size > 0.1 * depth.size
    aperture = defocus.apertures_file[m]
    focus = defocus.focus_dists_file[m]
    coc = aperture * np.abs(focus - z) / focus * defocus.focal / z
    max_coc.append(coc.max())
  # The large-aperture setting reaches 12 px; none goes far beyond.
  assert 11.0 <= max(max_coc) <= 12.5


def test_seed_agreement_of_every_scene_is_at_least_35_db():
  with open(os.path.join(VALIDATION_DIR, 'SCENE_CHECKS.json')) as f:
    checks = json.load(f)
  for name in SCENES:
    assert checks[name]['in_focus_min_psnr'] >= 35.0, name
    assert checks[name]['defocus_min_psnr'] >= 35.0, name


def _splits():
  with open(os.path.join(VALIDATION_DIR, 'splits.json')) as f:
    return json.load(f)


def test_splits_file_puts_every_scene_in_one_split():
  splits = _splits()
  tune, test = splits['tune'], splits['test']
  assert tune == make_validation_set.SPLITS['tune']
  assert test == make_validation_set.SPLITS['test']
  assert sorted(tune + test) == SCENES and not set(tune) & set(test)
  # The defaults were chosen on the first four: never test scenes.
  assert set(FIRST_FOUR) <= set(tune)
  assert len(test) >= 4 and set(test) <= set(NEW)
  assert sorted(splits['scenes']) == SCENES
  for name, entry in splits['scenes'].items():
    info = _info(name)
    assert entry['split'] == ('tune' if name in tune else 'test')
    assert entry['layout'] == info['layout']
    assert entry['size'] == [info['width'], info.get('height', info['width'])]
    assert entry['kinds'] == make_validation_set.scene_kinds(info)
    assert entry['differs'] == make_validation_set.NOTES[name]


def _split_kinds(split):
  scenes = _splits()['scenes']
  return {k for n in _splits()[split] for k in scenes[n]['kinds']}


@pytest.mark.parametrize('split', ['tune', 'test'])
def test_each_split_covers_the_kinds_of_users_scenes(split):
  kinds = _split_kinds(split)
  missing = set(make_validation_set.BOTH_SPLITS_KINDS) - kinds
  assert not missing, (split, missing)


def test_test_split_is_at_least_as_varied_as_tune():
  assert _split_kinds('tune') <= _split_kinds('test')
  sizes = {
    n: tuple(e['size'])
    for n, e in _splits()['scenes'].items()
    if e['split'] == 'test'
  }
  assert min(max(s) for s in sizes.values()) <= 100
  assert max(max(s) for s in sizes.values()) >= 256


@pytest.mark.parametrize('name', SCENES)
def test_kinds_show_in_the_images(name):
  kinds = make_validation_set.scene_kinds(_info(name))
  images = [_composited(p) for p in _test_images(name)]
  covered = np.mean([mask.mean() for _, mask in images])
  if 'walk_around' in kinds:
    # Opaque photos: every pixel sees a surface or the sky.
    assert covered == 1.0
  if 'object' in kinds:
    if 'backdrop' in kinds:
      # The cyclorama's cut leaves a gap above its rim in a few corners.
      assert covered > 0.98
    else:
      assert 0.05 < covered < 0.9
  # Mean brightness (sRGB) of what the scene shows, not of the white:
  # 0.17-0.22 dark, 0.40-0.60 drawn, 0.74-0.78 bright when shipped.
  brightness = np.mean([rgb[mask].mean() for rgb, mask in images])
  if 'dark_world' in kinds:
    assert brightness < 0.3, brightness
  elif 'bright_world' in kinds:
    assert brightness > 0.68, brightness
  else:
    assert 0.3 <= brightness <= 0.68, brightness


@pytest.mark.parametrize(
  'name', [n for n in NEW if _flags(n)[2].get('backdrop')]
)
def test_backdrop_scenes_are_nearly_opaque_and_inside_near_far(name):
  data_dir = os.path.join(VALIDATION_DIR, name)
  coverage = []
  for folder in ('train', 'val', 'test', 'test_defocus'):
    for file in os.listdir(os.path.join(data_dir, folder)):
      image = iio.imread(os.path.join(data_dir, folder, file))
      assert image.shape[-1] == 4, file
      coverage.append(np.mean(image[..., 3] == 255))
  # The backdrop fills the views but for the gap the cyclorama's cut
  # leaves above its rim (tests/scene_spec_test.py): ~0.6 % of the pixels.
  assert np.mean(coverage) > 0.985 and np.min(coverage) > 0.9, coverage
  # Every pixel that sees a surface sees it between the loader's near and
  # far; the others see the background the loader composites on.
  test = datasets.load_dataset('test', _config(name))
  depths = test.depths
  seen = np.isfinite(depths) & (depths > 0)
  assert seen.mean() > 0.985
  assert depths[seen].min() >= test.near and depths[seen].max() <= test.far


def _reprojection_agreement(test, i, j, fy_scale=1.0):
  """How well view j's depth map agrees with view i's surface points.

  View i's depth map through the loader's rays gives 3D points; they are
  projected into view j (focal fx, fy = fy_scale * fx, centred). Where j
  sees a surface nearer than a point, the point is hidden from j and
  tells nothing; of the others, the fraction where j's depth is the
  point's depth to 1 % is returned. Wrong intrinsics put points where j
  sees farther surfaces (free space), so the fraction drops.
  """
  rays = test.pose_rays(test.camtoworlds[i])
  depth = test.depths[i]
  ok = np.isfinite(depth) & (depth > 0)
  points = (rays.origins + rays.directions * depth[..., None])[ok]
  c2w = test.camtoworlds[j].astype(np.float64)
  cam = (points - c2w[:3, 3]) @ c2w[:3, :3]
  z = -cam[:, 2]
  fx = test.focal
  u = fx * cam[:, 0] / z + 0.5 * test.width
  v = -fy_scale * fx * cam[:, 1] / z + 0.5 * test.height
  inside = (u >= 0) & (u < test.width) & (v >= 0) & (v < test.height)
  z = z[inside]
  target = test.depths[j][v[inside].astype(int), u[inside].astype(int)]
  # No surface there (object scenes' background) is free space too.
  target = np.where(np.isfinite(target) & (target > 0), target, np.inf)
  visible = target > 0.99 * z
  agree = np.abs(target - z) < 0.01 * z
  return agree.sum() / max(visible.sum(), 1)


@pytest.mark.parametrize(
  'name',
  [n for n in SCENES if make_validation_set.SCENES[n][0] == 'blender'],
)
def test_object_frames_reproject_with_the_loaders_intrinsics(name):
  # camera_angle_x fixes fx; a non-square frame needs fy = fx (square
  # pixels, Blender's horizontal sensor fit), which is what the loader
  # uses. Depth maps of two test views then agree where both see a
  # surface, and a wrong fy (from the height) makes them disagree.
  test = datasets.load_dataset('test', _config(name))
  info = _info(name)
  assert test.images.shape[1:3] == (
    info.get('height', info['width']),
    info['width'],
  )
  pairs = [(0, 1), (1, 2), (2, 0)]
  if name in WALKAROUND:
    # Outward-looking views all round: pair each view with the one whose
    # optical axis is nearest (consecutive ones may share no surface).
    axes = -test.camtoworlds[:, :3, 2]
    cos = axes @ axes.T - 2.0 * np.eye(len(axes))
    pairs = [(i, int(np.argmax(cos[i]))) for i in range(len(axes))]
    pairs = [(i, j) for i, j in pairs if cos[i, j] > np.cos(np.radians(30))]
    assert len(pairs) >= 2, pairs
  right = np.mean([_reprojection_agreement(test, i, j) for i, j in pairs])
  assert right > 0.85, right
  if test.height != test.width:
    scale = test.height / test.width
    wrong = np.mean(
      [_reprojection_agreement(test, i, j, scale) for i, j in pairs]
    )
    assert wrong < 0.75 * right, (right, wrong)


def test_the_validation_set_fits_its_budget():
  total = 0
  for root, _, files in os.walk(VALIDATION_DIR):
    total += sum(os.path.getsize(os.path.join(root, f)) for f in files)
  assert total <= MAX_VALIDATION_BYTES, total


def test_contact_sheet_shows_the_new_scenes():
  path = os.path.join(REPO, 'docs', 'validation_set.png')
  sheet = iio.imread(path)
  # Two scenes a row, each a test view and a thin-lens frame of >= 192 px.
  rows = -(-len(NEW) // 2)
  assert sheet.shape[0] >= rows * 192 and sheet.shape[1] >= 4 * 192


def _frames(data_dir, split):
  with open(os.path.join(data_dir, f'transforms_{split}.json')) as f:
    return json.load(f)['frames']


@pytest.mark.parametrize('name', WALKAROUND)
def test_walkaround_photos_are_opaque_rgb_of_surfaces_and_sky(name):
  data_dir = os.path.join(VALIDATION_DIR, name)
  for folder in ('train', 'val', 'test', 'test_defocus'):
    for file in os.listdir(os.path.join(data_dir, folder)):
      image = iio.imread(os.path.join(data_dir, folder, file))
      # No alpha channel: RGB as a phone takes them.
      assert image.ndim == 3 and image.shape[-1] == 3, (folder, file)
  test = datasets.load_dataset('test', _config(name))
  sky_fraction = []
  for image, depth in zip(test.images, test.depths, strict=True):
    sky = depth == 0
    sky_fraction.append(sky.mean())
    assert np.all(np.isfinite(depth)) and np.all(depth >= 0)
    # The sky (depth 0) is blue, not the loader's white background.
    sky_rgb = image[sky]
    assert np.all(sky_rgb[:, 2] > sky_rgb[:, 0] + 0.05)
    assert np.all(sky_rgb.min(axis=-1) < 0.95)
  # Most test views see the sky above the skyline (a view pitched down at
  # a tall block may not), all of them surfaces below it.
  sky_fraction = np.array(sky_fraction)
  assert np.mean(sky_fraction > 0.005) >= 0.5, sky_fraction
  assert sky_fraction.max() < 0.7, sky_fraction


@pytest.mark.parametrize('name', WALKAROUND)
def test_walkaround_cameras_look_outward_all_round(name):
  data_dir = os.path.join(VALIDATION_DIR, name)
  headings = []
  for split in ('train', 'val', 'test'):
    for frame in _frames(data_dir, split):
      c2w = np.array(frame['transform_matrix'])
      eye, forward = c2w[:3, 3], -c2w[:3, 2]
      # Away from the scene's central axis, never towards the origin.
      assert forward[:2] @ eye[:2] > 0.4 * np.linalg.norm(eye[:2]), frame
      headings.append(np.degrees(np.arctan2(forward[1], forward[0])))
  degrees = np.sort(np.array(headings) % 360)
  assert np.diff(np.append(degrees, degrees[0] + 360)).max() < 45


@pytest.mark.parametrize('name', WALKAROUND)
def test_walkaround_near_far_hold_every_test_depth(name):
  info = _info(name)
  assert info['bounded'] is False and info['sky_depth'] == 0.0
  near, far = info['near'], info['far']
  test = datasets.load_dataset('test', _config(name))
  assert (test.near, test.far) == (near, far)
  seen = test.depths[test.depths > 0]
  # (Recorded to 4 decimals.)
  assert info['nearest_depth'] <= seen.min() + 1e-4
  assert seen.max() <= info['farthest_depth'] + 1e-4
  # Near is 0.9 x the nearest depth of any rendered view (train ones too).
  assert near == pytest.approx(0.9 * info['nearest_depth'], abs=1e-3)
  assert near < seen.min()
  # Far is well beyond the farthest wall (1.5 x the farthest depth seen),
  # which is 10-40 units away: an unbounded scene, not near 2 .. far 6.
  assert 10.0 <= seen.max() <= 40.0
  assert far >= 1.4 * seen.max() and far == pytest.approx(
    1.5 * info['farthest_depth'], abs=0.06
  )


@pytest.mark.parametrize('name', WALKAROUND)
def test_walkaround_focal_planes_lie_at_each_views_finite_depths(name):
  config = _config(name)
  test = datasets.load_dataset('test', config)
  defocus = datasets.load_defocus(config)
  settings = {}
  frames = _frames(config.data_dir, 'test_defocus')
  for m, frame in enumerate(frames):
    depth = test.depths[defocus.pose_indices[m]]
    z = depth[depth > 0]
    focus = defocus.focus_dists_file[m]
    # The focal plane sits on a surface depth of the view: its 10th, 50th
    # or 90th percentile (never the sky's missing depth).
    percentile = {'focus_near': 10, 'focus_far': 90, 'large_aperture': 50}
    want = np.percentile(z, percentile[frame['setting']])
    assert focus == pytest.approx(want, abs=2e-3), frame['file_path']
    assert config.near < focus < config.far
    settings.setdefault(frame['test_index'], set()).add(frame['setting'])
    coc = defocus.apertures_file[m] * np.abs(focus - z) / focus
    coc *= defocus.focal / z
    assert 6.5 <= coc.max() <= 12.5
  assert len(settings) == len(test.images)
  assert all(len(s) == 3 for s in settings.values())
