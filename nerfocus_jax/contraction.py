"""mip-NeRF 360's scene contraction, and Gaussians pushed through it.

For unbounded scenes (a background at any distance), the field is read in
contracted coordinates (Barron et al. 2022, Eq. 10):

  contract(x) = x                        if |x| <= 1,
              = (2 - 1 / |x|) x / |x|    otherwise,

which is the identity on the unit ball (where the scene's foreground is
put) and maps all of space into the ball of radius 2, so a field over the
cube [-2, 2]^3 (CONTRACTED_BOX_CENTER, CONTRACTED_BOX_HALF_SIZE) covers the
whole scene; the farther a point, the fewer cells it gets.

A frustum's Gaussian is pushed through the contraction by linearising it
at the mean (mip-NeRF 360, Sec. 2.2): mean -> contract(mean), covariance
-> J cov J^T, J the Jacobian at the mean (contract_gaussians; the diagonal
of J cov J^T is all the axis-aligned IPE reads). A hash-grid point's
isotropic standard deviation s maps to s |det J|^(1/3) (Zip-NeRF,
Barron et al. 2023, Sec. 3: the radius of the ball with the contracted
volume; contract_points_and_scales). Outside the unit ball J has the
eigenvalue 1 / r^2 along x and (2 r - 1) / r^2 twice across it (r = |x|),
so det J = (2 r - 1)^2 / r^6; all of it is computed in closed form here.

Only the field's reads are contracted: the composite cones and their
frustum Gaussians are made in world space as before (cones.py,
render.py), so the lens conventions are unchanged.
"""

import jax
import jax.numpy as jnp

# A foreground ball (centre, radius) in world units; the unit ball about the
# origin unless a scene says otherwise (Model.foreground_center, _radius).
Foreground = tuple[tuple[float, float, float], float]
UNIT_BALL: Foreground = ((0.0, 0.0, 0.0), 1.0)

# Model.contraction's values: none, or mip-NeRF 360's (this module).
CONTRACTIONS = ('none', 'mipnerf360')
# The field's box in contracted space: the cube around the radius-2 ball.
CONTRACTED_BOX_CENTER = (0.0, 0.0, 0.0)
CONTRACTED_BOX_HALF_SIZE = 2.0


def check_contraction(contraction: str):
  """Raises ValueError unless contraction is one of CONTRACTIONS."""
  if contraction not in CONTRACTIONS:
    raise ValueError(
      f'contraction must be one of {CONTRACTIONS}, got {contraction!r}'
    )


