"""Per-image affine colour corrections learned with the scene.

Photos of one capture differ in exposure and white balance. With
Config.per_image_exposure every training image i gets a 3x3 colour matrix
and a bias (12 numbers, as Zip-NeRF's per-image affine colour transform),
applied to the rendered colour of its rays before the loss:
rgb_i = M_i rgb + b_i. They are stored beside the model's parameters under
EXPOSURE_KEY as offsets from the identity, all zero at the start, so an
untrained correction returns the rendered colour exactly.

The corrections are centred: M_i = I + D_i - mean_j D_j and
b_i = c_i - mean_j c_j, so their mean over the training images is always
the identity. Without that the field and the corrections could trade a
common colour cast freely; with it the field holds the photos' average
appearance, which is what a novel view (rendered with no correction) shows.

A blurred P-training target is a convolution of its image, and an affine
colour map commutes with a normalised blur kernel, so the same correction
serves every kernel.
"""

from typing import Any
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

EXPOSURE_KEY = 'exposure'
# train.py writes report() here in the run directory.
REPORT_FILE = 'exposure.json'
# Numbers per image: a 3x3 matrix and a bias.
PARAMS_PER_IMAGE = 12


def init_params(num_images: int) -> dict[str, np.ndarray]:
  """The identity corrections of num_images training images.

  Args:
    num_images: images in the whole training split.

  Returns:
    {'matrix': [num_images, 3, 3] float32 zeros (offsets from the identity),
    'bias': [num_images, 3] float32 zeros}.
  """
  if num_images < 1:
    raise ValueError(f'need num_images >= 1, got {num_images}')
  return {
    'matrix': np.zeros((num_images, 3, 3), np.float32),
    'bias': np.zeros((num_images, 3), np.float32),
  }


def corrections(exposure_params: Any) -> tuple[jax.Array, jax.Array]:
  """The centred corrections of every training image.

  Args:
    exposure_params: from init_params (possibly traced).

  Returns:
    matrices [N, 3, 3] and biases [N, 3]; their means over the N images are
    the identity and zero.
  """
  offsets = exposure_params['matrix']
  bias = exposure_params['bias']
  matrices = jnp.eye(3, dtype=offsets.dtype) + offsets - offsets.mean(axis=0)
  return matrices, bias - bias.mean(axis=0)


def apply_to_rgb(
  rgb: jax.Array, image_ids: jax.Array, exposure_params: Any
) -> jax.Array:
  """Each ray's colour under its image's correction.

  Args:
    rgb: [B, 3] rendered colours.
    image_ids: [B] int32 index of each ray's image in the training split.
    exposure_params: from init_params (possibly traced).

  Returns:
    [B, 3] corrected colours M_i rgb + b_i (not clipped).
  """
  matrices, bias = corrections(exposure_params)
  # An elementwise product and sum rather than a matmul: accelerators may
  # run float32 matmuls at reduced precision (TF32), and the identity must
  # give back rgb exactly.
  mixed = jnp.sum(matrices[image_ids] * rgb[..., None, :], axis=-1)
  return mixed + bias[image_ids]


def split_params(params: Any) -> tuple[Any, Optional[Any]]:
  """(other parameters, exposure parameters or None) of a TrainState's."""
  if EXPOSURE_KEY not in params:
    return params, None
  rest = {k: v for k, v in params.items() if k != EXPOSURE_KEY}
  return rest, params[EXPOSURE_KEY]


def join_params(params: Any, exposure_params: Any) -> dict[str, Any]:
  """The TrainState params holding both (inverse of split_params)."""
  return {**params, EXPOSURE_KEY: exposure_params}


def report(
  exposure_params: Any, names: list[str], image_indices: np.ndarray
) -> dict[str, Any]:
  """The learned corrections of the loaded training images.

  Args:
    exposure_params: the trained exposure parameters.
    names: [N] image names of the loaded training images.
    image_indices: [N] their indices in the training split.

  Returns:
    {'images': [{'name', 'matrix' (3x3), 'bias' (3), 'gain' (3: the
    corrected colour of white minus that of black, per channel)}]}.
  """
  matrices, bias = (np.asarray(x) for x in corrections(exposure_params))
  images = []
  for name, i in zip(names, np.asarray(image_indices), strict=True):
    images.append(
      {
        'name': name,
        'matrix': matrices[i].tolist(),
        'bias': bias[i].tolist(),
        'gain': matrices[i].sum(axis=-1).tolist(),
      }
    )
  return {'images': images}
