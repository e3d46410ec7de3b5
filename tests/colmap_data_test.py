"""The COLMAP loader on sparse models exported from a Blender-layout scene.

tools/export_capture.py writes the tiny test scene's cameras as a COLMAP text
model (world-to-camera, OpenCV axes) with images/; pycolmap reads it (and
the binary model it writes back). Loaded rays must be the Blender layout's.
"""

import json
import os
import shutil
import sys

import numpy as np
import pycolmap
import pytest

from nerfocus_jax import configs
from nerfocus_jax import datasets

sys.path.insert(0, os.path.join(configs.REPO_DIR, 'tools'))
import export_capture  # noqa: E402
import scene_fixtures  # noqa: E402

RAY_KEYS = ('origins', 'directions', 'viewdirs', 'radii')


_config = scene_fixtures.plain_config


def _load(data_dir, split='test', **kwargs):
  return scene_fixtures.load_split('colmap', data_dir, split, **kwargs)


def _blender_rays_by_name(tiny_scene):
  """{exported name: (rays of that image, image)} of the Blender layout."""
  out = {}
  for split in ('train', 'test'):
    ds = datasets.load_dataset(split, _config(tiny_scene))
    for i, name in enumerate(ds.names):
      rays = {k: getattr(ds.rays, k)[i] for k in RAY_KEYS}
      out[f'{split}_{name}'] = (rays, ds.images[i], ds.camtoworlds[i])
  return out


@pytest.fixture(scope='module')
def blender_rays(tiny_scene):
  return _blender_rays_by_name(tiny_scene)


@pytest.mark.parametrize('binary', [False, True])
def test_rays_match_blender_layout(tiny_scene, tmp_path, blender_rays, binary):
  out = str(tmp_path / 'col')
  export_capture.export_colmap(tiny_scene, out, num_points=300)
  if binary:
    model = os.path.join(out, 'sparse', '0')
    rec = pycolmap.Reconstruction(model)
    for stem in ('cameras', 'images', 'points3D'):
      os.remove(os.path.join(model, stem + '.txt'))
    rec.write_binary(model)
  for split in ('train', 'test'):
    ds = _load(out, split, llffhold=4)
    assert isinstance(ds, datasets.Colmap)
    for i, name in enumerate(ds.names):
      rays, image, c2w = blender_rays[name]
      np.testing.assert_allclose(ds.camtoworlds[i], c2w, atol=1e-6)
      for key in RAY_KEYS:
        np.testing.assert_allclose(
          getattr(ds.rays, key)[i], rays[key], atol=1e-5
        )
      np.testing.assert_allclose(ds.images[i], image, atol=0.5 / 255)
  # The test split: 14 images sorted by name, every 4th (0, 4, 8, 12).
  assert ds.size == 4
  assert ds.bounds.rule == 'points'
  assert 2.7 <= ds.near < 3.0 and 5.0 < ds.far <= 5.5


@pytest.mark.parametrize(
  'model, dist',
  [
    ('SIMPLE_PINHOLE', None),
    ('SIMPLE_RADIAL', (-0.1, 0.0, 0.0, 0.0)),
    ('RADIAL', (-0.1, 0.03, 0.0, 0.0)),
    ('OPENCV', (-0.05, 0.01, 0.003, -0.002)),
  ],
)
def test_camera_models_and_distortion(tiny_scene, tmp_path, model, dist):
  out = str(tmp_path / 'col')
  export_capture.export_colmap(
    tiny_scene,
    out,
    max_frames=4,
    model=model,
    distortion=dist,
    intrinsics=lambda _, f, size: (f, f, size[0] / 2 + 0.75, size[1] / 2 - 1),
  )
  ds = _load(out, 'train', llffhold=8)
  fx, fy, cx, cy = ds.intrinsics[0].astype(np.float64)
  assert cx == pytest.approx(8.75) and cy == pytest.approx(7.0)
  want = np.zeros(4) if dist is None else np.array(dist)
  if dist is None:
    assert ds.distortion is None
  else:
    np.testing.assert_allclose(ds.distortion[0, :4], want, atol=1e-7)
  rot = ds.camtoworlds[:, None, None, :3, :3].astype(np.float64)
  cam = np.einsum('nhwji,nhwj->nhwi', rot, ds.rays.directions)
  x, y = cam[..., 0] / -cam[..., 2], cam[..., 1] / cam[..., 2]
  x_d, y_d = export_capture.distort(x, y, want)
  u, v = np.meshgrid(np.arange(ds.width) + 0.5, np.arange(ds.height) + 0.5)
  np.testing.assert_allclose(
    x_d, np.broadcast_to((u - cx) / fx, x_d.shape), atol=1e-5
  )
  np.testing.assert_allclose(
    y_d, np.broadcast_to((v - cy) / fy, y_d.shape), atol=1e-5
  )


