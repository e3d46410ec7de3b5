"""Frustum Gaussians of the thin-lens composite cone, and volume rendering.

The composite cone of a pixel seen through a thin lens (NeRFocus) has, at ray
parameter t, the radius

  diameter_sum (the paper, Eq. 7):  r(t) = p(t) + |e(t)|
  variance_sum (footprint * disk):  r(t) = sqrt(p(t)^2 + e(t)^2)

where p(t) = p0 + p1 t is the pixel term (a cone: p0 = 0, p1 = radii; a
cylinder: p0 = radii, p1 = 0) and e(t) = coc_slope * (t - t_focus) the
signed defocus bicone radius from lens.defocus_profile. A frustum [t0, t1] of
this solid of revolution, with uniform density inside it, is approximated by
the Gaussian with its mean and covariance (mip-NeRF, Sec. 3.1). With A = 0
this is exactly mip-NeRF's conical frustum or cylinder.
"""

import jax
import jax.numpy as jnp

from nerfocus_jax import lens

RAY_SHAPES = ('cone', 'cylinder')

# Relative floor for the radius scale and the frustum mass, in float32.
_TINY = jnp.finfo(jnp.float32).tiny
_EPS = jnp.finfo(jnp.float32).eps


def lift_gaussian(
  d: jax.Array, t_mean: jax.Array, t_var: jax.Array, r_var: jax.Array, diag
) -> tuple[jax.Array, jax.Array]:
  """Lifts a Gaussian along a ray (mean and variance in t, lateral variance).

  Args:
    d: [..., 3] the ray direction (unnormalised).
    t_mean: [..., n] mean of t.
    t_var: [..., n] variance of t.
    r_var: [..., n] lateral variance (per axis) in world units^2.
    diag: return only the diagonal of the covariance.

  Returns:
    means [..., n, 3] and covs [..., n, 3] (diag) or [..., n, 3, 3].
  """
  means = d[..., None, :] * t_mean[..., None]
  # Clamp so a zero direction cannot divide by zero.
  d_mag_sq = jnp.maximum(_TINY, jnp.sum(d**2, axis=-1, keepdims=True))
  if diag:
    d_outer_diag = d**2
    null_outer_diag = 1 - d_outer_diag / d_mag_sq
    t_cov_diag = t_var[..., None] * d_outer_diag[..., None, :]
    xy_cov_diag = r_var[..., None] * null_outer_diag[..., None, :]
    return means, t_cov_diag + xy_cov_diag
  d_outer = d[..., :, None] * d[..., None, :]
  eye = jnp.eye(d.shape[-1])
  null_outer = eye - d[..., :, None] * (d / d_mag_sq)[..., None, :]
  t_cov = t_var[..., None, None] * d_outer[..., None, :, :]
  xy_cov = r_var[..., None, None] * null_outer[..., None, :, :]
  return means, t_cov + xy_cov


def conical_frustum_to_gaussian(
  d: jax.Array,
  t0: jax.Array,
  t1: jax.Array,
  base_radius: jax.Array,
  diag: bool,
  stable: bool = True,
) -> tuple[jax.Array, jax.Array]:
  """mip-NeRF's pinhole conical frustum (Eqs. 7-8), stable or naive.

  Kept as the reference for A = 0 and to show where the naive closed form
  breaks in float32; the model calls composite_frustum_to_gaussian.

  Args:
    d: [..., 3] ray direction.
    t0: [..., n] interval starts.
    t1: [..., n] interval ends.
    base_radius: [..., 1] cone radius at t = 1.
    diag: diagonal covariance only.
    stable: the reparametrised form (mip-NeRF's stable=True) or the naive one.

  Returns:
    means and covs as lift_gaussian.
  """
  if stable:
    mu = (t0 + t1) / 2
    hw = (t1 - t0) / 2
    t_mean = mu + (2 * mu * hw**2) / (3 * mu**2 + hw**2)
    t_var = (hw**2) / 3 - (4 / 15) * (
      (hw**4 * (12 * mu**2 - hw**2)) / (3 * mu**2 + hw**2) ** 2
    )
    r_var = base_radius**2 * (
      (mu**2) / 4 + (5 / 12) * hw**2 - 4 / 15 * (hw**4) / (3 * mu**2 + hw**2)
    )
  else:
    t_mean = (3 * (t1**4 - t0**4)) / (4 * (t1**3 - t0**3))
    r_var = base_radius**2 * (3 / 20 * (t1**5 - t0**5) / (t1**3 - t0**3))
    t_mosq = 3 / 5 * (t1**5 - t0**5) / (t1**3 - t0**3)
    t_var = t_mosq - t_mean**2
  return lift_gaussian(d, t_mean, t_var, r_var, diag)


