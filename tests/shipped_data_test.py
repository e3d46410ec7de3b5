"""Checks the shipped demo scenes (data/) against their JSON and bounds.

Plain numpy/json/imageio: no bpy needed. The scenes come from
tools/make_scene.py; see tools/README_scenes.md.
"""

import json
import os

import imageio.v3 as iio
import numpy as np
import pytest

DATA_DIR = os.path.join(os.path.dirname(os.path.dirname(__file__)), 'data')
BLENDER_DIR = os.path.join(DATA_DIR, 'demo_blender')
LLFF_DIR = os.path.join(DATA_DIR, 'demo_llff')
SPLITS = ('train', 'val', 'test')
MAX_DATA_BYTES = 15 * 2**20


def _load_json(path):
  with open(path) as f:
    return json.load(f)


def _blender_meta(split):
  return _load_json(os.path.join(BLENDER_DIR, f'transforms_{split}.json'))


def _read_image(path):
  image = iio.imread(path)
  assert image.dtype == np.uint8, path
  return image


def _check_rotation(c2w):
  c2w = np.asarray(c2w, np.float64)
  assert np.all(np.isfinite(c2w))
  rotation = c2w[:3, :3]
  np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-5)
  np.testing.assert_allclose(np.linalg.det(rotation), 1.0, atol=1e-5)


def _coc_px(aperture, focus_dist, depth, focal):
  return aperture * np.abs(focus_dist - depth) / focus_dist * focal / depth


def test_data_size():
  """The demo scenes; the validation set has its own limit
  (validation_data_test)."""
  total = 0
  for root, dirs, files in os.walk(DATA_DIR):
    dirs[:] = [d for d in dirs if d != 'validation']
    total += sum(os.path.getsize(os.path.join(root, f)) for f in files)
  assert total <= MAX_DATA_BYTES


@pytest.mark.parametrize('split', SPLITS)
def test_blender_split(split):
  meta = _blender_meta(split)
  assert 0.1 < meta['camera_angle_x'] < np.pi
  frames = meta['frames']
  assert len(frames) >= {'train': 90, 'val': 10, 'test': 8}[split]
  shapes = set()
  for frame in frames:
    assert frame['file_path'].startswith(f'./{split}/')
    assert not frame['file_path'].endswith('.png')
    image = _read_image(os.path.join(BLENDER_DIR, frame['file_path'] + '.png'))
    shapes.add(image.shape)
    c2w = np.asarray(frame['transform_matrix'])
    assert c2w.shape == (4, 4)
    _check_rotation(c2w)
    np.testing.assert_allclose(c2w[3], [0, 0, 0, 1])
    # Cameras sit at radius 4 on the upper hemisphere, looking at the origin.
    position = c2w[:3, 3]
    np.testing.assert_allclose(np.linalg.norm(position), 4.0, rtol=1e-4)
    assert position[2] > 0
    forward = -c2w[:3, 2]
    miss = position - np.dot(position, forward) * forward
    assert np.linalg.norm(miss) < 1e-3
  assert len(shapes) == 1
  height, width, channels = shapes.pop()
  assert channels == 4
  assert (height, width) == (128, 128)


def test_blender_images_not_empty():
  frame = _blender_meta('train')['frames'][0]
  image = _read_image(os.path.join(BLENDER_DIR, frame['file_path'] + '.png'))
  coverage = np.mean(image[..., 3] > 0)
  assert 0.05 < coverage < 0.9
  assert image[..., :3][image[..., 3] == 255].std() > 10


def test_blender_depth():
  meta = _blender_meta('test')
  for frame in meta['frames']:
    assert frame['depth_path'].startswith('./depth_test/')
    depth = np.load(os.path.join(BLENDER_DIR, frame['depth_path'] + '.npy'))
    image = _read_image(os.path.join(BLENDER_DIR, frame['file_path'] + '.png'))
    assert depth.dtype == np.float32
    assert depth.shape == image.shape[:2]
    assert np.all(np.isfinite(depth))
    assert np.all(depth >= 0)
    surface = depth > 0
    # Inside the near=2 / far=6 bounds of the object scene.
    assert np.all((depth[surface] > 2.0) & (depth[surface] < 6.0))
    # Depth and alpha describe the same silhouette (up to edge pixels).
    opaque = image[..., 3] > 127
    assert np.mean(surface == opaque) > 0.97


def test_blender_defocus():
  meta = _load_json(os.path.join(BLENDER_DIR, 'transforms_test_defocus.json'))
  test_meta = _blender_meta('test')
  assert meta['camera_angle_x'] == test_meta['camera_angle_x']
  test_frames = test_meta['frames']
  width = _read_image(
    os.path.join(BLENDER_DIR, test_frames[0]['file_path'] + '.png')
  ).shape[1]
  focal = 0.5 * width / np.tan(0.5 * meta['camera_angle_x'])
  frames = meta['frames']
  assert len(frames) >= 2 * len(test_frames)
  seen = set()
  for frame in frames:
    lens = frame['lens']
    assert lens['aperture'] > 0
    assert lens['focus_distance'] > 0
    index = frame['test_index']
    seen.add(index)
    test_frame = test_frames[index]
    np.testing.assert_array_equal(
      frame['transform_matrix'], test_frame['transform_matrix']
    )
    image = _read_image(os.path.join(BLENDER_DIR, frame['file_path'] + '.png'))
    assert image.shape == (width, width, 4)
    depth = np.load(
      os.path.join(BLENDER_DIR, test_frame['depth_path'] + '.npy')
    )
    coc = _coc_px(
      lens['aperture'], lens['focus_distance'], depth[depth > 0], focal
    )
    assert 3.0 < coc.max() < 13.0
  assert seen == set(range(len(test_frames)))


