"""Tests for blur: the kernel bank and reflect-101 convolution."""

import numpy as np
import pytest

from nerfocus_jax import blur


def _cv2_closed_form(size):
  """cv2.getGaussianKernel(size, 0) for size > 7: the sigma formula."""
  sigma = 0.3 * ((size - 1) * 0.5 - 1) + 0.8
  x = np.arange(size) - (size - 1) / 2
  taps = np.exp(-(x**2) / (2 * sigma**2))
  taps /= taps.sum()
  return np.outer(taps, taps)


def _direct_correlate(image, kernel):
  """Float64 reference: reflect-101 padding and an explicit sum of shifts."""
  kh, kw = kernel.shape
  padded = np.pad(
    image, ((kh // 2, kh // 2), (kw // 2, kw // 2), (0, 0)), mode='reflect'
  )
  out = np.zeros(image.shape)
  for i in range(kh):
    for j in range(kw):
      out += (
        kernel[i, j] * padded[i : i + image.shape[0], j : j + image.shape[1]]
      )
  return out


@pytest.mark.parametrize('size', [9, 11, 21, 51, 101])
def test_gaussian_kernel_is_cv2_closed_form(size):
  kernel = blur.make_kernel(size, 'gaussian')
  assert kernel.shape == (size, size) and kernel.dtype == np.float64
  np.testing.assert_allclose(kernel, _cv2_closed_form(size), rtol=1e-12)
  np.testing.assert_allclose(kernel.sum(), 1.0, rtol=1e-12)
  np.testing.assert_allclose(
    blur.gaussian_sigma(size), 0.3 * ((size - 1) * 0.5 - 1) + 0.8
  )


def test_gaussian_small_sizes_use_cv2_fixed_taps():
  # cv2.getGaussianKernel(k, sigma <= 0) returns fixed binomial taps for
  # k <= 7, and cv2.GaussianBlur(img, (k, k), 0) passes sigma = 0 through.
  np.testing.assert_array_equal(blur.make_kernel(1, 'gaussian'), [[1.0]])
  np.testing.assert_allclose(
    blur.gaussian_kernel_1d(3), [0.25, 0.5, 0.25], rtol=1e-12
  )
  np.testing.assert_allclose(
    blur.gaussian_kernel_1d(5), np.array([1, 4, 6, 4, 1]) / 16, rtol=1e-12
  )
  np.testing.assert_allclose(
    blur.gaussian_kernel_1d(7),
    [0.03125, 0.109375, 0.21875, 0.28125, 0.21875, 0.109375, 0.03125],
    rtol=1e-12,
  )


@pytest.mark.parametrize('size', [1, 3, 7, 15, 31])
def test_disk_kernel(size):
  kernel = blur.make_kernel(size, 'disk')
  assert kernel.shape == (size, size)
  np.testing.assert_allclose(kernel.sum(), 1.0, rtol=1e-12)
  np.testing.assert_allclose(kernel, kernel.T, atol=1e-15)
  np.testing.assert_allclose(kernel, kernel[::-1, ::-1], atol=1e-15)
  if size > 1:
    # A uniform disk of diameter D has per-axis variance D^2 / 16; pixel
    # coverage adds a little more for small disks.
    np.testing.assert_allclose(
      blur.kernel_variance(kernel), size**2 / 16, rtol=0.05
    )
  if size >= 7:
    assert kernel[0, 0] == 0  # The corners lie outside the disk.


def test_kernel_variances():
  sizes = (1, 3, 9, 21)
  var = blur.kernel_variances(sizes, 'gaussian')
  assert var.shape == (4,) and var.dtype == np.float32
  assert var[0] == 0
  np.testing.assert_allclose(var[1], 0.5)  # Taps (1, 2, 1) / 4.
  # Large Gaussians: close to sigma^2 (less the truncated tails).
  np.testing.assert_allclose(var[3], blur.gaussian_sigma(21) ** 2, rtol=0.05)
  assert np.all(np.diff(blur.kernel_variances(sizes, 'disk')) > 0)


@pytest.mark.parametrize(
  'size,shape,match',
  [
    (4, 'gaussian', 'odd'),
    (0, 'disk', 'odd'),
    (2.5, 'gaussian', 'odd'),
    (3, 'box', 'box'),
  ],
)
def test_bad_kernel_raises(size, shape, match):
  with pytest.raises(ValueError, match=match):
    blur.make_kernel(size, shape)


@pytest.mark.parametrize('shape', ['gaussian', 'disk'])
def test_blur_preserves_constant(shape):
  image = np.full((10, 12, 3), 0.3) * np.array([1.0, 2.0, 3.0])
  out = blur.blur_image(image, blur.make_kernel(9, shape))
  np.testing.assert_allclose(out, image, atol=1e-12)


@pytest.mark.parametrize(
  'shape,size,hw',
  [
    ('gaussian', 3, (9, 7)),
    ('gaussian', 11, (12, 16)),
    ('disk', 5, (9, 7)),
    ('disk', 9, (12, 16)),
  ],
)
def test_blur_matches_direct_reflect101(shape, size, hw):
  rng = np.random.default_rng(0)
  image = rng.random(hw + (3,))
  kernel = blur.make_kernel(size, shape)
  out = blur.blur_image(image, kernel)
  np.testing.assert_allclose(out, _direct_correlate(image, kernel), atol=1e-10)


def test_blur_borders_are_reflect101():
  # A single bright pixel on the border: reflect-101 (dcb|abcd) does not
  # repeat the edge pixel, so with taps (1, 2, 1) / 4 along x, the border
  # value is 2/4 from itself + 2 * 1/4 from its inner neighbour.
  image = np.zeros((1, 5, 1))
  image[0, 1, 0] = 1.0
  kernel = np.array([[0.25, 0.5, 0.25]])
  out = blur.blur_image(image, kernel)[0, :, 0]
  np.testing.assert_allclose(out, [0.5, 0.5, 0.25, 0.0, 0.0], atol=1e-12)


def test_general_kernel_is_correlation():
  # Asymmetric, non-separable kernel: cv2.filter2D correlates.
  rng = np.random.default_rng(1)
  image = rng.random((8, 9, 2))
  kernel = rng.random((3, 3))
  kernel /= kernel.sum()
  np.testing.assert_allclose(
    blur.blur_image(image, kernel), _direct_correlate(image, kernel), atol=1e-10
  )


def test_blur_image_stack():
  rng = np.random.default_rng(2)
  images = rng.random((3, 16, 16, 3)).astype(np.float32)
  sizes = (1, 5, 11)
  stack = blur.blur_image_stack(images, sizes, 'disk')
  assert stack.shape == (3, 3, 16, 16, 3) and stack.dtype == np.float32
  np.testing.assert_array_equal(stack[0], images)
  for k, size in enumerate(sizes):
    kernel = blur.make_kernel(size, 'disk')
    np.testing.assert_allclose(
      stack[k, 2], blur.blur_image(images[2], kernel), atol=1e-6
    )
  # Kernels larger than the image still reflect correctly.
  tiny = rng.random((2, 8, 8, 3))
  big = blur.blur_image_stack(tiny, (21,), 'gaussian')[0, 1]
  np.testing.assert_allclose(
    big, _direct_correlate(tiny[1], blur.make_kernel(21, 'gaussian')), atol=1e-6
  )
