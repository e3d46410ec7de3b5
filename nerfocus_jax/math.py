"""Generic numerics: guarded trig and exp, precise matmul, LR schedules."""

import jax
import jax.numpy as jnp
import numpy as np

# Beyond this magnitude float32 sin/cos lose all precision: wrap first.
_TRIG_WRAP = 100 * np.pi


def matmul(a: jax.Array, b: jax.Array) -> jax.Array:
  """jnp.matmul at full float32 precision (TPU/GPU default to bfloat16)."""
  return jnp.matmul(a, b, precision=jax.lax.Precision.HIGHEST)


def _safe_trig(x: jax.Array, fn) -> jax.Array:
  """Applies fn to x after wrapping large |x| into [0, 100 pi)."""
  return fn(jnp.where(jnp.abs(x) < _TRIG_WRAP, x, x % _TRIG_WRAP))


def safe_sin(x: jax.Array) -> jax.Array:
  """jnp.sin, accurate for large inputs (mip-NeRF math.safe_sin)."""
  return _safe_trig(x, jnp.sin)


def safe_cos(x: jax.Array) -> jax.Array:
  """jnp.cos, accurate for large inputs (mip-NeRF math.safe_cos)."""
  return _safe_trig(x, jnp.cos)


def safe_div(n: jax.Array, d: jax.Array, eps: float = 1e-30) -> jax.Array:
  """Divides n by d with |d| clamped away from zero (keeping its sign)."""
  d_safe = jnp.where(d >= 0, jnp.maximum(d, eps), jnp.minimum(d, -eps))
  return n / d_safe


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
