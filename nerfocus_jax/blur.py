"""The P-training blur-kernel bank, made on the host (replaces datatool.py).

NeRFocus trains on copies of the training images blurred by kernels of
several sizes. Gaussian kernels reproduce the original cv2.GaussianBlur(img,
(k, k), 0); disk kernels model a real aperture's footprint. Everything here is
numpy only and runs once at load time.
"""

from collections.abc import Sequence
import time
from typing import Optional

import numpy as np

KERNEL_SHAPES = ('gaussian', 'disk')

# cv2.getGaussianKernel uses these fixed (binomial) taps for odd sizes <= 7
# when sigma <= 0, which is what cv2.GaussianBlur(img, (k, k), 0) asks for.
_CV2_SMALL_GAUSSIAN_TAB = {
  1: (1.0,),
  3: (0.25, 0.5, 0.25),
  5: (0.0625, 0.25, 0.375, 0.25, 0.0625),
  7: (0.03125, 0.109375, 0.21875, 0.28125, 0.21875, 0.109375, 0.03125),
}
# Supersampling per pixel side for the disk's anti-aliased coverage.
DISK_SUPERSAMPLE = 16
# Relative tolerance for treating a kernel as separable (rank one).
_SEPARABLE_RTOL = 1e-9


def _check_size(size: int) -> int:
  """Returns size as an int, or raises ValueError naming it."""
  if isinstance(size, bool) or int(size) != size or size < 1 or size % 2 != 1:
    raise ValueError(
      f'blur kernel size must be an odd integer >= 1, got {size}'
    )
  return int(size)


def gaussian_sigma(size: int) -> float:
  """OpenCV's default sigma for a Gaussian of `size` taps (sigma <= 0).

  Args:
    size: odd kernel size, pixels.

  Returns:
    0.3 * ((size - 1) * 0.5 - 1) + 0.8, pixels.
  """
  return 0.3 * ((_check_size(size) - 1) * 0.5 - 1) + 0.8


def gaussian_kernel_1d(size: int) -> np.ndarray:
  """The taps of cv2.getGaussianKernel(size, 0), float64, summing to 1.

  Args:
    size: odd kernel size, pixels.

  Returns:
    [size] taps: OpenCV's fixed binomial taps for size <= 7, else a sampled
    Gaussian with sigma = gaussian_sigma(size), normalised.
  """
  size = _check_size(size)
  if size in _CV2_SMALL_GAUSSIAN_TAB:
    taps = np.array(_CV2_SMALL_GAUSSIAN_TAB[size], dtype=np.float64)
  else:
    x = np.arange(size, dtype=np.float64) - (size - 1) * 0.5
    taps = np.exp(-0.5 * (x / gaussian_sigma(size)) ** 2)
  return taps / taps.sum()


def disk_kernel(size: int, supersample: int = DISK_SUPERSAMPLE) -> np.ndarray:
  """An anti-aliased disk of diameter `size` pixels, normalised.

  Args:
    size: odd kernel size = disk diameter, pixels.
    supersample: sub-samples per pixel side for the coverage estimate.

  Returns:
    [size, size] float64 pixel coverages of the disk, summing to 1.
  """
  size = _check_size(size)
  if size == 1:
    return np.ones((1, 1))
  radius = size * 0.5
  # Sub-pixel sample positions, relative to the centre of the middle pixel.
  sub = (np.arange(size * supersample) + 0.5) / supersample - radius
  inside = (sub[:, None] ** 2 + sub[None, :] ** 2) <= radius**2
  coverage = inside.reshape(size, supersample, size, supersample).mean((1, 3))
  return coverage / coverage.sum()


def make_kernel(size: int, shape: str = 'gaussian') -> np.ndarray:
  """A blur kernel of the P-training bank.

  Args:
    size: odd kernel size, pixels; 1 is the identity.
    shape: 'gaussian' (cv2.GaussianBlur(img, (size, size), 0)) or 'disk' (an
      aperture footprint of diameter size).

  Returns:
    [size, size] float64 kernel summing to 1.

  Raises:
    ValueError: size is not an odd integer >= 1, or shape is unknown.
  """
  size = _check_size(size)
  if shape == 'gaussian':
    taps = gaussian_kernel_1d(size)
    return np.outer(taps, taps)
  if shape == 'disk':
    return disk_kernel(size)
  raise ValueError(
    f'blur kernel shape must be one of {KERNEL_SHAPES}, got {shape!r}'
  )


def kernel_variance(kernel: np.ndarray) -> float:
  """Per-axis variance of a kernel about its centre, px^2.

  Args:
    kernel: [k, k] kernel (normalised here); the bank's kernels are isotropic,
      so the x variance returned equals the y variance.

  Returns:
    sum_ij w_ij * x_j^2 with x the column offset from the centre, px^2.
  """
  kernel = np.asarray(kernel, dtype=np.float64)
  x = np.arange(kernel.shape[1]) - (kernel.shape[1] - 1) * 0.5
  return float(np.sum(kernel.sum(0) * x**2) / kernel.sum())


