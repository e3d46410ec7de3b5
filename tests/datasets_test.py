"""Tests for datasets: tiny synthetic scenes in both layouts."""

import json
import os

import imageio.v3 as iio
import numpy as np
import pytest

from nerfocus_jax import camera_utils
from nerfocus_jax import configs
from nerfocus_jax import datasets

H, W = 8, 8
N_LLFF = 5
CAMERA_ANGLE_X = 0.8


def _config(data_dir, **kwargs):
  kwargs.setdefault('blur_kernel_sizes', (1, 3))
  kwargs.setdefault('blur_kernel_probs', (0.5, 0.5))
  return configs.Config(data_dir=str(data_dir), **kwargs)


def _write_png(path, img):
  os.makedirs(os.path.dirname(path), exist_ok=True)
  iio.imwrite(path, np.round(np.clip(img, 0, 1) * 255).astype(np.uint8))


def _rgba(rng):
  img = rng.random((H, W, 4))
  img[0, 0] = [1.0, 0.0, 0.0, 0.0]  # Fully transparent red.
  img[0, 1] = [1.0, 0.0, 0.0, 1.0]  # Opaque red.
  img[0, 2, 3] = 128 / 255
  return img


def _write_blender(root, n=(3, 2, 2), defocus=True, depth=True):
  rng = np.random.default_rng(0)
  poses = camera_utils.generate_circle_poses(sum(n), radius=4.0)
  i = 0
  for split, count in zip(('train', 'val', 'test'), n, strict=True):
    frames = []
    for j in range(count):
      _write_png(os.path.join(root, split, f'r_{j}.png'), _rgba(rng))
      mat = np.concatenate([poses[i], [[0, 0, 0, 1]]], 0).tolist()
      frame = {'file_path': f'./{split}/r_{j}', 'transform_matrix': mat}
      if split == 'test' and depth:
        np.save(
          os.path.join(root, split, f'r_{j}_depth.npy'),
          np.full((H, W), 3.0 + j, np.float32),
        )
        frame['depth_path'] = f'./{split}/r_{j}_depth'
      frames.append(frame)
      i += 1
    meta = {'camera_angle_x': CAMERA_ANGLE_X, 'frames': frames}
    with open(os.path.join(root, f'transforms_{split}.json'), 'w') as f:
      json.dump(meta, f)
  if defocus:
    test = json.load(open(os.path.join(root, 'transforms_test.json')))
    frames = []
    for j, (aperture, focus) in enumerate([(0.1, 3.5), (0.2, 4.5)]):
      _write_png(os.path.join(root, 'test_defocus', f'd_{j}.png'), _rgba(rng))
      frames.append(
        {
          'file_path': f'./test_defocus/d_{j}',
          'transform_matrix': test['frames'][j]['transform_matrix'],
          'lens': {'aperture': aperture, 'focus_distance': focus},
        }
      )
    meta = {'camera_angle_x': CAMERA_ANGLE_X, 'frames': frames}
    with open(os.path.join(root, 'transforms_test_defocus.json'), 'w') as f:
      json.dump(meta, f)
  return poses


def _llff_c2ws():
  """Forward-facing NeRF-convention cameras, jittered around z = 0."""
  rng = np.random.default_rng(1)
  c2ws = []
  for _ in range(N_LLFF):
    target = np.array([0.0, 0.0, -5.0]) + rng.normal(scale=0.1, size=3)
    c2ws.append(
      camera_utils.look_at(rng.normal(scale=0.2, size=3), target, [0, 1, 0])
    )
  return np.stack(c2ws)


def _write_llff(root, full_hw=(16, 16), focal=12.0, defocus=True):
  c2ws = _llff_c2ws()
  bounds = np.stack([np.linspace(2.0, 2.4, N_LLFF), np.full(N_LLFF, 9.0)], 1)
  # NeRF [right, up, back] -> LLFF [down, right, back].
  llff = np.concatenate(
    [-c2ws[:, :, 1:2], c2ws[:, :, 0:1], c2ws[:, :, 2:4]], axis=2
  )
  hwf = np.broadcast_to(
    np.array([full_hw[0], full_hw[1], focal])[None, :, None], (N_LLFF, 3, 1)
  )
  rows = np.concatenate(
    [np.concatenate([llff, hwf], 2).reshape(-1, 15), bounds], 1
  )
  np.save(os.path.join(root, 'poses_bounds.npy'), rows)
  rng = np.random.default_rng(2)
  for i in range(N_LLFF):
    _write_png(
      os.path.join(root, 'images', f'img_{i:03d}.png'),
      rng.random(full_hw + (3,)),
    )
  if defocus:
    entries = []
    for j, index in enumerate((0, 3)):
      name = f'def_{j}.png'
      _write_png(
        os.path.join(root, 'images_defocus', name), rng.random(full_hw + (3,))
      )
      entries.append(
        {
          'image': name,
          'pose_index': index,
          'aperture': 0.05 * (j + 1),
          'focus_distance': 3.0 + j,
        }
      )
    with open(os.path.join(root, 'defocus.json'), 'w') as f:
      json.dump(entries, f)
  return c2ws, bounds


