"""The transforms.json loader on files exported from a Blender-layout scene.

tools/export_capture.py writes the tiny test scene's cameras and images as a
nerfstudio / instant-ngp capture (optionally with other intrinsics and an
OPENCV distortion resampled into the images); the loaded rays are checked
against the Blender layout's rays and against the known distortion.
"""

import dataclasses
import json
import os
import sys

import imageio.v3 as iio
import numpy as np
import PIL.Image
import pytest

from nerfocus_jax import configs
from nerfocus_jax import datasets

sys.path.insert(0, os.path.join(configs.REPO_DIR, 'tools'))
import export_capture  # noqa: E402
import scene_fixtures  # noqa: E402

DIST = (-0.08, 0.02, 0.004, -0.003)
RAY_KEYS = ('origins', 'directions', 'viewdirs', 'radii')


_config = scene_fixtures.plain_config


def _load(data_dir, split='test', **kwargs):
  return scene_fixtures.load_split('transforms', data_dir, split, **kwargs)


def _camera_dirs(ds):
  """[N, H, W, 3] camera-space (NeRF axes) directions of a dataset's rays."""
  rot = ds.camtoworlds[:, None, None, :3, :3].astype(np.float64)
  return np.einsum('nhwji,nhwj->nhwi', rot, ds.rays.directions)


def _pixel_grid(width, height):
  return np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)


def test_rays_and_images_match_blender_layout(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out)
  for split in ('train', 'test'):
    blender = datasets.load_dataset(split, _config(tiny_scene))
    ds = _load(out, split)
    assert isinstance(ds, datasets.Transforms)
    assert ds.names == [f'{split}_{n}' for n in blender.names]
    for key in RAY_KEYS:
      np.testing.assert_allclose(
        getattr(ds.rays, key), getattr(blender.rays, key), atol=1e-5
      )
    np.testing.assert_allclose(ds.images, blender.images, atol=0.5 / 255)
    np.testing.assert_allclose(ds.focal, blender.focal, rtol=1e-6)
  # No points: near/far from the cameras (all at distance 4 from the
  # origin, so the NeRF-synthetic bounds 2 and 6).
  assert ds.bounds.rule == 'cameras'
  assert ds.near == pytest.approx(2.0, abs=1e-4)
  assert ds.far == pytest.approx(6.0, abs=1e-4)


