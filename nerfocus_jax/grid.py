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
# How level l's features are weighted by a point's standard deviation s:
# Zip-NeRF's erf (the fraction of the Gaussian inside a cell, decaying as
# 1 / (s n) once s n > 1), or 'gaussian', the attenuation of a sinusoid at a
# quarter of the level's sample rate (decaying as exp(-s^2 n^2)); see
# downweights.
DOWNWEIGHTINGS = ('erf', 'gaussian')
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


def downweights(
  scale: jax.Array, resolutions: tuple[int, ...], kind: str = 'erf'
) -> jax.Array:
  """Per-level weights of a point's features by its Gaussian's size.

  'erf': Zip-NeRF's erf(1 / sqrt(8 s^2 n^2)) (Eq. 9), the fraction of an
  isotropic Gaussian of standard deviation s inside a cube of side 1 / n
  centred on its mean, per axis: -> 1 for s << 1 / n, ~ 0.2 / (s n) for
  s >> 1 / n, so a frustum many cells wide still reads a tenth or so of a
  fine level.

  'gaussian': exp(-pi^2 s^2 n^2 / 8), the factor by which a Gaussian of
  standard deviation s attenuates a sinusoid of n / 4 cycles per unit (a
  quarter of the level's n samples per unit, half its Nyquist frequency):
  within 0.1 of erf's weight for s n <= 1, then a prefilter that removes a
  level the frustum is several cells wide on (7e-3 at s n = 2, 2.7e-9 at 4).

  Args:
    scale: [...] standard deviations s in unit box coordinates (>= 0).
    resolutions: the levels' n.
    kind: one of DOWNWEIGHTINGS.

  Returns:
    [..., L] weights in [0, 1].

  Raises:
    ValueError: an unknown kind.
  """
  if kind not in DOWNWEIGHTINGS:
    raise ValueError(
      f'downweighting must be one of {DOWNWEIGHTINGS}, got {kind!r}'
    )
  res = jnp.asarray(resolutions, jnp.float32)
  q = jnp.maximum(scale[..., None] * res, _MIN_SCALE_RES)
  if kind == 'gaussian':
    # exp(-pi^2 / 8 * 100^2) is 0 in float32; the clamp keeps the
    # gradient 0 rather than inf * 0 at s = inf.
    q = jnp.minimum(q, 100.0)
    return jnp.exp(-(np.pi**2 / 8) * q**2)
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
  downweighting: str = 'erf',
) -> tuple[jax.Array, jax.Array]:
  """Multisampled, downweighted grid features of each frustum.

  Args:
    table: [E, F] the concatenated table.
    points: [..., K, 3] multisample positions (world or NDC units).
    scales: [..., K] each point's isotropic standard deviation (same units).
    layout: the GridLayout.
    box_center: [3] the box's centre.
    box_half_size: the box's half side (> 0).
    downweighting: the levels' weights, one of DOWNWEIGHTINGS (downweights).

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
  w = downweights(scales / side, layout.resolutions, downweighting)
  w = w / points.shape[-2]
  feats = _weighted_read(table, jnp.clip(x, 0.0, 1.0), w, layout)
  features = feats.reshape(feats.shape[:-2] + (-1,))
  return features, jnp.mean(inside.astype(features.dtype), axis=-1)


# Level L >= 1 of a max pyramid bounds the values within this many of its
# own vertex spacings of a read point (max_pyramid). 2 reaches about half as
# far past a cone's radius as 1 does, at the same cost.
MAX_PYRAMID_COVER = 2


def _max_along(
  values: jax.Array, index: jax.Array, axis: int, half_window: int, stride
) -> tuple[jax.Array, jax.Array]:
  """Every stride-th vertex's max over half_window vertices each side.

  Args:
    values: [..., c + 1, ...] vertex values along axis.
    index: the same shape: what to carry from each max's argmax.
    axis: the axis to pool.
    half_window: the window's half width, in vertices.
    stride: 1 or 2.

  Returns:
    The maxima and their argmax's index, [..., ceil(c / stride) + 1, ...]
    each; ties go to the first vertex.
  """
  cells = values.shape[axis] - 1
  out = -(-cells // stride)
  # The pad is -inf, so it never wins; with stride 2 and an odd number of
  # cells the far side gets one vertex more, so the output spans the input.
  pad = [(0, 0)] * values.ndim
  pad[axis] = (half_window, half_window + stride * out - cells)
  values = jnp.pad(values, pad, constant_values=-jnp.inf)
  index = jnp.pad(index, pad)
  best, best_index = None, None
  # Strided slices and selects that carry the argmax, so a read's gradient
  # is a gather's: XLA's CPU backend runs the gradient of a max
  # reduce_window (select_and_scatter) far slower (docs/experiments.md).
  for k in range(2 * half_window + 1):
    window = [slice(None)] * values.ndim
    window[axis] = slice(k, k + stride * out + 1, stride)
    v, i = values[tuple(window)], index[tuple(window)]
    if best is None:
      best, best_index = v, i
    else:
      take = v > best
      best = jnp.where(take, v, best)
      best_index = jnp.where(take, i, best_index)
  return best, best_index


def max_pyramid(values: jax.Array, num_levels: int) -> tuple[jax.Array, ...]:
  """Where the maxima of a dense level's values over growing windows lie.

  Level 0 is the dense level, with cell h_0. Level L >= 1 has vertex
  spacing h_L = 2^L h_0; its vertex v stands for D_L(v), the max of the
  level-0 values at the vertices j with |j - v|_inf <= (MAX_PYRAMID_COVER
  + 1) h_L, and holds the row of the level-0 vertex where it lies. A
  trilinear read of D_L at a point p (read_max_pyramid) is a convex
  combination of the 8 corners of p's cell, each within h_L of p, so it is
  >= every level-0 value within MAX_PYRAMID_COVER h_L of p, and it reads
  nothing farther than (MAX_PYRAMID_COVER + 2) h_L.

  Args:
    values: [n + 1, n + 1, n + 1] vertex values of a dense level, indexed
      [z, y, x] (dense_indices' row-major order, reshaped).
    num_levels: the levels to build above level 0 (>= 0).

  Returns:
    num_levels + 1 int32 arrays of level-0 rows (no gradient), level L
    [m_L + 1, m_L + 1, m_L + 1] with m_L = ceil(n / 2^L); level 0 is each
    vertex's own row.
  """
  values = jax.lax.stop_gradient(values)
  index = jnp.arange(values.size, dtype=jnp.int32).reshape(values.shape)
  levels = [index]
  for level in range(1, num_levels + 1):
    # Level 1 pools the dense level over half = 2 (cover + 1) of its
    # vertices; each later level pools its predecessor's maxima over
    # half = cover + 1 of their spacings, which with their own windows
    # makes (cover + 1) h_L. Per axis in two passes: +-a about every other
    # vertex, then +-b of those (a + 2 b = half; a >= 1 leaves no vertex
    # out). The strided passes go first, so the others run on the coarse
    # lattice.
    half = (MAX_PYRAMID_COVER + 1) * (2 if level == 1 else 1)
    a = 2 - half % 2
    for axis in range(3):
      values, index = _max_along(values, index, axis, a, 2)
    for axis in range(3):
      values, index = _max_along(values, index, axis, (half - a) // 2, 1)
    levels.append(index)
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
  table: jax.Array,
  pyramid: tuple[jax.Array, ...],
  x: jax.Array,
  level: jax.Array,
) -> jax.Array:
  """Trilinear read of each point at its own level of a max pyramid.

  Each corner reads the table at its maximum's row, so gradients reach the
  argmax. Level 0 reads as interpolate does on a dense level.

  Args:
    table: [(n + 1)^3, F] the dense level's rows.
    pyramid: max_pyramid's arrays.
    x: [..., 3] points in unit box coordinates, in [0, 1].
    level: [...] int32 level of each point.

  Returns:
    [..., F] the interpolated values.
  """
  cells = pyramid[0].shape[0] - 1
  res = np.array([v.shape[0] - 1 for v in pyramid], np.int32)
  offsets = np.cumsum([0] + [v.size for v in pyramid[:-1]]).astype(np.int32)
  rows = jnp.concatenate([v.reshape(-1) for v in pyramid])
  # A point's coordinate in level L's cells of 2^L level-0 cells.
  scale = jnp.asarray(cells / 2.0 ** np.arange(len(pyramid)), jnp.float32)
  pos = x * scale[level][..., None]
  level_res = jnp.asarray(res)[level]
  base = jnp.clip(jnp.floor(pos), 0, level_res[..., None] - 1)
  frac = pos - base
  base = base.astype(jnp.int32)
  level_offset = jnp.asarray(offsets)[level]

  def corner(total, offset):
    # The corner's maximum's row, then its value. A scan over the corners
    # keeps XLA from fusing the pyramid's last pooling passes into the
    # gathers, where it recomputes them for every read (docs/experiments.md).
    idx = dense_indices(base + offset, level_res) + level_offset
    row = rows.at[idx].get(mode='promise_in_bounds')
    value = table.at[row].get(mode='promise_in_bounds')  # [..., F]
    w = jnp.prod(jnp.where(offset > 0, frac, 1 - frac), axis=-1)
    return total + w[..., None] * value, None

  zeros = jnp.zeros(x.shape[:-1] + table.shape[-1:], table.dtype)
  total, _ = jax.lax.scan(corner, zeros, jnp.asarray(_CORNERS))
  return total