def _llff_images():
  names = sorted(os.listdir(os.path.join(LLFF_DIR, 'images')))
  return [n for n in names if n.endswith('.png')]


def test_llff_poses_bounds():
  poses_bounds = np.load(os.path.join(LLFF_DIR, 'poses_bounds.npy'))
  names = _llff_images()
  assert poses_bounds.ndim == 2
  assert poses_bounds.shape == (len(names), 17)
  assert len(names) >= 16
  assert np.all(np.isfinite(poses_bounds))
  shapes = {
    _read_image(os.path.join(LLFF_DIR, 'images', n)).shape for n in names
  }
  assert len(shapes) == 1
  height, width, channels = shapes.pop()
  assert channels == 3
  poses = poses_bounds[:, :15].reshape(-1, 3, 5)
  hwf = poses[:, :, 4]
  np.testing.assert_array_equal(hwf[:, 0], height)
  np.testing.assert_array_equal(hwf[:, 1], width)
  assert np.all(hwf[:, 2] > 0.5 * width)
  bounds = poses_bounds[:, 15:]
  assert np.all(bounds[:, 0] > 0)
  assert np.all(bounds[:, 1] > bounds[:, 0])


def test_llff_pose_round_trip():
  poses_bounds = np.load(os.path.join(LLFF_DIR, 'poses_bounds.npy'))
  c2ws = np.load(os.path.join(LLFF_DIR, 'cameras_c2w.npy'))
  assert c2ws.shape == (poses_bounds.shape[0], 4, 4)
  # mip-NeRF's LLFF loader: [down, right, back] -> [right, up, back].
  poses = poses_bounds[:, :15].reshape(-1, 3, 5)
  poses = np.concatenate(
    [poses[:, :, 1:2], -poses[:, :, 0:1], poses[:, :, 2:]], -1
  )
  np.testing.assert_array_equal(poses[:, :, :4], c2ws[:, :3, :4])
  for c2w in c2ws:
    _check_rotation(c2w)
    np.testing.assert_array_equal(c2w[3], [0, 0, 0, 1])
  # Forward facing: all optical axes within 20 degrees of their mean.
  forward = -c2ws[:, :3, 2]
  mean = forward.mean(0) / np.linalg.norm(forward.mean(0))
  assert np.all(forward @ mean > np.cos(np.deg2rad(20)))


def test_llff_defocus():
  entries = _load_json(os.path.join(LLFF_DIR, 'defocus.json'))
  poses_bounds = np.load(os.path.join(LLFF_DIR, 'poses_bounds.npy'))
  num = poses_bounds.shape[0]
  shape = _read_image(os.path.join(LLFF_DIR, 'images', _llff_images()[0])).shape
  assert len(entries) >= 2 * len(range(0, num, 8))
  indices = set()
  for entry in entries:
    assert entry['aperture'] > 0
    assert entry['focus_distance'] > 0
    index = entry['pose_index']
    assert 0 <= index < num
    assert index % 8 == 0
    indices.add(index)
    near, far = poses_bounds[index, 15:]
    assert near < entry['focus_distance'] < far
    image = _read_image(
      os.path.join(LLFF_DIR, 'images_defocus', entry['image'])
    )
    assert image.shape == shape
  assert indices == set(range(0, num, 8))


def test_scene_checks():
  checks = _load_json(os.path.join(DATA_DIR, 'SCENE_CHECKS.json'))
  for layout in ('blender', 'llff'):
    agreement = checks[f'seed_agreement_{layout}']
    assert agreement['defocus_min_psnr'] >= 40.0
    assert agreement['in_focus_min_psnr'] >= 40.0
  aperture = checks['aperture']
  assert aperture['max_abs_relative_error'] < 0.1
  for case in aperture['cases']:
    assert case['predicted_diameter_px'] > 3.0
  # The depth pass is z-depth along the axis, not distance along the ray.
  depth = checks['depth_pass']
  assert depth['max_abs_error'] < 1e-3
  assert depth['ray_distance_at_corner'] - depth['plane_distance'] > 0.1


DEFOCUSED_DIR = os.path.join(DATA_DIR, 'demo_blender_defocused')


def test_defocused_variant():
  """Every training view carries its lens; the eval splits are the demo's."""
  meta = _load_json(os.path.join(DEFOCUSED_DIR, 'transforms_train.json'))
  info = _load_json(os.path.join(DEFOCUSED_DIR, 'scene_info.json'))
  assert info['train_lens'] == 'random'
  for frame in meta['frames']:
    lens = frame['lens']
    assert 0 < lens['aperture'] < 2.0
    assert 2.0 < lens['focus_distance'] < 6.0
    image = _read_image(
      os.path.join(DEFOCUSED_DIR, frame['file_path'] + '.png')
    )
    assert image.shape == (128, 128, 4)
  demo = _load_json(os.path.join(BLENDER_DIR, 'transforms_train.json'))
  poses = np.array([f['transform_matrix'] for f in meta['frames']])
  np.testing.assert_allclose(
    poses, [f['transform_matrix'] for f in demo['frames']], atol=1e-6
  )
  for name in ('transforms_test.json', 'transforms_test_defocus.json'):
    assert _load_json(os.path.join(DEFOCUSED_DIR, name)) == _load_json(
      os.path.join(BLENDER_DIR, name)
    )
  for frame in _load_json(os.path.join(BLENDER_DIR, 'transforms_test.json'))[
    'frames'
  ]:
    path = frame['file_path'] + '.png'
    a = _read_image(os.path.join(DEFOCUSED_DIR, path))
    np.testing.assert_array_equal(
      a, _read_image(os.path.join(BLENDER_DIR, path))
    )
