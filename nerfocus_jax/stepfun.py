"""Step functions along rays: sampling, resampling and the interlevel bound.

Naming follows multinerf stepfun.py: a step function is given by its n + 1
endpoints t and its n per-interval weights w.
"""

import functools
from typing import Optional

import jax
import jax.numpy as jnp

# Weights are floored here so an all-zero histogram still has a valid PDF.
_EPS = jnp.finfo(jnp.float32).eps


def _jitter(rng: jax.Array, x: jax.Array) -> jax.Array:
  """Stratifies sorted endpoints x [..., n + 1] with a PRNG key.

  Each endpoint is drawn uniformly between its neighbours' midpoints (the
  first and last between themselves and their midpoint), so the result
  stays sorted and inside [x[..., 0], x[..., -1]].
  """
  mids = 0.5 * (x[..., 1:] + x[..., :-1])
  upper = jnp.concatenate([mids, x[..., -1:]], axis=-1)
  lower = jnp.concatenate([x[..., :1], mids], axis=-1)
  u = jax.random.uniform(rng, x.shape)
  return lower + (upper - lower) * u


def sample_intervals(
  rng: Optional[jax.Array],
  near: jax.Array,
  far: jax.Array,
  num_samples: int,
  lindisp: bool = False,
) -> jax.Array:
  """Stratified interval endpoints between near and far.

  With lindisp the endpoints are spaced (and jittered) uniformly in
  s = 1 / t between 1 / near and 1 / far, mip-NeRF 360's g(t) = 1 / t:
  intervals grow as t^2, so a far bound of 1e3 or 1e6 scene units costs no
  more samples than 1e2. It needs near > 0 (a zero near bound is floored
  at float32 eps, putting nearly every endpoint next to the camera).

  Args:
    rng: a PRNG key for jittering the endpoints, or None for evenly spaced
      (deterministic) endpoints.
    near: [..., 1] near bound on t.
    far: [..., 1] far bound on t.
    num_samples: the number of intervals (static).
    lindisp: space the endpoints linearly in disparity instead of depth.

  Returns:
    tdist: [..., num_samples + 1] sorted endpoints in [near, far].
  """
  s = jnp.linspace(0.0, 1.0, num_samples + 1)
  if not lindisp:
    tdist = near * (1 - s) + far * s
    tdist = jnp.broadcast_to(tdist, near.shape[:-1] + (num_samples + 1,))
    return tdist if rng is None else _jitter(rng, tdist)
  s = jnp.broadcast_to(s, near.shape[:-1] + (num_samples + 1,))
  if rng is not None:
    # Jittered in s, so every interval is stratified in disparity (in t
    # the last, widest interval would put its samples near far).
    s = _jitter(rng, s)
  # Guard the disparity of a zero near bound.
  inv_near = 1 / jnp.maximum(near, _EPS)
  inv_far = 1 / jnp.maximum(far, _EPS)
  tdist = 1 / (inv_near * (1 - s) + inv_far * s)
  # The reciprocals round: pin the ends of the range to near and far, and
  # keep every endpoint inside it.
  tdist = jnp.where(s <= 0, near, jnp.where(s >= 1, far, tdist))
  return jnp.clip(tdist, near, far)


def blur_weights(w: jax.Array, padding: float) -> jax.Array:
  """mip-NeRF's weight 'blurpool': a 2-tap max then a 2-tap average, plus pad.

  Args:
    w: [..., n] interval weights.
    padding: added to every weight so no interval gets zero probability.

  Returns:
    [..., n] the smoothed weights.
  """
  w_pad = jnp.concatenate([w[..., :1], w, w[..., -1:]], axis=-1)
  w_max = jnp.maximum(w_pad[..., :-1], w_pad[..., 1:])
  return 0.5 * (w_max[..., :-1] + w_max[..., 1:]) + padding


def searchsorted(a: jax.Array, v: jax.Array, side: str = 'left') -> jax.Array:
  """jnp.searchsorted over the last axis of batches of sorted rows.

  Args:
    a: [..., n] rows sorted along the last axis.
    v: [..., m] queries (the same batch shape).
    side: 'left' (the first index i with a[i] >= v) or 'right' (a[i] > v).

  Returns:
    [..., m] int32 insertion indices in [0, n].
  """
  flat_a = a.reshape(-1, a.shape[-1])
  flat_v = v.reshape(-1, v.shape[-1])
  idx = jax.vmap(functools.partial(jnp.searchsorted, side=side))(flat_a, flat_v)
  return idx.reshape(v.shape).astype(jnp.int32)


