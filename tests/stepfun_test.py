"""Tests for stepfun.py: stratified and PDF sampling."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import stepfun


def test_sample_intervals_deterministic_and_sorted():
  near, far = jnp.full((3, 1), 2.0), jnp.full((3, 1), 6.0)
  t = stepfun.sample_intervals(None, near, far, 8)
  np.testing.assert_allclose(t[0], np.linspace(2, 6, 9), rtol=1e-6)
  tj = stepfun.sample_intervals(jax.random.PRNGKey(0), near, far, 8)
  assert np.all(np.diff(tj, axis=-1) >= 0)
  assert np.all((tj >= 2) & (tj <= 6))
  assert not np.allclose(tj, t)


def test_sample_intervals_lindisp():
  t = stepfun.sample_intervals(
    None, jnp.ones((1, 1)), jnp.full((1, 1), 4.0), 3, lindisp=True
  )
  np.testing.assert_allclose(1 / t[0], np.linspace(1, 0.25, 4), rtol=1e-6)


@pytest.mark.parametrize('near,far', [(2.0, 1e3), (0.05, 1e3), (0.5, 1e6)])
def test_sample_intervals_lindisp_to_a_far_bound(near, far):
  """Unbounded scenes: uniform in disparity, exactly [near, far], sorted,
  and the jitter stratifies each interval in disparity."""
  shape = (2000, 1)
  near_a, far_a = jnp.full(shape, near), jnp.full(shape, far)
  n = 16
  t = stepfun.sample_intervals(None, near_a[:1], far_a[:1], n, lindisp=True)
  disp = np.linspace(1 / near, 1 / far, n + 1)
  np.testing.assert_allclose(1 / np.float64(t[0]), disp, rtol=1e-5)
  assert float(t[0, 0]) == np.float32(near)
  assert float(t[0, -1]) == np.float32(far)
  tj = np.asarray(
    stepfun.sample_intervals(
      jax.random.PRNGKey(0), near_a, far_a, n, lindisp=True
    )
  )
  assert np.all(np.isfinite(tj)) and np.all(np.diff(tj, axis=-1) >= 0)
  assert np.all((tj >= np.float32(near)) & (tj <= np.float32(far)))
  # The last endpoint is uniform in disparity between the last mid and
  # 1 / far (in depth, its mean would sit near far / 2 instead).
  mid = 0.5 * (disp[-2] + disp[-1])
  std_err = (mid - disp[-1]) / np.sqrt(12 * shape[0])
  np.testing.assert_allclose(
    np.mean(1 / np.float64(tj[:, -1])), 0.5 * (mid + disp[-1]), atol=5 * std_err
  )


def test_sample_pdf_matches_target_cdf():
  t = jnp.array([0.0, 1.0, 2.0, 4.0, 5.0])
  w = jnp.array([1.0, 0.0, 3.0, 1.0])
  n = 20_000
  s = stepfun.sample_pdf(jax.random.PRNGKey(1), t, w, n)
  assert np.all(np.diff(s) >= 0)
  # Empirical CDF against the piecewise-linear target CDF.
  cdf_t = np.concatenate([[0], np.cumsum(w) / np.sum(w)])
  grid = np.linspace(0, 5, 101)
  target = np.interp(grid, np.asarray(t), cdf_t)
  empirical = np.searchsorted(np.asarray(s), grid) / n
  np.testing.assert_allclose(empirical, target, atol=5e-3)
  # No samples where the weight is zero.
  assert np.sum((np.asarray(s) > 1.0 + 1e-4) & (np.asarray(s) < 2.0)) == 0


def test_sample_pdf_deterministic_quantiles():
  t = jnp.array([0.0, 1.0])
  s = stepfun.sample_pdf(None, t, jnp.array([1.0]), 5)
  np.testing.assert_allclose(s, np.linspace(0, 1, 5), atol=1e-6)
  s2 = stepfun.sample_pdf(None, t, jnp.array([1.0]), 5)
  np.testing.assert_array_equal(s, s2)


def test_sample_pdf_zero_weights_is_uniform():
  t = jnp.linspace(0.0, 1.0, 5)
  s = stepfun.sample_pdf(None, t, jnp.zeros(4), 9)
  assert np.all(np.isfinite(s))
  np.testing.assert_allclose(s, np.linspace(0, 1, 9), atol=1e-5)


def test_resample_intervals_shape_and_no_gradient():
  tdist = jnp.broadcast_to(jnp.linspace(2.0, 6.0, 9), (4, 9))
  w = jnp.ones((4, 8))

  def fn(w):
    return jnp.sum(stepfun.resample_intervals(None, tdist, w, 16))

  assert stepfun.resample_intervals(None, tdist, w, 16).shape == (4, 17)
  np.testing.assert_allclose(jax.grad(fn)(w), 0.0)


def test_blur_weights():
  w = jnp.array([0.0, 1.0, 0.0, 0.0])
  np.testing.assert_allclose(
    stepfun.blur_weights(w, 0.0), [0.5, 1.0, 0.5, 0.0], atol=1e-7
  )


def _outer_reference(t, t_env, w_env):
  """float64 loops: the envelope weight over each interval of t."""
  out = np.zeros(len(t) - 1)
  for j in range(len(t) - 1):
    for k in range(len(w_env)):
      if t_env[k + 1] > t[j] and t_env[k] < t[j + 1]:
        out[j] += w_env[k]
  return out


def test_outer_bound_matches_a_brute_force_overlap_sum():
  rng = np.random.default_rng(3)
  for trial in range(20):
    t_env = np.sort(rng.uniform(2, 6, 9))
    t_env[0], t_env[-1] = 2.0, 6.0
    w_env = rng.uniform(0, 1, 8)
    t = np.sort(rng.uniform(2, 6, 13))
    t[0], t[-1] = 2.0, 6.0
    if trial % 2:
      # Shared endpoints: a touching interval does not overlap.
      t[3:6] = t_env[2:5]
    got = stepfun.outer_bound(
      jnp.asarray(t), jnp.asarray(t_env), jnp.asarray(w_env)
    )
    np.testing.assert_allclose(
      got, _outer_reference(t, t_env, w_env), atol=1e-6
    )


def test_interlevel_loss_is_zero_under_the_envelope_and_trains_only_it():
  t = jnp.linspace(2.0, 6.0, 9)
  w = jnp.asarray([0.0, 0.1, 0.5, 0.2, 0.1, 0.0, 0.0, 0.05])
  # The same step function bounds itself; a flatter envelope does not.
  assert float(stepfun.lossfun_outer(t, w, t, w)) < 1e-12
  flat = jnp.full((8,), 0.05)
  loss, (g_w, g_env) = jax.value_and_grad(
    stepfun.lossfun_outer, argnums=(1, 3)
  )(t, w, t, flat)
  assert float(loss) > 0.1
  np.testing.assert_array_equal(g_w, 0.0)
  assert np.all(np.isfinite(g_env)) and float(jnp.min(g_env)) < 0


def test_distortion_loss_is_the_double_integral_of_the_step_function():
  """lossfun_distortion against a float64 midpoint quadrature (400
  points an interval) of int int p(s) p(s') |s - s'| ds ds' for the
  piecewise-constant density p of the weights on s in [0, 1] (mip-NeRF 360,
  Eq. 14), ray by ray, with uneven intervals, and where the first interval
  starts away from 0 and the last ends before 1."""
  rng = np.random.default_rng(0)
  s = np.sort(rng.uniform(0.1, 0.9, (4, 9)), axis=-1)
  w = rng.uniform(0.0, 1.0, (4, 8))
  w /= w.sum(-1, keepdims=True) * rng.uniform(1.0, 1.5, (4, 1))
  for ray in range(4):
    # 400 midpoints in each interval, each carrying 1/400 of its weight.
    u = (np.arange(400) + 0.5) / 400
    x = (s[ray, :-1, None] + np.diff(s[ray])[:, None] * u).ravel()
    mass = np.repeat(w[ray] / 400, 400)
    reference = np.sum(
      mass[:, None] * mass[None] * np.abs(x[:, None] - x[None])
    )
    got = stepfun.lossfun_distortion(
      jnp.asarray(s[ray : ray + 1], jnp.float32),
      jnp.asarray(w[ray : ray + 1], jnp.float32),
    )
    np.testing.assert_allclose(got, reference, rtol=2e-3)


@pytest.mark.parametrize('lindisp', [False, True])
def test_normalized_distance_inverts_the_first_level_s_spacing(lindisp):
  """sample_intervals' evenly spaced endpoints (no jitter) come out at
  s = 0, 1/n, ..., 1 in normalized_distance, for depth and disparity
  spacing, near the camera and with a far bound of 1e3; t outside [near,
  far] is clipped; the gradient is finite with a near bound of 0."""
  near = jnp.array([[0.05], [2.0]])
  far = jnp.array([[1e3], [6.0]])
  t = stepfun.sample_intervals(None, near, far, 16, lindisp)
  s = stepfun.normalized_distance(t, near, far, lindisp)
  want = np.broadcast_to(np.linspace(0, 1, 17), (2, 17))
  np.testing.assert_allclose(s, want, atol=2e-5)
  outside = stepfun.normalized_distance(
    jnp.array([[0.01, 2e3], [1.0, 7.0]]), near, far, lindisp
  )
  np.testing.assert_array_equal(outside, [[0.0, 1.0], [0.0, 1.0]])
  grad = jax.grad(
    lambda t: stepfun.normalized_distance(
      t, jnp.zeros((1, 1)), jnp.ones((1, 1)), lindisp
    ).sum()
  )(jnp.linspace(0.0, 1.0, 9)[None])
  assert np.all(np.isfinite(grad))


def test_distortion_loss_favours_one_short_interval_and_has_finite_grads():
  """All the weight in one interval scores below the same weight spread
  along the ray; the gradient is finite there and for all-zero weights."""
  t = jnp.linspace(0.0, 1.0, 9)[None]
  one = jnp.zeros((1, 8)).at[0, 3].set(1.0)
  spread = jnp.full((1, 8), 1 / 8)
  assert stepfun.lossfun_distortion(t, one) < stepfun.lossfun_distortion(
    t, spread
  )
  for w in (one, spread, jnp.zeros((1, 8))):
    grad = jax.grad(stepfun.lossfun_distortion, argnums=(0, 1))(t, w)
    assert all(np.all(np.isfinite(g)) for g in grad)
