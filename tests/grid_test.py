"""Tests for grid.py: hashing, interpolation, downweighting, multisampling."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import grid
from nerfocus_jax import render


def _trilinear_reference(values, x):
  """float64 trilinear interpolation of a dense [n+1]^3 array at x in [0,1]."""
  n = values.shape[0] - 1
  pos = np.clip(x, 0, 1) * n
  base = np.clip(np.floor(pos), 0, n - 1).astype(int)
  frac = pos - base
  out = np.zeros(x.shape[:-1])
  for dx in (0, 1):
    for dy in (0, 1):
      for dz in (0, 1):
        w = (
          (frac[..., 0] if dx else 1 - frac[..., 0])
          * (frac[..., 1] if dy else 1 - frac[..., 1])
          * (frac[..., 2] if dz else 1 - frac[..., 2])
        )
        out += (
          w * values[base[..., 0] + dx, base[..., 1] + dy, base[..., 2] + dz]
        )
  return out


def _dense_table(layout, fn):
  """A table whose entries are fn(vertex position in [0,1]^3, level)."""
  table = np.zeros((layout.num_entries, layout.num_features), np.float64)
  for level, (n, offset) in enumerate(
    zip(layout.resolutions, layout.offsets, strict=True)
  ):
    assert layout.dense[level]
    ijk = np.stack(np.meshgrid(*[np.arange(n + 1)] * 3, indexing='ij'), -1)
    ijk = ijk.reshape(-1, 3)
    idx = np.asarray(grid.dense_indices(jnp.asarray(ijk, jnp.int32), n))
    table[offset + idx] = fn(ijk / n, level)[:, None]
  return table


def test_layout_dense_where_it_fits_then_hashed():
  layout = grid.make_layout(6, 12, 2, 4, 64)
  assert layout.resolutions[0] == 4 and layout.resolutions[-1] == 64
  for n, size, dense in zip(
    layout.resolutions, layout.sizes, layout.dense, strict=True
  ):
    assert dense == ((n + 1) ** 3 <= 2**12)
    assert size == ((n + 1) ** 3 if dense else 2**12)
  assert layout.dense[0] and not layout.dense[-1]
  np.testing.assert_array_equal(
    np.diff(layout.offsets), np.asarray(layout.sizes[:-1])
  )


@pytest.mark.parametrize(
  'args',
  [(0, 12, 2, 4, 64), (4, 12, 2, 64, 4), (4, 40, 2, 4, 64), (4, 12, 0, 4, 8)],
)
def test_bad_layouts_raise(args):
  with pytest.raises(ValueError, match='grid'):
    grid.make_layout(*args)


def test_hash_indices_in_range_and_spread():
  corners = jnp.asarray(
    np.random.default_rng(0).integers(0, 5000, (20000, 3)), jnp.int32
  )
  idx = np.asarray(grid.hash_indices(corners, 2**10))
  assert idx.min() >= 0 and idx.max() < 2**10
  # A good hash fills the table about uniformly.
  counts = np.bincount(idx, minlength=2**10)
  assert counts.min() > 0 and counts.max() < 3 * counts.mean()
  # x has prime 1: neighbours along x differ (no collision between them).
  step = np.asarray(grid.hash_indices(corners + jnp.array([1, 0, 0]), 2**10))
  assert np.mean(step != idx) > 0.99


def test_hash_matches_numpy_reference():
  corners = np.random.default_rng(1).integers(0, 2**20, (1000, 3))
  ref = (
    (corners[:, 0].astype(np.uint64) * 1)
    ^ (corners[:, 1].astype(np.uint64) * 2654435761)
    ^ (corners[:, 2].astype(np.uint64) * 805459861)
  ) % (2**14)
  got = grid.hash_indices(jnp.asarray(corners, jnp.int32), 2**14)
  np.testing.assert_array_equal(np.asarray(got), ref.astype(np.int64))


def test_trilinear_matches_float64_reference():
  layout = grid.make_layout(2, 14, 1, 5, 9)
  rng = np.random.default_rng(2)
  levels = [rng.normal(size=(n + 1,) * 3) for n in layout.resolutions]
  table = _dense_table(
    layout,
    lambda p, level: levels[level][
      tuple(np.round(p * layout.resolutions[level]).astype(int).T)
    ],
  )
  x = rng.uniform(-0.1, 1.1, (500, 3))
  got = np.asarray(
    grid.interpolate(
      jnp.asarray(table, jnp.float32), jnp.asarray(x, jnp.float32), layout
    )
  )
  for level in range(2):
    ref = _trilinear_reference(levels[level], x)
    np.testing.assert_allclose(got[:, level, 0], ref, atol=2e-5)


def test_dense_and_hashed_agree_without_collisions():
  """A level read densely equals the same level read through the hash.

  With a table much larger than the level (and entries copied to their
  hashed rows), the two indexings give the same features.
  """
  n = 6
  dense = grid.make_layout(1, 12, 1, n, n)
  hashed = grid.make_layout(1, 8, 1, n, n)
  assert dense.dense[0] and not hashed.dense[0]
  ijk = np.stack(np.meshgrid(*[np.arange(n + 1)] * 3, indexing='ij'), -1)
  ijk = jnp.asarray(ijk.reshape(-1, 3), jnp.int32)
  vals = np.sin(np.arange(ijk.shape[0]))[:, None]
  d_idx = np.asarray(grid.dense_indices(ijk, n))
  h_idx = np.asarray(grid.hash_indices(ijk, 2**8))
  # Only test points whose 8 corners have distinct hashed rows.
  t_dense = np.zeros((dense.num_entries, 1))
  t_dense[d_idx] = vals
  t_hash = np.zeros((hashed.num_entries, 1))
  t_hash[h_idx] = vals
  x = np.random.default_rng(3).uniform(0, 1, (400, 3)).astype(np.float32)
  idx, _ = grid.corner_indices_and_weights(jnp.asarray(x), hashed)
  idx = np.asarray(idx)[:, 0]
  unique = np.array([len(set(row)) == 8 for row in idx])
  # Rows that collide between vertices break the copy; keep the others.
  collided = np.bincount(h_idx, minlength=2**8) > 1
  clean = unique & ~collided[idx].any(axis=-1)
  assert clean.sum() > 20
  a = grid.interpolate(jnp.asarray(t_dense, jnp.float32), x, dense)
  b = grid.interpolate(jnp.asarray(t_hash, jnp.float32), x, hashed)
  np.testing.assert_allclose(
    np.asarray(a)[clean], np.asarray(b)[clean], atol=1e-6
  )


def test_downweights_limits():
  res = (16, 64, 256)
  small = np.asarray(grid.downweights(jnp.asarray([1e-6, 0.0]), res))
  np.testing.assert_allclose(small, 1.0, atol=1e-6)
  large = np.asarray(grid.downweights(jnp.asarray([10.0, 1e10]), res))
  assert np.all(large < 1e-2) and np.all(large >= 0)
  # Monotone: coarser levels and smaller scales keep more.
  mid = np.asarray(grid.downweights(jnp.asarray([0.01]), res))[0]
  assert np.all(np.diff(mid) < 0)
  np.testing.assert_allclose(
    mid,
    [float(jax.scipy.special.erf(1 / (np.sqrt(8) * 0.01 * n))) for n in res],
  )


@pytest.mark.parametrize('scale', [0.0, 1e-10, 1e-3, 1.0, 1e10, np.inf])
def test_downweights_finite_gradients(scale):
  g = jax.grad(lambda s: jnp.sum(grid.downweights(s, (16, 256))))(
    jnp.float32(scale)
  )
  assert np.isfinite(g)


def _one_ray(radius, aperture=0.0, focus=3.0):
  origins = jnp.asarray([[0.0, 0.0, 3.0]])
  directions = jnp.asarray([[0.0, 0.0, -1.0]])
  tdist = jnp.asarray([[2.9, 3.1]])
  p0, p1 = grid.pixel_terms(jnp.asarray([[radius]]), 'cone')
  slope = jnp.asarray([[aperture / (2 * focus)]])
  return tdist, origins, directions, p0, p1, slope, jnp.asarray([[focus]])


def test_multisamples_match_frustum_moments():
  """The 6 points' mean and spread are the composite frustum's moments."""
  tdist, o, d, p0, p1, slope, t_focus = _one_ray(0.05, aperture=0.4, focus=2)
  pts, perp = grid.multisample(None, tdist, o, d, p0, p1, slope, t_focus)
  assert pts.shape == (1, 1, 6, 3) and perp.shape == (1, 1, 6)
  t_mean, t_var, r_var = render.composite_frustum_moments(
    tdist[..., :-1], tdist[..., 1:], p0, p1, slope, t_focus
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
  base = _one_ray(0.001)
  _, perp_pin = grid.multisample(None, *base)
  far = _one_ray(0.001, aperture=0.5, focus=6.0)
  _, perp_far = grid.multisample(None, *far)
  on = _one_ray(0.001, aperture=0.5, focus=3.0)
  _, perp_on = grid.multisample(None, *on)
  coc = 0.5 * (6.0 - 3.0) / (2 * 6.0)
  np.testing.assert_allclose(
    np.asarray(perp_far - perp_pin).mean(), np.sqrt(0.5) * coc, rtol=0.02
  )
  # On the focal plane only the interval's own length adds blur.
  assert np.asarray(perp_on).max() < 0.5 * np.asarray(perp_far).min()


def test_multisample_random_rotation_keeps_radius():
  args = _one_ray(0.02)
  a, pa = grid.multisample(jax.random.PRNGKey(0), *args)
  b, pb = grid.multisample(jax.random.PRNGKey(1), *args)
  np.testing.assert_allclose(pa, pb, rtol=1e-6)
  assert np.abs(np.asarray(a - b)).max() > 1e-4


_ANALYTIC_LAYOUT = grid.make_layout(4, 20, 1, 8, 64)


def _analytic_setup():
  """4 dense levels; level l holds a sinusoid of period 8 of its cells."""
  layout = _ANALYTIC_LAYOUT

  def level_field(p, level):
    n = layout.resolutions[level]
    return np.sin(2 * np.pi * p[..., 0] * n / 8) * np.cos(
      2 * np.pi * p[..., 1] * n / 8
    )

  return layout, jnp.asarray(_dense_table(layout, level_field), jnp.float32)


@jax.jit
def _cone_feature(table, key, origins, p1):
  """Level-mean feature of one multisampled, downweighted cone frustum."""
  layout = _ANALYTIC_LAYOUT
  directions = jnp.asarray([[0.0, 0.0, -1.0]])
  tdist = jnp.asarray([[1.99, 2.01]])
  zero, one = jnp.zeros((1, 1)), jnp.ones((1, 1))
  pts, perp = grid.multisample(
    key, tdist, origins, directions, zero, p1, zero, one
  )
  f, inside = grid.encode(table, pts, 0.5 * perp, layout, jnp.zeros(3), 1.0)
  return jnp.mean(f), inside[0, 0]


def _cone_features(table, x0, radius_unit, draws=32):
  """Mean feature (over levels and random rotations) of a cone through x0.

  The box is [-1, 1]^3 (unit coordinates (w + 1) / 2); the cone runs along
  -z with a lateral radius of radius_unit (box units) at x0.
  """
  center = 2 * x0 - 1
  origins = jnp.asarray([center + np.array([0, 0, 2.0])], jnp.float32)
  p1 = jnp.asarray([[radius_unit]], jnp.float32)
  feats = []
  for k in range(draws):
    f, inside = _cone_feature(table, jax.random.PRNGKey(k), origins, p1)
    assert float(inside) == 1.0
    feats.append(float(f))
  return np.mean(feats)


def _disk_average(layout, table, x0, radius_unit, num=40000):
  """Monte-Carlo average of the grid's field over the disk (level mean)."""
  u = np.random.default_rng(4).uniform(size=(num, 2))
  r, theta = radius_unit * np.sqrt(u[:, 0]), 2 * np.pi * u[:, 1]
  pts = np.stack(
    [x0[0] + r * np.cos(theta), x0[1] + r * np.sin(theta), np.full(num, x0[2])],
    -1,
  )
  f = grid.interpolate(table, jnp.asarray(pts, jnp.float32), layout)
  return float(jnp.mean(f))