def test_factor_reads_images_n_and_no_points(tiny_scene, tmp_path):
  out = str(tmp_path / 'col')
  export_capture.export_colmap(tiny_scene, out, downsample=2)
  full = _load(out, 'test')
  half = _load(out, 'test', factor=2)
  assert half.images.shape[1:3] == (8, 8)
  np.testing.assert_allclose(half.intrinsics, full.intrinsics / 2, rtol=1e-6)
  shutil.rmtree(os.path.join(out, 'images_2'))
  again = _load(out, 'test', factor=2)
  np.testing.assert_allclose(again.images, half.images, atol=1 / 255)
  # No points3D: bounds from the cameras (distance 4 from the origin).
  assert full.bounds.rule == 'cameras'
  assert full.near == pytest.approx(2.0, abs=1e-3)
  assert full.far == pytest.approx(6.0, abs=1e-3)


def _rewrite(path, fn):
  with open(path) as f:
    lines = f.read().splitlines()
  with open(path, 'w') as f:
    f.write('\n'.join(fn(lines)) + '\n')


def test_bad_input_is_one_line_error(tiny_scene, tmp_path):
  out = str(tmp_path / 'col')
  export_capture.export_colmap(tiny_scene, out, max_frames=3)
  sparse = os.path.join(out, 'sparse', '0')
  images = os.path.join(out, 'images')

  def load_error(match):
    with pytest.raises(datasets.DataError, match=match) as err:
      _load(out, 'train')
    assert '\n' not in str(err.value)

  # A photo that the model does not have (an unregistered image).
  shutil.copy(
    os.path.join(images, 'train_r_0.png'), os.path.join(images, 'extra.png')
  )
  load_error(r'images/extra\.png: not in the COLMAP model')
  os.remove(os.path.join(images, 'extra.png'))
  # An image whose size disagrees with its camera.
  cameras = os.path.join(sparse, 'cameras.txt')
  original = open(cameras).read()
  _rewrite(
    cameras,
    lambda ls: [ls[0]] + [ls[1].replace(' 16 16 ', ' 18 16 ', 1)] + ls[2:],
  )
  load_error(
    r'images/test_r_1\.png: image size 16x16 disagrees with the 18x16 '
    r'camera of .*cameras\.txt camera 1'
  )
  # An unknown camera model (FOV: fx, fy, cx, cy, omega).
  _rewrite(
    cameras,
    lambda ls: [ls[0]] + [ls[1].replace('PINHOLE', 'FOV') + ' 0.5'] + ls[2:],
  )
  load_error(
    r'cameras\.txt: camera 1 \(image test_r_0\.png\) has camera model FOV'
  )
  with open(cameras, 'w') as f:
    f.write(original)
  # No model at all.
  shutil.rmtree(os.path.join(out, 'sparse'))
  load_error(r'sparse/0: no COLMAP model found')


def test_unregistered_image_in_model_is_an_error(tiny_scene, tmp_path):
  out = str(tmp_path / 'col')
  export_capture.export_colmap(tiny_scene, out, max_frames=2)
  model = os.path.join(out, 'sparse', '0')
  rec = pycolmap.Reconstruction(model)
  image_id = sorted(rec.images)[0]
  name = rec.images[image_id].name
  if not hasattr(rec, 'deregister_frame'):
    pytest.skip('this pycolmap cannot deregister images')
  rec.deregister_frame(rec.images[image_id].frame_id)
  for stem in ('cameras', 'images', 'points3D'):
    os.remove(os.path.join(model, stem + '.txt'))
  rec.write_binary(model)
  # pycolmap drops the image's pose (or the image, on writing): either way
  # the loader names it.
  with pytest.raises(datasets.DataError, match=rf'{name}.*unregistered'):
    _load(out, 'train')


def _remove_photos(out, names, folder='images'):
  for name in names:
    os.remove(os.path.join(out, folder, name))