# ----------------------------------------------------------------------------
# Blender.


def test_blender_shapes_and_rays(tmp_path):
  poses = _write_blender(tmp_path)
  ds = datasets.load_dataset('train', _config(tmp_path))
  assert isinstance(ds, datasets.Blender)
  assert ds.names == ['r_0.png', 'r_1.png', 'r_2.png']
  assert ds.images.shape == (3, H, W, 3) and ds.images.dtype == np.float32
  assert (ds.height, ds.width) == (H, W)
  np.testing.assert_allclose(ds.focal, 0.5 * W / np.tan(0.5 * CAMERA_ANGLE_X))
  np.testing.assert_allclose(ds.camtoworlds, poses[:3], atol=1e-6)
  assert (ds.near, ds.far, ds.scene_scale) == (2.0, 6.0, 1.0)
  assert ds.depths is None
  np.testing.assert_allclose(
    ds.pixtocams, camera_utils.get_pixtocam(ds.focal, W, H), rtol=1e-6
  )
  rays = ds.rays
  for name in ('origins', 'directions', 'viewdirs'):
    assert getattr(rays, name).shape == (3, H, W, 3)
  for name in ('radii', 'near', 'far', 'aperture', 'focus_dist', 'ndc_near'):
    assert getattr(rays, name).shape == (3, H, W, 1)
  np.testing.assert_allclose(rays.radii, 2 / np.sqrt(12) / ds.focal, rtol=1e-5)
  assert np.all(rays.aperture == 0) and np.all(rays.focus_dist == 6.0)
  assert np.all(rays.ndc_near == 0) and np.all(rays.ndc_focal == 0)
  # t is depth: the camera-space z of origin + t * direction is -t.
  c2w = ds.camtoworlds[1]
  point = rays.origins[1, 3, 5] + 2.5 * rays.directions[1, 3, 5]
  np.testing.assert_allclose(
    ((point - c2w[:, 3]) @ c2w[:, :3])[2], -2.5, rtol=1e-5
  )
  # The train split carries the kernel bank.
  assert ds.blurred_images.shape == (2, 3, H, W, 3)
  np.testing.assert_array_equal(ds.blurred_images[0], ds.images)
  np.testing.assert_allclose(ds.kernel_variances, [0.0, 0.5])
  one = ds.pose_rays(ds.camtoworlds[1])
  assert one.origins.shape == (H, W, 3)
  np.testing.assert_allclose(one.directions, rays.directions[1], atol=1e-6)


def test_blender_compositing(tmp_path):
  _write_blender(tmp_path, defocus=False)
  white = datasets.load_dataset('test', _config(tmp_path, white_bkgd=True))
  black = datasets.load_dataset('test', _config(tmp_path, white_bkgd=False))
  np.testing.assert_allclose(white.images[0, 0, 0], [1, 1, 1])
  np.testing.assert_allclose(black.images[0, 0, 0], [0, 0, 0])
  np.testing.assert_allclose(white.images[0, 0, 1], [1, 0, 0])
  np.testing.assert_allclose(black.images[0, 0, 1], [1, 0, 0])
  np.testing.assert_allclose(
    white.images[0, 0, 2] - black.images[0, 0, 2], 1 - 128 / 255, atol=1e-6
  )
  assert white.blurred_images is None
  assert white.depths.shape == (2, H, W)
  np.testing.assert_allclose(white.depths[1], 4.0)


def test_blender_val_falls_back_to_test(tmp_path):
  _write_blender(tmp_path, defocus=False)
  os.remove(tmp_path / 'transforms_val.json')
  ds = datasets.load_dataset('val', _config(tmp_path))
  assert len(ds.names) == 2


