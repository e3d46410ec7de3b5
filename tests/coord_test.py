"""Tests for coord.py: PE and IPE."""

import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import coord


def test_pos_enc_matches_numpy():
  x = np.random.default_rng(0).normal(size=(5, 3))
  got = coord.pos_enc(jnp.array(x, jnp.float32), 0, 4, append_identity=True)
  scales = 2.0 ** np.arange(4)
  xb = (x[:, None, :] * scales[:, None]).reshape(5, -1)
  ref = np.concatenate([x, np.sin(xb), np.cos(xb)], -1)
  np.testing.assert_allclose(got, ref, atol=1e-5)


@pytest.mark.parametrize('scale', [0.01, 0.3, 1.0])
def test_integrated_pos_enc_matches_sampling(scale):
  rng = np.random.default_rng(1)
  mean = rng.normal(size=(4, 3))
  var = (rng.uniform(0.1, 1.0, size=(4, 3)) * scale) ** 2
  got = coord.integrated_pos_enc(jnp.array(mean), jnp.array(var), 0, 5)
  n = 200_000
  samples = mean[:, None] + np.sqrt(var)[:, None] * rng.normal(size=(4, n, 3))
  pe = coord.pos_enc(
    jnp.array(samples, jnp.float32), 0, 5, append_identity=False
  )
  np.testing.assert_allclose(got, np.mean(np.asarray(pe), 1), atol=1e-2)


def test_expected_sin_limits():
  x = jnp.linspace(-3, 3, 7)
  np.testing.assert_allclose(coord.expected_sin(x, 0 * x), jnp.sin(x), 1e-6)
  np.testing.assert_allclose(coord.expected_sin(x, 0 * x + 1e4), 0, atol=1e-6)


def test_large_inputs_are_finite():
  x = jnp.array([[1e8, -1e8, 3e7]])
  assert np.all(np.isfinite(coord.pos_enc(x, 0, 16)))
  ipe = coord.integrated_pos_enc(x, jnp.ones_like(x), 0, 16)
  assert np.all(np.isfinite(ipe))
