"""Scoring renders of the validation scenes against their ground truth.

Shared by the benchmarks that score trained runs: the test split and the
thin-lens frames as eval.py loads them, each frame's true circle of
confusion, PSNR per circle-of-confusion band and per depth region (edges
against surfaces), and the brute-force aperture-sampling rays a single cone
is compared with.
"""

import os

import common
import imageio.v3 as iio
import numpy as np

from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import image
from nerfocus_jax import lens

COC_BANDS = ((0.0, 2.0), (2.0, 6.0), (6.0, np.inf))
# The A = 0 error near depth edges (silhouettes, occlusions) apart from the
# rest of the surfaces: pixels within EDGE_WIDTH_PX of a 4-neighbour pair
# where one hits a surface and the other does not, or whose depths differ
# by more than EDGE_DEPTH_JUMP (a fraction).
EDGE_WIDTH_PX = 2
EDGE_DEPTH_JUMP = 0.1


def load_scene(gin_files, data_dir, train_dir=None, bindings=()):
  """The test split and the defocus ground truth, as eval.py loads them.

  The parsed gin config (the files, then bindings) stays bound
  (configs.load_config() gives it), with Config.train_dir set when
  train_dir is given.
  """
  configs.parse_gin(
    [os.path.join(common.REPO, g) for g in gin_files],
    list(bindings),
    data_dir=data_dir,
    train_dir=train_dir,
  )
  config = configs.load_config()
  return datasets.load_dataset('test', config), datasets.load_defocus(config)


def view_depths(test, data_dir, indices) -> np.ndarray | None:
  """[len(indices), H, W] true depths of test views, None if a file is missing.

  Object scenes carry them in the test split (its scaled units); forward
  scenes have DATA_DIR/depth/imageNNN.npy (file units) for some frames,
  named by the view's row in poses_bounds.npy.
  """
  if getattr(test, 'depths', None) is not None:
    return test.depths[np.asarray(indices)]
  rows = getattr(test, 'poses_bounds_indices', None)
  if rows is None:
    return None
  paths = [
    os.path.join(data_dir, 'depth', f'image{int(rows[i]):03d}.npy')
    for i in indices
  ]
  if not all(os.path.isfile(p) for p in paths):
    return None
  return np.stack([np.load(p) for p in paths])


def true_depths(test, defocus, data_dir):
  """[M, H, W] z-depth (file units, NaN: no surface) of each defocus frame."""
  depths = view_depths(test, data_dir, test_index_of(test, defocus))
  if depths is None:
    raise FileNotFoundError(f'{data_dir}: no depth maps of the defocus frames')
  if getattr(test, 'depths', None) is not None:
    depths = depths / defocus.scene_scale
  return np.where(depths > 0, depths, np.nan)


def test_index_of(test, defocus):
  """For each defocus frame, the index of its pose in the test split."""
  rows = getattr(test, 'poses_bounds_indices', None)
  if rows is None:
    return np.asarray(defocus.pose_indices)
  lookup = {int(r): i for i, r in enumerate(rows)}
  return np.array([lookup[int(p)] for p in defocus.pose_indices])


def _psnr(a, b):
  return float(image.compute_psnr(a, b))


def _read(path):
  return iio.imread(path)[..., :3].astype(np.float32) / 255.0


def coc_maps(test, defocus, data_dir) -> np.ndarray:
  """[M, H, W] true circle of confusion (px) of each defocus frame's pixels.

  NaN where no surface was hit (those pixels fall in no band).
  """
  depths = true_depths(test, defocus, data_dir)
  return np.stack(
    [
      np.asarray(
        lens.coc_diameter_pixels(
          depths[m],
          defocus.apertures_file[m],
          defocus.focus_dists_file[m],
          defocus.focal,
        )
      )
      for m in range(len(defocus.names))
    ]
  )


def coc_band_scores(rendered, truth, coc) -> dict:
  """PSNR over all frames' pixels within each COC_BANDS band.

  Args:
    rendered: [M, H, W, 3] renders.
    truth: [M, H, W, 3] thin-lens frames.
    coc: [M, H, W] circle of confusion in pixels (coc_maps).

  Returns:
    {'coc_0_2_psnr': dB, 'coc_0_2_pixels': count, ...} (NaN for an empty
    band).
  """
  out = {}
  err = (np.asarray(rendered, np.float64) - truth) ** 2
  for lo, hi in COC_BANDS:
    mask = (coc >= lo) & (coc < hi)
    key = f'coc_{int(lo)}_{12 if hi == np.inf else int(hi)}_psnr'
    band = err[mask]
    out[key] = float(-10 * np.log10(band.mean())) if band.size else float('nan')
    out[key.replace('_psnr', '_pixels')] = int(mask.sum())
  return out


