"""Visualisations without matplotlib: depth colouring, error maps, montages."""

from collections.abc import Sequence
from typing import Optional

import numpy as np

# Polynomial fit of Google's Turbo colormap (Mikhailov 2019, public domain
# "polynomial approximation"): channel = sum_i c_i x^i, x in [0, 1].
_TURBO_COEFFS = np.array(
  [
    [
      0.13572138,
      4.61539260,
      -42.66032258,
      132.13108234,
      -152.94239396,
      59.28637943,
    ],
    [0.09140261, 2.19418839, 4.84296658, -14.18503333, 4.27729857, 2.82956604],
    [
      0.10667330,
      12.64194608,
      -60.58204836,
      110.36276771,
      -89.90310912,
      27.34824973,
    ],
  ]
)


def turbo(x: np.ndarray) -> np.ndarray:
  """The Turbo colormap (polynomial approximation).

  Args:
    x: [...] values in [0, 1] (clipped).

  Returns:
    [..., 3] float32 RGB in [0, 1].
  """
  x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
  powers = np.stack([x**i for i in range(_TURBO_COEFFS.shape[1])], axis=-1)
  rgb = powers @ _TURBO_COEFFS.T
  return np.clip(rgb, 0.0, 1.0).astype(np.float32)


def colorize_depth(
  depth: np.ndarray,
  near: Optional[float] = None,
  far: Optional[float] = None,
  inverse: bool = True,
) -> np.ndarray:
  """Colours a depth map with Turbo (near: red, far: blue).

  Args:
    depth: [H, W] depths, world units (non-finite values are shown black).
    near: depth mapped to one end of the colormap (default: the 1st
      percentile of the finite depths).
    far: depth mapped to the other end (default: the 99th percentile).
    inverse: interpolate in disparity 1 / depth (needs near > 0), which
      spreads forward-facing scenes better; else linearly in depth.

  Returns:
    [H, W, 3] float32 RGB in [0, 1].
  """
  depth = np.asarray(depth, dtype=np.float64)
  finite = np.isfinite(depth)
  values = depth[finite]
  if near is None:
    near = float(np.percentile(values, 1)) if values.size else 0.0
  if far is None:
    far = float(np.percentile(values, 99)) if values.size else 1.0
  eps = np.finfo(np.float32).eps
  if inverse and near > 0 and far > 0:
    safe = np.maximum(np.where(finite, depth, far), eps)
    x = (1.0 / safe - 1.0 / far) / (1.0 / near - 1.0 / far + eps)
  else:
    x = 1.0 - (np.where(finite, depth, far) - near) / max(far - near, eps)
  # Turbo runs blue -> red, so x = 1 (near) is red.
  rgb = turbo(x)
  return np.where(finite[..., None], rgb, 0.0).astype(np.float32)


def stack_images_side_by_side(
  images: Sequence[np.ndarray], pad: int = 0, pad_value: float = 1.0
) -> np.ndarray:
  """Concatenates images horizontally, padding heights and channels.

  Args:
    images: [H_i, W_i] or [H_i, W_i, C_i] images (C_i in 1, 3, 4).
    pad: gap between images, pixels.
    pad_value: colour of the gap and of the height padding.

  Returns:
    [max H_i, sum W_i + pad * (n - 1), 3] float32 image.
  """
  if not images:
    raise ValueError('stack_images_side_by_side needs at least one image')
  rgbs = []
  for img in images:
    img = np.asarray(img, dtype=np.float32)
    if img.ndim == 2:
      img = img[..., None]
    if img.shape[-1] == 1:
      img = np.repeat(img, 3, axis=-1)
    rgbs.append(img[..., :3])
  height = max(img.shape[0] for img in rgbs)
  cols = []
  for i, img in enumerate(rgbs):
    if img.shape[0] < height:
      fill = np.full((height - img.shape[0],) + img.shape[1:], pad_value)
      img = np.concatenate([img, fill.astype(np.float32)], axis=0)
    if i and pad:
      cols.append(np.full((height, pad, 3), pad_value, dtype=np.float32))
    cols.append(img)
  return np.concatenate(cols, axis=1)