def test_wide_cone_reads_the_disk_filtered_field():
  """Narrow cones read the point value, wide ones the disk average.

  The field's finest levels vary at the cell scale, as a trained grid's do;
  a cone's multisampled, downweighted features follow the Monte-Carlo disk
  average of the same field (within the downweighting's approximation: it
  removes somewhat more than the disk does at intermediate widths).
  """
  layout, table = _analytic_setup()
  x0 = np.array([0.53, 0.47, 0.5])
  point = _disk_average(layout, table, x0, 0.0, num=1)
  assert abs(point) > 0.2
  narrow = _cone_features(table, x0, 1e-4)
  np.testing.assert_allclose(narrow, point, atol=1e-3)
  for radius, atol in [(0.03, 0.04), (0.1, 0.04), (0.3, 0.01)]:
    feat = _cone_features(table, x0, radius)
    disk = _disk_average(layout, table, x0, radius)
    np.testing.assert_allclose(feat, disk, atol=atol, err_msg=f'r={radius}')
  # The widest cone has filtered the texture away, as the disk has.
  assert abs(_cone_features(table, x0, 0.3)) < 0.02 * abs(point) + 0.01


_SMALL_LAYOUT = grid.make_layout(3, 10, 2, 4, 32)


@jax.jit
def _encode_grads(table, tdist, o, d, p0, p1, slope, t_focus):
  """Gradients of a loss on multisampled features (table, radius, slope)."""

  def loss(table, p1, slope):
    pts, perp = grid.multisample(
      jax.random.PRNGKey(0), tdist, o, d, p0, p1, slope, t_focus
    )
    f, inside = grid.encode(
      table, pts, 0.5 * perp, _SMALL_LAYOUT, jnp.zeros(3), 2.0
    )
    return jnp.sum(f**2) + jnp.sum(inside)

  return jax.grad(loss, argnums=(0, 1, 2))(table, p1, slope)


