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


def _ray_batch(n, seed=0):
  rng = np.random.default_rng(seed)
  origins = rng.normal(size=(n, 3)).astype(np.float32)
  directions = rng.normal(size=(n, 3)).astype(np.float32)
  aperture = rng.uniform(0.05, 2.0, (n, 1)).astype(np.float32)
  focus = rng.uniform(0.5, 8.0, (n, 1)).astype(np.float32)
  return origins, directions, aperture, focus


def test_split_aperture_one_is_the_chief_ray():
  o, d, a, f = _ray_batch(16)
  so, sd, sa = lens.split_aperture(jax.random.PRNGKey(0), o, d, a, f, 1)
  np.testing.assert_allclose(so[:, 0], o, atol=1e-6)
  np.testing.assert_allclose(sd[:, 0], d, atol=1e-6)
  np.testing.assert_allclose(sa[:, 0], a)


@pytest.mark.parametrize('num_sub', [2, 3, 4, 8])
def test_split_aperture_sub_rays_meet_at_the_focal_point(num_sub):
  o, d, a, f = _ray_batch(32)
  so, sd, sa = lens.split_aperture(jax.random.PRNGKey(1), o, d, a, f, num_sub)
  assert so.shape == (32, num_sub, 3) and sa.shape == (32, num_sub, 1)
  focal_point = o + f * d
  np.testing.assert_allclose(
    so + f[:, None] * sd,
    np.broadcast_to(focal_point[:, None], so.shape),
    atol=2e-5,
  )
  # Offsets lie in the plane normal to the ray, and centre on it.
  offsets = np.asarray(so) - o[:, None]
  np.testing.assert_allclose(np.einsum('nkc,nc->nk', offsets, d), 0, atol=2e-5)
  np.testing.assert_allclose(offsets.mean(axis=1), 0, atol=2e-5)
  np.testing.assert_allclose(
    sa, np.broadcast_to(a[:, None] / np.sqrt(num_sub), sa.shape), rtol=1e-6
  )


@pytest.mark.parametrize('num_sub', [2, 4, 7])
def test_split_aperture_mixture_has_the_disk_second_moment(num_sub):
  """Monte Carlo: points uniform in the sub-disks spread like the whole disk.

  The union of the sub-apertures (each a disk of the returned diameter around
  its sub-ray's origin) must have the lateral covariance of the aperture
  disk, (A / 2)^2 / 4 per axis, which is what the composite cone models.
  """
  origin = np.zeros((1, 3), np.float32)
  direction = np.array([[0.3, -0.2, -1.0]], np.float32)
  aperture, focus = np.array([[1.6]], np.float32), np.array([[3.0]], np.float32)
  so, _, sa = lens.split_aperture(
    jax.random.PRNGKey(2), origin, direction, aperture, focus, num_sub
  )
  unit = direction[0] / np.linalg.norm(direction[0])
  u = np.cross(unit, [1.0, 0.0, 0.0])
  u /= np.linalg.norm(u)
  v = np.cross(unit, u)
  rng = np.random.default_rng(3)
  n = 200_000
  radius = np.sqrt(rng.uniform(size=(num_sub, n))) * float(sa[0, 0, 0]) / 2
  angle = rng.uniform(0, 2 * np.pi, (num_sub, n))
  local = np.stack([radius * np.cos(angle), radius * np.sin(angle)], -1)
  centres = np.stack([np.asarray(so[0]) @ u, np.asarray(so[0]) @ v], -1)
  points = (centres[:, None] + local).reshape(-1, 2)
  expected = (float(aperture[0, 0]) / 2) ** 2 / 4
  cov = np.cov(points.T)
  np.testing.assert_allclose(np.trace(cov) / 2, expected, rtol=0.02)
  if num_sub >= 3:
    # Two sub-apertures lie on a line: isotropic only over the random turn.
    np.testing.assert_allclose(cov, expected * np.eye(2), atol=0.02 * expected)
  np.testing.assert_allclose(points.mean(axis=0), 0, atol=0.01)


def test_split_aperture_finite_at_edge_cases():
  """A = 0, a huge aperture, focus at the camera, axis-aligned rays."""
  o = np.zeros((4, 3), np.float32)
  d = np.array(
    [[0, 0, -1], [1, 0, 0], [0.3, 0.1, -1], [1e-8, 1, 1e-8]], np.float32
  )
  a = np.array([[0.0], [1e3], [0.5], [0.5]], np.float32)
  f = np.array([[2.0], [3.0], [0.0], [1e4]], np.float32)

  def total(a, f):
    so, sd, sa = lens.split_aperture(jax.random.PRNGKey(0), o, d, a, f, 4)
    return jnp.sum(so) + jnp.sum(sd) + jnp.sum(sa)

  value, grads = jax.value_and_grad(total, argnums=(0, 1))(a, f)
  assert np.isfinite(float(value))
  for g in grads:
    assert np.all(np.isfinite(g))
  so, sd, _ = lens.split_aperture(None, o, d, a, f, 4)
  np.testing.assert_allclose(
    so[0], 0, atol=0
  )  # A = 0: every sub-ray is the ray
  np.testing.assert_allclose(sd[0], np.broadcast_to(d[0], (4, 3)), atol=0)


def test_split_aperture_rejects_zero():
  o, d, a, f = _ray_batch(2)
  with pytest.raises(ValueError, match='num_sub'):
    lens.split_aperture(None, o, d, a, f, 0)
