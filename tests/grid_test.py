"""Tests for grid.py: hashing, interpolation, downweighting, encoding."""

import math

import cone_reference
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import cones
from nerfocus_jax import grid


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
  level = (hashed.resolutions[0], hashed.sizes[0], hashed.offsets[0], False)
  idx, _ = grid.level_corners(jnp.asarray(x), *level)
  idx = np.asarray(idx)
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


@pytest.mark.parametrize('kind', grid.DOWNWEIGHTINGS)
@pytest.mark.parametrize('scale', [0.0, 1e-10, 1e-3, 1.0, 1e10, np.inf])
def test_downweights_finite_gradients(scale, kind):
  g = jax.grad(lambda s: jnp.sum(grid.downweights(s, (16, 256), kind)))(
    jnp.float32(scale)
  )
  assert np.isfinite(g)


def test_gaussian_downweights_are_a_sinusoids_attenuation():
  # Monte-Carlo: the mean of cos(2 pi f x) over x ~ N(0, s^2), f = n / 4.
  rng = np.random.default_rng(0)
  z = rng.standard_normal(400_000)
  res = (16, 64, 256)
  for s in (0.001, 0.004, 0.01):
    w = np.asarray(grid.downweights(jnp.float32(s), res, 'gaussian'))
    mc = [np.mean(np.cos(2 * np.pi * (n / 4) * s * z)) for n in res]
    np.testing.assert_allclose(w, mc, atol=5e-3)


def test_gaussian_downweights_track_erf_then_fall_faster():
  q = np.linspace(0.0, 1.0, 201, dtype=np.float32)
  erf = np.asarray(grid.downweights(jnp.asarray(q), (1,), 'erf'))[:, 0]
  gauss = np.asarray(grid.downweights(jnp.asarray(q), (1,), 'gaussian'))
  np.testing.assert_allclose(gauss[:, 0], erf, atol=0.1)
  wide = jnp.asarray([2.0, 4.0, 1e10])
  erf_wide = np.asarray(grid.downweights(wide, (1,), 'erf'))[:, 0]
  gauss_wide = np.asarray(grid.downweights(wide, (1,), 'gaussian'))[:, 0]
  assert np.all(erf_wide[:2] > 0.09)
  assert gauss_wide[0] < 1e-2 and gauss_wide[1] < 1e-8
  assert np.all(gauss_wide >= 0)


def test_downweights_refuse_an_unknown_kind():
  with pytest.raises(ValueError, match='downweighting must be one of'):
    grid.downweights(jnp.float32(0.1), (16,), 'box')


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
  profile = cones.ConeProfile(zero, p1, zero, one)
  pts, perp = cones.multisample(key, tdist, origins, directions, profile)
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
def _encode_grads(table, tdist, o, d, profile):
  """Gradients of a loss on multisampled features (table, radius, slope)."""

  def loss(table, p1, slope):
    lensed = profile.replace(p1=p1, coc_slope=slope)
    pts, perp = cones.multisample(jax.random.PRNGKey(0), tdist, o, d, lensed)
    f, inside = grid.encode(
      table, pts, 0.5 * perp, _SMALL_LAYOUT, jnp.zeros(3), 2.0
    )
    return jnp.sum(f**2) + jnp.sum(inside)

  return jax.grad(loss, argnums=(0, 1, 2))(table, profile.p1, profile.coc_slope)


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
  _, o, d, profile = cone_reference.one_ray(radius, aperture, focus=3.0)
  tdist = jnp.asarray([[2.0, 2.5, 3.0, 3.5]])

  grads = _encode_grads(table, tdist, o, d, profile)
  for g in grads:
    assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize('var', [0.0, 1e-20, 1.0, 1e30])
def test_gaussian_scale_finite(var):
  covs = jnp.full((2, 3), var, jnp.float32)
  s, g = jax.value_and_grad(lambda c: jnp.sum(grid.gaussian_scale(c)))(covs)
  assert np.isfinite(s) and np.all(np.isfinite(g))


def test_points_outside_the_box_are_flagged():
  layout = grid.make_layout(2, 10, 2, 4, 8)
  table = jnp.ones((layout.num_entries, 2))
  pts = jnp.asarray([[[0.0, 0.0, 0.0]], [[3.0, 0.0, 0.0]]])
  encode = jax.jit(grid.encode, static_argnums=(3, 5))
  _, inside = encode(table, pts, jnp.zeros((2, 1)), layout, jnp.zeros(3), 1.0)
  np.testing.assert_array_equal(np.asarray(inside), [1.0, 0.0])


def _vertex_positions(n):
  """[(n + 1)^3, 3] (x, y, z) cell coordinates of a [z, y, x] array's rows."""
  zyx = np.stack(np.meshgrid(*[np.arange(n + 1)] * 3, indexing='ij'), -1)
  return zyx.reshape(-1, 3)[:, ::-1].astype(np.float64)