def test_missing_photos_are_counted_and_skipped(tiny_scene, tmp_path, capsys):
  out = str(tmp_path / 'col')
  export_capture.export_colmap(tiny_scene, out, num_points=300)
  # Every photo its own lens: aperture 0.01 x its place in the name order.
  names = sorted(os.listdir(os.path.join(out, 'images')))
  lenses = {n: {'aperture': 0.01 * i, 'focus_distance': 3.0}
            for i, n in enumerate(names)}  # fmt: skip
  with open(os.path.join(out, 'lens.json'), 'w') as f:
    json.dump(lenses, f)
  full = {
    name: ds.camtoworlds[i]
    for ds in (_load(out, 'train'), _load(out, 'test'))
    for i, name in enumerate(ds.names)
  }
  missing = ['test_r_1.png', 'train_r_10.png', 'train_r_3.png']
  _remove_photos(out, missing)
  images_file = os.path.join(out, 'sparse', '0', 'images.txt')
  with pytest.raises(datasets.DataError) as err:
    _load(out, 'train')
  assert str(err.value) == (
    f'3 of 14 photos named by {images_file} are missing from '
    f'{os.path.join(out, "images")}: test_r_1.png, train_r_10.png, '
    'train_r_3.png; set Config.skip_missing_images = True to train on the '
    'other 11'
  )
  capsys.readouterr()
  test = _load(out, 'test', llffhold=4, skip_missing_images=True)
  train = _load(out, 'train', llffhold=4, skip_missing_images=True)
  assert capsys.readouterr().err.startswith(
    f'{images_file}: skipped 3 of 14 photos, missing from'
  )
  # The hold-out runs over the photos left (sorted by name); lens.json may
  # name the missing ones.
  kept = [n for n in names if n not in missing]
  assert test.names == kept[::4]
  assert sorted(train.names) == sorted(set(kept) - set(kept[::4]))
  for ds in (train, test):
    for i, name in enumerate(ds.names):
      np.testing.assert_allclose(ds.camtoworlds[i], full[name])
    np.testing.assert_allclose(
      ds.lens_apertures,
      [lenses[n]['aperture'] for n in ds.names],
      rtol=1e-6,
    )
    assert ds.all_camtoworlds.shape == (11, 3, 4)
  assert train.bounds.rule == 'points'


def test_missing_photos_at_the_factor(tiny_scene, tmp_path):
  out = str(tmp_path / 'col')
  export_capture.export_colmap(tiny_scene, out, max_frames=3, downsample=2)
  # Only the half-size copies shipped: factor 2 reads them, factor 1 has
  # no photo at all.
  shutil.rmtree(os.path.join(out, 'images'))
  half = _load(out, 'train', factor=2)
  assert half.size == 4 and half.images.shape[1:3] == (8, 8)
  with pytest.raises(
    datasets.DataError,
    match=r'^all 5 photos named by .*images\.txt are missing from .*/images: '
    r'test_r_0\.png, test_r_1\.png, train_r_0\.png, \.\.\.$',
  ):
    _load(out, 'train', skip_missing_images=True)
  # A half-size copy missing: the full-size photo would be read instead.
  _remove_photos(out, ['train_r_1.png'], 'images_2')
  with pytest.raises(
    datasets.DataError,
    match=r'^1 of 5 .* missing from .*/images: train_r_1\.png; set',
  ):
    _load(out, 'train', factor=2)


@pytest.mark.parametrize('factor', [1, 2])
@pytest.mark.parametrize('stored_turned', [False, True])
def test_exif_orientation_follows_the_camera(
  tiny_scene, tmp_path, stored_turned, factor
):
  out = str(tmp_path / 'col')
  export_capture.export_colmap(
    tiny_scene, out, max_frames=2, size=(20, 14), downsample=2
  )
  _rewrite(
    os.path.join(out, 'sparse', '0', 'images.txt'),
    lambda ls: [ln.replace('train_r_0.png', 'train_r_0.jpg') for ln in ls],
  )
  want = scene_fixtures.gradient_image(20, 14)
  # COLMAP reads the pixels as stored: its camera (20x14) is theirs. Poses
  # of photos turned by their tag (6: 90 degrees clockwise) have stored
  # pixels that are the camera's turned back.
  for folder, img in (('images', want), ('images_2', want[::2, ::2])):
    _remove_photos(out, ['train_r_0.png'], folder)
    scene_fixtures.write_tagged_jpeg(
      os.path.join(out, folder, 'train_r_0.jpg'),
      np.rot90(img, 1) if stored_turned else img,
      6,
    )
  ds = _load(out, 'train', factor=factor)
  i = ds.names.index('train_r_0.jpg')
  np.testing.assert_allclose(
    ds.images[i], want[::factor, ::factor] / 255.0, atol=3 / 255
  )


def test_exif_orientation_fitting_no_camera_is_an_error(tiny_scene, tmp_path):
  out = str(tmp_path / 'col')
  export_capture.export_colmap(tiny_scene, out, max_frames=2, size=(20, 14))
  _rewrite(
    os.path.join(out, 'sparse', '0', 'images.txt'),
    lambda ls: [ln.replace('train_r_0.png', 'train_r_0.jpg') for ln in ls],
  )
  _remove_photos(out, ['train_r_0.png'])
  scene_fixtures.write_tagged_jpeg(
    os.path.join(out, 'images', 'train_r_0.jpg'),
    scene_fixtures.gradient_image(12, 20),
    8,
  )
  with pytest.raises(
    datasets.DataError,
    match=r'train_r_0\.jpg: image size 12x20 \(20x12 turned by its EXIF '
    r'orientation 8\) disagrees with the 20x14 camera of .*cameras\.txt',
  ):
    _load(out, 'train')