def _outside_terms(x: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
  """1 / r, the unit direction and whether each point is outside the ball.

  Args:
    x: [..., 3] points.

  Returns:
    inv_r [..., 1], unit [..., 3] and outside [..., 1]. Inside the ball r
    is replaced by 1 (the where-trick), so the unused branch of every
    where is finite with a finite gradient, also at x = 0.
  """
  r_sq = jnp.sum(x**2, axis=-1, keepdims=True)
  outside = r_sq > 1
  r = jnp.sqrt(jnp.where(outside, r_sq, 1.0))
  inv_r = 1 / r
  # Everything below is written in 1 / r, never in r^2 or r^6, so nothing
  # overflows for large |x| (r_sq itself is finite up to |x| ~ 1e19).
  return inv_r, x * inv_r, outside


def contract(x: jax.Array) -> jax.Array:
  """mip-NeRF 360's contraction (Eq. 10).

  Args:
    x: [..., 3] points (world units, the foreground in the unit ball).

  Returns:
    [..., 3] contracted points, |contract(x)| < 2.
  """
  inv_r, unit, outside = _outside_terms(x)
  return jnp.where(outside, (2 - inv_r) * unit, x)


def contract_jacobian(x: jax.Array) -> jax.Array:
  """The Jacobian of contract, in closed form.

  Outside the unit ball, with r = |x| and u = x / r,
  J = g I + (1 / r^2 - g) u u^T with g = (2 r - 1) / r^2 = (2 - 1 / r) / r:
  1 / r^2 along u and g across it. It is the identity inside the ball and
  continuous on the sphere (g = 1 / r^2 = 1 at r = 1).

  Args:
    x: [..., 3] points.

  Returns:
    [..., 3, 3] the Jacobians d contract(x)_i / d x_k, indexed [i, k].
  """
  inv_r, unit, outside = _outside_terms(x)
  tangential = (2 - inv_r) * inv_r
  radial = inv_r**2
  eye = jnp.eye(3, dtype=x.dtype)
  jac = tangential[..., None] * eye + (radial - tangential)[..., None] * (
    unit[..., :, None] * unit[..., None, :]
  )
  return jnp.where(outside[..., None], jac, eye)


def contract_scale_factor(x: jax.Array) -> jax.Array:
  """|det J|^(1/3) of the contraction at x, in closed form.

  det J = (1 / r^2) g^2 = (2 r - 1)^2 / r^6 outside the unit ball, so
  |det J|^(1/3) = (2 - 1 / r)^(2/3) (1 / r)^(4/3); 1 inside it.

  Args:
    x: [..., 3] points.

  Returns:
    [...] the factors, in (0, 1].
  """
  inv_r, _, outside = _outside_terms(x)
  # (2 - 1 / r) is in [1, 2), and (1 / r)^(4/3) has a finite gradient at 0.
  factor = (2 - inv_r) ** (2 / 3) * inv_r ** (4 / 3)
  return jnp.where(outside, factor, 1.0)[..., 0]


def to_foreground_units(
  points: jax.Array, center: tuple[float, float, float], radius: float
) -> jax.Array:
  """World points [..., 3] in units of the foreground ball (centre, radius).

  The contraction's unit ball is the scene's foreground ball
  (Model.foreground_center, Model.foreground_radius): x -> (x - c) / R.
  Standard deviations divide by R and covariances by R^2.
  """
  return (points - jnp.asarray(center, points.dtype)) / radius


def contract_gaussians(
  means: jax.Array, covs: jax.Array, foreground: Foreground = UNIT_BALL
) -> tuple[jax.Array, jax.Array]:
  """Diagonal Gaussians pushed through contract by linearisation.

  mip-NeRF 360, Sec. 2.2: the mean is contracted and the covariance is
  J diag(covs) J^T with J the Jacobian at the mean; its diagonal is
  sum_k J_ik^2 covs_k (the off-diagonal terms, which the axis-aligned IPE
  does not read, are dropped).

  Args:
    means: [..., 3] Gaussian means (world units).
    covs: [..., 3] covariance diagonals (world units^2).
    foreground: the ball contract leaves as it is, (centre, radius) in
      world units: the Gaussians are first put in units of it.

  Returns:
    The contracted means [..., 3] and covariance diagonals [..., 3].
  """
  means = to_foreground_units(means, *foreground)
  covs = covs / foreground[1] ** 2
  jac = contract_jacobian(means)
  return contract(means), jnp.einsum('...ik,...k->...i', jac**2, covs)


def contract_points_and_scales(
  points: jax.Array, scales: jax.Array, foreground: Foreground = UNIT_BALL
) -> tuple[jax.Array, jax.Array]:
  """Points and their isotropic standard deviations through contract.

  Zip-NeRF's isotropic linearisation: a point's standard deviation s maps
  to s |det J|^(1/3), each point by its own Jacobian.

  Args:
    points: [..., 3] points (world units).
    scales: [...] their standard deviations (world units).
    foreground: the ball contract leaves as it is, (centre, radius) in
      world units: the points and scales are first put in units of it.

  Returns:
    The contracted points [..., 3] and standard deviations [...].
  """
  points = to_foreground_units(points, *foreground)
  scales = scales / foreground[1]
  return contract(points), scales * contract_scale_factor(points)