# Jitted: one compile is quicker than dispatching the passes op by op.
_max_pyramid = jax.jit(grid.max_pyramid, static_argnums=1)


@pytest.mark.parametrize('cells', [8, 9])
def test_max_pyramid_reads_bound_the_values_within_their_cover(cells):
  """Level L >= 1 read at p is >= every level-0 value within
  MAX_PYRAMID_COVER 2^L cells of p and <= the max within (cover + 2) 2^L
  (float64 brute force over the vertices); level 0 reads as interpolate
  on a dense level; odd resolutions too."""
  rng = np.random.default_rng(cells)
  values = rng.normal(size=(cells + 1,) * 3).astype(np.float32)
  table = jnp.asarray(values.reshape(-1, 1))
  num_levels = 3
  pyramid = _max_pyramid(jnp.asarray(values), num_levels)
  assert [v.shape[0] for v in pyramid] == [
    -(-cells // 2**i) + 1 for i in range(num_levels + 1)
  ]
  x = jnp.asarray(rng.uniform(size=(400, 3)), jnp.float32)
  level = rng.integers(1, num_levels + 1, 400)
  read = jax.jit(grid.read_max_pyramid)
  got = np.asarray(read(table, pyramid, x, jnp.asarray(level, jnp.int32)))[:, 0]
  vertices = _vertex_positions(cells)
  flat = values.reshape(-1).astype(np.float64)
  cover = grid.MAX_PYRAMID_COVER
  for p, lvl, out in zip(np.asarray(x) * cells, level, got, strict=True):
    dist = np.abs(vertices - p).max(axis=-1)
    assert out >= flat[dist <= cover * 2**lvl].max() - 1e-6
    assert out <= flat[dist <= (cover + 2) * 2**lvl].max() + 1e-6
  layout = grid.make_layout(1, 14, 1, cells, cells)
  np.testing.assert_allclose(
    read(table, pyramid, x, jnp.zeros(400, jnp.int32)),
    grid.interpolate(table, x, layout)[:, 0],
    rtol=0,
    atol=1e-6,
  )


def test_max_pyramid_level_is_the_finest_that_covers_the_radius():
  """Under a cell: level 0; else the smallest L >= 1 whose cover
  MAX_PYRAMID_COVER 2^L is >= radius + 1 cell, clipped to the levels."""
  cover = grid.MAX_PYRAMID_COVER
  radii = np.concatenate([np.linspace(0, 40, 801), [0.999, 1.0, 3.0, 7.0]])
  for num_levels in (0, 1, 4):
    level = np.asarray(
      grid.max_pyramid_level(jnp.asarray(radii, jnp.float32), num_levels)
    )
    for r, lvl in zip(radii, level, strict=True):
      if r < 1 or num_levels == 0:
        assert lvl == 0
        continue
      assert 1 <= lvl <= num_levels
      assert lvl == num_levels or cover * 2**lvl >= r + 1
      assert lvl == 1 or cover * 2 ** (lvl - 1) < r + 1


def test_max_pyramid_gradient_goes_to_the_windows_argmax():
  """A read's gradient is finite, sums to 1 (convex weights, one argmax a
  window) and sits on at most 8 vertices, each its window's max."""
  rng = np.random.default_rng(3)
  values = rng.normal(size=(17, 17, 17)).astype(np.float32)
  x = jnp.asarray([[0.37, 0.52, 0.61]], jnp.float32)
  pyramid = _max_pyramid(jnp.asarray(values), 2)

  def read(table):
    return grid.read_max_pyramid(table, pyramid, x, jnp.asarray([2])).sum()

  g = np.asarray(jax.grad(read)(jnp.asarray(values.reshape(-1, 1))))[:, 0]
  assert np.all(np.isfinite(g))
  np.testing.assert_allclose(g.sum(), 1.0, rtol=1e-5)
  assert 1 <= np.count_nonzero(g) <= 8
  # The level-2 corners of the point's cell (spacing 4 cells), and the
  # window of (cover + 1) 4 cells each corner's value is the max over.
  base = np.floor(np.asarray(x[0]) * 16 / 4)
  corners = 4 * (base + np.asarray(list(np.ndindex(2, 2, 2))))
  vertices = _vertex_positions(16)
  flat = values.reshape(-1)
  maxima = []
  for c in corners:
    window = np.abs(vertices - c).max(-1) <= (grid.MAX_PYRAMID_COVER + 1) * 4
    maxima.append(np.flatnonzero(window)[np.argmax(flat[window])])
  assert set(np.flatnonzero(g)) <= set(maxima)
