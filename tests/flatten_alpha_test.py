"""tools/flatten_alpha.py: RGBA scenes copied with their alpha in the photos."""

import json
import os
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from nerfocus_jax import configs
from nerfocus_jax.datasets import base

sys.path.insert(0, os.path.join(configs.REPO_DIR, 'tools'))
import flatten_alpha  # noqa: E402


def test_flatten_matches_the_loaders_white_composite():
  rng = np.random.default_rng(0)
  rgba = rng.integers(0, 256, (5, 7, 4), dtype=np.uint8)
  rgba[0, 0, 3], rgba[0, 1, 3] = 0, 255
  flat = flatten_alpha.flatten(rgba)
  assert flat.shape == (5, 7, 3) and flat.dtype == np.uint8
  want = base.to_rgb(rgba.astype(np.float64) / 255, white_bkgd=True)
  # One 8-bit rounding step apart.
  np.testing.assert_allclose(flat / 255, want, atol=0.5 / 255 + 1e-12)
  np.testing.assert_array_equal(flat[0, 0], 255)
  np.testing.assert_array_equal(flat[0, 1], rgba[0, 1, :3])
  rgb = rgba[..., :3]
  assert flatten_alpha.flatten(rgb) is rgb
  with pytest.raises(ValueError, match='RGB or RGBA'):
    flatten_alpha.flatten(rgba[..., :2])


def test_flatten_scene_copies_and_marks_the_scene(tmp_path):
  src = tmp_path / 'scene'
  (src / 'train').mkdir(parents=True)
  rgba = np.zeros((4, 4, 4), np.uint8)
  rgba[:2, :, :] = (10, 20, 30, 255)
  iio.imwrite(src / 'train' / 'r_0.png', rgba)
  iio.imwrite(src / 'train' / 'r_1.png', rgba[..., :3])
  np.save(src / 'depth.npy', np.ones((4, 4), np.float32))
  (src / 'scene_info.json').write_text(json.dumps({'layout': 'blender'}))
  out = tmp_path / 'out'
  assert flatten_alpha.flatten_scene(str(src), str(out)) == 1
  flat = iio.imread(out / 'train' / 'r_0.png')
  assert flat.shape == (4, 4, 3)
  np.testing.assert_array_equal(
    flat[:2], np.broadcast_to((10, 20, 30), (2, 4, 3))
  )
  np.testing.assert_array_equal(flat[2:], 255)
  np.testing.assert_array_equal(
    iio.imread(out / 'train' / 'r_1.png'), rgba[..., :3]
  )
  np.testing.assert_array_equal(np.load(out / 'depth.npy'), 1)
  info = json.loads((out / 'scene_info.json').read_text())
  assert info == {'layout': 'blender', 'alpha_flattened': 'white'}
  # The source is untouched; an existing output or a non-scene is refused.
  assert iio.imread(src / 'train' / 'r_0.png').shape == (4, 4, 4)
  with pytest.raises(FileExistsError, match='exists'):
    flatten_alpha.flatten_scene(str(src), str(out))
  with pytest.raises(FileNotFoundError, match='scene_info.json'):
    flatten_alpha.flatten_scene(str(tmp_path / 'train'), str(tmp_path / 'x'))