def _encode_reference(table, points, scales, layout, half):
  """float64 numpy encode: rows, weights and features, levels in a loop.

  Returns the [P, L * F] features and, per level, the rows [P, K, 8] and
  their weights (trilinear x downweight / K) for the gradient reference.
  """
  x = np.clip((points + half) / (2 * half), 0, 1)  # [P, K, 3]
  s = scales / (2 * half)
  feats, rows = [], []
  for n, size, offset, dense in zip(
    layout.resolutions, layout.sizes, layout.offsets, layout.dense, strict=True
  ):
    pos = x * n
    base = np.clip(np.floor(pos), 0, n - 1).astype(np.int64)
    frac = pos - base
    idx, wts = [], []
    for dz in (0, 1):
      for dy in (0, 1):
        for dx in (0, 1):
          c = base + np.array([dx, dy, dz])
          if dense:
            i = c[..., 0] + (n + 1) * (c[..., 1] + (n + 1) * c[..., 2])
          else:
            i = c[..., 0] ^ (c[..., 1] * 2654435761) ^ (c[..., 2] * 805459861)
            i = i % size
          w = np.prod(np.where([dx, dy, dz], frac, 1 - frac), axis=-1)
          idx.append(offset + i)
          wts.append(w)
    idx, wts = np.stack(idx, -1), np.stack(wts, -1)  # [P, K, 8]
    down = _erf(1 / (np.sqrt(8) * np.maximum(s * n, 0.01)))
    wts = wts * down[..., None] / points.shape[1]
    feats.append(np.einsum('pkc,pkcf->pf', wts, table[idx]))
    rows.append((idx, wts))
  return np.concatenate(feats, -1), rows


