"""Tests for render.py: composite-cone frustum Gaussians and compositing."""

import cone_reference
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import cones
from nerfocus_jax import lens
from nerfocus_jax import render

LENS_MODELS = ('diameter_sum', 'variance_sum')


@pytest.mark.parametrize('lens_model', LENS_MODELS)
@pytest.mark.parametrize(
  'where', ['before', 'across', 'behind', 'at_start', 'at_end']
)
def test_monte_carlo_moments(lens_model, where):
  """Closed form against rejection sampling of the real 3D shape."""
  rng = np.random.default_rng(0)
  aperture, focus = 0.4, 3.0
  t0, t1 = {
    'before': (1.5, 2.6),
    'across': (2.2, 3.9),
    'behind': (3.4, 5.0),
    'at_start': (3.0, 4.0),
    'at_end': (2.0, 3.0),
  }[where]
  radius = 0.05
  d = np.array([0.3, -0.2, -1.0])
  slope, t_focus = (float(x) for x in lens.defocus_profile(aperture, focus))
  n = 2_000_000
  t = rng.uniform(t0, t1, n)
  r_max = cone_reference.radius_fn(
    np.array([t0, t1]), 0, radius, slope, t_focus, lens_model
  )
  r_max = r_max.max()
  xy = rng.uniform(-r_max, r_max, (n, 2))
  keep = np.hypot(xy[:, 0], xy[:, 1]) <= cone_reference.radius_fn(
    t, 0, radius, slope, t_focus, lens_model
  )
  t, xy = t[keep], xy[keep]
  # An orthonormal basis of the plane perpendicular to d.
  dn = d / np.linalg.norm(d)
  b1 = np.cross(dn, [1.0, 0, 0])
  b1 /= np.linalg.norm(b1)
  b2 = np.cross(dn, b1)
  pts = t[:, None] * d + xy[:, :1] * b1 + xy[:, 1:] * b2
  mc_mean = pts.mean(0)
  mc_cov = np.cov(pts.T)

  profile = cones.ConeProfile(
    jnp.zeros((1,)),
    jnp.array([radius]),
    jnp.array([slope]),
    jnp.array([t_focus]),
    lens_model,
  )
  (mean, cov), (_, cov_diag) = (
    render.composite_frustum_to_gaussian(
      jnp.array(d, jnp.float32),
      jnp.array([t0]),
      jnp.array([t1]),
      profile,
      diag=diag,
    )
    for diag in (False, True)
  )
  np.testing.assert_allclose(mean[0], mc_mean, atol=2e-3, rtol=0)
  scale = np.abs(mc_cov).max()
  np.testing.assert_allclose(cov[0], mc_cov, atol=1e-2 * scale, rtol=0)
  # The diagonal path equals the diagonal of the full covariance.
  np.testing.assert_allclose(cov_diag[0], np.diag(cov[0]), rtol=1e-5)


@pytest.mark.parametrize('diag', [True, False])
@pytest.mark.parametrize('lens_model', LENS_MODELS)
def test_zero_aperture_is_mipnerf_cone(diag, lens_model):
  rng = np.random.default_rng(1)
  n = 64
  d = jnp.array(rng.normal(size=(n, 3)), jnp.float32)
  t = np.sort(rng.uniform(0.1, 10, (n, 9)), axis=-1)
  t0, t1 = jnp.array(t[:, :-1]), jnp.array(t[:, 1:])
  radii = jnp.array(rng.uniform(1e-3, 0.1, (n, 1)), jnp.float32)
  zeros = jnp.zeros((n, 1))
  profile = cones.ConeProfile(zeros, radii, zeros, zeros + 2.0, lens_model)
  ours = render.composite_frustum_to_gaussian(d, t0, t1, profile, diag)
  ref = render.conical_frustum_to_gaussian(d, t0, t1, radii, diag)
  for a, b in zip(ours, ref, strict=True):
    np.testing.assert_allclose(a, b, rtol=2e-6, atol=1e-7)


def _cylinder_to_gaussian(
  d: jax.Array, t0: jax.Array, t1: jax.Array, radius: jax.Array, diag: bool
) -> tuple[jax.Array, jax.Array]:
  """mip-NeRF's cylinder of constant radius between t0 and t1 (the reference).

  Args:
    d: [..., 3] ray direction.
    t0: [..., n] interval starts.
    t1: [..., n] interval ends.
    radius: [..., 1] cylinder radius.
    diag: diagonal covariance only.

  Returns:
    means and covs as lift_gaussian.
  """
  t_mean = (t0 + t1) / 2
  r_var = radius**2 / 4
  t_var = (t1 - t0) ** 2 / 12
  return render.lift_gaussian(
    d, t_mean, t_var, jnp.broadcast_to(r_var, t0.shape), diag
  )


