"""A scale-aware multiresolution hash grid read through composite cones.

Instant-NGP's encoding (Mueller et al. 2022): L levels of resolution n_l,
geometric from min_resolution to max_resolution, each a table of F features
per vertex of an n_l^3 lattice over the scene's box, read by trilinear
interpolation. A level whose (n_l + 1)^3 vertices fit the table size T is
indexed densely (one entry per vertex, no collisions); finer levels hash
vertex (x, y, z) to (x * 1 ^ y * 2654435761 ^ z * 805459861) mod T. All
levels live in one table parameter, concatenated (offsets in GridLayout).

Made scale-aware as in Zip-NeRF (Barron et al. 2023, Sec. 3):
* multisampling: each frustum is read at K = 6 points, a hexagonal spiral
  across its cross-section and along its length (camp_zipnerf's
  coord.hexify). Here the lateral spread follows the COMPOSITE cone radius
  (pixel cone plus the defocus bicone, render.py) at each point's depth, so
  defocus spreads the points over the blur disk; the features are averaged
  over the K points;
* downweighting: level l's features of a point with isotropic standard
  deviation s (in the box's unit coordinates) are scaled by
  erf(1 / sqrt(8 s^2 n_l^2)), the fraction of the Gaussian inside a cell
  (Zip-NeRF Eq. 9).

sizing_from_scene sizes the grid by the scene (box, finest resolution,
table size); its docstring states the rule.
"""

import dataclasses
import math as pymath
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from nerfocus_jax import lens
from nerfocus_jax import render

# Instant-NGP's spatial hash primes (the first is 1 for cache coherence).
HASH_PRIMES = (1, 2654435761, 805459861)
# Zip-NeRF's multisample count; 1 reads the frustum's mean only.
MULTISAMPLE_COUNTS = (1, 6)
# How a frustum read at its mean only is downweighted: by the RMS standard
# deviation of its Gaussian over the three axes (gaussian_scale), or by its
# cross-section's alone (cross_section_scale).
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


def corner_indices_and_weights(
  x: jax.Array, layout: GridLayout
) -> tuple[jax.Array, jax.Array]:
  """Table rows and trilinear weights of the 8 cell corners on every level.

  Args:
    x: [..., 3] points in the box's unit coordinates, in [0, 1].
    layout: the GridLayout.

  Returns:
    indices [..., L, 8] int32 rows of the concatenated table, and weights
    [..., L, 8] (summing to 1 over the corners).
  """
  levels = [
    level_corners(x, *args) for args in zip(*_per_level(layout), strict=True)
  ]
  indices, weights = zip(*levels, strict=True)
  return jnp.stack(indices, axis=-2), jnp.stack(weights, axis=-2)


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


def composite_radius(
  t: jax.Array,
  p0: jax.Array,
  p1: jax.Array,
  coc_slope: jax.Array,
  t_focus: jax.Array,
  lens_model: str = 'diameter_sum',
) -> jax.Array:
  """Radius of the composite cone at ray parameter t (render.py's r(t)).

  Args:
    t: [..., n] ray parameters.
    p0: [..., 1] pixel term p(t) = p0 + p1 t, constant part.
    p1: [..., 1] pixel term slope.
    coc_slope: [..., 1] defocus radius per unit t (lens.defocus_profile).
    t_focus: [..., 1] ray parameter of the focal plane.
    lens_model: 'diameter_sum' (p + |e|) or 'variance_sum' (sqrt(p^2 + e^2)).

  Returns:
    [..., n] radii (world units, or NDC units for NDC rays).
  """
  if lens_model not in lens.LENS_MODELS:
    raise ValueError(
      f'lens_model must be one of {lens.LENS_MODELS}, got {lens_model!r}'
    )
  pixel = jnp.abs(p0 + p1 * t)
  defocus = coc_slope * jnp.abs(t - t_focus)
  if lens_model == 'diameter_sum':
    return pixel + defocus
  # Floor under the sqrt so its gradient stays finite at a zero radius.
  return jnp.sqrt(jnp.maximum(pixel**2 + defocus**2, _TINY))


