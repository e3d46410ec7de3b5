"""Tests for render.py: composite-cone frustum Gaussians and compositing."""

import functools

from hypothesis import given
from hypothesis import settings
from hypothesis import strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import lens
from nerfocus_jax import render

LENS_MODELS = ('diameter_sum', 'variance_sum')
GL_NODES, GL_WEIGHTS = np.polynomial.legendre.leggauss(12)


def radius_fn(t, p0, p1, slope, t_focus, lens_model):
  """Composite-cone radius at t (float64 NumPy)."""
  p = p0 + p1 * t
  e = slope * np.abs(t - t_focus)
  if lens_model == 'diameter_sum':
    return p + e
  return np.sqrt(p**2 + e**2)


def ref_moments(t0, t1, p0, p1, slope, t_focus, lens_model):
  """Float64 Gauss-Legendre reference of the frustum moments.

  Each piece between t0, t_focus and t1 has a polynomial r^2 and r^4 (degree
  <= 4 and 8 times t^2), which 12-point Gauss-Legendre integrates exactly.
  """
  t0, t1, p0, p1, slope, t_focus = (
    np.float64(x) for x in (t0, t1, p0, p1, slope, t_focus)
  )
  c = 0.5 * (t0 + t1)
  cuts = [t0, t1]
  if t0 < t_focus < t1:
    cuts = [t0, t_focus, t1]
  m0 = m1 = m2 = j = 0.0
  for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
    half = 0.5 * (hi - lo)
    t = lo + half * (GL_NODES + 1)
    w = GL_WEIGHTS * half
    r2 = radius_fn(t, p0, p1, slope, t_focus, lens_model) ** 2
    m0 += np.sum(w * r2)
    m1 += np.sum(w * (t - c) * r2)
    m2 += np.sum(w * (t - c) ** 2 * r2)
    j += np.sum(w * r2**2)
  mean = c + m1 / m0
  var = m2 / m0 - (m1 / m0) ** 2
  return mean, var, j / (4 * m0)


