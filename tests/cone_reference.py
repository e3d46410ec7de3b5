"""Float64 references and a fixture of the composite cone, for the tests.

Shared by cones_test.py, render_test.py and grid_test.py: the radius r(t)
and a frustum's moments by exact Gauss-Legendre quadrature in NumPy, and
one ray's profile in JAX.
"""

import jax.numpy as jnp
import numpy as np

from nerfocus_jax import cones

GL_NODES, GL_WEIGHTS = np.polynomial.legendre.leggauss(12)


def radius_fn(t, p0, p1, slope, t_focus, lens_model):
  """Composite-cone radius at t (float64 NumPy)."""
  p = p0 + p1 * t
  e = slope * np.abs(t - t_focus)
  if lens_model == 'diameter_sum':
    return p + e
  return np.sqrt(p**2 + e**2)


def ref_moments(t0, t1, p0, p1, slope, t_focus, lens_model):
  """Float64 Gauss-Legendre reference of the frustum moments.

  Each piece between t0, t_focus and t1 has a polynomial r^2 and r^4 (degree
  <= 4 and 8 times t^2), which 12-point Gauss-Legendre integrates exactly.
  """
  t0, t1, p0, p1, slope, t_focus = (
    np.float64(x) for x in (t0, t1, p0, p1, slope, t_focus)
  )
  c = 0.5 * (t0 + t1)
  cuts = [t0, t1]
  if t0 < t_focus < t1:
    cuts = [t0, t_focus, t1]
  m0 = m1 = m2 = j = 0.0
  for lo, hi in zip(cuts[:-1], cuts[1:], strict=True):
    half = 0.5 * (hi - lo)
    t = lo + half * (GL_NODES + 1)
    w = GL_WEIGHTS * half
    r2 = radius_fn(t, p0, p1, slope, t_focus, lens_model) ** 2
    m0 += np.sum(w * r2)
    m1 += np.sum(w * (t - c) * r2)
    m2 += np.sum(w * (t - c) ** 2 * r2)
    j += np.sum(w * r2**2)
  mean = c + m1 / m0
  var = m2 / m0 - (m1 / m0) ** 2
  return mean, var, j / (4 * m0)


def one_ray(radius, aperture=0.0, focus=3.0):
  """One cone along -z from (0, 0, 3) over t in [2.9, 3.1], through a lens.

  Returns:
    tdist [1, 2], origins [1, 3], directions [1, 3] and the ConeProfile.
  """
  origins = jnp.asarray([[0.0, 0.0, 3.0]])
  directions = jnp.asarray([[0.0, 0.0, -1.0]])
  tdist = jnp.asarray([[2.9, 3.1]])
  profile = cones.cone_profile(
    jnp.asarray([[radius]]),
    jnp.asarray([[aperture / (2 * focus)]]),
    jnp.asarray([[focus]]),
  )
  return tdist, origins, directions, profile
