"""Tests for vis.py."""

import numpy as np
import pytest

from nerfocus_jax import vis


def test_turbo_range_and_ends():
  rgb = vis.turbo(np.linspace(0, 1, 11))
  assert rgb.shape == (11, 3)
  assert np.all((rgb >= 0) & (rgb <= 1))
  # Turbo runs from blue through green to red, dark at both ends.
  low, high = vis.turbo(np.array([0.2, 0.85]))
  assert low[2] > low[0] and high[0] > high[2]
  assert rgb[0].sum() < rgb[5].sum() and rgb[-1].sum() < rgb[5].sum()


def test_colorize_depth_near_is_red_and_nan_is_black():
  depth = np.array([[2.0, 6.0], [np.nan, 4.0]])
  rgb = vis.colorize_depth(depth, near=2.0, far=6.0)
  assert rgb.shape == (2, 2, 3)
  assert rgb[0, 0, 0] > rgb[0, 0, 2]
  # Far is the dark end; in between is brighter.
  assert rgb[0, 1].sum() < rgb[1, 1].sum()
  np.testing.assert_array_equal(rgb[1, 0], 0.0)


def test_stack_images_side_by_side():
  out = vis.stack_images_side_by_side(
    [np.zeros((4, 3, 3)), np.ones((2, 5))], pad=1
  )
  assert out.shape == (4, 3 + 1 + 5, 3)
  with pytest.raises(ValueError):
    vis.stack_images_side_by_side([])
