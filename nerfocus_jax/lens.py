"""The thin lens: circle of confusion, the defocus bicone and blur scales.

Units follow docs/conventions.md: the aperture A is a DIAMETER and the
focus distance l a depth along the optical axis, both in world units; ray
directions are unnormalised so the ray parameter t is that depth.

At depth z the defocus bicone has diameter |A (l - z) / l|, so its radius is
a slope times the distance to the focal plane:

  r_e(t) = coc_slope * |t - t_focus|,   coc_slope = A / (2 l),   t_focus = l.

The frustum code (render.py) integrates the composite cone exactly given that
pair; this module computes it, also for rays in NDC.
"""

from typing import Optional
from typing import Union

import jax
import jax.numpy as jnp
import numpy as np

Array = Union[np.ndarray, jax.Array]
ArrayLike = Union[float, np.ndarray, jax.Array]

LENS_MODELS = ('diameter_sum', 'variance_sum')

# Focus distances are clamped to at least this fraction of a world unit: the
# bicone slope A / (2 l) divides by l.
_MIN_FOCUS_DIST = 1e-6


def coc_radius(t: Array, aperture: Array, focus_dist: Array) -> Array:
  """Lateral radius of the defocus bicone at depth t (world units).

  Args:
    t: [...] depth along the optical axis, world units.
    aperture: [...] aperture diameter A, world units.
    focus_dist: [...] focus distance l, world units.

  Returns:
    [...] A |l - t| / (2 l), the bicone's radius at depth t.
  """
  focus_dist = jnp.maximum(focus_dist, _MIN_FOCUS_DIST)
  return aperture * jnp.abs(focus_dist - t) / (2 * focus_dist)


def coc_diameter_pixels(
  z: Array, aperture: Array, focus_dist: Array, focal_px: Array
) -> Array:
  """Circle-of-confusion diameter in pixels of a point at depth z.

  Args:
    z: [...] depth along the optical axis, world units (> 0).
    aperture: [...] aperture diameter, world units.
    focus_dist: [...] focus distance, world units.
    focal_px: [...] focal length in pixels (fx).

  Returns:
    [...] A |l - z| / l * fx / z, in pixels.
  """
  return 2 * coc_radius(z, aperture, focus_dist) * focal_px / z


def fstop_to_aperture(fstop: ArrayLike, focal_length: ArrayLike):
  """Aperture diameter from an f-number: A = f / N (world units as f).

  Args:
    fstop: [...] f-number N (> 0).
    focal_length: [...] focal length f (> 0).

  Returns:
    A float for scalar arguments, else a [...] float64 array.

  Raises:
    ValueError: some N or f is not > 0.
  """
  fstop_a, focal_a = np.asarray(fstop, np.float64), np.asarray(focal_length)
  if np.any(fstop_a <= 0) or np.any(focal_a <= 0):
    raise ValueError(
      f'f-number and focal length must be > 0, got {fstop}, {focal_length}'
    )
  aperture = focal_a / fstop_a
  return float(aperture) if aperture.ndim == 0 else aperture


