"""Frustum Gaussians of the thin-lens composite cone, and volume rendering.

A frustum [t0, t1] of the composite cone (cones.py: the pixel cone plus the
defocus bicone), with uniform density inside it, is approximated by the
Gaussian with its mean and covariance (mip-NeRF, Sec. 3.1). With A = 0 this
is exactly mip-NeRF's conical frustum or cylinder.
"""

import jax
import jax.numpy as jnp

from nerfocus_jax import cones

# Floors in float32: a direction's squared norm, a ray's opacity.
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


def composite_frustum_to_gaussian(
  d: jax.Array,
  t0: jax.Array,
  t1: jax.Array,
  profile: cones.ConeProfile,
  diag: bool,
) -> tuple[jax.Array, jax.Array]:
  """Gaussian of a thin-lens composite-cone frustum, lifted to world space.

  Args:
    d: [..., 3] ray direction (unnormalised; t is depth).
    t0: [..., n] interval starts.
    t1: [..., n] interval ends.
    profile: the cones' ConeProfile (arrays [..., 1]).
    diag: diagonal covariance only.

  Returns:
    means [..., n, 3] (relative to the ray origin) and covs.
  """
  t_mean, t_var, r_var = cones.composite_frustum_moments(t0, t1, profile)
  return lift_gaussian(d, t_mean, t_var, r_var, diag)


def cast_rays(
  tdist: jax.Array,
  origins: jax.Array,
  directions: jax.Array,
  profile: cones.ConeProfile,
  diag: bool = True,
) -> tuple[jax.Array, jax.Array]:
  """Casts composite cones (or cylinders) and returns their frustum Gaussians.

  Args:
    tdist: [..., n + 1] interval endpoints along the rays.
    origins: [..., 3] ray origins.
    directions: [..., 3] ray directions (unnormalised; t is depth).
    profile: the rays' ConeProfile (cones.cone_profile: the pixel footprint,
      already scaled for P-training or focus breathing, and the defocus
      bicone from lens.defocus_profile).
    diag: diagonal covariance only.

  Returns:
    means [..., n, 3] and covs [..., n, 3] or [..., n, 3, 3].
  """
  means, covs = composite_frustum_to_gaussian(
    directions, tdist[..., :-1], tdist[..., 1:], profile, diag
  )
  return means + origins[..., None, :], covs


def _optical_depths(
  density: jax.Array, tdist: jax.Array, dirs: jax.Array
) -> tuple[jax.Array, jax.Array]:
  """Each interval's optical depth [..., n] and the depth before it."""
  t_delta = tdist[..., 1:] - tdist[..., :-1]
  density_delta = (
    density * t_delta * jnp.linalg.norm(dirs[..., None, :], axis=-1)
  )
  before = jnp.concatenate(
    [
      jnp.zeros_like(density_delta[..., :1]),
      jnp.cumsum(density_delta[..., :-1], axis=-1),
    ],
    axis=-1,
  )
  return density_delta, before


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
  density_delta, before = _optical_depths(density, tdist, dirs)
  alpha = 1 - jnp.exp(-density_delta)
  trans = jnp.exp(-before)
  return alpha * trans, trans


def bounding_weights(
  density_max: jax.Array,
  density_min: jax.Array,
  tdist: jax.Array,
  dirs: jax.Array,
) -> jax.Array:
  """Weights no smaller than those of any density between two bounds.

  A weight is alpha times the transmittance before the interval: alpha
  grows with the interval's own density and the transmittance falls with
  the densities before it, so alpha from density_max and transmittance
  from density_min bound the weights of every density in between. Equal
  bounds give compute_alpha_weights' weights.

  Args:
    density_max: [..., n] upper bounds on the densities.
    density_min: [..., n] lower bounds (<= density_max, >= 0).
    tdist: [..., n + 1] interval endpoints.
    dirs: [..., 3] ray directions; interval lengths are scaled by their norm.

  Returns:
    [..., n] the weights (their sum may exceed 1).
  """
  density_delta, _ = _optical_depths(density_max, tdist, dirs)
  _, before = _optical_depths(density_min, tdist, dirs)
  return (1 - jnp.exp(-density_delta)) * jnp.exp(-before)


def volumetric_rendering(
  rgb: jax.Array,
  density: jax.Array,
  tdist: jax.Array,
  dirs: jax.Array,
  background: jax.Array | float,
) -> dict[str, jax.Array]:
  """Composites colours along rays (NeRF Eq. 3, mip-NeRF's discretisation).

  Args:
    rgb: [..., n, 3] colours.
    density: [..., n] densities.
    tdist: [..., n + 1] interval endpoints (t is depth along the axis).
    dirs: [..., 3] ray directions.
    background: the colour the remaining transmittance is composited onto,
      a scalar (1 white, 0 black) or [3] or [..., 3].

  Returns:
    A dict with 'rgb' [..., 3], 'depth' [...] (expected t, so z-depth for
    metric rays, clipped to the sampled range), 'acc' [...] (opacity) and
    'weights' [..., n].
  """
  weights, _ = compute_alpha_weights(density, tdist, dirs)
  acc = jnp.sum(weights, axis=-1)
  comp_rgb = jnp.sum(weights[..., None] * rgb, axis=-2)
  comp_rgb = comp_rgb + (1 - acc[..., None]) * background
  t_mids = 0.5 * (tdist[..., :-1] + tdist[..., 1:])
  # Normalise by the opacity, guarded so empty rays give the far bound.
  depth = jnp.sum(weights * t_mids, axis=-1) / jnp.maximum(acc, _EPS)
  depth = jnp.where(acc > _EPS, depth, tdist[..., -1])
  depth = jnp.clip(depth, tdist[..., 0], tdist[..., -1])
  return {'rgb': comp_rgb, 'depth': depth, 'acc': acc, 'weights': weights}
