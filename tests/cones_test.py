"""Tests for cones.py: the composite cone's moments and multisamples."""

import functools

import cone_reference
from hypothesis import given
from hypothesis import settings
from hypothesis import strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import cones
from nerfocus_jax import grid
from nerfocus_jax import lens
from nerfocus_jax import render

LENS_MODELS = ('diameter_sum', 'variance_sum')


def moments32(t0, t1, p0, p1, slope, t_focus, lens_model):
  as32 = functools.partial(jnp.asarray, dtype=jnp.float32)
  profile = cones.ConeProfile(
    as32([p0]), as32([p1]), as32([slope]), as32([t_focus]), lens_model
  )
  out = cones.composite_frustum_moments(as32([t0]), as32([t1]), profile)
  return [float(x[0]) for x in out]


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
  ref = cone_reference.ref_moments(
    t0, t1, 0.0, radius, slope, focus, lens_model
  )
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
  ref = cone_reference.ref_moments(t0, t1, 0.0, 1e-3, 0.0, 1.0, 'diameter_sum')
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
  ref = cone_reference.ref_moments(
    t0, t1, 0.0, radius, slope, focus, lens_model
  )
  got = moments32(t0, t1, 0.0, radius, slope, focus, lens_model)
  # The lateral variance is relative to the frustum's extent; t_var to h^2.
  assert abs(got[0] - ref[0]) <= 1e-4 * abs(ref[0])
  assert abs(got[1] - ref[1]) <= 1e-4 * abs(ref[1]) + 1e-6 * (t1 - t0) ** 2
  assert abs(got[2] - ref[2]) <= 1e-4 * abs(ref[2])


def test_defocus_widens_away_from_focus():
  """Added blur is zero on the focal plane and grows away from it."""
  t = jnp.linspace(1.0, 6.0, 51)
  tdist = jnp.stack([t - 1e-3, t + 1e-3], -1)
  radius = jnp.array([1e-3])
  slope, t_focus = lens.defocus_profile(0.5, 3.0)
  t0, t1 = tdist[:, :1], tdist[:, 1:]
  lensed = cones.ConeProfile(
    jnp.zeros((1,)), radius, slope[None], t_focus[None]
  )
  pinhole = lensed.replace(coc_slope=jnp.zeros((1,)))
  _, _, r_var = cones.composite_frustum_moments(t0, t1, lensed)
  _, _, r_var0 = cones.composite_frustum_moments(t0, t1, pinhole)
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
  profile = cones.ConeProfile(
    jnp.zeros(1), jnp.array([radius]), slope[None], t_focus[None]
  )
  _, _, r_var = cones.composite_frustum_moments(
    t0, t1, profile.replace(lens_model='variance_sum')
  )
  r_pix = radius * 4.0
  r_coc = float(lens.coc_radius(4.0, aperture, focus))
  np.testing.assert_allclose(r_var[0], (r_pix**2 + r_coc**2) / 4, rtol=1e-3)
  _, _, r_var_d = cones.composite_frustum_moments(t0, t1, profile)
  np.testing.assert_allclose(r_var_d[0], (r_pix + r_coc) ** 2 / 4, rtol=1e-3)


def test_multisamples_match_frustum_moments():
  """The 6 points' mean and spread are the composite frustum's moments."""
  tdist, o, d, profile = cone_reference.one_ray(0.05, aperture=0.4, focus=2)
  pts, perp = cones.multisample(None, tdist, o, d, profile)
  assert pts.shape == (1, 1, 6, 3) and perp.shape == (1, 1, 6)
  t_mean, t_var, r_var = cones.composite_frustum_moments(
    tdist[..., :-1], tdist[..., 1:], profile
  )
  t = 3.0 - np.asarray(pts[0, 0, :, 2])
  np.testing.assert_allclose(t.mean(), t_mean[0, 0], rtol=1e-5)
  np.testing.assert_allclose(t.var(), t_var[0, 0], rtol=1e-3)
  # Laterally: zero mean, per-axis variance r(t)^2 / 4 of the composite disk.
  xy = np.asarray(pts[0, 0, :, :2])
  np.testing.assert_allclose(xy.mean(0), 0, atol=1e-6)
  # The radius changes along the hexagon's spiral: isotropic only to ~2%.
  np.testing.assert_allclose(xy.var(0).mean(), r_var[0, 0], rtol=1e-2)
  np.testing.assert_allclose(xy.var(0), r_var[0, 0], rtol=0.05)


def test_defocus_spreads_the_multisamples():
  """Off the focal plane the points spread over the blur disk; on it not."""
  base = cone_reference.one_ray(0.001)
  _, perp_pin = cones.multisample(None, *base)
  far = cone_reference.one_ray(0.001, aperture=0.5, focus=6.0)
  _, perp_far = cones.multisample(None, *far)
  on = cone_reference.one_ray(0.001, aperture=0.5, focus=3.0)
  _, perp_on = cones.multisample(None, *on)
  coc = 0.5 * (6.0 - 3.0) / (2 * 6.0)
  np.testing.assert_allclose(
    np.asarray(perp_far - perp_pin).mean(), np.sqrt(0.5) * coc, rtol=0.02
  )
  # On the focal plane only the interval's own length adds blur.
  assert np.asarray(perp_on).max() < 0.5 * np.asarray(perp_far).min()