def cylinder_to_gaussian(
  d: jax.Array, t0: jax.Array, t1: jax.Array, radius: jax.Array, diag: bool
) -> tuple[jax.Array, jax.Array]:
  """mip-NeRF's cylinder of constant radius between t0 and t1.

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
  return lift_gaussian(
    d, t_mean, t_var, jnp.broadcast_to(r_var, t0.shape), diag
  )


def _power_integrals(lo: jax.Array, hi: jax.Array, max_power: int):
  """[int_lo^hi u^k du for k = 0..max_power], each [...]."""
  out = []
  lo_k, hi_k = lo, hi
  for k in range(max_power + 1):
    out.append((hi_k - lo_k) / (k + 1))
    lo_k, hi_k = lo_k * lo, hi_k * hi
  return out


def _piece_moments(q0, q1, q2, lo, hi):
  """Moments over u in [lo, hi] of the density r^2 = q0 + q1 u + q2 u^2.

  Returns int r^2, int u r^2, int u^2 r^2 and int r^4 (all du), each [...].
  """
  m = _power_integrals(lo, hi, 4)
  i0 = q0 * m[0] + q1 * m[1] + q2 * m[2]
  i1 = q0 * m[1] + q1 * m[2] + q2 * m[3]
  i2 = q0 * m[2] + q1 * m[3] + q2 * m[4]
  # r^4 = (q0 + q1 u + q2 u^2)^2, expanded.
  j = (
    q0**2 * m[0]
    + 2 * q0 * q1 * m[1]
    + (q1**2 + 2 * q0 * q2) * m[2]
    + 2 * q1 * q2 * m[3]
    + q2**2 * m[4]
  )
  return i0, i1, i2, j


def composite_frustum_moments(
  t0: jax.Array,
  t1: jax.Array,
  p0: jax.Array,
  p1: jax.Array,
  coc_slope: jax.Array,
  t_focus: jax.Array,
  lens_model: str = 'diameter_sum',
) -> tuple[jax.Array, jax.Array, jax.Array]:
  """Mean and variance of t, and lateral variance, of a composite frustum.

  The frustum is the solid of revolution of radius r(t) (module docstring)
  between t0 and t1, filled with uniform density, so the density along t is
  proportional to r(t)^2 and a cross-section (a disk) has per-axis variance
  r(t)^2 / 4:

    E[t] = int t r^2 / int r^2,   Var[t] = int t^2 r^2 / int r^2 - E[t]^2,
    lateral variance = int r^4 / (4 int r^2).

  For float32 stability everything is integrated in the local coordinate
  u = (t - c) / h in [-1, 1] (c, h: the interval's centre and half width,
  mip-NeRF's reparametrisation), where r^2 is a quadratic in u. The
  diameter_sum radius has a kink where e(t) = 0 (the focal plane); the
  interval is split there and both affine pieces are integrated exactly.
  The defocus term is evaluated from t0 - t_focus, which float32 computes
  exactly when the interval is near the focal plane (Sterbenz), so the kink
  is placed accurately even at large t.
  Radii are divided by the interval's largest radius before the fourth
  powers are taken, so neither tiny nor huge radii under- or overflow.

  Args:
    t0: [..., n] interval starts.
    t1: [..., n] interval ends (>= t0).
    p0: [..., 1] pixel term p(t) = p0 + p1 t, constant part (>= 0).
    p1: [..., 1] pixel term slope (>= 0).
    coc_slope: [..., 1] defocus radius per unit t from the focal plane (>= 0).
    t_focus: [..., 1] ray parameter of the focal plane.
    lens_model: 'diameter_sum' or 'variance_sum'.

  Returns:
    t_mean, t_var, r_var: [..., n] each.
  """
  if lens_model not in lens.LENS_MODELS:
    raise ValueError(
      f'lens_model must be one of {lens.LENS_MODELS}, got {lens_model!r}'
    )
  h = (t1 - t0) / 2
  c = t0 + h
  # Pixel and defocus terms at the centre, and their change over a half width.
  pc = p0 + p1 * c
  ph = p1 * h
  ec = coc_slope * ((t0 - t_focus) + h)
  eh = coc_slope * h
  # Where e vanishes, in u; no kink (u = 1) when the bicone is flat (A = 0)
  # or the interval has zero width.
  has_kink = (coc_slope > 0) & (h > 0)
  h_safe = jnp.where(h > 0, h, 1.0)
  u_kink = jnp.where(
    has_kink, jnp.clip(-(t0 - t_focus) / h_safe - 1, -1.0, 1.0), 1.0
  )
  pieces = ((-jnp.ones_like(c), u_kink), (u_kink, jnp.ones_like(c)))

  # Per-piece affine radius a + b u (diameter_sum) or the two affine terms
  # (variance_sum), all in the same global u.
  coeffs = []
  for lo, hi in pieces:
    if lens_model == 'diameter_sum':
      sign = jnp.where(ec + eh * (lo + hi) / 2 >= 0, 1.0, -1.0)
      coeffs.append(((pc + sign * ec, ph + sign * eh),))
    else:
      coeffs.append(((pc, ph), (ec, eh)))
  # Scale by the largest radius on the interval (a bound: |a| + |b|).
  scale = jnp.zeros_like(c)
  for terms in coeffs:
    scale = jnp.maximum(scale, sum(jnp.abs(a) + jnp.abs(b) for a, b in terms))
  scale_safe = jnp.where(scale > _TINY, scale, 1.0)

  i0, i1, i2, j = 0.0, 0.0, 0.0, 0.0
  for (lo, hi), terms in zip(pieces, coeffs, strict=True):
    q0, q1, q2 = 0.0, 0.0, 0.0
    for a, b in terms:
      a, b = a / scale_safe, b / scale_safe
      q0, q1, q2 = q0 + a**2, q1 + 2 * a * b, q2 + b**2
    k0, k1, k2, k3 = _piece_moments(q0, q1, q2, lo, hi)
    i0, i1, i2, j = i0 + k0, i1 + k1, i2 + k2, j + k3

  # A degenerate frustum (zero radius throughout) falls back to the uniform
  # moments of a line segment: E[u] = 0, E[u^2] = 1/3, no lateral extent.
  valid = i0 > _EPS * _EPS
  i0_safe = jnp.where(valid, i0, 1.0)
  mean_u = jnp.where(valid, i1 / i0_safe, 0.0)
  mean_u2 = jnp.where(valid, i2 / i0_safe, 1 / 3)
  t_mean = c + h * mean_u
  t_var = h**2 * jnp.maximum(0.0, mean_u2 - mean_u**2)
  r_var = jnp.where(valid, j / (4 * i0_safe), 0.0) * scale_safe**2
  return t_mean, t_var, r_var


def composite_frustum_to_gaussian(
  d: jax.Array,
  t0: jax.Array,
  t1: jax.Array,
  p0: jax.Array,
  p1: jax.Array,
  coc_slope: jax.Array,
  t_focus: jax.Array,
  diag: bool,
  lens_model: str = 'diameter_sum',
) -> tuple[jax.Array, jax.Array]:
  """Gaussian of a thin-lens composite-cone frustum, lifted to world space.

  Args:
    d: [..., 3] ray direction (unnormalised; t is depth).
    t0: [..., n] interval starts.
    t1: [..., n] interval ends.
    p0: [..., 1] pixel term constant part (see composite_frustum_moments).
    p1: [..., 1] pixel term slope.
    coc_slope: [..., 1] defocus radius slope (lens.defocus_profile).
    t_focus: [..., 1] ray parameter of the focal plane.
    diag: diagonal covariance only.
    lens_model: 'diameter_sum' or 'variance_sum'.

  Returns:
    means [..., n, 3] (relative to the ray origin) and covs.
  """
  t_mean, t_var, r_var = composite_frustum_moments(
    t0, t1, p0, p1, coc_slope, t_focus, lens_model
  )
  return lift_gaussian(d, t_mean, t_var, r_var, diag)


def cast_rays(
  tdist: jax.Array,
  origins: jax.Array,
  directions: jax.Array,
  radii: jax.Array,
  coc_slope: jax.Array,
  t_focus: jax.Array,
  ray_shape: str = 'cone',
  diag: bool = True,
  lens_model: str = 'diameter_sum',
) -> tuple[jax.Array, jax.Array]:
  """Casts composite cones (or cylinders) and returns their frustum Gaussians.

  Args:
    tdist: [..., n + 1] interval endpoints along the rays.
    origins: [..., 3] ray origins.
    directions: [..., 3] ray directions (unnormalised; t is depth).
    radii: [..., 1] pixel-footprint radius at t = 1 (already scaled for
      P-training or focus breathing where those apply).
    coc_slope: [..., 1] defocus radius slope from lens.defocus_profile;
      0 is a pinhole.
    t_focus: [..., 1] ray parameter of the focal plane.
    ray_shape: 'cone' or 'cylinder' for the pixel term.
    diag: diagonal covariance only.
    lens_model: 'diameter_sum' or 'variance_sum'.

  Returns:
    means [..., n, 3] and covs [..., n, 3] or [..., n, 3, 3].
  """
  if ray_shape == 'cone':
    p0, p1 = jnp.zeros_like(radii), radii
  elif ray_shape == 'cylinder':
    p0, p1 = radii, jnp.zeros_like(radii)
  else:
    raise ValueError(
      f'ray_shape must be one of {RAY_SHAPES}, got {ray_shape!r}'
    )
  t0 = tdist[..., :-1]
  t1 = tdist[..., 1:]
  means, covs = composite_frustum_to_gaussian(
    directions, t0, t1, p0, p1, coc_slope, t_focus, diag, lens_model
  )
  return means + origins[..., None, :], covs


def compute_alpha_weights(
  density: jax.Array, tdist: jax.Array, dirs: jax.Array
) -> tuple[jax.Array, jax.Array]:
  """Alpha-compositing weights of intervals with constant density.

  Args:
    density: [..., n] non-negative densities.
    tdist: [..., n + 1] interval endpoints.
    dirs: [..., 3] ray directions; interval lengths are scaled by their norm.

  Returns:
    weights [..., n] and transmittance [..., n] before each interval.
  """
  t_delta = tdist[..., 1:] - tdist[..., :-1]
  density_delta = (
    density * t_delta * jnp.linalg.norm(dirs[..., None, :], axis=-1)
  )
  alpha = 1 - jnp.exp(-density_delta)
  trans = jnp.exp(
    -jnp.concatenate(
      [
        jnp.zeros_like(density_delta[..., :1]),
        jnp.cumsum(density_delta[..., :-1], axis=-1),
      ],
      axis=-1,
    )
  )
  return alpha * trans, trans


def volumetric_rendering(
  rgb: jax.Array,
  density: jax.Array,
  tdist: jax.Array,
  dirs: jax.Array,
  white_bkgd: bool,
) -> dict[str, jax.Array]:
  """Composites colours along rays (NeRF Eq. 3, mip-NeRF's discretisation).

  Args:
    rgb: [..., n, 3] colours.
    density: [..., n] densities.
    tdist: [..., n + 1] interval endpoints (t is depth along the axis).
    dirs: [..., 3] ray directions.
    white_bkgd: composite the remaining transmittance onto white.

  Returns:
    A dict with 'rgb' [..., 3], 'depth' [...] (expected t, so z-depth for
    metric rays, clipped to the sampled range), 'acc' [...] (opacity) and
    'weights' [..., n].
  """
  weights, _ = compute_alpha_weights(density, tdist, dirs)
  acc = jnp.sum(weights, axis=-1)
  comp_rgb = jnp.sum(weights[..., None] * rgb, axis=-2)
  if white_bkgd:
    comp_rgb = comp_rgb + (1 - acc[..., None])
  t_mids = 0.5 * (tdist[..., :-1] + tdist[..., 1:])
  # Normalise by the opacity, guarded so empty rays give the far bound.
  depth = jnp.sum(weights * t_mids, axis=-1) / jnp.maximum(acc, _EPS)
  depth = jnp.where(acc > _EPS, depth, tdist[..., -1])
  depth = jnp.clip(depth, tdist[..., 0], tdist[..., -1])
  return {'rgb': comp_rgb, 'depth': depth, 'acc': acc, 'weights': weights}
