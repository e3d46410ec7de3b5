"""Tests for lens_units.py: photographic lens settings in scene units."""

import json
import math
import os

import numpy as np
import pytest

from nerfocus_jax import configs
from nerfocus_jax import lens
from nerfocus_jax import lens_units

DEMO_SCENE = os.path.join(configs.REPO_DIR, 'data', 'demo_blender')


def demo_camera():
  """The demo scene's test camera: (focal length px, width px)."""
  with open(os.path.join(DEMO_SCENE, 'transforms_test.json')) as f:
    angle_x = json.load(f)['camera_angle_x']
  with open(os.path.join(DEMO_SCENE, 'scene_info.json')) as f:
    width = json.load(f)['width']
  return 0.5 * width / math.tan(0.5 * angle_x), width


def thin_lens_coc_mm(fstop, focal_mm, focus_m, object_m):
  """The textbook thin-lens circle of confusion on the sensor, mm.

  c = (f / N) f / (s - f) |d - s| / d, everything in mm.
  """
  s, d = 1000.0 * focus_m, 1000.0 * object_m
  return (focal_mm / fstop) * focal_mm / (s - focal_mm) * abs(d - s) / d


def test_focal_length_from_fov_is_the_demo_scenes_lens():
  focal_px, width = demo_camera()
  # tools/make_scene.py: a 50 mm lens on a 36 mm wide sensor.
  assert lens_units.focal_length_mm_from_fov(focal_px, width) == (
    pytest.approx(50.0, rel=1e-6)
  )
  # Independent of the resolution (Config.factor halves both).
  assert lens_units.focal_length_mm_from_fov(
    focal_px / 2, width / 2
  ) == pytest.approx(50.0, rel=1e-6)
  assert lens_units.focal_length_mm_from_fov(
    focal_px, width, 24.0
  ) == pytest.approx(50.0 * 24 / 36, rel=1e-6)
  with pytest.raises(ValueError, match='must be > 0'):
    lens_units.focal_length_mm_from_fov(100.0, 128, 0.0)


@pytest.mark.parametrize('units_per_metre', [1.0, 0.25, 40.0])
@pytest.mark.parametrize('width', [None, 6000])
def test_f2_50mm_at_1m_blurs_a_4m_background_as_a_thin_lens(
  units_per_metre, width
):
  """f/2, 50 mm, focus 1 m, background 3 m behind it: the thin lens's CoC.

  At the demo scene's capture resolution (128 px across a 36 mm sensor)
  and at a 24-megapixel full-frame one (6000 px).
  """
  if width is None:
    focal_px, width = demo_camera()
  else:
    focal_px = width * 50.0 / 36.0
  focal_mm = lens_units.focal_length_mm_from_fov(focal_px, width)
  pitch_mm = 36.0 / width
  expected_px = thin_lens_coc_mm(2.0, focal_mm, 1.0, 4.0) / pitch_mm

  photo = lens_units.PhotoLens(focal_mm, 'test', units_per_metre)
  focus = float(photo.metres_to_units(1.0, 'focus'))
  aperture = photo.aperture(2.0, focus, 'f/2')
  got_px = lens.coc_diameter_pixels(
    4.0 * units_per_metre, aperture, focus, focal_px
  )
  np.testing.assert_allclose(got_px, expected_px, rtol=1e-5)
  # The plain A = f / N (Blender's aperture_fstop) blurs (s - f) / s as
  # much: 5 % less at 1 m and 50 mm.
  plain = lens.fstop_to_aperture(2.0, photo.focal_length_units('f'))
  plain_px = lens.coc_diameter_pixels(
    4.0 * units_per_metre, plain, focus, focal_px
  )
  np.testing.assert_allclose(plain_px / expected_px, 0.95, rtol=1e-5)


def test_thin_lens_aperture_formula_and_inverse():
  focus = np.array([0.1, 1.0, 10.0])
  aperture = lens_units.fstop_to_thin_lens_aperture(2.0, 0.05, focus)
  np.testing.assert_allclose(aperture, 0.025 * focus / (focus - 0.05))
  # Towards infinity it is f / N.
  np.testing.assert_allclose(
    lens_units.fstop_to_thin_lens_aperture(2.0, 0.05, 1e9), 0.025, rtol=1e-9
  )
  np.testing.assert_allclose(
    lens_units.thin_lens_aperture_to_fstop(aperture, 0.05, focus), 2.0
  )
  assert lens_units.thin_lens_aperture_to_fstop(0.0, 0.05, 1.0) == np.inf
  assert np.isnan(lens_units.thin_lens_aperture_to_fstop(0.1, 0.05, 0.04))
  with pytest.raises(ValueError, match='not beyond the focal length'):
    lens_units.fstop_to_thin_lens_aperture(2.0, 0.05, 0.05)
  with pytest.raises(ValueError, match='must be > 0'):
    lens_units.fstop_to_thin_lens_aperture(0.0, 0.05, 1.0)


def test_photo_lens_units_and_round_trip():
  photo = lens_units.PhotoLens(50.0, 'test', units_per_metre=0.25)
  assert photo.has_scale
  np.testing.assert_allclose(photo.metres_to_units(4.0, 'x'), 1.0)
  np.testing.assert_allclose(photo.units_to_metres(1.0), 4.0)
  np.testing.assert_allclose(photo.focal_length_units('x'), 0.0125)
  np.testing.assert_allclose(
    photo.aperture(4.0, 0.5, 'x', focal_length_mm=100.0),
    0.025 / 4 * 0.5 / (0.5 - 0.025),
  )
  focus = np.array([0.5, 1.0, 3.0])
  np.testing.assert_allclose(
    photo.fstop(photo.aperture(2.8, focus, 'x'), focus), 2.8
  )


def test_photo_lens_errors_are_one_line():
  photo = lens_units.PhotoLens(50.0, 'test')
  assert not photo.has_scale
  with pytest.raises(ValueError) as info:
    photo.aperture(2.0, 1.0, '--fstop without --focal_length')
  message = str(info.value)
  assert '\n' not in message
  assert message.startswith('--fstop without --focal_length is in ')
  assert 'give --units_per_metre' in message
  with pytest.raises(ValueError, match='--focus_distance_m is in photo'):
    photo.metres_to_units(1.0, '--focus_distance_m')
  with pytest.raises(ValueError, match='--units_per_metre must be > 0'):
    lens_units.PhotoLens(50.0, 'test', units_per_metre=0.0)
  with pytest.raises(ValueError, match=r'must be > 0 mm.*--focal_length_mm'):
    lens_units.PhotoLens(-1.0, '--focal_length_mm', units_per_metre=1.0)