def test_multisample_random_rotation_keeps_radius():
  args = cone_reference.one_ray(0.02)
  a, pa = cones.multisample(jax.random.PRNGKey(0), *args)
  b, pb = cones.multisample(jax.random.PRNGKey(1), *args)
  np.testing.assert_allclose(pa, pb, rtol=1e-6)
  assert np.abs(np.asarray(a - b)).max() > 1e-4


def _cross_section_reference(t0, t1, p0, p1, slope, t_focus, n=200001):
  """float64 per-axis lateral std of a diameter_sum composite frustum by a
  fine quadrature: sqrt(int r^4 / (4 int r^2)) over [t0, t1]."""
  t = np.linspace(t0, t1, n, dtype=np.float64)
  r = p0 + p1 * t + slope * np.abs(t - t_focus)
  return np.sqrt(np.trapezoid(r**4, t) / (4 * np.trapezoid(r**2, t)))


@pytest.mark.parametrize(
  't0,t1,radius,aperture,focus',
  [
    (2.0, 2.5, 1e-3, 0.0, 3.0),  # A = 0
    (1000.0, 1000.01, 1e-3, 0.0, 3.0),  # a thin frustum far away
    (2.9, 3.1, 1e-3, 0.5, 3.0),  # the focal plane inside the frustum
    (2.0, 4.0, 1e-3, 1e4, 3.0),  # a very large aperture
    (2.0, 2.1, 1e-3, 0.5, 0.01),  # focus near the camera
  ],
)
def test_cross_section_scale_matches_a_fine_quadrature(
  t0, t1, radius, aperture, focus
):
  slope = aperture / (2 * focus)
  profile = cones.cone_profile(
    jnp.asarray([[radius]]),
    jnp.asarray([[slope]], jnp.float32),
    jnp.asarray([[focus]], jnp.float32),
  )
  s = cones.cross_section_scale(jnp.asarray([[t0, t1]], jnp.float32), profile)
  want = _cross_section_reference(t0, t1, 0.0, radius, slope, focus)
  np.testing.assert_allclose(float(s[0, 0]), want, rtol=2e-3)


def test_cross_section_scale_leaves_out_the_length_along_the_ray():
  """A long, thin frustum: the RMS over the axes is ruled by its length,
  the cross-section's scale is sqrt(int r^4 / (4 int r^2)), about r / 2."""
  _, o, d, profile = cone_reference.one_ray(1e-3)
  tdist = jnp.asarray([[2.0, 2.5]])
  cross = float(cones.cross_section_scale(tdist, profile)[0, 0])
  _, covs = render.cast_rays(tdist, o, d, profile)
  rms = float(grid.gaussian_scale(covs)[0, 0])
  # r = 1e-3 t on [2, 2.5]: int t^4 = (2.5^5 - 2^5) / 5, int t^2 likewise.
  want = 1e-3 * np.sqrt((2.5**5 - 32) / 5 / (4 * (2.5**3 - 8) / 3))
  np.testing.assert_allclose(cross, want, rtol=1e-4)
  assert rms > 50 * cross


@pytest.mark.parametrize(
  'radius,aperture', [(0.0, 0.0), (1e-3, 0.0), (1e-3, 0.3), (10.0, 1e6)]
)
def test_cross_section_scale_finite_gradients(radius, aperture):
  _, _, _, profile = cone_reference.one_ray(radius, aperture, focus=3.0)
  tdist = jnp.asarray([[2.0, 2.5, 3.0, 3.5]])

  def total(tdist, p1, slope):
    lensed = profile.replace(p1=p1, coc_slope=slope)
    return jnp.sum(cones.cross_section_scale(tdist, lensed))

  grads = jax.grad(total, argnums=(0, 1, 2))(
    tdist, profile.p1, profile.coc_slope
  )
  for g in grads:
    assert np.all(np.isfinite(np.asarray(g)))


def test_composite_radius_matches_the_reference():
  t = jnp.linspace(1.0, 5.0, 9)[None]
  for lens_model in LENS_MODELS:
    profile = cones.ConeProfile(
      jnp.asarray([[0.01]]),
      jnp.asarray([[0.02]]),
      jnp.asarray([[0.1]]),
      jnp.asarray([[3.0]]),
      lens_model,
    )
    want = cone_reference.radius_fn(
      np.asarray(t, np.float64), 0.01, 0.02, 0.1, 3.0, lens_model
    )
    np.testing.assert_allclose(
      cones.composite_radius(t, profile), want, rtol=1e-6
    )


def test_bad_static_options_raise():
  z = jnp.zeros((1, 1))
  with pytest.raises(ValueError, match='ray_shape'):
    cones.cone_profile(z, z, z, 'box')
  with pytest.raises(ValueError, match='lens_model'):
    cones.cone_profile(z, z, z, 'cone', 'other')
  with pytest.raises(ValueError, match='lens_model'):
    cones.composite_frustum_moments(
      z, z + 1, cones.ConeProfile(z, z, z, z, 'other')
    )