def score_run(train_dir, step, test, defocus, data_dir) -> dict:
  """The floor, own-A = 0 and CoC-band scores of one evaluated run."""
  eval_dir = os.path.join(train_dir, 'eval')
  stem = lambda n: os.path.splitext(n)[0]  # noqa: E731
  idx = test_index_of(test, defocus)
  floor, own, rendered = [], [], []
  for m, name in enumerate(defocus.names):
    truth = defocus.images[m]
    sharp = test.images[idx[m]]
    a0 = _read(
      os.path.join(eval_dir, f'step_{step}', stem(test.names[idx[m]]) + '.png')
    )
    rendered.append(
      _read(os.path.join(eval_dir, f'step_{step}_defocus', stem(name) + '.png'))
    )
    floor.append(_psnr(sharp, truth))
    own.append(_psnr(a0, truth))
  out = {
    'floor_psnr': float(np.mean(floor)),
    'own_a0_psnr': float(np.mean(own)),
  }
  out.update(
    coc_band_scores(
      np.stack(rendered), defocus.images, coc_maps(test, defocus, data_dir)
    )
  )
  return out


def depth_edges(
  depth: np.ndarray, width: int = EDGE_WIDTH_PX, jump: float = EDGE_DEPTH_JUMP
) -> np.ndarray:
  """[H, W] bool: the pixels within width px (Chebyshev) of a depth edge.

  Args:
    depth: [H, W] depths; NaN, inf or <= 0 where no surface was hit.
    width: how far the edge mask reaches from an edge, in pixels.
    jump: the relative depth difference between neighbours that is an edge.
  """
  hit = np.isfinite(depth) & (depth > 0)
  log_depth = np.log(np.where(hit, depth, 1.0))
  edge = np.zeros(depth.shape, bool)
  for axis in (0, 1):
    lo = [slice(None)] * 2
    hi = [slice(None)] * 2
    lo[axis], hi[axis] = slice(None, -1), slice(1, None)
    lo, hi = tuple(lo), tuple(hi)
    cut = (hit[lo] != hit[hi]) | (
      hit[lo]
      & hit[hi]
      & (np.abs(log_depth[lo] - log_depth[hi]) > np.log1p(jump))
    )
    edge[lo] |= cut
    edge[hi] |= cut
  padded = np.pad(edge, width)
  h, w = depth.shape
  grown = np.zeros_like(edge)
  for dy in range(2 * width + 1):
    for dx in range(2 * width + 1):
      grown |= padded[dy : dy + h, dx : dx + w]
  return grown


def region_scores(train_dir, step, test, data_dir) -> dict:
  """A = 0 PSNR over the test views' depth-edge pixels and over the rest.

  Returns {'a0_edge_psnr', 'a0_surface_psnr': dB over all views' pixels
  pooled, 'a0_edge_fraction', 'a0_surface_fraction': their share of the
  pixels}; surface is every other pixel that hits a surface (background
  pixels are in neither). Empty where the scene has no test-view depths.
  """
  depths = view_depths(test, data_dir, range(len(test.names)))
  if depths is None:
    return {}
  eval_dir = os.path.join(train_dir, 'eval', f'step_{step}')
  sums = {'edge': [0.0, 0], 'surface': [0.0, 0]}
  for i, name in enumerate(test.names):
    render = _read(os.path.join(eval_dir, os.path.splitext(name)[0] + '.png'))
    err = np.mean((render - test.images[i]) ** 2, -1)
    edge = depth_edges(depths[i])
    hit = np.isfinite(depths[i]) & (depths[i] > 0)
    for region, mask in (('edge', edge), ('surface', hit & ~edge)):
      sums[region][0] += float(err[mask].sum())
      sums[region][1] += int(mask.sum())
  total = depths.size
  out = {}
  for region, (se, n) in sums.items():
    psnr = float(-10 * np.log10(se / n)) if se > 0 else np.inf
    out[f'a0_{region}_psnr'] = psnr if n else np.nan
    out[f'a0_{region}_fraction'] = n / total
  return out


# Aperture sampling: the K-th ray's angle on the lens disk (a sunflower).
GOLDEN_ANGLE = np.pi * (3 - np.sqrt(5))


def aperture_sample_rays(rays, c2w, aperture, focus, k):
  """K pinhole ray bundles through points of the aperture disk.

  Each ray starts at a point of the lens disk (in the camera's x-y plane)
  and passes through the pixel's point on the focal plane; directions are
  scaled so t stays the depth along the optical axis.
  """
  right, up = c2w[:3, 0], c2w[:3, 1]
  focal_points = rays.origins + focus * rays.directions
  bundles = []
  for i in range(k):
    radius = aperture / 2 * np.sqrt((i + 0.5) / k)
    angle = i * GOLDEN_ANGLE
    offset = radius * (np.cos(angle) * right + np.sin(angle) * up)
    origins = rays.origins + offset
    directions = (focal_points - origins) / focus
    viewdirs = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    bundles.append(
      rays.replace(
        origins=origins.astype(np.float32),
        directions=directions.astype(np.float32),
        viewdirs=viewdirs.astype(np.float32),
        aperture=np.zeros_like(rays.aperture),
      )
    )
  return bundles
