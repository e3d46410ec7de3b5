"""Tests for image: PSNR/MSE, SSIM against scikit-image, sRGB, to8b."""

import jax
import numpy as np
import pytest
from skimage.metrics import structural_similarity

from nerfocus_jax import image


def test_mse_to_psnr():
  mse = np.array([1e-6, 1e-3, 0.01, 0.5, 1.0])
  psnr = image.mse_to_psnr(mse)
  np.testing.assert_allclose(psnr, -10 * np.log10(mse), rtol=1e-6)


def test_compute_psnr():
  rng = np.random.default_rng(0)
  a = rng.random((8, 8, 3))
  b = np.clip(a + rng.normal(scale=0.05, size=a.shape), 0, 1)
  expected = -10 * np.log10(np.mean((a - b) ** 2))
  np.testing.assert_allclose(image.compute_psnr(a, b), expected, rtol=1e-5)


def _skimage_ssim(a, b):
  return structural_similarity(
    a,
    b,
    gaussian_weights=True,
    sigma=1.5,
    use_sample_covariance=False,
    data_range=1.0,
    channel_axis=-1,
  )


def _structured_pair(rng, size=48):
  y, x = np.mgrid[0:size, 0:size] / size
  img = np.stack(
    [np.sin(6 * x) * 0.5 + 0.5, (x * y) % 0.3 / 0.3, (x > 0.5) * 0.8 + 0.1],
    axis=-1,
  )
  noisy = np.clip(img + rng.normal(scale=0.08, size=img.shape), 0, 1)
  return img, noisy


def _random_pair(rng, size=40):
  a = rng.random((size, size + 7, 3))
  b = np.clip(0.7 * a + 0.3 * rng.random(a.shape), 0, 1)
  return a, b


@pytest.mark.parametrize('make_pair', [_random_pair, _structured_pair])
def test_ssim_matches_skimage(make_pair):
  rng = np.random.default_rng(1)
  a, b = make_pair(rng)
  # skimage crops (win_size - 1) // 2 = 5 pixels per side before its mean,
  # which is exactly mip-NeRF's 'valid' 11x11 convolution.
  ours = float(image.compute_ssim(a, b))
  np.testing.assert_allclose(ours, _skimage_ssim(a, b), atol=1e-4)


def test_ssim_identical_is_one_and_batches():
  rng = np.random.default_rng(2)
  a, b = _random_pair(rng, 24)
  np.testing.assert_allclose(image.compute_ssim(a, a), 1.0, atol=1e-5)
  batch = image.compute_ssim(np.stack([a, b]), np.stack([b, b]))
  assert batch.shape == (2,)
  np.testing.assert_allclose(batch[0], image.compute_ssim(a, b), atol=1e-6)
  np.testing.assert_allclose(
    jax.jit(image.compute_ssim)(a, b), image.compute_ssim(a, b), atol=1e-6
  )
  ssim_map = image.compute_ssim(a, b, return_map=True)
  assert ssim_map.shape == (14, 21, 3)


def test_srgb_round_trip_and_golden():
  x = np.linspace(0, 1, 101)
  np.testing.assert_allclose(
    image.srgb_to_linear(image.linear_to_srgb(x)), x, atol=1e-5
  )
  # 0.5 linear is 0.7354 in sRGB; the linear segment below 0.0031308.
  np.testing.assert_allclose(image.linear_to_srgb(0.5), 0.735357, atol=1e-5)
  np.testing.assert_allclose(image.linear_to_srgb(0.001), 0.01292, atol=1e-6)


def test_to8b():
  out = image.to8b(np.array([-0.5, 0.0, 0.5, 1.0, 2.0, np.nan]))
  assert out.dtype == np.uint8
  np.testing.assert_array_equal(out, [0, 0, 128, 255, 255, 0])


def test_fit_colour_affine_undoes_a_colour_map():
  rng = np.random.default_rng(0)
  rgb = rng.uniform(0.2, 0.6, (8, 9, 3))
  matrix = np.array([[1.1, 0.05, 0.0], [0.0, 0.9, 0.02], [0.03, 0.0, 1.2]])
  target = rgb @ matrix.T + np.array([0.02, -0.01, 0.03])
  fitted = image.fit_colour_affine(rgb, target)
  assert fitted.shape == rgb.shape
  np.testing.assert_allclose(fitted, target, atol=1e-5)
  # Already matching colours are left as they are.
  np.testing.assert_allclose(image.fit_colour_affine(rgb, rgb), rgb, atol=1e-6)
