"""A scale-aware multiresolution hash grid read through composite cones.

Instant-NGP's encoding (Mueller et al. 2022): L levels of resolution n_l,
geometric from min_resolution to max_resolution, each a table of F features
per vertex of an n_l^3 lattice over the scene's box, read by trilinear
interpolation. A level whose (n_l + 1)^3 vertices fit the table size T is
indexed densely (one entry per vertex, no collisions); finer levels hash
vertex (x, y, z) to (x * 1 ^ y * 2654435761 ^ z * 805459861) mod T. All
levels live in one table parameter, concatenated (offsets in GridLayout).

Made scale-aware as in Zip-NeRF (Barron et al. 2023, Sec. 3):
* multisampling: each frustum is read at K points and the features are
  averaged over them; cones.multisample places them over the COMPOSITE
  cone's cross-section (pixel cone plus the defocus bicone), so defocus
  spreads them over the blur disk; K = 1 reads the frustum's mean;
* downweighting: level l's features of a point with isotropic standard
  deviation s (in the box's unit coordinates) are scaled by
  erf(1 / sqrt(8 s^2 n_l^2)), the fraction of the Gaussian inside a cell
  (Zip-NeRF Eq. 9).

grid_sizing.py sizes the grid by the scene (box, finest resolution, table).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

# Instant-NGP's spatial hash primes (the first is 1 for cache coherence).
HASH_PRIMES = (1, 2654435761, 805459861)
# Zip-NeRF's multisample count; 1 reads the frustum's mean only.
MULTISAMPLE_COUNTS = (1, 6)
# How a frustum read at its mean only is downweighted: by the RMS standard
# deviation of its Gaussian over the three axes (gaussian_scale), or by its
# cross-section's alone (cones.cross_section_scale).
MEANS_SCALES = ('rms', 'cross_section')
# Indices are int32: a table of more entries cannot be addressed.
MAX_ENTRIES = 2**31 - 1

_TINY = float(jnp.finfo(jnp.float32).tiny)
# s * n below this gives erf(1 / sqrt(8) / 0.01) = 1 to float32 precision;
# the clamp keeps 1 / (s n) and its gradient finite at s = 0.
_MIN_SCALE_RES = 0.01


@dataclasses.dataclass(frozen=True)
class GridLayout:
  """Static description of the levels of a hash grid.

  Attributes:
    resolutions: level resolutions n_l (cells per box side), coarse first.
    sizes: entries of each level: (n_l + 1)^3 if dense, else the table size.
    offsets: first entry of each level in the concatenated table.
    dense: whether each level is indexed densely (else hashed).
    num_features: features per entry.
  """

  resolutions: tuple[int, ...]
  sizes: tuple[int, ...]
  offsets: tuple[int, ...]
  dense: tuple[bool, ...]
  num_features: int

  @property
  def num_entries(self) -> int:
    """Rows of the concatenated table."""
    return self.offsets[-1] + self.sizes[-1]


def level_resolutions(
  num_levels: int, min_resolution: int, max_resolution: int
) -> tuple[int, ...]:
  """Resolutions geometric from min to max (Instant-NGP Eq. 2), rounded."""
  res = np.geomspace(min_resolution, max_resolution, num_levels)
  return tuple(int(r) for r in np.round(res))


def make_layout(
  num_levels: int,
  log2_table_size: int,
  num_features: int,
  min_resolution: int,
  max_resolution: int,
) -> GridLayout:
  """The levels' resolutions, table sizes and offsets.

  Args:
    num_levels: L >= 1.
    log2_table_size: log2 of T, the most entries of one level.
    num_features: F >= 1 features per entry.
    min_resolution: coarsest resolution (>= 1).
    max_resolution: finest resolution (>= min_resolution).

  Returns:
    The GridLayout.

  Raises:
    ValueError: an option is out of range or the table cannot be addressed.
  """
  if num_levels < 1 or num_features < 1:
    raise ValueError(
      f'a grid needs >= 1 level and feature, got {num_levels} levels of '
      f'{num_features} features'
    )
  if not 1 <= min_resolution <= max_resolution:
    raise ValueError(
      'grid resolutions must satisfy 1 <= min <= max, got '
      f'{min_resolution}..{max_resolution}'
    )
  if not 4 <= log2_table_size <= 30:
    raise ValueError(
      f'grid log2_table_size must be in [4, 30], got {log2_table_size}'
    )
  table_size = 2**log2_table_size
  resolutions = level_resolutions(num_levels, min_resolution, max_resolution)
  dense = tuple((n + 1) ** 3 <= table_size for n in resolutions)
  sizes = tuple(
    (n + 1) ** 3 if d else table_size
    for n, d in zip(resolutions, dense, strict=True)
  )
  offsets = tuple(int(o) for o in np.cumsum((0,) + sizes[:-1]))
  layout = GridLayout(resolutions, sizes, offsets, dense, num_features)
  if layout.num_entries * num_features > MAX_ENTRIES:
    raise ValueError(
      f'grid of {layout.num_entries} entries x {num_features} features does '
      'not fit int32 indexing: use fewer levels or a smaller table'
    )
  return layout


def dense_indices(corners: jax.Array, resolution) -> jax.Array:
  """Row-major index of lattice vertices in a dense level.

  Args:
    corners: [..., 3] int32 vertex coordinates in [0, resolution].
    resolution: cells per side n (n + 1 vertices), an int or an int32
      scalar array.

  Returns:
    [...] int32 indices in [0, (n + 1)^3).
  """
  side = resolution + 1
  return corners[..., 0] + side * (corners[..., 1] + side * corners[..., 2])


def hash_indices(corners: jax.Array, table_size) -> jax.Array:
  """Instant-NGP's spatial hash of lattice vertices (Eq. 4).

  Args:
    corners: [..., 3] int32 non-negative vertex coordinates.
    table_size: T, a power of two, an int or an integer scalar array.

  Returns:
    [...] int32 indices in [0, T).
  """
  # uint32 products wrap modulo 2^32, as in Instant-NGP.
  c = corners.astype(jnp.uint32)
  h = c[..., 0] * jnp.uint32(HASH_PRIMES[0])
  h = h ^ (c[..., 1] * jnp.uint32(HASH_PRIMES[1]))
  h = h ^ (c[..., 2] * jnp.uint32(HASH_PRIMES[2]))
  mask = (jnp.asarray(table_size) - 1).astype(jnp.uint32)
  return (h & mask).astype(jnp.int32)


_CORNERS = np.array(
  [[(i >> k) & 1 for k in range(3)] for i in range(8)], np.int32
)  # [8, 3]: corner offsets, x fastest.


def _per_level(layout: GridLayout) -> tuple[np.ndarray, ...]:
  """The layout's per-level resolutions, sizes, offsets and dense flags."""
  return (
    np.asarray(layout.resolutions, np.int32),
    np.asarray(layout.sizes, np.int64),
    np.asarray(layout.offsets, np.int32),
    np.asarray(layout.dense),
  )


