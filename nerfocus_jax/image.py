"""Image metrics (PSNR, SSIM) and colour conversions."""

from typing import Optional
from typing import Union

import jax
import jax.numpy as jnp
import numpy as np

Array = Union[np.ndarray, jax.Array]

# mip-NeRF's SSIM parameters.
SSIM_MAX_VAL = 1.0
SSIM_FILTER_SIZE = 11
SSIM_FILTER_SIGMA = 1.5
SSIM_K1 = 0.01
SSIM_K2 = 0.03


def mse_to_psnr(mse: Array) -> jax.Array:
  """PSNR in dB of a mean squared error, for images in [0, 1]."""
  return -10.0 / jnp.log(10.0) * jnp.log(mse)


def compute_psnr(img0: Array, img1: Array) -> jax.Array:
  """PSNR in dB between two images in [0, 1] of the same shape."""
  return mse_to_psnr(jnp.mean((jnp.asarray(img0) - jnp.asarray(img1)) ** 2))


def _gaussian_filter_1d(size: int, sigma: float) -> jax.Array:
  """A normalised 1D Gaussian of `size` taps centred on the middle tap."""
  hw = size // 2
  shift = (2 * hw - size + 1) / 2
  f_i = ((jnp.arange(size) - hw + shift) / sigma) ** 2
  filt = jnp.exp(-0.5 * f_i)
  return filt / jnp.sum(filt)


def compute_ssim(
  img0: Array,
  img1: Array,
  max_val: float = SSIM_MAX_VAL,
  filter_size: int = SSIM_FILTER_SIZE,
  filter_sigma: float = SSIM_FILTER_SIGMA,
  k1: float = SSIM_K1,
  k2: float = SSIM_K2,
  return_map: bool = False,
) -> jax.Array:
  """SSIM as in mip-NeRF (math.compute_ssim).

  A separable Gaussian window with 'valid' convolution, per channel, then the
  mean over pixels and channels.

  Args:
    img0: [..., H, W, C] image.
    img1: [..., H, W, C] image of the same shape.
    max_val: dynamic range of the images.
    filter_size: Gaussian window size, pixels (H, W >= filter_size).
    filter_sigma: Gaussian window standard deviation, pixels.
    k1: SSIM stabiliser for the means.
    k2: SSIM stabiliser for the variances.
    return_map: return the SSIM map instead of its mean.

  Returns:
    [...] mean SSIM, or [..., H - size + 1, W - size + 1, C] if return_map.
  """
  img0 = jnp.asarray(img0, jnp.float32)
  img1 = jnp.asarray(img1, jnp.float32)
  filt = _gaussian_filter_1d(filter_size, filter_sigma)

  def convolve2d(z, f):
    return jax.scipy.signal.convolve2d(
      z, f, mode='valid', precision=jax.lax.Precision.HIGHEST
    )

  # Flatten the leading axes and channels into one vmapped axis of 2D images.
  shape = img0.shape

  def blur2d(z):
    return convolve2d(convolve2d(z, filt[:, None]), filt[None, :])

  def filt_fn(z):
    planes = jnp.moveaxis(z.reshape((-1,) + shape[-3:]), -1, 1)
    planes = planes.reshape((-1,) + shape[-3:-1])
    out = jax.vmap(blur2d)(planes)
    out = out.reshape((-1, shape[-1]) + out.shape[-2:])
    return jnp.moveaxis(out, 1, -1).reshape(
      shape[:-3] + out.shape[-2:] + shape[-1:]
    )

  mu0 = filt_fn(img0)
  mu1 = filt_fn(img1)
  mu00 = mu0 * mu0
  mu11 = mu1 * mu1
  mu01 = mu0 * mu1
  sigma00 = filt_fn(img0**2) - mu00
  sigma11 = filt_fn(img1**2) - mu11
  sigma01 = filt_fn(img0 * img1) - mu01
  # Clip the variances and covariances to valid values: the variance must be
  # non-negative and |cov| <= sqrt(var0 * var1) (Cauchy-Schwarz).
  sigma00 = jnp.maximum(0.0, sigma00)
  sigma11 = jnp.maximum(0.0, sigma11)
  sigma01 = jnp.sign(sigma01) * jnp.minimum(
    jnp.sqrt(sigma00 * sigma11), jnp.abs(sigma01)
  )
  c1 = (k1 * max_val) ** 2
  c2 = (k2 * max_val) ** 2
  numer = (2 * mu01 + c1) * (2 * sigma01 + c2)
  denom = (mu00 + mu11 + c1) * (sigma00 + sigma11 + c2)
  ssim_map = numer / denom
  if return_map:
    return ssim_map
  return jnp.mean(ssim_map, axis=(-3, -2, -1))


def linear_to_srgb(linear: Array, eps: Optional[float] = None) -> jax.Array:
  """Converts linear RGB to sRGB (multinerf image.linear_to_srgb)."""
  if eps is None:
    eps = jnp.finfo(jnp.float32).eps
  linear = jnp.asarray(linear)
  srgb0 = 323 / 25 * linear
  srgb1 = (211 * jnp.maximum(eps, linear) ** (5 / 12) - 11) / 200
  return jnp.where(linear <= 0.0031308, srgb0, srgb1)


def srgb_to_linear(srgb: Array, eps: Optional[float] = None) -> jax.Array:
  """Converts sRGB to linear RGB (multinerf image.srgb_to_linear)."""
  if eps is None:
    eps = jnp.finfo(jnp.float32).eps
  srgb = jnp.asarray(srgb)
  linear0 = 25 / 323 * srgb
  linear1 = jnp.maximum(eps, ((200 * srgb + 11) / 211)) ** (12 / 5)
  return jnp.where(srgb <= 0.04045, linear0, linear1)


def fit_colour_affine(rgb: Array, target: Array) -> np.ndarray:
  """Maps rgb by the 3x3 + bias colour map that best matches target.

  The least-squares fit over all pixels, in float64: an evaluation aid that
  scores a render without the global colour cast a per-photo exposure
  leaves (it sees the target, so it is no metric of colour).

  Args:
    rgb: [..., 3] rendered colours.
    target: [..., 3] target colours, the same shape.

  Returns:
    [..., 3] float32 mapped colours, clipped to [0, 1].
  """
  rgb = np.asarray(rgb, np.float64).reshape(-1, 3)
  shape = np.shape(target)
  target = np.asarray(target, np.float64).reshape(-1, 3)
  design = np.concatenate([rgb, np.ones_like(rgb[:, :1])], axis=1)
  coef, *_ = np.linalg.lstsq(design, target, rcond=None)
  return np.clip(design @ coef, 0.0, 1.0).reshape(shape).astype(np.float32)


def to8b(img: Array) -> np.ndarray:
  """Float image in [0, 1] to uint8 (clipped, rounded to nearest)."""
  return (
    np.clip(np.nan_to_num(np.asarray(img, np.float64)), 0.0, 1.0) * 255.0 + 0.5
  ).astype(np.uint8)
