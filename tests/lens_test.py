"""Tests for lens.py: the thin-lens bicone, NDC conversion, blur scales."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import lens


def test_coc_radius_zero_at_focus_and_aperture_at_lens():
  np.testing.assert_allclose(lens.coc_radius(3.0, 0.4, 3.0), 0.0)
  np.testing.assert_allclose(lens.coc_radius(0.0, 0.4, 3.0), 0.2)
  # Diameter |A (l - z) / l|: grows again behind the focal plane.
  np.testing.assert_allclose(lens.coc_radius(9.0, 0.4, 3.0), 0.4)


def test_coc_diameter_pixels_formula():
  z, aperture, focus, fx = 4.0, 0.1, 2.0, 150.0
  np.testing.assert_allclose(
    lens.coc_diameter_pixels(z, aperture, focus, fx),
    aperture * abs(focus - z) / focus * fx / z,
    rtol=1e-6,
  )


def test_defocus_profile_metric():
  slope, t_focus = lens.defocus_profile(jnp.array(0.4), jnp.array(3.0))
  t = np.linspace(0, 8, 17)
  np.testing.assert_allclose(
    slope * np.abs(t - t_focus), lens.coc_radius(t, 0.4, 3.0), rtol=1e-6
  )


def _to_ndc(points, focal, width, height, near):
  """mip-NeRF's NDC map of camera-space points (an independent copy)."""
  x, y, z = points[..., 0], points[..., 1], points[..., 2]
  return np.stack(
    [
      -focal / (width / 2) * x / z,
      -focal / (height / 2) * y / z,
      1 + 2 * near / z,
    ],
    -1,
  )


@pytest.mark.parametrize('focus', [1.5, 4.0, 30.0])
def test_defocus_profile_ndc_matches_projection(focus):
  """The NDC bicone radius equals the projected metric bicone radius."""
  focal, width, height, near, aperture = 100.0, 128.0, 128.0, 1.0, 0.05
  z = np.linspace(1.2, 50.0, 40)
  r_metric = np.asarray(lens.coc_radius(z, aperture, focus))
  centre = np.stack([0 * z, 0 * z, -z], -1)
  offset = centre + np.stack([r_metric, 0 * z, 0 * z], -1)
  r_ndc_true = (
    _to_ndc(offset, focal, width, height, near)[:, 0]
    - _to_ndc(centre, focal, width, height, near)[:, 0]
  )
  # NDC ray parameter of depth z for a ray starting on the near plane.
  s = 1 - near / z
  slope, t_focus = lens.defocus_profile(
    aperture, focus, ndc_near=near, ndc_focal=2 * focal / width
  )
  np.testing.assert_allclose(
    slope * np.abs(s - t_focus), np.abs(r_ndc_true), rtol=1e-4, atol=1e-7
  )


def test_defocus_profile_ndc_off_is_metric():
  metric = lens.defocus_profile(0.3, 2.0)
  mixed = lens.defocus_profile(0.3, 2.0, ndc_near=0.0, ndc_focal=1.5)
  np.testing.assert_allclose(metric, mixed)


def test_radius_scale_matches_footprint_convolution():
  """Sampling a pixel box convolved with a kernel gives the scaled cone."""
  rng = np.random.default_rng(0)
  offsets = np.arange(-3, 4)
  weights = np.exp(-(offsets**2) / 4.0)
  weights /= weights.sum()
  kernel_var = np.sum(weights * offsets**2)
  n = 1_000_000
  x = rng.uniform(-0.5, 0.5, n) + rng.choice(offsets, n, p=weights)
  scale = float(lens.radius_scale_from_kernel_variance(kernel_var))
  r0 = 2 / np.sqrt(12)  # Base radius of a one-pixel footprint, in pixels.
  np.testing.assert_allclose((scale * r0) ** 2 / 4, x.var(), rtol=1e-2)
  np.testing.assert_allclose(lens.radius_scale_from_kernel_variance(0.0), 1)


def test_pixel_radius_scale():
  np.testing.assert_allclose(lens.pixel_radius_scale(2.0), 1.0)
  np.testing.assert_allclose(lens.pixel_radius_scale(2.0, 0.5), 0.75)
  assert float(lens.pixel_radius_scale(0.1, 0.5)) > 0


def test_fstop_to_aperture():
  np.testing.assert_allclose(lens.fstop_to_aperture(2.0, 0.05), 0.025)
  with pytest.raises(ValueError, match='f-number'):
    lens.fstop_to_aperture(0.0, 0.05)


def test_gradients_finite_at_focus():
  def fn(t, aperture, focus):
    slope, t_focus = lens.defocus_profile(aperture, focus)
    return slope * jnp.abs(t - t_focus) + lens.coc_radius(t, aperture, focus)

  grads = jax.grad(fn, argnums=(0, 1, 2))(3.0, 0.5, 3.0)
  assert all(np.isfinite(g) for g in grads)
  grads = jax.grad(fn, argnums=(0, 1, 2))(3.0, 0.0, 1e-9)
  assert all(np.isfinite(g) for g in grads)