def level_corners(
  x: jax.Array, res, size, offset, dense
) -> tuple[jax.Array, jax.Array]:
  """Table rows and trilinear weights of the 8 cell corners on one level.

  The level's description may be traced scalars (a scan over levels).

  Args:
    x: [..., 3] points in the box's unit coordinates, in [0, 1].
    res: the level's resolution n.
    size: the level's number of entries (a power of two if hashed).
    offset: the level's first row in the concatenated table.
    dense: whether the level is indexed densely.

  Returns:
    indices [..., 8] int32 rows of the concatenated table, and weights
    [..., 8] (summing to 1 over the corners).
  """
  pos = x * jnp.asarray(res, x.dtype)
  # Clip the cell so x = 1 interpolates inside the last cell.
  base = jnp.clip(jnp.floor(pos), 0, res - 1)
  frac = pos - base
  corners = base.astype(jnp.int32)[..., None, :] + _CORNERS  # [..., 8, 3]
  w = jnp.prod(
    jnp.where(_CORNERS, frac[..., None, :], 1 - frac[..., None, :]), axis=-1
  )
  idx = jnp.where(
    dense, dense_indices(corners, res), hash_indices(corners, size)
  )
  return idx + offset, w


def _weighted_read(
  table: jax.Array, x: jax.Array, scale: jax.Array, layout: GridLayout
) -> jax.Array:
  """Sum over points and corners of weighted table rows, per level.

  The levels are a scan, each level's corners one gather and one
  contraction (a dot) with the weights. On XLA's CPU backend this measured
  about 25x faster (train step, 6 multisamples) than all levels in one
  program: there XLA fused the points' computation into every corner
  index and level and recomputed it, and copied each level's block into
  place; an optimization barrier does not stop it (the CPU pipeline
  removes barriers before fusion). The scan body is rematerialised in the
  backward pass rather than stacking its residuals (no slower, far less
  memory). benchmarks/grid_speed.py measures it.

  Args:
    table: [E, F] the concatenated table.
    x: [..., K, 3] points in unit box coordinates, in [0, 1].
    scale: [..., K, L] a factor per point and level.
    layout: the GridLayout.

  Returns:
    [..., L, F]: sum_k scale[k, l] * (level l's trilinear read at x[k]).
  """

  @jax.checkpoint
  def level(carry, args):
    *description, level_scale = args
    idx, w = level_corners(x, *description)  # [..., K, 8]
    # Indices are in range by construction: skip the bounds handling.
    values = table.at[idx].get(mode='promise_in_bounds')  # [..., K, 8, F]
    w = w * level_scale[..., None]
    return carry, jnp.einsum('...kc,...kcf->...f', w, values)

  args = _per_level(layout) + (jnp.moveaxis(scale, -1, 0),)
  _, feats = jax.lax.scan(level, None, args)  # [L, ..., F]
  return jnp.moveaxis(feats, 0, -2)


