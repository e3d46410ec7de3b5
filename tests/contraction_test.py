"""Tests for contraction.py against float64 NumPy and autodiff references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import contraction


def _np_contract(x):
  """mip-NeRF 360 Eq. 10 in float64 NumPy, written directly."""
  x = np.asarray(x, np.float64)
  r = np.linalg.norm(x, axis=-1, keepdims=True)
  with np.errstate(divide='ignore', invalid='ignore'):
    out = (2 - 1 / r) * x / r
  return np.where(r <= 1, x, out)


def _points(seed, n=200):
  """Points at radii from 0.01 to 100, in random directions."""
  rng = np.random.default_rng(seed)
  d = rng.normal(size=(n, 3))
  d /= np.linalg.norm(d, axis=-1, keepdims=True)
  return d * np.geomspace(1e-2, 1e2, n)[:, None]


def test_contract_matches_numpy_reference():
  x = _points(0)
  np.testing.assert_allclose(
    contraction.contract(jnp.asarray(x, jnp.float32)),
    _np_contract(x),
    rtol=1e-6,
    atol=1e-6,
  )


def test_identity_inside_the_unit_ball_and_inside_radius_two():
  x = _points(1)
  z = np.asarray(contraction.contract(jnp.asarray(x, jnp.float32)))
  inside = np.linalg.norm(x, axis=-1) <= 1
  np.testing.assert_array_equal(z[inside], np.float32(x[inside]))
  far = np.array([[1e10, 0, 0], [-3e9, 4e9, 0], [1, 2, 2]], np.float32)
  radii = np.linalg.norm(contraction.contract(far), axis=-1)
  assert np.all(radii <= 2) and np.all(np.linalg.norm(z, axis=-1) < 2 + 1e-6)
  np.testing.assert_allclose(radii, [2.0, 2.0, 2 - 1 / 3], rtol=1e-6)


def test_jacobian_and_determinant_match_autodiff_in_float64():
  x = _points(2, 60)
  with jax.enable_x64(True):
    x64 = jnp.asarray(x, jnp.float64)
    autodiff = jax.vmap(jax.jacfwd(contraction.contract))(x64)
    closed = contraction.contract_jacobian(x64)
    np.testing.assert_allclose(closed, autodiff, rtol=1e-12, atol=1e-12)
    det = np.abs(np.linalg.det(np.asarray(autodiff)))
    np.testing.assert_allclose(
      contraction.contract_scale_factor(x64), det ** (1 / 3), rtol=1e-12
    )
    # The closed form of the task: det = (2 r - 1)^2 / r^6 outside the ball.
    r = np.linalg.norm(x, axis=-1)
    out = r > 1
    np.testing.assert_allclose(
      det[out], (2 * r[out] - 1) ** 2 / r[out] ** 6, rtol=1e-12
    )


def test_jacobian_matches_central_differences():
  x = _points(3, 40)
  h = 1e-6
  with jax.enable_x64(True):
    fd = np.stack(
      [
        (_np_contract(x + h * e) - _np_contract(x - h * e)) / (2 * h)
        for e in np.eye(3)
      ],
      axis=-1,
    )
    # Away from the sphere, where the second derivative jumps.
    far_from_sphere = np.abs(np.linalg.norm(x, axis=-1) - 1) > 1e-3
    closed = np.asarray(contraction.contract_jacobian(jnp.asarray(x)))
  np.testing.assert_allclose(
    closed[far_from_sphere], fd[far_from_sphere], rtol=1e-6, atol=1e-8
  )


def test_jacobian_eigenvalues():
  r = 3.0
  x = jnp.array([0.0, r, 0.0], jnp.float32)
  eig = np.sort(
    np.linalg.eigvalsh(np.asarray(contraction.contract_jacobian(x)))
  )
  np.testing.assert_allclose(
    eig, [1 / r**2, (2 * r - 1) / r**2, (2 * r - 1) / r**2], rtol=1e-6
  )


def test_pushed_gaussians_match_jacobian_sandwich_in_float64():
  rng = np.random.default_rng(4)
  means = _points(4, 50)
  covs = rng.uniform(0.01, 2.0, size=(50, 3))
  with jax.enable_x64(True):
    jac = np.asarray(jax.vmap(jax.jacfwd(contraction.contract))(means))
    full = np.einsum('nij,nj,nkj->nik', jac, covs, jac)
    got_means, got_covs = contraction.contract_gaussians(
      jnp.asarray(means), jnp.asarray(covs)
    )
  np.testing.assert_allclose(got_means, _np_contract(means), rtol=1e-12)
  np.testing.assert_allclose(
    got_covs, np.diagonal(full, axis1=-2, axis2=-1), rtol=1e-10
  )


@pytest.mark.parametrize('radius', [0.5, 1.5, 4.0, 30.0])
def test_pushed_gaussians_match_monte_carlo(radius):
  """Small Gaussians: contracted samples' mean and variance match."""
  rng = np.random.default_rng(5)
  mean = np.array([0.6, -0.48, 0.64]) * radius
  std = 1e-3 * radius * np.array([1.0, 2.0, 0.5])
  samples = mean + std * rng.normal(size=(200_000, 3))
  z = _np_contract(samples)
  got_mean, got_cov = contraction.contract_gaussians(
    jnp.asarray(mean, jnp.float32), jnp.asarray(std**2, jnp.float32)
  )
  scale = np.sqrt(np.var(z, axis=0))
  np.testing.assert_allclose(got_mean, z.mean(0), atol=0.01 * scale.max())
  np.testing.assert_allclose(got_cov, np.var(z, axis=0), rtol=0.03)
  # The isotropic scale: the cube root of the contracted covariance volume,
  # det(J diag(v) J^T)^(1/6) = |det J|^(1/3) (prod std)^(1/3).
  iso = np.prod(std) ** (1 / 3)
  _, got_scale = contraction.contract_points_and_scales(
    jnp.asarray(mean, jnp.float32), jnp.asarray(iso, jnp.float32)
  )
  mc_volume = np.linalg.det(np.cov(z.T)) ** (1 / 6)
  np.testing.assert_allclose(got_scale, mc_volume, rtol=0.02)


