"""Generic numerics: guarded trig and exp, precise matmul, LR schedules."""

import jax
import jax.numpy as jnp
import numpy as np


def matmul(a: jax.Array, b: jax.Array) -> jax.Array:
  """jnp.matmul at full float32 precision (TPU/GPU default to bfloat16)."""
  return jnp.matmul(a, b, precision=jax.lax.Precision.HIGHEST)


def _split_8_bits(value: float) -> float:
  """Rounds value to 8 significant bits."""
  exponent = np.floor(np.log2(abs(value))) - 7
  return float(np.round(value / 2**exponent) * 2**exponent)


# Cody-Waite split of 2 pi in three parts: the first two have 8 significant
# bits, so k * part is exact in float32 for |k| < 2^16, and the reduction
# x - k 2 pi loses nothing beyond the rounding of x itself.
_TWO_PI_A = _split_8_bits(2 * np.pi)
_TWO_PI_B = _split_8_bits(2 * np.pi - _TWO_PI_A)
_TWO_PI_C = np.float32(2 * np.pi - _TWO_PI_A - _TWO_PI_B)
_TWO_PI_A, _TWO_PI_B = np.float32(_TWO_PI_A), np.float32(_TWO_PI_B)
# Taylor coefficients of sin(r) / r in r^2, highest first; on [-pi/2, pi/2]
# the r^15 remainder is below 6e-8.
_SIN_COEFFS = tuple(
  np.float32((-1) ** k / float(np.prod(np.arange(1, 2 * k + 2))))
  for k in range(6, -1, -1)
)


def safe_sin(x: jax.Array) -> jax.Array:
  """sin(x) by explicit range reduction and a polynomial, for float32.

  XLA's CPU sin is an order of magnitude slower than a few fused
  multiply-adds and dominates the positional encodings, so: reduce x to
  r in [-pi, pi] (Cody-Waite), fold to [-pi/2, pi/2] with sin(pi - r) =
  sin(r), and evaluate the Taylor polynomial. Absolute error is below 5e-7
  for |x| < 4e5 (2^16 turns), and the result stays in [-1, 1] for any
  finite x (the folded argument is clamped), like mip-NeRF's safe_sin.

  Args:
    x: [...] any float32 array.

  Returns:
    [...] sin(x).
  """
  x = jnp.asarray(x)
  k = jnp.round(x * np.float32(1 / (2 * np.pi)))
  r = ((x - k * _TWO_PI_A) - k * _TWO_PI_B) - k * _TWO_PI_C
  half_pi = np.float32(np.pi / 2)
  r = jnp.where(r > half_pi, np.float32(np.pi) - r, r)
  r = jnp.where(r < -half_pi, np.float32(-np.pi) - r, r)
  r = jnp.clip(r, -half_pi, half_pi)
  r2 = r * r
  poly = jnp.full_like(r, _SIN_COEFFS[0])
  for c in _SIN_COEFFS[1:]:
    poly = poly * r2 + c
  return poly * r


def log_lerp(t: jax.Array, v0: float, v1: float) -> jax.Array:
  """Interpolates log-linearly from v0 (t = 0) to v1 (t = 1)."""
  if v0 <= 0 or v1 <= 0:
    raise ValueError(f'log_lerp needs positive values, got {v0}, {v1}')
  t = jnp.clip(t, 0.0, 1.0)
  return jnp.exp(jnp.log(v0) * (1 - t) + jnp.log(v1) * t)


def learning_rate_decay(
  step: jax.Array,
  lr_init: float,
  lr_final: float,
  max_steps: int,
  lr_delay_steps: int = 0,
  lr_delay_mult: float = 1.0,
) -> jax.Array:
  """mip-NeRF's log-linear learning-rate decay with a sine-eased warm-up.

  Args:
    step: the current optimisation step (scalar, int or float).
    lr_init: learning rate at step 0 (before the warm-up factor).
    lr_final: learning rate at max_steps.
    max_steps: length of the schedule.
    lr_delay_steps: length of the warm-up; 0 disables it.
    lr_delay_mult: the warm-up starts at lr_delay_mult * lr.

  Returns:
    The learning rate at step (scalar).
  """
  if lr_delay_steps > 0:
    # Ease in from lr_delay_mult to 1 along half a sine period.
    delay_rate = lr_delay_mult + (1 - lr_delay_mult) * jnp.sin(
      0.5 * np.pi * jnp.clip(step / lr_delay_steps, 0, 1)
    )
  else:
    delay_rate = 1.0
  return delay_rate * log_lerp(step / max_steps, lr_init, lr_final)