def defocus_profile(
  aperture: Array,
  focus_dist: Array,
  ndc_near: Optional[Array] = None,
  ndc_focal: Optional[Array] = None,
) -> tuple[jax.Array, jax.Array]:
  """The bicone radius along a ray as r_e(t) = coc_slope * |t - t_focus|.

  Metric rays: r_e(t) = A |l - t| / (2 l), so coc_slope = A / (2 l) and
  t_focus = l.

  NDC rays (ndc_near > 0): a point at NDC ray parameter s has metric depth
  z = n / (1 - s) (n = ndc_near, the metric near plane of the warp), and a
  lateral metric offset x at depth z becomes ndc_focal * x / z in NDC, with
  ndc_focal = 2 f / W. So the bicone radius in NDC units is

    r(s) = ndc_focal * A |l - z| / (2 l z) = ndc_focal A / (2 n) |s - s_l|,

  with s_l = 1 - n / l, the focal plane's NDC parameter: again a slope times
  the distance to the focal plane. This takes the camera depth equal to the
  warp's depth, exact for the forward-facing cameras NDC is meant for
  (mip-NeRF makes the same assumption); l stays metric.

  The focal plane is returned as a location rather than folded into an
  affine e0 + e1 t: near a distant focal plane e0 + e1 t cancels
  catastrophically in float32, while t - t_focus is exact there.

  Args:
    aperture: [..., 1] aperture diameter A, world units (>= 0).
    focus_dist: [..., 1] focus distance l, world units (> 0).
    ndc_near: [..., 1] metric near plane of the NDC warp; <= 0 or None means
      metric rays.
    ndc_focal: [..., 1] NDC lateral scale 2 f / W (only used in NDC).

  Returns:
    coc_slope: [..., 1] growth of the bicone radius per unit of t (>= 0).
    t_focus: [..., 1] ray parameter of the focal plane.
  """
  aperture = jnp.asarray(aperture)
  focus_dist = jnp.maximum(jnp.asarray(focus_dist), _MIN_FOCUS_DIST)
  coc_slope = aperture / (2 * focus_dist)
  t_focus = focus_dist
  if ndc_near is None:
    return coc_slope, t_focus
  ndc_near = jnp.asarray(ndc_near)
  is_ndc = ndc_near > 0
  near_safe = jnp.where(is_ndc, ndc_near, 1.0)
  slope_ndc = jnp.asarray(ndc_focal) * aperture / (2 * near_safe)
  t_focus_ndc = 1 - near_safe / focus_dist
  return (
    jnp.where(is_ndc, slope_ndc, coc_slope),
    jnp.where(is_ndc, t_focus_ndc, t_focus),
  )


def pixel_radius_scale(
  focus_dist: Array, focal_length: Optional[float] = None
) -> Array:
  """Focus breathing: the factor on the pixel cone, (l - f) / l.

  The pixel term of the composite cone is d_c = d0 z (l - f) / (f l)
  (NeRFocus, Eq. 6): relative to the f << l cone it is scaled by 1 - f / l.

  Args:
    focus_dist: [...] focus distance l, world units.
    focal_length: the lens focal length f in world units, or None for f << l.

  Returns:
    [...] the factor (1 where focal_length is None); clamped to >= 1e-3 so a
    focus inside the focal length cannot collapse the cone.
  """
  focus_dist = jnp.asarray(focus_dist)
  if focal_length is None:
    return jnp.ones_like(focus_dist)
  scale = 1 - focal_length / jnp.maximum(focus_dist, _MIN_FOCUS_DIST)
  return jnp.maximum(scale, 1e-3)


def radius_scale_from_kernel_variance(kernel_variance: Array) -> Array:
  """Cone-radius scale that matches a blur kernel, for P-training.

  Derivation. The mip-NeRF base radius r0 = dx * 2 / sqrt(12) is chosen so
  that the disk of radius r0 * t, whose per-axis variance is (r0 t)^2 / 4, has
  the variance dx^2 t^2 / 12 of the square pixel footprint (one pixel wide,
  dx t in world units). Blurring the image by a kernel of per-axis variance
  sigma^2 (px^2) convolves the footprint with it, so the per-axis variance in
  pixels becomes 1/12 + sigma^2. A cone of radius s * r0 has per-axis
  variance s^2 / 12 px^2; equating,

    s = sqrt(1 + 12 sigma^2).

  A 1x1 kernel (sigma^2 = 0) gives s = 1.

  Args:
    kernel_variance: [...] per-axis variance of the blur kernel, px^2.

  Returns:
    [...] the factor on the base radii.
  """
  return jnp.sqrt(1 + 12 * jnp.asarray(kernel_variance))