def _sum_of_outputs(x, covs):
  means, pushed = contraction.contract_gaussians(x, covs)
  points, scales = contraction.contract_points_and_scales(x, covs[..., 0])
  return (
    jnp.sum(means)
    + jnp.sum(pushed)
    + jnp.sum(points)
    + jnp.sum(scales)
    + jnp.sum(contraction.contract_scale_factor(x))
  )


@pytest.mark.parametrize(
  'point',
  [
    (0.0, 0.0, 0.0),
    (1.0, 0.0, 0.0),
    (0.6, 0.0, 0.8),
    (1e-10, -1e-10, 0.0),
    (1e10, 0.0, 0.0),
    (-3e9, 4e9, 1e9),
  ],
)
@pytest.mark.parametrize('cov', [1e-10, 1.0, 1e10])
def test_finite_outputs_and_gradients(point, cov):
  x = jnp.asarray(point, jnp.float32)
  covs = jnp.full((3,), cov, jnp.float32)
  fn = jax.jit(jax.value_and_grad(_sum_of_outputs, argnums=(0, 1)))
  value, (gx, gc) = fn(x, covs)
  assert np.isfinite(float(value))
  assert np.all(np.isfinite(gx)) and np.all(np.isfinite(gc))


def test_continuous_across_the_sphere():
  u = np.array([0.0, 0.6, 0.8])
  for fn in (
    contraction.contract,
    contraction.contract_jacobian,
    contraction.contract_scale_factor,
  ):
    below = fn(jnp.asarray(u * (1 - 1e-6), jnp.float32))
    above = fn(jnp.asarray(u * (1 + 1e-6), jnp.float32))
    np.testing.assert_allclose(below, above, atol=1e-5)


def test_batch_polymorphic_and_jit():
  x = jnp.asarray(_points(6, 24).reshape(2, 3, 4, 3), jnp.float32)
  covs = jnp.ones_like(x)
  means, pushed = jax.jit(contraction.contract_gaussians)(x, covs)
  flat_means, flat_pushed = contraction.contract_gaussians(
    x.reshape(-1, 3), covs.reshape(-1, 3)
  )
  np.testing.assert_allclose(means.reshape(-1, 3), flat_means, rtol=1e-6)
  np.testing.assert_allclose(pushed.reshape(-1, 3), flat_pushed, rtol=1e-6)
  assert contraction.contract_scale_factor(x).shape == (2, 3, 4)


def test_unknown_contraction_raises():
  contraction.check_contraction('none')
  with pytest.raises(ValueError, match="'none', 'mipnerf360'"):
    contraction.check_contraction('zipnerf')