def _erf(x):
  """Elementwise float64 erf (math.erf)."""
  return np.vectorize(math.erf)(x)


def test_encode_and_its_gradient_match_a_numpy_reference():
  """Mixed dense and hashed levels, several multisamples, downweighted.

  The features equal a float64 loop over levels and corners, and the
  table's gradient of sum(features * c) equals the scatter-add of c times
  each row's weight.
  """
  layout = grid.make_layout(6, 10, 2, 4, 64)
  assert any(layout.dense) and not all(layout.dense)
  rng = np.random.default_rng(7)
  table = rng.normal(size=(layout.num_entries, 2))
  half = 1.5
  points = rng.uniform(-1.7, 1.7, (300, 6, 3))
  scales = rng.uniform(0, 0.1, (300, 6)) ** 2
  ref, rows = _encode_reference(table, points, scales, layout, half)
  encode = jax.jit(
    lambda t, p, s: grid.encode(t, p, s, layout, jnp.zeros(3), half)[0]
  )
  args = [jnp.asarray(a, jnp.float32) for a in (table, points, scales)]
  np.testing.assert_allclose(np.asarray(encode(*args)), ref, atol=2e-5)

  c = rng.normal(size=ref.shape)
  grad = jax.grad(lambda t: jnp.sum(encode(t, *args[1:]) * c))(args[0])
  ref_grad = np.zeros_like(table)
  num_f = layout.num_features
  for level, (idx, wts) in enumerate(rows):
    cl = c[:, level * num_f : (level + 1) * num_f]  # [P, F]
    contrib = wts[..., None] * cl[:, None, None, :]  # [P, K, 8, F]
    np.add.at(ref_grad, idx.reshape(-1), contrib.reshape(-1, num_f))
  np.testing.assert_allclose(np.asarray(grad), ref_grad, atol=2e-4)