def test_per_frame_non_square_off_centre_intrinsics(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')

  def intrinsics(i, focal, size):
    # Per frame: fx grows, fy != fx, principal point off the centre.
    fx = focal * (1.0 + 0.05 * i)
    return fx, 0.8 * fx, size[0] / 2 + 1.5, size[1] / 2 - 2.25

  frames = export_capture.export_transforms(
    tiny_scene,
    out,
    intrinsics=intrinsics,
    size=(20, 14),
    per_frame=True,
    with_extension=False,
  )
  ds = _load(out, 'train')
  assert ds.images.shape[1:3] == (14, 20)
  want = np.array([f['intrinsics'] for f in frames if f['split'] == 'train'])
  np.testing.assert_allclose(ds.intrinsics, want, rtol=1e-6)
  u, v = _pixel_grid(20, 14)
  fx, fy, cx, cy = (want[:, i, None, None] for i in range(4))
  cam = _camera_dirs(ds)
  # The convention: ((x - cx) / fx, -(y - cy) / fy, -1) at pixel centres.
  np.testing.assert_allclose(cam[..., 0], (u - cx) / fx, atol=1e-5)
  np.testing.assert_allclose(cam[..., 1], -(v - cy) / fy, atol=1e-5)
  np.testing.assert_allclose(cam[..., 2], -1.0, atol=1e-5)
  # Pixel footprint: the geometric mean of the two pixel spacings.
  np.testing.assert_allclose(
    ds.rays.radii[..., 0],
    np.broadcast_to(2 / np.sqrt(12) / np.sqrt(fx * fy), (len(want), 14, 20)),
    rtol=1e-5,
  )
  # New poses (render.py) use the first image's camera, undistorted.
  np.testing.assert_allclose(ds.render_intrinsics, want[0], rtol=1e-6)
  one = ds.pose_rays(ds.camtoworlds[0])
  np.testing.assert_allclose(one.directions, ds.rays.directions[0], atol=1e-6)


def test_undistortion_matches_the_known_distortion(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out, distortion=DIST)
  ds = _load(out, 'test')
  np.testing.assert_allclose(ds.distortion[:, :4], np.tile(DIST, (2, 1)))
  fx, fy, cx, cy = ds.intrinsics[0].astype(np.float64)
  cam = _camera_dirs(ds)
  x, y = cam[..., 0] / -cam[..., 2], cam[..., 1] / cam[..., 2]
  # The forward distortion of each ray's direction lands on its pixel centre.
  x_d, y_d = export_capture.distort(x, y, DIST)
  u, v = _pixel_grid(ds.width, ds.height)
  np.testing.assert_allclose(
    x_d, np.broadcast_to((u - cx) / fx, x_d.shape), atol=1e-5
  )
  np.testing.assert_allclose(
    y_d, np.broadcast_to((v - cy) / fy, y_d.shape), atol=1e-5
  )
  # Distortion moves the rays away from the pinhole ones (checks it is on).
  pinhole = datasets.load_dataset('test', _config(tiny_scene))
  assert np.abs(ds.rays.directions - pinhole.rays.directions).max() > 1e-3
  # The distorted photo's colours, looked up along the undistorted rays in
  # the pinhole photo, agree (interior pixels; bilinear resampling).
  src = pinhole.images[0].astype(np.float64)
  f0 = pinhole.focal
  back = export_capture.bilinear(
    src, ds.width / 2 + f0 * x[0], ds.height / 2 - f0 * -y[0]
  )
  inner = (slice(3, -3), slice(3, -3))
  assert np.abs(back[inner] - ds.images[0][inner]).max() < 2 / 255


def test_split_rules(tiny_scene, tmp_path):
  # Without split lists: every llffhold-th frame in file order is test.
  out = str(tmp_path / 'cap')
  frames = export_capture.export_transforms(tiny_scene, out, split_lists=False)
  test = _load(out, 'test', llffhold=4)
  want = [f'{f["split"]}_{f["name"]}.png' for f in frames][::4]
  assert test.names == want
  np.testing.assert_array_equal(test.frame_indices, np.arange(0, 14, 4))
  train = _load(out, 'train', llffhold=4)
  assert train.size == 14 - len(want)
  # val falls back to the test list where there is no val list.
  out2 = str(tmp_path / 'lists')
  export_capture.export_transforms(tiny_scene, out2)
  assert _load(out2, 'val').names == _load(out2, 'test').names


def test_masks_points_and_lens(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out, masks=True, num_points=400)
  path = os.path.join(out, 'transforms.json')
  with open(path) as f:
    meta = json.load(f)
  meta['frames'][0]['lens'] = {'aperture': 0.1, 'focus_distance': 3.5}
  with open(path, 'w') as f:
    json.dump(meta, f)
  ds = _load(out, 'train')
  assert ds.masks.shape == (12, 16, 16)
  alpha = np.stack(
    [
      iio.imread(os.path.join(tiny_scene, 'train', f'r_{i}.png'))[..., 3]
      for i in range(12)
    ]
  )
  np.testing.assert_allclose(ds.masks, alpha / 255.0, atol=1e-6)
  # Bounds from the points: the sphere's depths seen from distance 4.
  assert ds.bounds.rule == 'points'
  assert 0.9 * 3.0 <= ds.near < 3.0 and 5.0 < ds.far <= 1.1 * 5.0
  np.testing.assert_allclose(ds.bounds.box, [[-1] * 3, [1] * 3], atol=0.6)
  np.testing.assert_allclose(ds.lens_apertures[:2], [0.1, 0.0])
  np.testing.assert_allclose(ds.rays.aperture[0], 0.1)
  np.testing.assert_allclose(ds.rays.focus_dist[0], 3.5)


def test_exif_focal_length_of_the_split_s_first_photo(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out, split_lists=False)
  assert _load(out).exif_focal_length_mm is None  # PNGs without EXIF.
  path = os.path.join(out, 'transforms.json')
  with open(path) as f:
    meta = json.load(f)
  for i, frame in enumerate(meta['frames']):
    png = os.path.join(out, frame['file_path'])
    exif = PIL.Image.Exif()
    # The Exif sub-IFD's FocalLength, as cameras write it.
    exif.get_ifd(0x8769)[0x920A] = 35.0 + i
    PIL.Image.open(png).convert('RGB').save(png[:-4] + '.jpg', exif=exif)
    os.remove(png)
    frame['file_path'] = frame['file_path'][:-4] + '.jpg'
  with open(path, 'w') as f:
    json.dump(meta, f)
  for split in ('train', 'test'):
    ds = _load(out, split)
    assert ds.exif_focal_length_mm == 35.0 + ds.frame_indices[0]


def test_factor_reads_images_n(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out, downsample=2)
  full = _load(out, 'test')
  half = _load(out, 'test', factor=2)
  assert half.images.shape[1:3] == (8, 8)
  np.testing.assert_allclose(half.intrinsics, full.intrinsics / 2, rtol=1e-6)
  # Same images as downsampling in the loader (images_2/ removed).
  os.rename(os.path.join(out, 'images_2'), os.path.join(out, 'gone'))
  again = _load(out, 'test', factor=2)
  np.testing.assert_allclose(again.images, half.images, atol=1 / 255)
  np.testing.assert_allclose(again.rays.directions, half.rays.directions)


def _edit(out, fn):
  path = os.path.join(out, 'transforms.json')
  with open(path) as f:
    meta = json.load(f)
  fn(meta)
  with open(path, 'w') as f:
    json.dump(meta, f)
  return path


@pytest.mark.parametrize(
  'edit, match',
  [
    (
      lambda m: [m.pop(k) for k in ('fl_x', 'fl_y')],
      r'transforms\.json: frame 0 has no intrinsics',
    ),
    (
      lambda m: m.update(camera_model='OPENCV_FISHEYE'),
      r"transforms\.json: frame 0 has camera_model 'OPENCV_FISHEYE'",
    ),
    (
      lambda m: m['frames'][3].update(w=32),
      r'train_r_3\.png: image size 16x16 disagrees with the 32x16 camera of '
      r'.*transforms\.json frame 3',
    ),
    (
      lambda m: m['train_filenames'].pop(1),
      r'transforms\.json: frame 1 \(images/train_r_1\.png\) is in none',
    ),
  ],
)
def test_bad_input_is_one_line_error(tiny_scene, tmp_path, edit, match):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out, max_frames=4)
  _edit(out, edit)
  with pytest.raises(datasets.DataError, match=match) as err:
    _load(out, 'train')
  assert '\n' not in str(err.value)