def interpolate(
  table: jax.Array, x: jax.Array, layout: GridLayout
) -> jax.Array:
  """Trilinear interpolation of every level at points.

  Args:
    table: [E, F] the concatenated table (E = layout.num_entries).
    x: [..., 3] points in unit box coordinates (clipped to [0, 1]).
    layout: the GridLayout.

  Returns:
    [..., L, F] features.
  """
  x = jnp.clip(x, 0.0, 1.0)[..., None, :]
  ones = jnp.ones(x.shape[:-1] + (len(layout.resolutions),), table.dtype)
  return _weighted_read(table, x, ones, layout)


def downweights(scale: jax.Array, resolutions: tuple[int, ...]) -> jax.Array:
  """Zip-NeRF's per-level weights erf(1 / sqrt(8 s^2 n^2)) (Eq. 9).

  The fraction of an isotropic Gaussian of standard deviation s inside a
  cube of side 1 / n centred on its mean, per axis: -> 1 for s << 1 / n,
  -> 0 for s >> 1 / n.

  Args:
    scale: [...] standard deviations s in unit box coordinates (>= 0).
    resolutions: the levels' n.

  Returns:
    [..., L] weights in [0, 1].
  """
  res = jnp.asarray(resolutions, jnp.float32)
  q = jnp.maximum(scale[..., None] * res, _MIN_SCALE_RES)
  return jax.scipy.special.erf(1 / (np.sqrt(8) * q))


def gaussian_scale(covs: jax.Array) -> jax.Array:
  """Isotropic standard deviation of diagonal covariances.

  Args:
    covs: [..., 3] covariance diagonals (world units^2).

  Returns:
    [...] sqrt of the mean variance (the RMS over the axes).
  """
  return jnp.sqrt(jnp.maximum(jnp.mean(covs, axis=-1), _TINY))


def encode(
  table: jax.Array,
  points: jax.Array,
  scales: jax.Array,
  layout: GridLayout,
  box_center: jax.Array,
  box_half_size: float,
) -> tuple[jax.Array, jax.Array]:
  """Multisampled, downweighted grid features of each frustum.

  Args:
    table: [E, F] the concatenated table.
    points: [..., K, 3] multisample positions (world or NDC units).
    scales: [..., K] each point's isotropic standard deviation (same units).
    layout: the GridLayout.
    box_center: [3] the box's centre.
    box_half_size: the box's half side (> 0).

  Returns:
    features [..., L * F], the mean over the K points of each level's
    weighted features, and inside [...], the fraction of the points inside
    the box (points outside read the clipped boundary and should carry no
    density).
  """
  side = 2 * box_half_size
  x = (points - (jnp.asarray(box_center) - box_half_size)) / side
  inside = jnp.all((x >= 0) & (x <= 1), axis=-1)
  # The mean over the K points folds into the weights of one contraction.
  w = downweights(scales / side, layout.resolutions) / points.shape[-2]
  feats = _weighted_read(table, jnp.clip(x, 0.0, 1.0), w, layout)
  features = feats.reshape(feats.shape[:-2] + (-1,))
  return features, jnp.mean(inside.astype(features.dtype), axis=-1)


# Level L >= 1 of a max pyramid bounds the values within this many of its
# own vertex spacings of a read point (max_pyramid). 2 reaches about half as
# far past a cone's radius as 1 does, at the same cost.
MAX_PYRAMID_COVER = 2


