"""The thin-lens composite cone: its radius, frustum moments and multisamples.

The composite cone of a pixel seen through a thin lens (NeRFocus) has, at ray
parameter t, the radius

  diameter_sum (the paper, Eq. 7):  r(t) = p(t) + |e(t)|
  variance_sum (footprint * disk):  r(t) = sqrt(p(t)^2 + e(t)^2)

where p(t) = p0 + p1 t is the pixel term (a cone: p0 = 0, p1 = radii; a
cylinder: p0 = radii, p1 = 0) and e(t) = coc_slope * (t - t_focus) the signed
defocus bicone radius from lens.defocus_profile. A ConeProfile carries these
terms for a batch of rays. This module is the one home of that geometry:
render.py lifts a frustum's moments to a Gaussian, and the grid field reads
the multisamples placed here.
"""

from typing import Optional

import flax
import jax
import jax.numpy as jnp
import numpy as np

from nerfocus_jax import lens

RAY_SHAPES = ('cone', 'cylinder')

# Floors in float32: the radius scale, the frustum mass and square roots.
_TINY = float(jnp.finfo(jnp.float32).tiny)
_EPS = float(jnp.finfo(jnp.float32).eps)


@flax.struct.dataclass
class ConeProfile:
  """The radius profile r(t) of a batch of composite cones.

  Attributes:
    p0: [..., 1] pixel term p(t) = p0 + p1 t, constant part (>= 0).
    p1: [..., 1] pixel term slope (>= 0).
    coc_slope: [..., 1] defocus radius per unit t from the focal plane
      (>= 0; lens.defocus_profile, 0 for a pinhole).
    t_focus: [..., 1] ray parameter of the focal plane.
    lens_model: 'diameter_sum' or 'variance_sum' (static).
  """

  p0: jax.Array
  p1: jax.Array
  coc_slope: jax.Array
  t_focus: jax.Array
  lens_model: str = flax.struct.field(pytree_node=False, default='diameter_sum')


def check_lens_model(lens_model: str):
  """Raises ValueError unless lens_model is one of lens.LENS_MODELS."""
  if lens_model not in lens.LENS_MODELS:
    raise ValueError(
      f'lens_model must be one of {lens.LENS_MODELS}, got {lens_model!r}'
    )


def cone_profile(
  radii: jax.Array,
  coc_slope: jax.Array,
  t_focus: jax.Array,
  ray_shape: str = 'cone',
  lens_model: str = 'diameter_sum',
) -> ConeProfile:
  """The composite cone of pixels with base radius radii through a lens.

  Args:
    radii: [..., 1] pixel-footprint radius at t = 1 (already scaled for
      P-training or focus breathing where those apply).
    coc_slope: [..., 1] defocus radius slope from lens.defocus_profile.
    t_focus: [..., 1] ray parameter of the focal plane.
    ray_shape: 'cone' (p0 = 0, p1 = radii) or 'cylinder' (p0 = radii).
    lens_model: 'diameter_sum' or 'variance_sum'.

  Returns:
    The ConeProfile.
  """
  check_lens_model(lens_model)
  if ray_shape == 'cone':
    p0, p1 = jnp.zeros_like(radii), radii
  elif ray_shape == 'cylinder':
    p0, p1 = radii, jnp.zeros_like(radii)
  else:
    raise ValueError(
      f'ray_shape must be one of {RAY_SHAPES}, got {ray_shape!r}'
    )
  return ConeProfile(p0, p1, coc_slope, t_focus, lens_model)


def composite_radius(t: jax.Array, profile: ConeProfile) -> jax.Array:
  """Radius of the composite cone at ray parameter t.

  Args:
    t: [..., n] ray parameters.
    profile: the ConeProfile (arrays [..., 1]).

  Returns:
    [..., n] radii (world units, or NDC units for NDC rays).
  """
  check_lens_model(profile.lens_model)
  pixel = jnp.abs(profile.p0 + profile.p1 * t)
  defocus = profile.coc_slope * jnp.abs(t - profile.t_focus)
  if profile.lens_model == 'diameter_sum':
    return pixel + defocus
  # Floor under the sqrt so its gradient stays finite at a zero radius.
  return jnp.sqrt(jnp.maximum(pixel**2 + defocus**2, _TINY))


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


