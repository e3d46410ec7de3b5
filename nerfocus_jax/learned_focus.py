"""Per-image focus distances learned jointly with the scene.

When a training image's focus distance is unknown (Config.learn_focus), each
training image i gets one parameter, its log focus disparity
log(1 / l_i) = focus_lr_mult * raw_i, stored beside the model's parameters
under FOCUS_KEY. The multiplier scales the parameter's effective learning rate
without touching the optimiser (Adam's steps are scale-free in raw_i). Every
image starts at the middle of the scene's depth range in disparity,
l_0 = 2 / (1 / near + 1 / far), the focus that favours no end of the range.
"""

from typing import Any
from typing import Optional

import jax.numpy as jnp
import numpy as np

FOCUS_KEY = 'learned_focus'
# train.py writes report() here in the run directory.
REPORT_FILE = 'learned_focus.json'


def initial_focus_distance(near: float, far: float) -> float:
  """The focus distance every image starts from: mid-range in disparity."""
  if not 0 < near < far:
    raise ValueError(f'need 0 < near < far, got near={near}, far={far}')
  return 2.0 / (1.0 / near + 1.0 / far)


def init_params(
  num_images: int, near: float, far: float, lr_mult: float
) -> dict[str, np.ndarray]:
  """The focus parameters of num_images training images.

  Args:
    num_images: images in the whole training split.
    near: the scene's near bound, metric.
    far: the scene's far bound, metric.
    lr_mult: Config.focus_lr_mult.

  Returns:
    {'raw': [num_images] float32}.
  """
  raw = -np.log(initial_focus_distance(near, far)) / lr_mult
  return {'raw': np.full((num_images,), raw, np.float32)}


def focus_distances(focus_params: Any, lr_mult: float) -> Any:
  """[N] focus distances, metric, of the focus parameters."""
  return jnp.exp(-lr_mult * focus_params['raw'])


def split_params(params: Any) -> tuple[Any, Optional[Any]]:
  """(model parameters, focus parameters or None) of a TrainState's params."""
  if FOCUS_KEY not in params:
    return params, None
  model_params = {k: v for k, v in params.items() if k != FOCUS_KEY}
  return model_params, params[FOCUS_KEY]


def join_params(model_params: Any, focus_params: Any) -> dict[str, Any]:
  """The TrainState params holding both (inverse of split_params)."""
  return {**model_params, FOCUS_KEY: focus_params}


def apply_to_rays(
  rays: Any, image_ids: Any, focus_params: Any, lr_mult: float
) -> Any:
  """Rays whose focus distances are their images' learned ones.

  Args:
    rays: a Rays with batch shape [B].
    image_ids: [B] int32 index of each ray's image in the training split.
    focus_params: from init_params (possibly traced).
    lr_mult: Config.focus_lr_mult.

  Returns:
    rays with focus_dist [B, 1] replaced; pinhole rays (aperture 0) do not
    depend on it.
  """
  focus = focus_distances(focus_params, lr_mult)[image_ids]
  return rays.replace(focus_dist=focus[:, None])


def report(
  focus_params: Any,
  lr_mult: float,
  names: list[str],
  image_indices: np.ndarray,
  apertures: Optional[np.ndarray],
  true_focus: Optional[np.ndarray],
  focal_px: float,
  near: float,
  far: float,
) -> dict[str, Any]:
  """The learned focus distances against the recorded ones, if known.

  The error that matters for a photo is the blur it leaves on its true focal
  plane: a circle of confusion of focal_px * A * |1 / l - 1 / l_true| pixels.

  Distances are in the dataset's units (LLFF: the loader's rescaled ones).

  Args:
    focus_params: the trained focus parameters.
    lr_mult: Config.focus_lr_mult.
    names: [N] image names of the loaded training images.
    image_indices: [N] their indices in the training split.
    apertures: [N] recorded apertures (None: no lens records).
    true_focus: [N] recorded focus distances, NaN where unknown (or None).
    focal_px: focal length, pixels.
    near: near bound (for the start value).
    far: far bound.

  Returns:
    {'initial_focus_distance', 'images': [per image dict], and over the
    images with a lens and a recorded focus: 'num_compared',
    'median_rel_error', 'mean_rel_error', 'initial_mean_rel_error',
    'mean_coc_error_px', 'initial_mean_coc_error_px'}.
  """
  learned = np.asarray(focus_distances(focus_params, lr_mult))[image_indices]
  start = initial_focus_distance(near, far)
  n = len(names)
  apertures = np.zeros(n) if apertures is None else np.asarray(apertures)
  if true_focus is None:
    true_focus = np.full(n, np.nan)
  true_focus = np.asarray(true_focus, np.float64)
  # The images with a lens and a recorded focus.
  mask = np.isfinite(true_focus) & (apertures > 0)
  images = [
    {
      'name': names[i],
      'aperture': float(apertures[i]),
      'learned_focus_distance': float(learned[i]),
      'recorded_focus_distance': float(true_focus[i]) if mask[i] else None,
    }
    for i in range(n)
  ]
  out = {'initial_focus_distance': start, 'images': images}
  out['num_compared'] = int(mask.sum())
  if mask.any():
    truth, got, a = true_focus[mask], learned[mask], apertures[mask]
    rel = np.abs(got - truth) / truth
    rel0 = np.abs(start - truth) / truth
    coc = focal_px * a * np.abs(1.0 / got - 1.0 / truth)
    coc0 = focal_px * a * np.abs(1.0 / start - 1.0 / truth)
    out.update(
      median_rel_error=float(np.median(rel)),
      mean_rel_error=float(rel.mean()),
      initial_mean_rel_error=float(rel0.mean()),
      mean_coc_error_px=float(coc.mean()),
      initial_mean_coc_error_px=float(coc0.mean()),
    )
  return out
