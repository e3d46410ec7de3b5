"""Tests for math.py."""

import jax.numpy as jnp
import numpy as np

from nerfocus_jax import math


def test_safe_sin_large_inputs():
  x = jnp.array([10.0, 1e3, 1e4], jnp.float32)
  ref = np.sin(np.float64(np.asarray(x)))
  np.testing.assert_allclose(math.safe_sin(x), ref, atol=2e-3)
  huge = math.safe_sin(jnp.array([1e9, -1e12, 3e20], jnp.float32))
  assert np.all(np.isfinite(huge)) and np.all(np.abs(huge) <= 1)


def test_learning_rate_decay_endpoints():
  lr = lambda s: float(math.learning_rate_decay(s, 1e-2, 1e-4, 100))  # noqa: E731
  np.testing.assert_allclose(lr(0), 1e-2, rtol=1e-5)
  np.testing.assert_allclose(lr(50), 1e-3, rtol=1e-5)
  np.testing.assert_allclose(lr(100), 1e-4, rtol=1e-5)
  delayed = math.learning_rate_decay(0, 1e-2, 1e-4, 100, 10, 0.1)
  np.testing.assert_allclose(delayed, 1e-3, rtol=1e-5)


def test_safe_div():
  np.testing.assert_allclose(math.safe_div(1.0, 0.0), 1e30, rtol=1e-5)
  np.testing.assert_allclose(math.safe_div(1.0, 2.0), 0.5)