def kernel_variances(
  sizes: Sequence[int], shape: str = 'gaussian'
) -> np.ndarray:
  """Per-axis variances of the bank's kernels.

  Args:
    sizes: [K] odd kernel sizes, pixels.
    shape: 'gaussian' or 'disk'.

  Returns:
    [K] float32 variances, px^2.
  """
  return np.array(
    [kernel_variance(make_kernel(s, shape)) for s in sizes], dtype=np.float32
  )


def _reflect101_index(idx: np.ndarray, n: int) -> np.ndarray:
  """Maps any integer index into [0, n) by BORDER_REFLECT_101 (dcb|abcd|cba)."""
  if n == 1:
    return np.zeros_like(idx)
  period = 2 * (n - 1)
  m = np.mod(idx, period)
  return np.where(m >= n, period - m, m)


def _blur_matrix(taps: np.ndarray, n: int) -> np.ndarray:
  """[n, n] matrix B with (B @ x)_i = sum_j taps_j x[reflect101(i + j - r)]."""
  r = (taps.shape[0] - 1) // 2
  mat = np.zeros((n, n))
  rows = np.arange(n)
  for j, w in enumerate(taps):
    np.add.at(mat, (rows, _reflect101_index(rows + j - r, n)), w)
  return mat


def _separable_taps(
  kernel: np.ndarray,
) -> Optional[tuple[np.ndarray, np.ndarray]]:
  """(column taps, row taps) if the kernel is rank one, else None."""
  col = kernel.sum(1)
  row = kernel.sum(0) / kernel.sum()
  if np.allclose(np.outer(col, row), kernel, rtol=0, atol=_SEPARABLE_RTOL):
    return col, row
  return None


def _blur_batch(images: np.ndarray, kernel: np.ndarray) -> np.ndarray:
  """Correlates [N, H, W, C] images with a kernel, BORDER_REFLECT_101."""
  kernel = np.asarray(kernel, dtype=np.float64)
  images = np.asarray(images, dtype=np.float64)
  _, height, width, _ = images.shape
  if kernel.shape == (1, 1):
    return images * kernel[0, 0]
  taps = _separable_taps(kernel)
  if taps is not None:
    # Separable: one banded matrix per axis, borders folded into the matrix.
    mat_y = _blur_matrix(taps[0], height)
    mat_x = _blur_matrix(taps[1], width)
    out = np.einsum('ij,njwc->niwc', mat_y, images, optimize=True)
    return np.einsum('kw,nhwc->nhkc', mat_x, out, optimize=True)
  # General kernel: reflect-101 padding, then a linear FFT convolution of the
  # flipped kernel (correlation, as cv2.filter2D) and the 'valid' crop.
  kh, kw = kernel.shape
  ry, rx = kh // 2, kw // 2
  padded = np.pad(images, ((0, 0), (ry, ry), (rx, rx), (0, 0)), mode='reflect')
  fft_shape = (padded.shape[1] + kh - 1, padded.shape[2] + kw - 1)
  spec = np.fft.rfft2(padded, s=fft_shape, axes=(1, 2))
  spec *= np.fft.rfft2(kernel[::-1, ::-1], s=fft_shape)[None, :, :, None]
  full = np.fft.irfft2(spec, s=fft_shape, axes=(1, 2))
  return full[:, kh - 1 : kh - 1 + height, kw - 1 : kw - 1 + width]


def blur_image(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
  """Blurs one image as cv2.filter2D with the default border would.

  Args:
    image: [H, W, C] image.
    kernel: [k, k] kernel, k odd.

  Returns:
    [H, W, C] float64 blurred image (BORDER_REFLECT_101 borders).
  """
  image = np.asarray(image)
  if image.ndim != 3:
    raise ValueError(f'image must be [H, W, C], got shape {image.shape}')
  return _blur_batch(image[None], kernel)[0]


def blur_image_stack(
  images: np.ndarray,
  sizes: Sequence[int],
  shape: str = 'gaussian',
  verbose: bool = False,
) -> np.ndarray:
  """Blurs every image with every kernel of the bank.

  Args:
    images: [N, H, W, C] images.
    sizes: [K] odd kernel sizes, pixels.
    shape: 'gaussian' or 'disk'.
    verbose: print one progress line per kernel.

  Returns:
    [K, N, H, W, C] float32 blurred images; kernel size 1 is a copy.
  """
  images = np.asarray(images)
  if images.ndim != 4:
    raise ValueError(f'images must be [N, H, W, C], got shape {images.shape}')
  out = np.empty((len(sizes),) + images.shape, dtype=np.float32)
  for k, size in enumerate(sizes):
    start = time.time()
    out[k] = _blur_batch(images, make_kernel(size, shape))
    if verbose:
      print(
        f'blurred {images.shape[0]} images with a {size} px {shape} kernel '
        f'in {time.time() - start:.2f} s'
      )
  return out