def pixel_terms(
  radii: jax.Array, ray_shape: str
) -> tuple[jax.Array, jax.Array]:
  """The pixel term p(t) = p0 + p1 t of render.cast_rays.

  Args:
    radii: [..., 1] pixel-footprint radius at t = 1.
    ray_shape: 'cone' (p0 = 0, p1 = radii) or 'cylinder' (p0 = radii).

  Returns:
    p0, p1: [..., 1] each.
  """
  if ray_shape == 'cone':
    return jnp.zeros_like(radii), radii
  if ray_shape == 'cylinder':
    return radii, jnp.zeros_like(radii)
  raise ValueError(
    f'ray_shape must be one of {render.RAY_SHAPES}, got {ray_shape!r}'
  )


def perpendicular_basis(directions: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Two unit vectors spanning the plane normal to each direction.

  Args:
    directions: [..., 3] non-zero directions.

  Returns:
    u, v: [..., 3] each, orthonormal and normal to the directions.
  """
  norm = jnp.linalg.norm(directions, axis=-1, keepdims=True)
  unit = directions / jnp.maximum(norm, _TINY)
  # Cross with the axis least aligned with the ray, so the cross never
  # vanishes (camp_zipnerf's construct_perp_basis handles this by a switch).
  helper = jnp.eye(3, dtype=unit.dtype)[jnp.argmin(jnp.abs(unit), axis=-1)]
  u = jnp.cross(unit, helper)
  u = u / jnp.maximum(jnp.linalg.norm(u, axis=-1, keepdims=True), _TINY)
  return u, jnp.cross(unit, u)


# Zip-NeRF's hexagon ordering (hexify): angles whose sample covariance,
# paired with the linear spread along the ray, is isotropic.
_HEX_ANGLES = (np.pi / 3) * np.array([0, 2, 4, 3, 5, 1], np.float32)


def multisample(
  rng: Optional[jax.Array],
  tdist: jax.Array,
  origins: jax.Array,
  directions: jax.Array,
  p0: jax.Array,
  p1: jax.Array,
  coc_slope: jax.Array,
  t_focus: jax.Array,
  lens_model: str = 'diameter_sum',
) -> tuple[jax.Array, jax.Array]:
  """Zip-NeRF's 6 multisamples of each composite-cone frustum.

  Along the ray the 6 points are spread linearly about the frustum's mean t
  with the frustum's variance of t (render.composite_frustum_moments, so
  the defocus term weights the interval); across it, point j lies at angle
  theta_j and distance sqrt(1/2) r(t_j) from the axis, r the composite
  radius at the point's own depth. Six points at sqrt(1/2) r have the
  per-axis variance r^2 / 4 of the disk of radius r (Zip-NeRF's choice,
  camp_zipnerf coord.hexify). With a key each hexagon is rotated randomly
  and half are mirrored; without one, every other hexagon is mirrored and
  turned by 30 degrees.

  Args:
    rng: a PRNG key, or None for the deterministic pattern.
    tdist: [..., n + 1] interval endpoints.
    origins: [..., 3] ray origins.
    directions: [..., 3] unnormalised directions (t is depth).
    p0: [..., 1] pixel term constant part (render.cast_rays: 0 for cones).
    p1: [..., 1] pixel term slope (the radii for cones, 0 for cylinders).
    coc_slope: [..., 1] defocus radius slope.
    t_focus: [..., 1] ray parameter of the focal plane.
    lens_model: 'diameter_sum' or 'variance_sum'.

  Returns:
    points [..., n, 6, 3] and their distance from the axis [..., n, 6]
    (world units; Zip-NeRF's perp_mag).
  """
  t0, t1 = tdist[..., :-1], tdist[..., 1:]
  t_mean, t_var, _ = render.composite_frustum_moments(
    t0, t1, p0, p1, coc_slope, t_focus, lens_model
  )
  spread = np.linspace(-1, 1, 6, dtype=np.float32)
  spread = spread / np.sqrt(np.mean(spread**2))  # unit second moment
  t_ms = t_mean[..., None] + jnp.sqrt(t_var)[..., None] * spread
  shape = t_ms.shape
  thetas = jnp.broadcast_to(_HEX_ANGLES, shape)
  if rng is not None:
    flip_key, turn_key = jax.random.split(rng)
    flip = jax.random.bernoulli(flip_key, shape=shape[:-1])
    thetas = jnp.where(flip[..., None], thetas[..., ::-1], thetas)
    thetas = thetas + (2 * np.pi) * jax.random.uniform(
      turn_key, shape[:-1] + (1,)
    )
  else:
    flip = (jnp.arange(shape[-2]) % 2).astype(bool)[:, None]
    thetas = jnp.where(flip, thetas[..., ::-1], thetas)
    thetas = thetas + jnp.where(flip, np.pi / 6, 0.0)
  radius = composite_radius(
    t_ms,
    p0[..., None],
    p1[..., None],
    coc_slope[..., None],
    t_focus[..., None],
    lens_model,
  )
  perp = np.sqrt(0.5) * radius
  u, v = perpendicular_basis(directions)
  offsets = (perp * jnp.cos(thetas))[..., None] * u[..., None, None, :] + (
    perp * jnp.sin(thetas)
  )[..., None] * v[..., None, None, :]
  points = (
    origins[..., None, None, :]
    + directions[..., None, None, :] * t_ms[..., None]
    + offsets
  )
  return points, perp


def gaussian_scale(covs: jax.Array) -> jax.Array:
  """Isotropic standard deviation of diagonal covariances.

  Args:
    covs: [..., 3] covariance diagonals (world units^2).

  Returns:
    [...] sqrt of the mean variance (the RMS over the axes).
  """
  return jnp.sqrt(jnp.maximum(jnp.mean(covs, axis=-1), _TINY))


def cross_section_scale(
  tdist: jax.Array,
  p0: jax.Array,
  p1: jax.Array,
  coc_slope: jax.Array,
  t_focus: jax.Array,
  lens_model: str = 'diameter_sum',
) -> jax.Array:
  """Per-axis standard deviation of each frustum's cross-section.

  The square root of render.composite_frustum_moments' lateral variance
  (about r / 2 for a composite radius r): the frustum's spread across the
  ray alone, the length along it left out, as Zip-NeRF's multisamples are
  downweighted by their distance from the axis only.

  Args:
    tdist: [..., n + 1] interval endpoints.
    p0: [..., 1] pixel term constant part.
    p1: [..., 1] pixel term slope.
    coc_slope: [..., 1] defocus radius slope.
    t_focus: [..., 1] ray parameter of the focal plane.
    lens_model: 'diameter_sum' or 'variance_sum'.

  Returns:
    [..., n] standard deviations (world units, or NDC units for NDC rays).
  """
  _, _, r_var = render.composite_frustum_moments(
    tdist[..., :-1], tdist[..., 1:], p0, p1, coc_slope, t_focus, lens_model
  )
  return jnp.sqrt(jnp.maximum(r_var, _TINY))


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


def table_entries_for(max_resolution: int, table_factor: float = 4.0) -> int:
  """The table-size rule: T = the power of two >= c n_max^2 (see below).

  Args:
    max_resolution: n_max, the finest level's cells per box side.
    table_factor: c, table entries per finest-level vertex of a box face.

  Returns:
    T, at least 16.
  """
  if not table_factor > 0:
    raise ValueError(f'grid table_factor must be > 0, got {table_factor}')
  wanted = max(table_factor * max_resolution**2, 1)
  return 2 ** max(4, pymath.ceil(pymath.log2(wanted)))


def sizing_from_scene(
  camera_centers: np.ndarray,
  camera_axes: np.ndarray,
  near: float,
  far: float,
  min_radius: float,
  ray_shape: str,
  use_ndc: bool,
  min_resolution: int,
  max_log2_table_size: int,
  table_factor: float = 4.0,
) -> dict[str, float]:
  """Sizes a grid by the scene: its box, finest resolution and table.

  The rule:
  * box. NDC: the NDC cube [-1, 1]^3. Metric (object scenes, cameras facing
    inward): centred on the point nearest all optical axes (least squares),
    half side max_i |c_i - centre| - near: nothing lies nearer than `near`
    to a camera, so content towards a camera is at most that far from the
    centre. If that is not positive (cameras not around the content), the
    half side is max_i |c_i - centre| + far, the reach of every ray.
  * finest resolution: one cell per pixel spacing at the nearest depth in
    the box. The pixel spacing is sqrt(3) times mip-NeRF's base radius
    (r0 = dx 2 / sqrt(12)); at depth t_min = max(near, the nearest camera's
    distance to the box) a cone's spacing is sqrt(3) r0 t_min (a cylinder's,
    in NDC, sqrt(3) r0). So n_max = ceil(2 h / spacing), at least
    min_resolution: finer cells are never seen by a training pixel (and
    the downweighting would switch them off at every sample).
  * table: T = 2^ceil(log2(c n_max^2)), at most 2^max_log2_table_size. A
    surface crossing the box touches about n_max^2 vertices of the finest
    level per box-face area; the table holds c entries per such vertex
    (c = table_factor; Instant-NGP resolves the remaining collisions
    through the coarser, dense levels). The cap bounds memory and, on a
    CPU, the step's time: gathers and scatter-adds into a larger table miss
    the cache. Chosen on the validation set of unseen scenes at a 300 s
    budget (benchmarks/results/unseen_scenes.json): c = 4 with cap 2^15
    (Grid's defaults) against c = 1/4 with cap 2^17 kept object scenes at
    2^15 and gave the NDC scenes 2^15 instead of 2^12 (75 instead of 67 ms
    per step; A = 0 PSNR +1.09 and +3.93 dB); 2^17 on an object scene made
    the step 2.5x slower and lost 3.9 dB at A = 0.

  Args:
    camera_centers: [N, 3] camera positions (metric scenes).
    camera_axes: [N, 3] optical axes (the viewing direction, any length).
    near: near bound on depth.
    far: far bound on depth.
    min_radius: the smallest base radius r0 of the rays (NDC or metric).
    ray_shape: 'cone' or 'cylinder'.
    use_ndc: the rays are in NDC.
    min_resolution: the coarsest level's resolution.
    max_log2_table_size: the cap on log2 T.
    table_factor: c, table entries per finest-level vertex of a box face.

  Returns:
    A dict with box_center (a tuple), box_half_size, max_resolution,
    log2_table_size, and for the log the table_factor and the intermediate
    t_min and cell (the finest cell's side).
  """
  if ray_shape not in render.RAY_SHAPES:
    raise ValueError(
      f'ray_shape must be one of {render.RAY_SHAPES}, got {ray_shape!r}'
    )
  if min_radius <= 0:
    raise ValueError(f'grid sizing needs a pixel radius > 0, got {min_radius}')
  if use_ndc:
    center = np.zeros(3)
    half = 1.0
    t_min = 1.0
  else:
    centers = np.asarray(camera_centers, np.float64).reshape(-1, 3)
    axes = np.asarray(camera_axes, np.float64).reshape(-1, 3)
    axes = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    # The point nearest all axes: sum_i (I - a a^T)(x - c_i) = 0; the small
    # ridge keeps parallel axes (a single view) solvable.
    proj = np.eye(3) - axes[:, :, None] * axes[:, None, :]
    lhs = proj.sum(0) + 1e-6 * np.eye(3)
    rhs = np.einsum('nij,nj->i', proj, centers)
    center = np.linalg.solve(lhs, rhs)
    dist = np.linalg.norm(centers - center, axis=-1)
    half = float(dist.max() - near)
    if half <= 0:
      half = float(dist.max() + far)
    # Distance from each camera to the (axis-aligned) box, 0 inside it.
    outside = np.maximum(np.abs(centers - center) - half, 0.0)
    t_min = max(near, float(np.linalg.norm(outside, axis=-1).min()))
  if ray_shape == 'cylinder':
    t_min = 1.0
  cell = np.sqrt(3) * min_radius * t_min
  # (The relative 1e-9 keeps float noise from adding a level's cell.)
  max_res = max(min_resolution, int(np.ceil(2 * half / cell * (1 - 1e-9))))
  log2_t = int(np.log2(table_entries_for(max_res, table_factor)))
  return {
    'box_center': tuple(float(c) for c in center),
    'box_half_size': float(half),
    'max_resolution': int(max_res),
    'log2_table_size': int(min(log2_t, max_log2_table_size)),
    'table_factor': float(table_factor),
    't_min': float(t_min),
    'cell': float(cell),
  }