def sample_pdf(
  rng: Optional[jax.Array], t: jax.Array, w: jax.Array, num_samples: int
) -> jax.Array:
  """Samples from the piecewise-constant PDF with endpoints t and weights w.

  Inverts the CDF at stratified (jittered) or evenly spaced quantiles, so the
  samples come out sorted.

  Args:
    rng: a PRNG key for jittered quantiles, or None for evenly spaced ones.
    t: [..., n + 1] sorted endpoints.
    w: [..., n] non-negative weights (need not be normalised).
    num_samples: number of samples (static).

  Returns:
    [..., num_samples] sorted samples of t.
  """
  # Guard all-zero histograms: floor the total, spread the deficit evenly.
  w_sum = jnp.sum(w, axis=-1, keepdims=True)
  padding = jnp.maximum(0, _EPS - w_sum)
  w = w + padding / w.shape[-1]
  w_sum = w_sum + padding
  pdf = w / w_sum
  cdf = jnp.minimum(1, jnp.cumsum(pdf[..., :-1], axis=-1))
  shape = cdf.shape[:-1] + (1,)
  cdf = jnp.concatenate([jnp.zeros(shape), cdf, jnp.ones(shape)], axis=-1)
  if rng is None:
    u = jnp.linspace(0.0, 1.0 - _EPS, num_samples)
    u = jnp.broadcast_to(u, cdf.shape[:-1] + (num_samples,))
  else:
    # Stratified: one uniform draw inside each of num_samples equal bins.
    s = 1 / num_samples
    u = jnp.arange(num_samples) * s
    u = u + jax.random.uniform(
      rng, cdf.shape[:-1] + (num_samples,), maxval=s - _EPS
    )
    u = jnp.minimum(u, 1.0 - _EPS)
  # The CDF bin every u falls into: cdf[i0] <= u < cdf[i0 + 1].
  i1 = jnp.clip(searchsorted(cdf, u, 'right'), 1, cdf.shape[-1] - 1)
  i0 = i1 - 1
  take = functools.partial(jnp.take_along_axis, axis=-1)
  t0, t1, cdf0, cdf1 = take(t, i0), take(t, i1), take(cdf, i0), take(cdf, i1)
  frac = jnp.nan_to_num((u - cdf0) / (cdf1 - cdf0), nan=0.0)
  frac = jnp.clip(frac, 0, 1)
  return t0 + frac * (t1 - t0)


def resample_intervals(
  rng: Optional[jax.Array],
  tdist: jax.Array,
  weights: jax.Array,
  num_samples: int,
  padding: float = 0.01,
) -> jax.Array:
  """mip-NeRF's hierarchical resampling: new endpoints from blurred weights.

  Args:
    rng: a PRNG key, or None for deterministic (evaluation) resampling.
    tdist: [..., n + 1] the previous level's endpoints.
    weights: [..., n] the previous level's rendering weights.
    num_samples: the number of new intervals (static).
    padding: mip-NeRF's resample_padding.

  Returns:
    [..., num_samples + 1] new endpoints, without gradient (as mip-NeRF).
  """
  w = blur_weights(weights, padding)
  new_t = sample_pdf(rng, tdist, w, num_samples + 1)
  return jax.lax.stop_gradient(new_t)