def _affine_pieces(t0, h, profile):
  """The interval split at the focal plane, and r's affine terms on each.

  Returns pieces ((lo, hi), (lo, hi)) in u in [-1, 1] and, per piece, the
  affine terms (a, b) of r = a + b u (diameter_sum: one term) or of the two
  summands under the square root (variance_sum: two terms).
  """
  c = t0 + h
  # Pixel and defocus terms at the centre, and their change over a half width.
  pc = profile.p0 + profile.p1 * c
  ph = profile.p1 * h
  ec = profile.coc_slope * ((t0 - profile.t_focus) + h)
  eh = profile.coc_slope * h
  # Where e vanishes, in u; no kink (u = 1) when the bicone is flat (A = 0)
  # or the interval has zero width.
  has_kink = (profile.coc_slope > 0) & (h > 0)
  h_safe = jnp.where(h > 0, h, 1.0)
  u_kink = jnp.where(
    has_kink, jnp.clip(-(t0 - profile.t_focus) / h_safe - 1, -1.0, 1.0), 1.0
  )
  pieces = ((-jnp.ones_like(c), u_kink), (u_kink, jnp.ones_like(c)))
  coeffs = []
  for lo, hi in pieces:
    if profile.lens_model == 'diameter_sum':
      sign = jnp.where(ec + eh * (lo + hi) / 2 >= 0, 1.0, -1.0)
      coeffs.append(((pc + sign * ec, ph + sign * eh),))
    else:
      coeffs.append(((pc, ph), (ec, eh)))
  return pieces, coeffs


def composite_frustum_moments(
  t0: jax.Array, t1: jax.Array, profile: ConeProfile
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
    profile: the ConeProfile (arrays [..., 1]).

  Returns:
    t_mean, t_var, r_var: [..., n] each.
  """
  check_lens_model(profile.lens_model)
  h = (t1 - t0) / 2
  c = t0 + h
  pieces, coeffs = _affine_pieces(t0, h, profile)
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


def cross_section_scale(tdist: jax.Array, profile: ConeProfile) -> jax.Array:
  """Per-axis standard deviation of each frustum's cross-section.

  The square root of composite_frustum_moments' lateral variance (about
  r / 2 for a composite radius r): the frustum's spread across the ray
  alone, the length along it left out, as Zip-NeRF's multisamples are
  downweighted by their distance from the axis only.

  Args:
    tdist: [..., n + 1] interval endpoints.
    profile: the ConeProfile (arrays [..., 1]).

  Returns:
    [..., n] standard deviations (world units, or NDC units for NDC rays).
  """
  _, _, r_var = composite_frustum_moments(
    tdist[..., :-1], tdist[..., 1:], profile
  )
  return jnp.sqrt(jnp.maximum(r_var, _TINY))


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


def _hexagon_angles(rng: Optional[jax.Array], shape) -> jax.Array:
  """[*shape] angles of the 6 points of each frustum's hexagon.

  With a key each hexagon is rotated randomly and half are mirrored;
  without one, every other hexagon is mirrored and turned by 30 degrees.
  """
  thetas = jnp.broadcast_to(_HEX_ANGLES, shape)
  if rng is not None:
    flip_key, turn_key = jax.random.split(rng)
    flip = jax.random.bernoulli(flip_key, shape=shape[:-1])
    thetas = jnp.where(flip[..., None], thetas[..., ::-1], thetas)
    return thetas + (2 * np.pi) * jax.random.uniform(
      turn_key, shape[:-1] + (1,)
    )
  flip = (jnp.arange(shape[-2]) % 2).astype(bool)[:, None]
  thetas = jnp.where(flip, thetas[..., ::-1], thetas)
  return thetas + jnp.where(flip, np.pi / 6, 0.0)


def multisample(
  rng: Optional[jax.Array],
  tdist: jax.Array,
  origins: jax.Array,
  directions: jax.Array,
  profile: ConeProfile,
) -> tuple[jax.Array, jax.Array]:
  """Zip-NeRF's 6 multisamples of each composite-cone frustum.

  Along the ray the 6 points are spread linearly about the frustum's mean t
  with the frustum's variance of t (composite_frustum_moments, so the
  defocus term weights the interval); across it, point j lies at angle
  theta_j and distance sqrt(1/2) r(t_j) from the axis, r the composite
  radius at the point's own depth. Six points at sqrt(1/2) r have the
  per-axis variance r^2 / 4 of the disk of radius r (Zip-NeRF's choice,
  camp_zipnerf coord.hexify).

  Args:
    rng: a PRNG key for the hexagons' rotations, or None for the
      deterministic pattern.
    tdist: [..., n + 1] interval endpoints.
    origins: [..., 3] ray origins.
    directions: [..., 3] unnormalised directions (t is depth).
    profile: the ConeProfile (arrays [..., 1]).

  Returns:
    points [..., n, 6, 3] and their distance from the axis [..., n, 6]
    (world units; Zip-NeRF's perp_mag).
  """
  t_mean, t_var, _ = composite_frustum_moments(
    tdist[..., :-1], tdist[..., 1:], profile
  )
  spread = np.linspace(-1, 1, 6, dtype=np.float32)
  spread = spread / np.sqrt(np.mean(spread**2))  # unit second moment
  t_ms = t_mean[..., None] + jnp.sqrt(t_var)[..., None] * spread
  thetas = _hexagon_angles(rng, t_ms.shape)
  per_point = jax.tree.map(lambda x: x[..., None], profile)
  perp = np.sqrt(0.5) * composite_radius(t_ms, per_point)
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
