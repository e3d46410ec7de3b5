"""benchmarks/trimip_cost.py's tri-plane mipmap read, against NumPy."""

from bench_util import load_benchmark
import jax
import jax.numpy as jnp
import numpy as np
import pytest


@pytest.fixture(scope='module')
def bench():
  return load_benchmark('trimip_cost')


def _planes(side=8, features=2, seed=0):
  rng = np.random.default_rng(seed)
  return rng.normal(size=(3, side, side, features)).astype(np.float32)


def _bilinear_np(img, uv):
  """float64 bilinear read of img [S, S, F] at uv in [0, 1]^2 (x, y)."""
  side = img.shape[0]
  pos = np.asarray(uv, np.float64) * side - 0.5
  lo = np.floor(pos).astype(int)
  frac = pos - lo
  out = 0.0
  for dx in (0, 1):
    for dy in (0, 1):
      ix = np.clip(lo[0] + dx, 0, side - 1)
      iy = np.clip(lo[1] + dy, 0, side - 1)
      w = (frac[0] if dx else 1 - frac[0]) * (frac[1] if dy else 1 - frac[1])
      out = out + w * img[iy, ix].astype(np.float64)
  return out


def test_mip_sides(bench):
  assert bench.mip_sides(16) == (16, 8, 4)
  assert bench.mip_sides(4) == (4,)
  for bad in (2, 12):
    with pytest.raises(ValueError, match='power of 2 >= 4'):
      bench.mip_sides(bad)


def test_mipmap_levels_are_two_by_two_means(bench):
  planes = _planes(8)
  flat = np.asarray(bench.mipmap(jnp.asarray(planes)))
  assert flat.shape == (3, 64 + 16, 2)
  np.testing.assert_allclose(flat[:, :64], planes.reshape(3, 64, 2))
  want = planes.reshape(3, 4, 2, 4, 2, 2).mean((2, 4)).reshape(3, 16, 2)
  np.testing.assert_allclose(flat[:, 64:], want, rtol=1e-6, atol=1e-6)


def test_read_is_bilinear_in_the_selected_levels(bench):
  planes = _planes(8)
  coarse = planes.reshape(3, 4, 2, 4, 2, 2).mean((2, 4))
  rng = np.random.default_rng(1)
  x = rng.uniform(0, 1, (5, 3))
  # s = 0 reads the finest plane; 2 s R = 2 reads level 1 alone; 2 s R =
  # sqrt(2) is halfway between them (lambda = 0.5).
  for s, t in ((0.0, 0.0), (2 / 16, 1.0), (np.sqrt(2) / 16, 0.5)):
    got = np.asarray(
      bench.trimip_encode(
        jnp.asarray(planes), jnp.asarray(x, jnp.float32), jnp.full(5, s)
      )
    )
    assert got.shape == (5, 6)
    for i in range(5):
      want = []
      for p, axes in enumerate(bench.PLANE_AXES):
        fine = _bilinear_np(planes[p], x[i, list(axes)])
        mid = _bilinear_np(coarse[p], x[i, list(axes)])
        want.append((1 - t) * fine + t * mid)
      np.testing.assert_allclose(got[i], np.concatenate(want), atol=2e-5)


def test_read_gradient_reaches_the_finest_plane(bench):
  planes = jnp.asarray(_planes(8))
  x = jnp.asarray([[0.3, 0.6, 0.9]], jnp.float32)

  def loss(p, s):
    return jnp.sum(bench.trimip_encode(p, x, s))

  for s in (0.0, 0.2, 10.0):
    grad = jax.grad(loss)(planes, jnp.full(1, s))
    assert np.all(np.isfinite(grad))
    # Each plane's weights sum to 1 over its texels: the gradient of the
    # summed features is F (= 2) per plane, however wide the read.
    np.testing.assert_allclose(grad.sum((1, 2, 3)), 2.0, rtol=1e-5)