def outer_bound(t: jax.Array, t_env: jax.Array, w_env: jax.Array) -> jax.Array:
  """The weight of an envelope step function over each interval of another.

  For interval j of t, the sum of the envelope's weights over the envelope
  intervals that overlap [t_j, t_{j+1}] (mip-NeRF 360, Eq. 12): an upper
  bound on the weight any step function below the envelope can put there.

  Args:
    t: [..., n + 1] sorted endpoints of the bounded step function.
    t_env: [..., m + 1] sorted endpoints of the envelope.
    w_env: [..., m] the envelope's weights (>= 0).

  Returns:
    [..., n] the bound of each interval of t.
  """
  cw = jnp.concatenate(
    [jnp.zeros_like(w_env[..., :1]), jnp.cumsum(w_env, axis=-1)], axis=-1
  )
  m = w_env.shape[-1]
  # Envelope interval k overlaps [a, b] iff e_{k+1} > a and e_k < b: from the
  # one holding a (e_k <= a) to the one holding b from the left (e_k < b).
  t_env = jnp.broadcast_to(t_env, t.shape[:-1] + t_env.shape[-1:])
  below = searchsorted(t_env, t[..., :-1], 'right')
  before = searchsorted(t_env, t[..., 1:], 'left')
  lo = jnp.clip(below - 1, 0, m - 1)
  hi = jnp.clip(before, 0, m)
  take = functools.partial(jnp.take_along_axis, axis=-1)
  return jnp.maximum(take(cw, hi) - take(cw, lo), 0.0)


def lossfun_outer(
  t: jax.Array, w: jax.Array, t_env: jax.Array, w_env: jax.Array
) -> jax.Array:
  """mip-NeRF 360's interlevel loss: w must stay under the envelope (Eq. 13).

  Only the envelope (a proposal's weights) is trained by it: the bounded
  weights w, the field's, are held fixed.

  Args:
    t: [..., n + 1] endpoints of the field's step function.
    w: [..., n] its weights.
    t_env: [..., m + 1] endpoints of the proposal's.
    w_env: [..., m] its weights.

  Returns:
    The mean over rays of sum_j max(0, w_j - bound_j)^2 / (w_j + eps).
  """
  w = jax.lax.stop_gradient(w)
  t = jax.lax.stop_gradient(t)
  excess = jnp.maximum(0.0, w - outer_bound(t, t_env, w_env))
  return jnp.mean(jnp.sum(excess**2 / (w + _EPS), axis=-1))


def normalized_distance(
  t: jax.Array, near: jax.Array, far: jax.Array, lindisp: bool = False
) -> jax.Array:
  """mip-NeRF 360's s-space: t mapped to [0, 1] by the sampling's spacing.

  s = (g(t) - g(near)) / (g(far) - g(near)) with g the spacing the first
  level's endpoints are uniform in (sample_intervals): g(t) = t, or
  g(t) = 1 / t with lindisp (mip-NeRF 360's s for unbounded scenes, where
  metric t would crowd every surface near 0 for a far bound of 1e3).

  Args:
    t: [..., n + 1] distances along the rays.
    near: [..., 1] the rays' near bounds (> 0 with lindisp).
    far: [..., 1] their far bounds.
    lindisp: space linearly in disparity instead of depth.

  Returns:
    [..., n + 1] s, clipped to [0, 1].
  """
  if lindisp:
    t, near, far = (1 / jnp.maximum(x, _EPS) for x in (t, near, far))
  span = far - near
  span = jnp.where(jnp.abs(span) < _EPS, _EPS, span)
  return jnp.clip((t - near) / span, 0.0, 1.0)


def lossfun_distortion(s: jax.Array, w: jax.Array) -> jax.Array:
  """mip-NeRF 360's distortion loss (Eq. 15) on the rays' s-space.

  The double integral of w(s) w(s') |s - s'| over the ray plus each
  interval's self term, for a step function of weights: it is smallest
  when the weight sits in one short interval, so it pulls half-transparent
  haze and floaters onto surfaces. s is normalised distance (e.g.
  normalized_distance), so the loss has no units. O(n) by running
  sums: sum_{i,j} w_i w_j |m_i - m_j| = 2 sum_i w_i (m_i W_<i - S_<i),
  with m the midpoints, W_<i and S_<i the sums of w_j and w_j m_j for j < i.

  Args:
    s: [..., n + 1] sorted endpoints in [0, 1].
    w: [..., n] weights.

  Returns:
    The mean over rays of the loss.
  """
  mid = (s[..., 1:] + s[..., :-1]) / 2
  w_before = jnp.cumsum(w, axis=-1) - w
  wm_before = jnp.cumsum(w * mid, axis=-1) - w * mid
  inter = 2 * jnp.sum(w * (mid * w_before - wm_before), axis=-1)
  intra = jnp.sum(w**2 * (s[..., 1:] - s[..., :-1]), axis=-1) / 3
  return jnp.mean(inter + intra)