def test_blender_defocus(tmp_path):
  _write_blender(tmp_path)
  config = _config(tmp_path)
  dset = datasets.load_defocus(config)
  assert dset.images.shape == (2, H, W, 3)
  np.testing.assert_allclose(dset.apertures, [0.1, 0.2], rtol=1e-6)
  np.testing.assert_allclose(dset.focus_dists, [3.5, 4.5], rtol=1e-6)
  np.testing.assert_array_equal(dset.pose_indices, [0, 1])
  np.testing.assert_allclose(dset.rays.aperture[1], 0.2, rtol=1e-6)
  np.testing.assert_allclose(dset.rays.focus_dist[0], 3.5, rtol=1e-6)
  test = datasets.load_dataset('test', config)
  np.testing.assert_allclose(dset.rays.origins, test.rays.origins, atol=1e-6)


def test_no_defocus_file_gives_none(tmp_path):
  _write_blender(tmp_path, defocus=False)
  assert datasets.load_defocus(_config(tmp_path)) is None
  os.makedirs(tmp_path / 'llff')
  _write_llff(tmp_path / 'llff', defocus=False)
  assert (
    datasets.load_defocus(_config(tmp_path / 'llff', dataset_loader='llff'))
    is None
  )


def _edit_json(path, fn):
  with open(path) as f:
    meta = json.load(f)
  fn(meta)
  with open(path, 'w') as f:
    json.dump(meta, f)


def _set_frame(key, value, index=0):
  def fn(meta):
    meta['frames'][index][key] = value

  return fn


def _del_frame(key):
  def fn(meta):
    del meta['frames'][0][key]

  return fn


def _del(key):
  return lambda meta: meta.pop(key)


BLENDER_JSON_ERRORS = [
  (_del('camera_angle_x'), 'missing "camera_angle_x"'),
  (_del('frames'), 'missing "frames"'),
  (_del_frame('file_path'), 'frame 0 is missing "file_path"'),
  (_del_frame('transform_matrix'), 'frame 0 is missing "transform_matrix"'),
  (_set_frame('transform_matrix', [[1, 0, 0], [0, 1, 0]]), 'must be 4x4'),
  (_set_frame('transform_matrix', np.zeros((4, 4)).tolist()), 'singular'),
  (
    _set_frame('transform_matrix', [[float('nan')] * 4] * 4),
    'non-finite pose',
  ),
  (_set_frame('file_path', './train/nope'), 'image file not found'),
]


@pytest.mark.parametrize('edit,message', BLENDER_JSON_ERRORS)
def test_blender_json_errors(tmp_path, edit, message):
  _write_blender(tmp_path, defocus=False)
  path = tmp_path / 'transforms_train.json'
  _edit_json(path, edit)
  with pytest.raises(datasets.DataError, match=message) as err:
    datasets.load_dataset('train', _config(tmp_path))
  assert '\n' not in str(err.value)
  assert 'transforms_train.json' in str(err.value) or 'nope.png' in str(
    err.value
  )


def test_blender_file_errors(tmp_path):
  with pytest.raises(datasets.DataError, match='scene folder not found'):
    datasets.load_dataset('train', _config(tmp_path / 'missing'))
  _write_blender(tmp_path, defocus=False)
  os.remove(tmp_path / 'transforms_train.json')
  with pytest.raises(
    datasets.DataError, match='transforms_train.json: file not found'
  ):
    datasets.load_dataset('train', _config(tmp_path))
  with open(tmp_path / 'transforms_train.json', 'w') as f:
    f.write('{"camera_angle_x": 0.5, "frames": [')
  with pytest.raises(datasets.DataError, match='malformed JSON') as err:
    datasets.load_dataset('train', _config(tmp_path))
  assert 'transforms_train.json' in str(err.value)
  # Mismatched image sizes.
  _write_blender(tmp_path, defocus=False)
  _write_png(str(tmp_path / 'train' / 'r_1.png'), np.ones((H, W + 2, 4)))
  with pytest.raises(datasets.DataError, match='differs from') as err:
    datasets.load_dataset('train', _config(tmp_path))
  assert 'r_1.png' in str(err.value)


@pytest.mark.parametrize(
  'lens,message',
  [
    ({'aperture': -0.1, 'focus_distance': 3.0}, 'aperture must be finite'),
    ({'aperture': 0.1, 'focus_distance': 0.0}, 'focus_distance must be'),
    ({'aperture': 0.1}, 'missing "focus_distance"'),
    (None, 'missing "lens"'),
  ],
)
def test_blender_defocus_errors(tmp_path, lens, message):
  _write_blender(tmp_path)
  path = tmp_path / 'transforms_test_defocus.json'
  _edit_json(path, _set_frame('lens', lens, index=1))
  with pytest.raises(datasets.DataError, match=message) as err:
    datasets.load_defocus(_config(tmp_path))
  assert 'transforms_test_defocus.json' in str(err.value)


