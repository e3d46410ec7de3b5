"""Tests for math.py."""

import jax
import jax.numpy as jnp
import numpy as np

from nerfocus_jax import math


def test_safe_sin_accuracy_and_large_inputs():
  x = np.concatenate(
    [
      np.linspace(-10, 10, 100_001),
      np.random.default_rng(0).uniform(-4e5, 4e5, 100_000),
    ]
  ).astype(np.float32)
  ref = np.sin(x.astype(np.float64))
  np.testing.assert_allclose(math.safe_sin(jnp.array(x)), ref, atol=5e-7)
  np.testing.assert_allclose(
    # The encodings take cos(x) as sin(x + pi / 2).
    math.safe_sin(jnp.array(x[:100_001]) + np.float32(np.pi / 2)),
    np.cos(x[:100_001].astype(np.float64)),
    atol=5e-7,
  )
  grad = jax.grad(lambda v: jnp.sum(math.safe_sin(v)))(jnp.array(x[:1000]))
  np.testing.assert_allclose(
    grad, np.cos(x[:1000].astype(np.float64)), atol=1e-6
  )
  huge = math.safe_sin(jnp.array([1e9, -1e12, 3e20], jnp.float32))
  assert np.all(np.isfinite(huge)) and np.all(np.abs(huge) <= 1)


def test_learning_rate_decay_endpoints():
  lr = lambda s: float(math.learning_rate_decay(s, 1e-2, 1e-4, 100))  # noqa: E731
  np.testing.assert_allclose(lr(0), 1e-2, rtol=1e-5)
  np.testing.assert_allclose(lr(50), 1e-3, rtol=1e-5)
  np.testing.assert_allclose(lr(100), 1e-4, rtol=1e-5)
  delayed = math.learning_rate_decay(0, 1e-2, 1e-4, 100, 10, 0.1)
  np.testing.assert_allclose(delayed, 1e-3, rtol=1e-5)
