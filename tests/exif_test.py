"""Tests for datasets/exif.py: the EXIF orientation tag of photos.

How the loaders use it (a camera of the stored or of the turned photo) is
tested in transforms_data_test.py and colmap_data_test.py.
"""

import imageio.v3 as iio
import numpy as np
from PIL import Image
from PIL import ImageOps
import pytest
import scene_fixtures

from nerfocus_jax.datasets import exif


@pytest.mark.parametrize('orientation', range(1, 9))
def test_apply_orientation_matches_pil_exif_transpose(tmp_path, orientation):
  stored = np.random.default_rng(orientation).integers(
    0, 256, (3, 5, 3), np.uint8
  )
  path = str(tmp_path / 'photo.png')
  img = Image.fromarray(stored)
  tags = img.getexif()
  tags[exif.ORIENTATION_TAG] = orientation
  img.save(path, exif=tags)
  assert exif.read_orientation(path) == orientation
  with Image.open(path) as f:
    want = np.asarray(ImageOps.exif_transpose(f))
  got = exif.apply_orientation(stored, orientation)
  np.testing.assert_array_equal(got, want)
  # imageio reads the pixels as stored, as COLMAP does.
  np.testing.assert_array_equal(iio.imread(path), stored)


def test_read_orientation_of_a_jpeg_and_of_untagged_files(tmp_path):
  stored = scene_fixtures.gradient_image(6, 4)
  tagged = str(tmp_path / 'tagged.jpg')
  scene_fixtures.write_tagged_jpeg(tagged, stored, 6)
  assert exif.read_orientation(tagged) == 6
  plain = str(tmp_path / 'plain.png')
  iio.imwrite(plain, stored)
  assert exif.read_orientation(plain) == 1
  # A value outside 1..8 (a broken tag) is read as "as stored".
  scene_fixtures.write_tagged_jpeg(tagged, stored, 0)
  assert exif.read_orientation(tagged) == 1
  # A turn by 90 degrees swaps the axes: 6 turns clockwise.
  turned = exif.apply_orientation(stored, 6)
  assert turned.shape == (6, 4, 3)
  np.testing.assert_array_equal(turned, np.rot90(stored, -1))