# ----------------------------------------------------------------------------
# LLFF.


def test_llff_split_and_poses(tmp_path):
  c2ws, bounds = _write_llff(tmp_path, full_hw=(H, W))
  config = _config(tmp_path, dataset_loader='llff', llffhold=2)
  train = datasets.load_dataset('train', config)
  test = datasets.load_dataset('test', config)
  val = datasets.load_dataset('val', config)
  assert isinstance(train, datasets.LLFF)
  np.testing.assert_array_equal(test.poses_bounds_indices, [0, 2, 4])
  np.testing.assert_array_equal(train.poses_bounds_indices, [1, 3])
  assert train.names == ['img_001.png', 'img_003.png']
  assert val.names == test.names
  assert train.images.shape == (2, H, W, 3)
  assert train.blurred_images.shape == (2, 2, H, W, 3)
  assert test.blurred_images is None
  scale = 1 / (bounds.min() * 0.75)
  assert train.scene_scale == pytest.approx(scale)
  np.testing.assert_allclose(train.bounds, bounds[[1, 3]] * scale, rtol=1e-6)
  assert train.near == pytest.approx(bounds.min() * scale)
  assert train.far == pytest.approx(bounds.max() * scale)
  assert train.focal == pytest.approx(12.0)
  # Pose round trip: the loader applies one similarity (recentre + scale),
  # so relative poses are the originals with translations scaled.
  ours = np.concatenate(
    [train.all_camtoworlds, np.tile([[[0, 0, 0, 1]]], (N_LLFF, 1, 1))], 1
  )
  orig = np.concatenate([c2ws, np.tile([[[0, 0, 0, 1]]], (N_LLFF, 1, 1))], 1)
  for i in range(1, N_LLFF):
    rel_ours = np.linalg.inv(ours[0]) @ ours[i]
    rel_orig = np.linalg.inv(orig[0]) @ orig[i]
    np.testing.assert_allclose(rel_ours[:3, :3], rel_orig[:3, :3], atol=1e-5)
    np.testing.assert_allclose(
      rel_ours[:3, 3], scale * rel_orig[:3, 3], atol=1e-5
    )
  np.testing.assert_allclose(
    camera_utils.poses_avg(train.all_camtoworlds), np.eye(4)[:3], atol=1e-5
  )
  path = train.spiral_path(6)
  assert path.shape == (6, 3, 4)
  rays = train.make_rays(path)
  assert rays.origins.shape == (6, H, W, 3)


def test_llff_no_hardcoded_test_indices(tmp_path):
  _write_llff(tmp_path, full_hw=(H, W), defocus=False)
  test = datasets.load_dataset(
    'test', _config(tmp_path, dataset_loader='llff', llffhold=8)
  )
  np.testing.assert_array_equal(test.poses_bounds_indices, [0])


def test_holdout_indices_every_llffhold_th_image_is_test():
  np.testing.assert_array_equal(
    datasets.base.holdout_indices(10, 4, 'test', 'x'), [0, 4, 8]
  )
  np.testing.assert_array_equal(
    datasets.base.holdout_indices(10, 4, 'val', 'x'), [0, 4, 8]
  )
  np.testing.assert_array_equal(
    datasets.base.holdout_indices(10, 4, 'train', 'x'), [1, 2, 3, 5, 6, 7, 9]
  )
  with pytest.raises(datasets.DataError, match='x: the train split is empty'):
    datasets.base.holdout_indices(1, 8, 'train', 'x')


def test_llff_factor_downsamples(tmp_path):
  _write_llff(tmp_path, full_hw=(16, 16), defocus=False)
  config = _config(tmp_path, dataset_loader='llff', factor=2, llffhold=2)
  ds = datasets.load_dataset('test', config)
  assert ds.images.shape == (3, 8, 8, 3)
  assert ds.focal == pytest.approx(6.0)
  full = iio.imread(tmp_path / 'images' / 'img_000.png') / 255.0
  np.testing.assert_allclose(
    ds.images[0], full.reshape(8, 2, 8, 2, 3).mean((1, 3)), atol=1e-6
  )
  # images_2/ takes precedence when present.
  for name in os.listdir(tmp_path / 'images'):
    _write_png(str(tmp_path / 'images_2' / name), np.zeros((8, 8, 3)))
  ds = datasets.load_dataset('test', config)
  assert np.all(ds.images == 0)