def test_missing_image_names_file_and_bad_model_in_pinhole(
  tiny_scene, tmp_path
):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(
    tiny_scene, out, max_frames=3, with_extension=False
  )
  os.remove(os.path.join(out, 'images', 'train_r_2.png'))
  with pytest.raises(
    datasets.DataError,
    match=r'1 of 5 photos named by .*transforms\.json are missing from '
    r'.*images: train_r_2\.png; set',
  ):
    _load(out, 'train')
  path = _edit(out, lambda m: m.update(camera_model='PINHOLE', k1=0.1))
  with pytest.raises(datasets.DataError, match='distortion coefficients'):
    _load(out, 'test', skip_missing_images=True)
  assert os.path.isfile(path)


def test_ply_reader_binary_and_ascii(tmp_path):
  pts = np.random.default_rng(0).normal(size=(5, 3))
  ascii_path = str(tmp_path / 'a.ply')
  export_capture.write_ply(ascii_path, pts)
  np.testing.assert_allclose(
    datasets.transforms.read_ply_points(ascii_path), pts, atol=1e-6
  )
  header = (
    'ply\nformat binary_little_endian 1.0\nelement vertex 5\n'
    'property double x\nproperty double y\nproperty double z\n'
    'property uchar red\nproperty uchar green\nproperty uchar blue\n'
    'end_header\n'
  )
  rec = np.zeros(5, dtype=[('x', '<f8'), ('y', '<f8'), ('z', '<f8'),
                           ('r', 'u1'), ('g', 'u1'), ('b', 'u1')])  # fmt: skip
  rec['x'], rec['y'], rec['z'] = pts.T
  bin_path = str(tmp_path / 'b.ply')
  with open(bin_path, 'wb') as f:
    f.write(header.encode() + rec.tobytes())
  np.testing.assert_allclose(datasets.transforms.read_ply_points(bin_path), pts)


def test_transforms_gin_selects_the_loader(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out, max_frames=2)
  import gin  # noqa: PLC0415

  gin.clear_config()
  try:
    gin.parse_config_files_and_bindings(
      [os.path.join(configs.REPO_DIR, 'gin_configs', 'transforms.gin')],
      [f"Config.data_dir = '{out}'"],
      skip_unknown=True,
    )
    config = dataclasses.replace(
      configs.Config(), blur_kernel_sizes=(1,), blur_kernel_probs=(1.0,)
    )
  finally:
    gin.clear_config()
  assert config.dataset_loader == 'transforms'
  assert datasets.load_dataset('test', config).size == 2


