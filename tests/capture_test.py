"""Tests for datasets/capture.py: what the capture layouts share.

The loaders that use it (transforms.json, COLMAP) are tested on exported
scenes in transforms_data_test.py and colmap_data_test.py.
"""

import numpy as np
import pytest

from nerfocus_jax import configs
from nerfocus_jax.datasets import capture


def test_render_path_spirals_forward_facing_captures():
  # A 3x3 grid of cameras looking down -z of a world whose frame is rotated
  # and shifted: the spiral stays near the cameras, looking the same way.
  rot = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
  rot *= np.sign(np.linalg.det(rot))
  shift = np.array([3.0, -1.0, 2.0])
  c2ws = []
  for x in (-0.2, 0.0, 0.2):
    for y in (-0.1, 0.0, 0.1):
      c2ws.append(
        np.concatenate([rot, (rot @ [x, y, 0.0] + shift)[:, None]], 1)
      )
  path = capture.capture_render_path(np.stack(c2ws), 2.0, 8.0, 10)
  assert path.shape == (10, 3, 4) and np.all(np.isfinite(path))
  assert np.abs(path[:, :, 3] - shift).max() < 1.0
  assert np.min(-path[:, :, 2] @ -rot[:, 2]) > np.cos(np.deg2rad(20))


def _ring_cameras(num=8, dist=4.0):
  """[num, 3, 4] cameras on a horizontal ring, all looking at the origin."""
  c2ws = []
  for angle in np.linspace(0.0, 2.0 * np.pi, num, endpoint=False):
    back = np.array([np.cos(angle), np.sin(angle), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(up, back)
    c2ws.append(np.stack([right, up, back, dist * back], axis=1))
  return np.stack(c2ws)


def test_scene_bounds_from_points_else_from_cameras():
  c2ws = _ring_cameras()
  intrinsics = np.tile([50.0, 50.0, 50.0, 50.0], (c2ws.shape[0], 1))
  from_cameras = capture.scene_bounds(c2ws, intrinsics, (100, 100), None, 'x')
  assert from_cameras.rule == 'cameras'
  np.testing.assert_allclose([from_cameras.near, from_cameras.far], [2, 6])
  # No camera sees the point (far above them): the cameras decide.
  unseen = capture.scene_bounds(
    c2ws, intrinsics, (100, 100), np.array([[0.0, 0.0, 100.0]]), 'x'
  )
  assert unseen.rule == 'cameras'
  points = np.random.default_rng(0).uniform(-0.5, 0.5, (200, 3))
  from_points = capture.scene_bounds(c2ws, intrinsics, (100, 100), points, 'x')
  assert from_points.rule == 'points'
  assert 3.0 < from_points.near < 4.0 < from_points.far < 5.5


def test_reject_ndc_names_the_llff_layout():
  capture.reject_ndc(configs.Config(dataset_loader='colmap'))
  config = configs.Config(dataset_loader='colmap', use_ndc=True)
  with pytest.raises(ValueError, match='only supported for LLFF scenes'):
    capture.reject_ndc(config)