def test_llff_ndc(tmp_path):
  _write_llff(tmp_path, full_hw=(H, W), defocus=False)
  config = _config(tmp_path, dataset_loader='llff', use_ndc=True, llffhold=2)
  ds = datasets.load_dataset('test', config)
  assert (ds.near, ds.far) == (0.0, 1.0)
  np.testing.assert_allclose(ds.rays.ndc_near, 1.0)
  np.testing.assert_allclose(ds.rays.ndc_focal, 2 * ds.focal / W, rtol=1e-6)
  np.testing.assert_allclose(ds.rays.origins[..., 2], -1.0, atol=1e-5)
  assert np.all(ds.rays.radii > 0)
  np.testing.assert_allclose(
    np.linalg.norm(ds.rays.viewdirs, axis=-1), 1.0, atol=1e-5
  )


def test_llff_defocus_scaled(tmp_path):
  c2ws, bounds = _write_llff(tmp_path, full_hw=(H, W))
  config = _config(tmp_path, dataset_loader='llff')
  dset = datasets.load_defocus(config)
  scale = 1 / (bounds.min() * 0.75)
  np.testing.assert_allclose(dset.apertures_file, [0.05, 0.1], rtol=1e-6)
  np.testing.assert_allclose(dset.focus_dists_file, [3.0, 4.0], rtol=1e-6)
  np.testing.assert_allclose(
    dset.apertures, [0.05 * scale, 0.1 * scale], rtol=1e-6
  )
  np.testing.assert_allclose(
    dset.focus_dists, [3 * scale, 4 * scale], rtol=1e-6
  )
  np.testing.assert_allclose(dset.rays.focus_dist[1], 4 * scale, rtol=1e-6)
  np.testing.assert_array_equal(dset.pose_indices, [0, 3])
  assert dset.names == ['def_0.png', 'def_1.png']
  train = datasets.load_dataset('train', config)
  np.testing.assert_allclose(
    dset.camtoworlds, train.all_camtoworlds[[0, 3]], atol=1e-6
  )
  # In NDC the lens values stay metric (scaled); the rays carry the warp.
  ndc = datasets.load_defocus(
    _config(tmp_path, dataset_loader='llff', use_ndc=True)
  )
  np.testing.assert_allclose(ndc.focus_dists, dset.focus_dists)
  np.testing.assert_allclose(ndc.rays.ndc_near, 1.0)
  np.testing.assert_allclose(ndc.rays.far, 1.0)
  np.testing.assert_allclose(ndc.rays.ndc_focal, 2 * ndc.focal / W, rtol=1e-6)


@pytest.mark.parametrize(
  'mutate,message',
  [
    (lambda rows: rows[:, :16], 'expected shape \\[N, 17\\]'),
    (lambda rows: rows.reshape(-1), 'expected shape \\[N, 17\\]'),
    (lambda rows: np.where(np.arange(17) == 3, np.nan, rows), 'non-finite'),
    (
      lambda rows: np.concatenate(
        [np.zeros_like(rows[:, :15]), rows[:, 15:]], 1
      ),
      'singular',
    ),
    (lambda rows: rows[:4], '4 poses but 5 images'),
  ],
)
def test_llff_pose_errors(tmp_path, mutate, message):
  _write_llff(tmp_path, full_hw=(H, W), defocus=False)
  path = tmp_path / 'poses_bounds.npy'
  np.save(path, mutate(np.load(path)))
  with pytest.raises(datasets.DataError, match=message) as err:
    datasets.load_dataset('train', _config(tmp_path, dataset_loader='llff'))
  assert 'poses_bounds.npy' in str(err.value)
  assert '\n' not in str(err.value)


def test_llff_file_errors(tmp_path):
  config = _config(tmp_path, dataset_loader='llff')
  with pytest.raises(datasets.DataError, match='poses_bounds.npy: file not'):
    datasets.load_dataset('train', config)
  _write_llff(tmp_path, full_hw=(H, W), defocus=False)
  _write_png(str(tmp_path / 'images' / 'img_002.png'), np.ones((H + 1, W, 3)))
  with pytest.raises(datasets.DataError, match='img_002.png: image size'):
    datasets.load_dataset('train', config)
  for name in os.listdir(tmp_path / 'images'):
    os.remove(tmp_path / 'images' / name)
  os.rmdir(tmp_path / 'images')
  with pytest.raises(datasets.DataError, match='images: image folder not'):
    datasets.load_dataset('train', config)