def test_camera_angle_x_fallback_and_sizes_from_images(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out)

  def to_angle(meta):
    # The NeRF-synthetic style: one field of view, sizes from the images.
    for key in ('fl_x', 'fl_y', 'cx', 'cy', 'w', 'h'):
      meta.pop(key)
    meta['camera_angle_x'] = scene_fixtures.CAMERA_ANGLE_X

  _edit(out, to_angle)
  ds = _load(out, 'test')
  blender = datasets.load_dataset('test', _config(tiny_scene))
  np.testing.assert_allclose(ds.intrinsics[:, 2:], 8.0)
  np.testing.assert_allclose(ds.intrinsics[:, 0], ds.intrinsics[:, 1])
  np.testing.assert_allclose(ds.focal, blender.focal, rtol=1e-6)
  for key in RAY_KEYS:
    np.testing.assert_allclose(
      getattr(ds.rays, key), getattr(blender.rays, key), atol=1e-5
    )


def test_render_path_orbits_object_captures(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out)
  path = _load(out, 'test').spiral_path(12)
  assert path.shape == (12, 3, 4)
  np.testing.assert_allclose(
    np.linalg.norm(path[:, :, 3], axis=-1), 4.0, rtol=1e-4
  )
  # Every pose looks at the centre the cameras look at (the origin).
  to_centre = -path[:, :, 3] / np.linalg.norm(path[:, :, 3], axis=-1)[:, None]
  np.testing.assert_allclose(-path[:, :, 2], to_centre, atol=1e-4)


def _remove_photos(out, names, folder='images'):
  for name in names:
    os.remove(os.path.join(out, folder, name))


def test_missing_photos_are_counted_and_named(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out)
  _remove_photos(out, [f'train_r_{i}.png' for i in (1, 4, 7, 9)])
  with pytest.raises(datasets.DataError) as err:
    _load(out, 'test')
  images = os.path.join(out, 'images')
  assert str(err.value) == (
    f'4 of 14 photos named by {os.path.join(out, "transforms.json")} are '
    f'missing from {images}: train_r_1.png, train_r_4.png, train_r_7.png, '
    '...; set Config.skip_missing_images = True to train on the other 10'
  )
  # With the option the other frames load; the explicit split lists lose
  # the missing ones.
  train = _load(out, 'train', skip_missing_images=True)
  want = [f'train_r_{i}.png' for i in (0, 2, 3, 5, 6, 8, 10, 11)]
  assert train.names == want
  np.testing.assert_array_equal(train.frame_indices, [0, 2, 3, 5, 6, 8, 10, 11])
  # Every photo missing, or all of a split's: errors even with the option.
  _remove_photos(out, ['test_r_0.png', 'test_r_1.png'])
  with pytest.raises(
    datasets.DataError,
    match=r'the test split .* is empty once the 6 missing photos are skipped',
  ):
    _load(out, 'test', skip_missing_images=True)
  _remove_photos(out, [n for n in os.listdir(images)])
  with pytest.raises(
    datasets.DataError,
    match=r'^all 14 photos named by .*transforms\.json are missing from '
    r'.*images: train_r_0\.png, train_r_1\.png, train_r_2\.png, \.\.\.$',
  ):
    _load(out, 'train', skip_missing_images=True)