def _max_pool_2x(values: jax.Array, half_window: int) -> jax.Array:
  """Every other vertex's max over the vertices within half_window of it.

  Args:
    values: [a + 1, b + 1, c + 1, F] vertex values.
    half_window: the window's half side, in vertices (inf norm).

  Returns:
    [ceil(a / 2) + 1, ceil(b / 2) + 1, ceil(c / 2) + 1, F]: at vertex v the
    max of values[j] over |j - 2 v|_inf <= half_window, per feature.
  """
  # Separable: a max over a cube is a max along each axis in turn. The pad
  # is -inf (reduce_window's init), so it never wins a window; an odd
  # number of cells pads the far side by one vertex more, so the coarse
  # lattice still spans the fine one.
  for axis in range(3):
    cells = values.shape[axis] - 1
    coarse = -(-cells // 2)
    window, strides, padding = [1] * 4, [1] * 4, [(0, 0)] * 4
    window[axis], strides[axis] = 2 * half_window + 1, 2
    padding[axis] = (half_window, half_window + 2 * coarse - cells)
    values = jax.lax.reduce_window(
      values, -jnp.inf, jax.lax.max, window, strides, padding
    )
  return values


def max_pyramid(values: jax.Array, num_levels: int) -> tuple[jax.Array, ...]:
  """A dense level's vertex values and its dilated, coarser copies.

  Level 0 is values itself, with cell h_0. Level L >= 1 has vertex spacing
  h_L = 2^L h_0 and holds at vertex v the max of the level-0 values at the
  vertices j with |j - v|_inf <= (MAX_PYRAMID_COVER + 1) h_L. A trilinear
  read of level L at a point p is a convex combination of the 8 corners of
  p's cell, each within h_L of p, so it is >= every level-0 value within
  MAX_PYRAMID_COVER h_L of p, and it reads nothing farther than
  (MAX_PYRAMID_COVER + 2) h_L. Negated values give a min pyramid. Gradients
  pass to each window's argmax.

  Args:
    values: [n + 1, n + 1, n + 1, F] vertex values of a dense level,
      indexed [z, y, x] (dense_indices' row-major order, reshaped).
    num_levels: the levels to build above level 0 (>= 0).

  Returns:
    num_levels + 1 arrays, level L [m_L + 1, m_L + 1, m_L + 1, F] with
    m_L = ceil(n / 2^L).
  """
  levels = [values]
  # Level 1 pools level 0 over (cover + 1) h_1; each later level pools its
  # predecessor over (cover + 1) of the predecessor's spacings, which with
  # the predecessor's own window makes (cover + 1) of its own.
  half_window = 2 * (MAX_PYRAMID_COVER + 1)
  for _ in range(num_levels):
    levels.append(_max_pool_2x(levels[-1], half_window))
    half_window = MAX_PYRAMID_COVER + 1
  return tuple(levels)


def max_pyramid_level(radii: jax.Array, num_levels: int) -> jax.Array:
  """The max pyramid level that bounds each cone's cross-section.

  Args:
    radii: [...] cone radii in level-0 cells (>= 0).
    num_levels: the levels built above level 0.

  Returns:
    [...] int32 levels: 0 (the plain level-0 read) for a radius under one
    cell, else the smallest L >= 1 with MAX_PYRAMID_COVER 2^L >= radius + 1
    (max_pyramid: a level-0 value within radius + 1 cells of the point is
    within radius of some point of the cross-section's disk), at most
    num_levels.
  """
  covers = MAX_PYRAMID_COVER * 2.0 ** np.arange(1, max(num_levels, 1))
  short = jnp.sum(covers < radii[..., None] + 1, axis=-1, dtype=jnp.int32)
  return jnp.where(radii < 1, 0, jnp.minimum(1 + short, num_levels))


def read_max_pyramid(
  levels: tuple[jax.Array, ...], x: jax.Array, level: jax.Array
) -> jax.Array:
  """Trilinear read of each point at its own level of a max pyramid.

  Level 0 reads as interpolate does on a dense level.

  Args:
    levels: max_pyramid's arrays.
    x: [..., 3] points in unit box coordinates, in [0, 1].
    level: [...] int32 level of each point.

  Returns:
    [..., F] the interpolated values.
  """
  cells = levels[0].shape[0] - 1
  res = np.array([v.shape[0] - 1 for v in levels], np.int32)
  rows = [v.size // v.shape[-1] for v in levels]
  offsets = np.cumsum([0] + rows[:-1]).astype(np.int32)
  # Level L spans m_L 2^L >= n level-0 cells: a point's coordinate in it.
  fraction = np.array(
    [cells / (2**i * m) for i, m in enumerate(res)], np.float32
  )
  table = jnp.concatenate([v.reshape(-1, v.shape[-1]) for v in levels])
  level = level[..., None]
  idx, w = level_corners(
    x * jnp.asarray(fraction)[level],
    jnp.asarray(res)[level],
    1,
    jnp.asarray(offsets)[level],
    True,
  )
  values = table.at[idx].get(mode='promise_in_bounds')  # [..., 8, F]
  return jnp.einsum('...c,...cf->...f', w, values)