@pytest.mark.parametrize(
  'key,value,message',
  [
    ('aperture', -1.0, 'entry 1 aperture must be finite and >= 0'),
    ('focus_distance', -2.0, 'entry 1 focus_distance must be finite and > 0'),
    ('pose_index', 7, 'out of range'),
    ('image', 'missing.png', 'missing.png: image file not found'),
  ],
)
def test_llff_defocus_errors(tmp_path, key, value, message):
  _write_llff(tmp_path, full_hw=(H, W))
  path = tmp_path / 'defocus.json'
  entries = json.load(open(path))
  entries[1][key] = value
  json.dump(entries, open(path, 'w'))
  with pytest.raises(datasets.DataError, match=message):
    datasets.load_defocus(_config(tmp_path, dataset_loader='llff'))


def test_make_rays_matches_dataset(tmp_path):
  _write_blender(tmp_path, defocus=False)
  ds = datasets.load_dataset('test', _config(tmp_path))
  poses = camera_utils.generate_circle_poses(3, radius=4.0)
  rays = datasets.make_rays(poses, H, W, ds.focal, ds.near, ds.far)
  again = ds.pose_rays(poses, aperture=0.1, focus_dist=np.array([3, 4, 5.0]))
  np.testing.assert_allclose(rays.directions, again.directions)
  np.testing.assert_allclose(again.focus_dist[2], 5.0)
  np.testing.assert_allclose(again.aperture, 0.1, rtol=1e-6)


def test_llff_lens_json_scaled_per_image(tmp_path):
  _, bounds = _write_llff(tmp_path, full_hw=(H, W), defocus=False)
  with open(os.path.join(tmp_path, 'lens.json'), 'w') as f:
    json.dump({'img_001.png': {'aperture': 0.1, 'focus_distance': 4.0}}, f)
  train = datasets.load_dataset(
    'train', _config(tmp_path, dataset_loader='llff')
  )
  scale = 1 / (bounds.min() * 0.75)
  row = train.names.index('img_001.png')
  np.testing.assert_allclose(train.rays.aperture[row], 0.1 * scale, rtol=1e-6)
  np.testing.assert_allclose(train.rays.focus_dist[row], 4 * scale, rtol=1e-6)
  other = train.names.index('img_002.png')
  np.testing.assert_allclose(train.rays.aperture[other], 0.0)


def test_llff_lens_json_unknown_focus(tmp_path):
  """A lens without focus_distance: an error, unless it is to be learned."""
  _write_llff(tmp_path, full_hw=(H, W), defocus=False)
  with open(os.path.join(tmp_path, 'lens.json'), 'w') as f:
    json.dump({'img_001.png': {'aperture': 0.1, 'focus_distance': None}}, f)
  with pytest.raises(datasets.DataError, match='img_001.png') as err:
    datasets.load_dataset('train', _config(tmp_path, dataset_loader='llff'))
  assert 'Config.learn_focus' in str(err.value)
  train = datasets.load_dataset(
    'train', _config(tmp_path, dataset_loader='llff', learn_focus=True)
  )
  row = train.names.index('img_001.png')
  assert np.isnan(train.lens_focus_dists[row])
  assert train.rays.aperture[row].max() > 0
  # The placeholder focus the train step replaces is finite (the far bound).
  np.testing.assert_allclose(train.rays.focus_dist[row], train.far)


def test_llff_lens_json_unknown_image(tmp_path):
  _write_llff(tmp_path, full_hw=(H, W), defocus=False)
  with open(os.path.join(tmp_path, 'lens.json'), 'w') as f:
    json.dump({'nope.png': {'aperture': 0.1, 'focus_distance': 4.0}}, f)
  with pytest.raises(datasets.DataError, match='lens.json: no image named'):
    datasets.load_dataset('train', _config(tmp_path, dataset_loader='llff'))


def test_image_shard_reads_only_its_images(debug_config):
  config = debug_config()
  full = datasets.load_dataset('train', config)
  part = datasets.load_dataset('train', config, ([1, 3], 5))
  assert part.num_split_images == full.size == 12
  np.testing.assert_array_equal(part.image_indices, [1, 3, 6, 8, 11])
  np.testing.assert_array_equal(part.images, full.images[[1, 3, 6, 8, 11]])
  assert part.names == [full.names[i] for i in [1, 3, 6, 8, 11]]
  with pytest.raises(datasets.DataError, match='too few to give one'):
    datasets.load_dataset('train', config, ([12], 13))