@pytest.mark.parametrize('diag', [True, False])
def test_zero_aperture_is_mipnerf_cylinder(diag):
  rng = np.random.default_rng(2)
  n = 32
  d = jnp.array(rng.normal(size=(n, 3)), jnp.float32)
  tdist = jnp.array(np.sort(rng.uniform(0.1, 10, (n, 9)), axis=-1))
  origins = jnp.array(rng.normal(size=(n, 3)), jnp.float32)
  radii = jnp.array(rng.uniform(1e-3, 0.1, (n, 1)), jnp.float32)
  zeros = jnp.zeros((n, 1))
  profile = cones.cone_profile(radii, zeros, zeros + 1, 'cylinder')
  ours = render.cast_rays(tdist, origins, d, profile, diag)
  means, covs = _cylinder_to_gaussian(
    d, tdist[:, :-1], tdist[:, 1:], radii, diag
  )
  np.testing.assert_allclose(ours[0], means + origins[:, None], rtol=1e-6)
  np.testing.assert_allclose(ours[1], covs, rtol=2e-6, atol=1e-8)


def _frustum_loss(t0, t1, radius, aperture, focus, lens_model, diag):
  slope, t_focus = lens.defocus_profile(aperture, focus)
  d = jnp.array([0.2, 0.1, -1.0])
  profile = cones.ConeProfile(
    jnp.zeros((1,)), radius[None], slope[None], t_focus[None], lens_model
  )
  means, covs = render.composite_frustum_to_gaussian(
    d, t0[None], t1[None], profile, diag
  )
  return jnp.sum(means) + jnp.sum(covs)


@pytest.mark.parametrize('diag', [True, False])
@pytest.mark.parametrize('lens_model', LENS_MODELS)
@pytest.mark.parametrize(
  'case',
  [
    ('t0_at_focus', 3.0, 3.5, 0.01, 0.5, 3.0),
    ('t1_at_focus', 2.5, 3.0, 0.01, 0.5, 3.0),
    ('zero_aperture', 2.5, 3.0, 0.01, 0.0, 3.0),
    ('zero_width', 3.0, 3.0, 0.01, 0.5, 3.0),
    ('zero_radius_zero_aperture', 2.5, 3.0, 0.0, 0.0, 3.0),
    ('tiny', 1e-10, 2e-10, 1e-10, 1e-10, 1.5e-10),
    ('huge', 1e9, 2e9, 1e-3, 1e3, 1.5e9),
    ('huge_aperture', 2.0, 3.0, 1e-3, 1e4, 2.5),
  ],
  ids=lambda c: c[0],
)
def test_finite_output_and_gradient(case, lens_model, diag):
  _, *values = case
  args = [jnp.float32(v) for v in values]
  fn = jax.jit(
    jax.value_and_grad(_frustum_loss, argnums=(0, 1, 2, 3, 4)),
    static_argnums=(5, 6),
  )
  value, grads = fn(*args, lens_model, diag)
  assert np.isfinite(value)
  for g in grads:
    assert np.isfinite(g), grads


def test_jit_and_vmap_match():
  rng = np.random.default_rng(3)
  n = 16
  tdist = jnp.array(np.sort(rng.uniform(1, 6, (n, 5)), axis=-1), jnp.float32)
  origins = jnp.array(rng.normal(size=(n, 3)), jnp.float32)
  dirs = jnp.array(rng.normal(size=(n, 3)), jnp.float32)
  radii = jnp.array(rng.uniform(1e-3, 1e-2, (n, 1)), jnp.float32)
  slope, t_focus = lens.defocus_profile(
    jnp.full((n, 1), 0.3), jnp.full((n, 1), 3.0)
  )

  def fn(tdist, origins, dirs, radii, slope, t_focus):
    profile = cones.cone_profile(radii, slope, t_focus)
    return render.cast_rays(tdist, origins, dirs, profile, diag=True)

  eager = fn(tdist, origins, dirs, radii, slope, t_focus)
  jitted = jax.jit(fn)(tdist, origins, dirs, radii, slope, t_focus)
  vmapped = jax.vmap(fn)(tdist, origins, dirs, radii, slope, t_focus)
  for a, b, c in zip(eager, jitted, vmapped, strict=True):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(a, c, rtol=1e-6, atol=1e-7)


def test_volume_rendering_matches_quadrature():
  """Compositing converges to a fine quadrature of an analytic field."""

  def sigma(t):
    return 3.0 * np.exp(-((t - 3.0) ** 2) / 0.1) + 0.2

  def color(t):
    return np.stack([np.sin(t) ** 2, t / 6.0, np.exp(-t)], -1)

  t_fine = np.linspace(2.0, 6.0, 400_001)
  dt = t_fine[1] - t_fine[0]
  optical = np.concatenate([[0.0], np.cumsum(sigma(t_fine[:-1])) * dt])
  trans = np.exp(-optical)
  integrand = (trans * sigma(t_fine))[:, None] * color(t_fine)
  ref_rgb = np.trapezoid(integrand, t_fine, axis=0)
  ref_acc = 1 - trans[-1]

  tdist = jnp.linspace(2.0, 6.0, 4097)[None]
  mids = 0.5 * (tdist[:, 1:] + tdist[:, :-1])
  out = render.volumetric_rendering(
    jnp.array(color(np.asarray(mids)), jnp.float32),
    jnp.array(sigma(np.asarray(mids)), jnp.float32),
    tdist,
    jnp.array([[0.0, 0.0, -1.0]]),
    background=0.0,
  )
  np.testing.assert_allclose(out['rgb'][0], ref_rgb, atol=2e-4)
  np.testing.assert_allclose(out['acc'][0], ref_acc, atol=2e-4)
  white = render.volumetric_rendering(
    jnp.array(color(np.asarray(mids)), jnp.float32),
    jnp.array(sigma(np.asarray(mids)), jnp.float32),
    tdist,
    jnp.array([[0.0, 0.0, -1.0]]),
    background=1.0,
  )
  np.testing.assert_allclose(
    white['rgb'][0], ref_rgb + (1 - ref_acc), atol=2e-4
  )