@pytest.mark.parametrize(
  'radius,aperture', [(0.0, 0.0), (1e-3, 0.0), (1e-3, 0.3), (10.0, 1e6)]
)
def test_encode_finite_gradients(radius, aperture):
  layout = _SMALL_LAYOUT
  table = 1e-2 * jax.random.normal(
    jax.random.PRNGKey(0), (layout.num_entries, 2)
  )
  tdist, o, d, p0, p1, slope, t_focus = _one_ray(radius, aperture, focus=3.0)
  tdist = jnp.asarray([[2.0, 2.5, 3.0, 3.5]])

  grads = _encode_grads(table, tdist, o, d, p0, p1, slope, t_focus)
  for g in grads:
    assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize('var', [0.0, 1e-20, 1.0, 1e30])
def test_gaussian_scale_finite(var):
  covs = jnp.full((2, 3), var, jnp.float32)
  s, g = jax.value_and_grad(lambda c: jnp.sum(grid.gaussian_scale(c)))(covs)
  assert np.isfinite(s) and np.all(np.isfinite(g))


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
  p0, p1 = grid.pixel_terms(jnp.asarray([[radius]]), 'cone')
  slope = aperture / (2 * focus)
  s = grid.cross_section_scale(
    jnp.asarray([[t0, t1]], jnp.float32),
    p0,
    p1,
    jnp.asarray([[slope]], jnp.float32),
    jnp.asarray([[focus]], jnp.float32),
  )
  want = _cross_section_reference(t0, t1, 0.0, radius, slope, focus)
  np.testing.assert_allclose(float(s[0, 0]), want, rtol=2e-3)


def test_cross_section_scale_leaves_out_the_length_along_the_ray():
  """A long, thin frustum: the RMS over the axes is ruled by its length,
  the cross-section's scale is sqrt(int r^4 / (4 int r^2)), about r / 2."""
  tdist, o, d, p0, p1, slope, t_focus = _one_ray(1e-3)
  tdist = jnp.asarray([[2.0, 2.5]])
  cross = float(grid.cross_section_scale(tdist, p0, p1, slope, t_focus)[0, 0])
  _, covs = render.cast_rays(tdist, o, d, p1, slope, t_focus)
  rms = float(grid.gaussian_scale(covs)[0, 0])
  # r = 1e-3 t on [2, 2.5]: int t^4 = (2.5^5 - 2^5) / 5, int t^2 likewise.
  want = 1e-3 * np.sqrt((2.5**5 - 32) / 5 / (4 * (2.5**3 - 8) / 3))
  np.testing.assert_allclose(cross, want, rtol=1e-4)
  assert rms > 50 * cross