def test_skip_missing_images_keeps_frames_aligned(tiny_scene, tmp_path, capsys):
  out = str(tmp_path / 'cap')

  def intrinsics(i, focal, size):
    # Every frame its own focal length, so a shifted camera shows.
    return focal * (1 + 0.05 * i), focal, size[0] / 2, size[1] / 2

  export_capture.export_transforms(
    tiny_scene, out, split_lists=False, per_frame=True, intrinsics=intrinsics
  )

  def lenses(meta):
    # Every frame its own lens: aperture 0.01 x its number in the file.
    for i, frame in enumerate(meta['frames']):
      frame['lens'] = {'aperture': 0.01 * i, 'focus_distance': 3.0}

  _edit(out, lenses)
  full = {
    name: (ds.camtoworlds[i], ds.intrinsics[i])
    for ds in (_load(out, 'train'), _load(out, 'test'))
    for i, name in enumerate(ds.names)
  }
  _remove_photos(out, ['train_r_2.png', 'train_r_5.png'])
  capsys.readouterr()
  kept = np.array([i for i in range(14) if i not in (2, 5)])
  test = _load(out, 'test', llffhold=4, skip_missing_images=True)
  train = _load(out, 'train', llffhold=4, skip_missing_images=True)
  note = capsys.readouterr().err.strip().splitlines()
  assert note[0] == (
    f'{os.path.join(out, "transforms.json")}: skipped 2 of 14 photos, '
    f'missing from {os.path.join(out, "images")}: train_r_2.png, '
    'train_r_5.png; using the other 12'
  )
  assert len(note) == 2 and note[1] == note[0]
  # The hold-out runs over the frames left, as if the file had no others.
  np.testing.assert_array_equal(test.frame_indices, kept[::4])
  np.testing.assert_array_equal(
    train.frame_indices, np.setdiff1d(kept, kept[::4])
  )
  for ds in (train, test):
    for i, name in enumerate(ds.names):
      np.testing.assert_allclose(ds.camtoworlds[i], full[name][0])
      np.testing.assert_allclose(ds.intrinsics[i], full[name][1])
    np.testing.assert_allclose(
      ds.lens_apertures, 0.01 * ds.frame_indices, rtol=1e-6
    )
    assert ds.all_camtoworlds.shape == (12, 3, 4)
  # One photo left: too few to train on.
  _remove_photos(out, [f'train_r_{i}.png' for i in (0, 1, 3, 4, 6, 7, 8, 9)])
  _remove_photos(out, ['train_r_10.png', 'train_r_11.png', 'test_r_0.png'])
  with pytest.raises(
    datasets.DataError,
    match=r'13 of 14 photos .* missing .*; the 1 left is too few to train on',
  ):
    _load(out, 'train', skip_missing_images=True)


def test_missing_photos_are_those_read_at_the_factor(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out, downsample=2)
  # train_r_0 only at half size, train_r_3 nowhere.
  _remove_photos(out, ['train_r_0.png', 'train_r_3.png'])
  _remove_photos(out, ['train_r_3.png'], 'images_2')
  images = os.path.join(out, 'images')
  with pytest.raises(
    datasets.DataError,
    match=rf'^1 of 14 .* missing from {images}: train_r_3\.png; set',
  ):
    _load(out, 'train', factor=2)
  with pytest.raises(
    datasets.DataError,
    match=rf'^2 of 14 .* missing from {images}: train_r_0\.png, '
    r'train_r_3\.png; set',
  ):
    _load(out, 'train')
  half = _load(out, 'train', factor=2, skip_missing_images=True)
  assert half.size == 11 and 'train_r_0.png' in half.names
  # Without "w" / "h" the full-size photo gives the camera's size: it is
  # read, so it must be there.
  _edit(out, lambda m: [m.pop(k) for k in ('w', 'h')])
  with pytest.raises(
    datasets.DataError, match=r'^2 of 14 .*: train_r_0\.png, train_r_3\.png'
  ):
    _load(out, 'train', factor=2)


def _tagged_frame_0(out, stored, orientation):
  """Replaces frame 0's photo by a JPEG of stored pixels with a tag."""
  os.remove(os.path.join(out, 'images', 'train_r_0.png'))
  jpeg = os.path.join(out, 'images', 'train_r_0.jpg')
  scene_fixtures.write_tagged_jpeg(jpeg, stored, orientation)
  _edit(out, lambda m: m['frames'][0].update(file_path='images/train_r_0.jpg'))


@pytest.mark.parametrize('stored_turned', [False, True])
def test_exif_orientation_follows_the_camera(
  tiny_scene, tmp_path, stored_turned
):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out, max_frames=2, size=(20, 14))
  want = scene_fixtures.gradient_image(20, 14)
  # COLMAP's and nerfstudio's convention: the camera (20x14) is the stored
  # pixels', the tag only says how to show them. Else the poses are those
  # of the photo turned by its tag (6: 90 degrees clockwise), so the stored
  # pixels are the camera's turned back.
  stored = np.rot90(want, 1) if stored_turned else want
  _tagged_frame_0(out, stored, 6)
  ds = _load(out, 'train')
  assert ds.names[0] == 'train_r_0.jpg'
  np.testing.assert_allclose(ds.images[0], want / 255.0, atol=3 / 255)


def test_exif_orientation_fitting_no_camera_is_an_error(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out, max_frames=2, size=(20, 14))
  _tagged_frame_0(out, scene_fixtures.gradient_image(12, 20), 6)
  with pytest.raises(
    datasets.DataError,
    match=r'train_r_0\.jpg: image size 12x20 \(20x12 turned by its EXIF '
    r'orientation 6\) disagrees with the 20x14 camera of .*transforms\.json '
    r'frame 0$',
  ):
    _load(out, 'train')