def test_alpha_weights_delta():
  """One huge density gives one-hot weights and depth at that interval."""
  density = jnp.array([[0.0, 0.0, 1e10, 0.0, 5.0]])
  tdist = jnp.linspace(1.0, 6.0, 6)[None]
  out = render.volumetric_rendering(
    jnp.ones((1, 5, 3)), density, tdist, jnp.array([[0, 0, -1.0]]), 1.0
  )
  np.testing.assert_allclose(out['weights'][0], [0, 0, 1, 0, 0], atol=1e-6)
  np.testing.assert_allclose(out['depth'][0], 3.5, atol=1e-5)
  np.testing.assert_allclose(out['acc'][0], 1.0, atol=1e-6)


def test_empty_ray_depth_is_far():
  out = render.volumetric_rendering(
    jnp.ones((1, 4, 3)),
    jnp.zeros((1, 4)),
    jnp.linspace(2.0, 6.0, 5)[None],
    jnp.array([[0, 0, -1.0]]),
    1.0,
  )
  np.testing.assert_allclose(out['depth'][0], 6.0)
  np.testing.assert_allclose(out['rgb'][0], [1, 1, 1])


@pytest.mark.parametrize('scale', [1e-10, 1e-5, 1.0, 1e5, 1e10])
def test_alpha_weights_finite(scale):
  density = jnp.array([[0.0, 1.0, 2.0, 3.0]]) * scale
  tdist = jnp.linspace(1.0, 2.0, 5)[None]

  def loss(density):
    w, _ = render.compute_alpha_weights(density, tdist, jnp.ones((1, 3)))
    return jnp.sum(w)

  value, grad = jax.value_and_grad(loss)(density)
  assert np.isfinite(value) and np.all(np.isfinite(grad))


def test_bounding_weights_bound_every_density_between():
  """Alpha from the upper bound and transmittance from the lower bound the
  weights of any density between them; equal bounds give the weights."""
  rng = np.random.default_rng(5)
  tdist = jnp.asarray(np.sort(rng.uniform(2, 6, (50, 17)), -1), jnp.float32)
  dirs = jnp.asarray(rng.normal(size=(50, 3)), jnp.float32)
  low = rng.exponential(0.5, (50, 16)) * rng.binomial(1, 0.5, (50, 16))
  high = low + rng.exponential(2.0, (50, 16))
  bound = render.bounding_weights(
    jnp.asarray(high, jnp.float32), jnp.asarray(low, jnp.float32), tdist, dirs
  )
  for frac in rng.uniform(size=(20, 50, 16)):
    density = jnp.asarray(low + frac * (high - low), jnp.float32)
    w, _ = render.compute_alpha_weights(density, tdist, dirs)
    assert np.all(np.asarray(w) <= np.asarray(bound) + 1e-6)
  same = jnp.asarray(high, jnp.float32)
  w, _ = render.compute_alpha_weights(same, tdist, dirs)
  np.testing.assert_array_equal(
    render.bounding_weights(same, same, tdist, dirs), w
  )


def test_background_colour_fills_the_remaining_transmittance():
  """A [3] or per-ray [..., 3] background adds (1 - acc) times itself."""
  rng = np.random.default_rng(0)
  rgb = jnp.asarray(rng.uniform(size=(4, 6, 3)), jnp.float32)
  density = jnp.asarray(rng.uniform(0, 0.5, size=(4, 6)), jnp.float32)
  tdist = jnp.broadcast_to(jnp.linspace(2.0, 6.0, 7), (4, 7))
  dirs = jnp.broadcast_to(jnp.array([0.0, 0.0, -1.0]), (4, 3))
  black = render.volumetric_rendering(rgb, density, tdist, dirs, 0.0)
  for background in (
    jnp.array([0.2, 0.5, 0.9]),
    jnp.asarray(rng.uniform(size=(4, 3))),
  ):
    out = render.volumetric_rendering(rgb, density, tdist, dirs, background)
    np.testing.assert_allclose(
      out['rgb'],
      black['rgb'] + (1 - black['acc'][:, None]) * background,
      atol=1e-6,
    )
    np.testing.assert_array_equal(out['acc'], black['acc'])