@pytest.mark.parametrize(
  'radius,aperture', [(0.0, 0.0), (1e-3, 0.0), (1e-3, 0.3), (10.0, 1e6)]
)
def test_cross_section_scale_finite_gradients(radius, aperture):
  tdist, _, _, p0, p1, slope, t_focus = _one_ray(radius, aperture, focus=3.0)
  tdist = jnp.asarray([[2.0, 2.5, 3.0, 3.5]])

  def total(tdist, p1, slope):
    return jnp.sum(grid.cross_section_scale(tdist, p0, p1, slope, t_focus))

  grads = jax.grad(total, argnums=(0, 1, 2))(tdist, p1, slope)
  for g in grads:
    assert np.all(np.isfinite(np.asarray(g)))


def test_points_outside_the_box_are_flagged():
  layout = grid.make_layout(2, 10, 2, 4, 8)
  table = jnp.ones((layout.num_entries, 2))
  pts = jnp.asarray([[[0.0, 0.0, 0.0]], [[3.0, 0.0, 0.0]]])
  encode = jax.jit(grid.encode, static_argnums=(3, 5))
  _, inside = encode(table, pts, jnp.zeros((2, 1)), layout, jnp.zeros(3), 1.0)
  np.testing.assert_array_equal(np.asarray(inside), [1.0, 0.0])


def test_sizing_object_scene_and_ndc():
  # Cameras on a sphere of radius 4 looking at the origin (Blender layout).
  dirs = np.random.default_rng(5).normal(size=(20, 3))
  dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
  centers = 4 * dirs
  r0 = 2 / np.sqrt(12) / 100  # 100 px across a unit-focal image
  sizing = grid.sizing_from_scene(
    centers, -centers, 2.0, 6.0, r0, 'cone', False, 16, 17
  )
  np.testing.assert_allclose(sizing['box_center'], 0, atol=1e-4)
  np.testing.assert_allclose(sizing['box_half_size'], 2.0, rtol=1e-4)
  # One cell per pixel spacing (1 / 100 at unit depth) at depth 2.
  assert sizing['max_resolution'] == int(np.ceil(4 / (2 / 100)))
  assert 2 ** sizing['log2_table_size'] >= sizing['max_resolution'] ** 2 / 4
  ndc = grid.sizing_from_scene(
    centers, -centers, 0.0, 1.0, r0, 'cylinder', True, 16, 14
  )
  assert ndc['box_half_size'] == 1.0 and ndc['box_center'] == (0.0, 0.0, 0.0)
  assert ndc['max_resolution'] == int(np.ceil(2 / (np.sqrt(3) * r0)))
  assert ndc['log2_table_size'] == 14  # capped


@pytest.mark.parametrize(
  'factor, log2_entries', [(0.25, 12), (1.0, 14), (4.0, 16), (1e-6, 4)]
)
def test_table_rule_factor(factor, log2_entries):
  # 116^2 = 13,456 finest-level face vertices; T is the next power of two
  # above c times that (at least 16).
  assert grid.table_entries_for(116, factor) == 2**log2_entries
  assert grid.table_entries_for(116, factor) >= factor * 116**2


def test_sizing_table_factor_and_cap():
  centers = np.array([[0.0, 0.0, 4.0], [4.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
  r0 = 2 / np.sqrt(12) / 100
  args = (centers, -centers, 2.0, 6.0, r0, 'cone', False, 16)
  small = grid.sizing_from_scene(*args, 30, table_factor=0.25)
  big = grid.sizing_from_scene(*args, 30, table_factor=4.0)
  assert small['max_resolution'] == big['max_resolution'] == 200
  assert small['log2_table_size'] == 14  # 200^2 / 4 = 10,000 -> 2^14
  assert big['log2_table_size'] == 18  # 4 * 200^2 = 160,000 -> 2^18
  capped = grid.sizing_from_scene(*args, 17, table_factor=4.0)
  assert capped['log2_table_size'] == 17
  with pytest.raises(ValueError, match='table_factor'):
    grid.sizing_from_scene(*args, 17, table_factor=0.0)