def split_aperture(
  rng: Optional[jax.Array],
  origins: Array,
  directions: Array,
  aperture: Array,
  focus_dist: Array,
  num_sub: int,
) -> tuple[jax.Array, jax.Array, jax.Array]:
  """Splits each ray's aperture into num_sub sub-apertures.

  Training from defocused photos: a pixel's colour is the average over the
  aperture of the sharp scene, but one composite cone lets the MLP explain a
  wide frustum by any colour. Averaging num_sub sub-cones, each from one
  part of the aperture through the pixel's focal point, ties the wide beam to
  narrower ones (num_sub -> inf: brute-force aperture sampling, 1: the plain
  composite cone).

  The sub-apertures are disks of diameter A / sqrt(num_sub) (each 1 / num_sub
  of the aperture's area) centred on a ring of radius
  rho = (A / 2) sqrt((1 - 1 / num_sub) / 2) at equal angles, the ring turned
  by a random angle per ray. The ring radius matches second moments: the
  mixture's per-axis lateral variance, rho^2 / 2 + (A / 2)^2 / (4 num_sub),
  equals the whole disk's (A / 2)^2 / 4 (law of total variance), and the
  centres average to the chief ray (num_sub >= 3 is isotropic per ray; two
  sub-apertures lie on a line, isotropic only over the random turn).
  Offsets lie in the plane normal to the ray, the same approximation as the
  composite cone itself (a beam circular about its chief ray); every sub-ray
  meets the chief ray at t = l.

  Args:
    rng: a PRNG key for the ring's rotation, or None (no rotation).
    origins: [..., 3] chief-ray origins, world units.
    directions: [..., 3] unnormalised directions (t is depth).
    aperture: [..., 1] aperture diameter A, world units.
    focus_dist: [..., 1] focus distance l, world units.
    num_sub: number of sub-apertures (>= 1), static.

  Returns:
    origins: [..., num_sub, 3] sub-ray origins on the lens.
    directions: [..., num_sub, 3] sub-ray directions, through o + l d at t = l.
    aperture: [..., num_sub, 1] sub-aperture diameters A / sqrt(num_sub).
  """
  if num_sub < 1:
    raise ValueError(f'num_sub must be >= 1, got {num_sub}')
  origins = jnp.asarray(origins)
  directions = jnp.asarray(directions)
  aperture = jnp.asarray(aperture)
  focus_dist = jnp.maximum(jnp.asarray(focus_dist), _MIN_FOCUS_DIST)
  # An orthonormal basis (u, v) of the plane normal to the ray: cross with
  # the coordinate axis least aligned with it, so the cross is never small.
  unit = directions / jnp.linalg.norm(directions, axis=-1, keepdims=True)
  helper = jnp.eye(3, dtype=unit.dtype)[jnp.argmin(jnp.abs(unit), axis=-1)]
  u = jnp.cross(unit, helper)
  u = u / jnp.linalg.norm(u, axis=-1, keepdims=True)
  v = jnp.cross(unit, u)
  if rng is None:
    turn = jnp.zeros(aperture.shape, aperture.dtype)
  else:
    turn = jax.random.uniform(rng, aperture.shape, aperture.dtype, 0, 2 * np.pi)
  angles = turn + 2 * np.pi * jnp.arange(num_sub) / num_sub  # [..., num_sub]
  ring = aperture / 2 * np.sqrt((1 - 1 / num_sub) / 2)  # [..., 1]
  offsets = ring[..., None] * (
    jnp.cos(angles)[..., None] * u[..., None, :]
    + jnp.sin(angles)[..., None] * v[..., None, :]
  )
  sub_origins = origins[..., None, :] + offsets
  sub_directions = directions[..., None, :] - offsets / focus_dist[..., None]
  sub_aperture = jnp.broadcast_to(
    (aperture / np.sqrt(num_sub))[..., None, :],
    (*aperture.shape[:-1], num_sub, 1),
  )
  return sub_origins, sub_directions, sub_aperture