def moments32(t0, t1, p0, p1, slope, t_focus, lens_model):
  as32 = functools.partial(jnp.asarray, dtype=jnp.float32)
  out = render.composite_frustum_moments(
    as32([t0]),
    as32([t1]),
    as32([p0]),
    as32([p1]),
    as32([slope]),
    as32([t_focus]),
    lens_model,
  )
  return [float(x[0]) for x in out]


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
  r_max = radius_fn(np.array([t0, t1]), 0, radius, slope, t_focus, lens_model)
  r_max = r_max.max()
  xy = rng.uniform(-r_max, r_max, (n, 2))
  keep = np.hypot(xy[:, 0], xy[:, 1]) <= radius_fn(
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

  mean, cov = render.composite_frustum_to_gaussian(
    jnp.array(d, jnp.float32),
    jnp.array([t0]),
    jnp.array([t1]),
    jnp.zeros((1,)),
    jnp.array([radius]),
    jnp.array([slope]),
    jnp.array([t_focus]),
    diag=False,
    lens_model=lens_model,
  )
  np.testing.assert_allclose(mean[0], mc_mean, atol=2e-3, rtol=0)
  scale = np.abs(mc_cov).max()
  np.testing.assert_allclose(cov[0], mc_cov, atol=1e-2 * scale, rtol=0)
  # The diagonal path equals the diagonal of the full covariance.
  _, cov_diag = render.composite_frustum_to_gaussian(
    jnp.array(d, jnp.float32),
    jnp.array([t0]),
    jnp.array([t1]),
    jnp.zeros((1,)),
    jnp.array([radius]),
    jnp.array([slope]),
    jnp.array([t_focus]),
    diag=True,
    lens_model=lens_model,
  )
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
  ours = render.composite_frustum_to_gaussian(
    d, t0, t1, zeros, radii, zeros, zeros + 2.0, diag, lens_model
  )
  ref = render.conical_frustum_to_gaussian(d, t0, t1, radii, diag)
  for a, b in zip(ours, ref, strict=True):
    np.testing.assert_allclose(a, b, rtol=2e-6, atol=1e-7)


@pytest.mark.parametrize('diag', [True, False])
def test_zero_aperture_is_mipnerf_cylinder(diag):
  rng = np.random.default_rng(2)
  n = 32
  d = jnp.array(rng.normal(size=(n, 3)), jnp.float32)
  tdist = jnp.array(np.sort(rng.uniform(0.1, 10, (n, 9)), axis=-1))
  origins = jnp.array(rng.normal(size=(n, 3)), jnp.float32)
  radii = jnp.array(rng.uniform(1e-3, 0.1, (n, 1)), jnp.float32)
  zeros = jnp.zeros((n, 1))
  ours = render.cast_rays(
    tdist, origins, d, radii, zeros, zeros + 1, 'cylinder', diag
  )
  means, covs = render.cylinder_to_gaussian(
    d, tdist[:, :-1], tdist[:, 1:], radii, diag
  )
  np.testing.assert_allclose(ours[0], means + origins[:, None], rtol=1e-6)
  np.testing.assert_allclose(ours[1], covs, rtol=2e-6, atol=1e-8)


EDGE_CASES = {
  # Each case is t0, t1, radius, aperture and focus distance.
  'far_thin': (1e4, 1e4 * (1 + 1e-4), 1e-3, 0.0, 3.0),
  'far_thin_defocus': (1e4, 1e4 * (1 + 1e-4), 1e-3, 0.5, 3.0),
  'far_straddle_focus': (1e4 - 0.3, 1e4 + 0.7, 1e-3, 0.5, 1e4),
  'mid_straddle_focus': (2.9, 3.1, 1e-3, 0.5, 3.0),
  'focus_at_near': (2.0, 2.05, 1e-3, 0.5, 2.0),
  'focus_at_far': (5.95, 6.0, 1e-3, 0.5, 6.0),
  'huge_aperture': (2.0, 2.1, 1e-3, 40.0, 3.0),
  'huge_aperture_straddle': (2.95, 3.05, 1e-3, 40.0, 3.0),
  'focus_near_camera': (2.0, 2.1, 1e-3, 0.5, 1e-2),
  'thin_near_focus': (3.0 - 1e-4, 3.0 + 2e-4, 1e-3, 0.5, 3.0),
  'zero_radius_defocus': (2.0, 4.0, 0.0, 0.5, 3.0),
  'wide_from_zero': (0.0, 5.0, 1e-2, 1.0, 3.0),
}


@pytest.mark.parametrize('lens_model', LENS_MODELS)
@pytest.mark.parametrize('case', sorted(EDGE_CASES))
def test_float32_matches_float64(case, lens_model):
  t0, t1, radius, aperture, focus = EDGE_CASES[case]
  t0, t1 = np.float32(t0), np.float32(t1)
  slope = np.float32(aperture) / (2 * np.float32(focus))
  ref = ref_moments(t0, t1, 0.0, radius, slope, focus, lens_model)
  got = moments32(t0, t1, 0.0, radius, slope, focus, lens_model)
  names = ('t_mean', 't_var', 'r_var')
  for name, g, r in zip(names, got, ref, strict=True):
    assert abs(g - r) <= 1e-4 * abs(r), (name, g, r)


def test_naive_formula_breaks_where_ours_holds():
  """mip-NeRF's naive closed form fails for thin far frustums; ours not."""
  t0, t1 = np.float32(1e3), np.float32(1e3 + 0.1)
  d = jnp.array([0.0, 0.0, -1.0])
  radius = jnp.array([1e-3])
  _, cov_naive = render.conical_frustum_to_gaussian(
    d, jnp.array([t0]), jnp.array([t1]), radius, True, stable=False
  )
  ref = ref_moments(t0, t1, 0.0, 1e-3, 0.0, 1.0, 'diameter_sum')
  got = moments32(t0, t1, 0.0, 1e-3, 0.0, 1.0, 'diameter_sum')
  naive_t_var = float(cov_naive[0, 2])
  assert abs(naive_t_var - ref[1]) > 0.5 * ref[1]
  assert abs(got[1] - ref[1]) < 1e-4 * ref[1]


@settings(max_examples=60, deadline=None)
@given(
  log_t0=st.floats(-1, 4),
  log_rel_width=st.floats(-4, 0.5),
  log_radius=st.floats(-4, -1),
  aperture=st.sampled_from([0.0, 0.01, 0.3, 3.0, 30.0]),
  focus_frac=st.floats(-0.5, 1.5),
  lens_model=st.sampled_from(LENS_MODELS),
)
def test_property_float32_matches_float64(
  log_t0, log_rel_width, log_radius, aperture, focus_frac, lens_model
):
  """Random intervals, the focal plane anywhere around them."""
  t0 = np.float32(10**log_t0)
  t1 = np.float32(t0 * (1 + 10**log_rel_width))
  focus = np.float32(max(t0 + focus_frac * (t1 - t0), 1e-2))
  radius = 10**log_radius
  slope = np.float32(aperture) / (2 * focus)
  ref = ref_moments(t0, t1, 0.0, radius, slope, focus, lens_model)
  got = moments32(t0, t1, 0.0, radius, slope, focus, lens_model)
  # The lateral variance is relative to the frustum's extent; t_var to h^2.
  assert abs(got[0] - ref[0]) <= 1e-4 * abs(ref[0])
  assert abs(got[1] - ref[1]) <= 1e-4 * abs(ref[1]) + 1e-6 * (t1 - t0) ** 2
  assert abs(got[2] - ref[2]) <= 1e-4 * abs(ref[2])


def _frustum_loss(t0, t1, radius, aperture, focus, lens_model, diag):
  slope, t_focus = lens.defocus_profile(aperture, focus)
  d = jnp.array([0.2, 0.1, -1.0])
  means, covs = render.composite_frustum_to_gaussian(
    d,
    t0[None],
    t1[None],
    jnp.zeros((1,)),
    radius[None],
    slope[None],
    t_focus[None],
    diag,
    lens_model,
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
  fn = functools.partial(render.cast_rays, diag=True)
  eager = fn(tdist, origins, dirs, radii, slope, t_focus)
  jitted = jax.jit(fn)(tdist, origins, dirs, radii, slope, t_focus)
  vmapped = jax.vmap(fn)(tdist, origins, dirs, radii, slope, t_focus)
  for a, b, c in zip(eager, jitted, vmapped, strict=True):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(a, c, rtol=1e-6, atol=1e-7)


def test_defocus_widens_away_from_focus():
  """Added blur is zero on the focal plane and grows away from it."""
  t = jnp.linspace(1.0, 6.0, 51)
  tdist = jnp.stack([t - 1e-3, t + 1e-3], -1)
  radius = jnp.array([1e-3])
  slope, t_focus = lens.defocus_profile(0.5, 3.0)
  args = (tdist[:, :1], tdist[:, 1:], jnp.zeros((1,)), radius)
  _, _, r_var = render.composite_frustum_moments(
    *args, slope[None], t_focus[None]
  )
  _, _, r_var0 = render.composite_frustum_moments(
    *args, jnp.zeros((1,)), t_focus[None]
  )
  extra = np.asarray(r_var - r_var0)[:, 0]
  at_focus = np.argmin(np.abs(np.asarray(t) - 3.0))
  assert extra[at_focus] < 1e-6
  assert np.all(np.diff(extra[:at_focus]) < 0)
  assert np.all(np.diff(extra[at_focus:]) > 0)


def test_variance_sum_adds_variances():
  """For a thin frustum, variance_sum lateral variance = sum of both terms."""
  t0, t1 = jnp.array([4.0]), jnp.array([4.0 + 1e-3])
  radius, aperture, focus = 0.01, 0.6, 2.0
  slope, t_focus = lens.defocus_profile(aperture, focus)
  _, _, r_var = render.composite_frustum_moments(
    t0,
    t1,
    jnp.zeros(1),
    jnp.array([radius]),
    slope[None],
    t_focus[None],
    'variance_sum',
  )
  r_pix = radius * 4.0
  r_coc = float(lens.coc_radius(4.0, aperture, focus))
  np.testing.assert_allclose(r_var[0], (r_pix**2 + r_coc**2) / 4, rtol=1e-3)
  _, _, r_var_d = render.composite_frustum_moments(
    t0,
    t1,
    jnp.zeros(1),
    jnp.array([radius]),
    slope[None],
    t_focus[None],
    'diameter_sum',
  )
  np.testing.assert_allclose(r_var_d[0], (r_pix + r_coc) ** 2 / 4, rtol=1e-3)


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
    white_bkgd=False,
  )
  np.testing.assert_allclose(out['rgb'][0], ref_rgb, atol=2e-4)
  np.testing.assert_allclose(out['acc'][0], ref_acc, atol=2e-4)
  white = render.volumetric_rendering(
    jnp.array(color(np.asarray(mids)), jnp.float32),
    jnp.array(sigma(np.asarray(mids)), jnp.float32),
    tdist,
    jnp.array([[0.0, 0.0, -1.0]]),
    white_bkgd=True,
  )
  np.testing.assert_allclose(
    white['rgb'][0], ref_rgb + (1 - ref_acc), atol=2e-4
  )


def test_alpha_weights_delta():
  """One huge density gives one-hot weights and depth at that interval."""
  density = jnp.array([[0.0, 0.0, 1e10, 0.0, 5.0]])
  tdist = jnp.linspace(1.0, 6.0, 6)[None]
  out = render.volumetric_rendering(
    jnp.ones((1, 5, 3)), density, tdist, jnp.array([[0, 0, -1.0]]), True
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
    True,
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


def test_bad_static_options_raise():
  z = jnp.zeros((1, 1))
  with pytest.raises(ValueError, match='ray_shape'):
    render.cast_rays(jnp.ones((1, 3)), z[:, [0, 0, 0]], z + 1, z, z, z, 'box')
  with pytest.raises(ValueError, match='lens_model'):
    render.composite_frustum_moments(z, z + 1, z, z, z, z, 'other')
