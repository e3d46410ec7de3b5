"""Positional encodings: plain (NeRF) and integrated (mip-NeRF)."""

import jax
import jax.numpy as jnp

from nerfocus_jax import math


def pos_enc(
  x: jax.Array, min_deg: int, max_deg: int, append_identity: bool = True
) -> jax.Array:
  """NeRF's positional encoding, sin and cos at scales 2^min_deg..2^max_deg-1.

  Args:
    x: [..., D] coordinates.
    min_deg: the lowest scale exponent (inclusive).
    max_deg: the highest scale exponent (exclusive).
    append_identity: also return x itself, as NeRF does.

  Returns:
    [..., 2 * D * (max_deg - min_deg) (+ D)] the encoding.
  """
  scales = 2.0 ** jnp.arange(min_deg, max_deg)
  xb = (x[..., None, :] * scales[:, None]).reshape(x.shape[:-1] + (-1,))
  # cos(x) = sin(x + pi / 2): one safe_sin call serves both.
  four_feat = math.safe_sin(jnp.concatenate([xb, xb + 0.5 * jnp.pi], axis=-1))
  if append_identity:
    return jnp.concatenate([x, four_feat], axis=-1)
  return four_feat


def expected_sin(x: jax.Array, x_var: jax.Array) -> jax.Array:
  """E[sin(y)] for y ~ N(x, x_var): exp(-x_var / 2) sin(x).

  Args:
    x: [...] means.
    x_var: [...] variances (>= 0).

  Returns:
    [...] the expected sine.
  """
  return jnp.exp(-0.5 * x_var) * math.safe_sin(x)


def integrated_pos_enc(
  means: jax.Array, variances: jax.Array, min_deg: int, max_deg: int
) -> jax.Array:
  """mip-NeRF's integrated positional encoding (Eq. 14).

  Each axis of a Gaussian (diagonal covariance) is encoded by the expected
  sin and cos of its scaled coordinate, which fades the frequencies whose
  period is small against the Gaussian's extent.

  Args:
    means: [..., D] Gaussian means.
    variances: [..., D] the diagonal of the Gaussian covariances.
    min_deg: the lowest scale exponent (inclusive).
    max_deg: the highest scale exponent (exclusive).

  Returns:
    [..., 2 * D * (max_deg - min_deg)] the encoding.
  """
  scales = 2.0 ** jnp.arange(min_deg, max_deg)
  shape = means.shape[:-1] + (-1,)
  scaled_means = (means[..., None, :] * scales[:, None]).reshape(shape)
  scaled_vars = (variances[..., None, :] * scales[:, None] ** 2).reshape(shape)
  # cos(x) = sin(x + pi / 2), with the same variance.
  return expected_sin(
    jnp.concatenate([scaled_means, scaled_means + 0.5 * jnp.pi], axis=-1),
    jnp.concatenate([scaled_vars] * 2, axis=-1),
  )
