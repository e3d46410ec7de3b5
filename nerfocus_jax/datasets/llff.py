"""The LLFF (forward-facing) layout: poses_bounds.npy and images/.

mip-NeRF's processing (rotate, rescale, recentre), optional NDC, the optional
lens.json of training lenses and the defocus.json ground truth
(docs/conventions.md).
"""

import dataclasses
import os
from typing import Any
from typing import Optional

import numpy as np

from nerfocus_jax import camera_utils
from nerfocus_jax.datasets import base
from nerfocus_jax.datasets import exif

# LLFF: optional per-image lens settings of the photos (training from
# defocused photos), {"image name": {"aperture": A, "focus_distance": l}}.
LLFF_LENS_FILE = 'lens.json'
# mip-NeRF's LLFF rescale: scale = 1 / (min bound * LLFF_BOUND_FACTOR).
LLFF_BOUND_FACTOR = 0.75


@dataclasses.dataclass
class _LLFFScene:
  """All rows of poses_bounds.npy after mip-NeRF's processing."""

  poses: np.ndarray  # [R, 3, 4] recentred, rescaled c2w (NeRF convention).
  bounds: np.ndarray  # [R, 2] scaled near/far bounds.
  hwf: np.ndarray  # [R, 3] height, width, focal as in the file.
  scale: float  # The rescale factor 1 / (bounds.min() * 0.75).


def _load_llff_scene(data_dir: str) -> _LLFFScene:
  """Reads poses_bounds.npy and applies mip-NeRF's rotate/rescale/recentre."""
  base.require_dir(data_dir, 'scene folder')
  path = os.path.join(data_dir, 'poses_bounds.npy')
  if not os.path.isfile(path):
    raise base.DataError(f'{path}: file not found')
  try:
    arr = np.load(path)
  except (ValueError, OSError) as e:
    raise base.DataError(f'{path}: unreadable .npy ({e})') from e
  if arr.ndim != 2 or arr.shape[1] != 17 or arr.shape[0] < 1:
    raise base.DataError(
      f'{path}: expected shape [N, 17] (3x5 pose + near, far), got {arr.shape}'
    )
  arr = arr.astype(np.float64)
  if not np.all(np.isfinite(arr)):
    bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
    raise base.DataError(f'{path}: non-finite values in row {bad}')
  poses = arr[:, :15].reshape(-1, 3, 5)
  bounds = arr[:, 15:]
  for i, pose in enumerate(poses):
    if abs(np.linalg.det(pose[:, :3])) < base.SINGULAR_DET:
      raise base.DataError(f'{path}: singular rotation in row {i}')
  if np.any(bounds <= 0):
    bad = int(np.argwhere(np.any(bounds <= 0, axis=1))[0, 0])
    raise base.DataError(f'{path}: non-positive near/far bounds in row {bad}')
  if np.any(poses[:, :, 4] <= 0):
    bad = int(np.argwhere(np.any(poses[:, :, 4] <= 0, axis=1))[0, 0])
    raise base.DataError(
      f'{path}: non-positive height/width/focal in row {bad}'
    )
  hwf = poses[:, :, 4]
  # LLFF stores rotation columns [down, right, back]; NeRF uses
  # [right, up, back].
  rot = np.concatenate(
    [poses[:, :, 1:2], -poses[:, :, 0:1], poses[:, :, 2:4]], axis=2
  )
  # Rescale so the nearest bound sits at 1 / 0.75 (mip-NeRF), then recentre.
  scale = 1.0 / (bounds.min() * LLFF_BOUND_FACTOR)
  rot[:, :, 3] *= scale
  bounds = bounds * scale
  poses, _ = camera_utils.recenter_poses(rot)
  return _LLFFScene(
    poses=poses[:, :3, :4], bounds=bounds, hwf=hwf, scale=float(scale)
  )


def _llff_folder(data_dir: str, stem: str, factor: int) -> tuple[str, int]:
  """The folder to read and the downsampling still left to do.

  {stem}_{factor}/ if it exists (nothing left to do), else {stem}/ with factor.
  """
  if factor > 1:
    folder = os.path.join(data_dir, f'{stem}_{factor}')
    if os.path.isdir(folder):
      return folder, 1
    return os.path.join(data_dir, stem), factor
  return os.path.join(data_dir, stem), 1


def _load_llff_images(
  data_dir: str, stem: str, factor: int, names: Optional[list[str]] = None
) -> tuple[list[str], np.ndarray]:
  """Loads images from {stem}_{factor}/ if present, else {stem}/ downsampled.

  Args:
    data_dir: scene folder.
    stem: 'images' or 'images_defocus'.
    factor: downsampling factor (<= 1: full size).
    names: file names to load (default: every image, sorted).

  Returns:
    names and [N, H, W, 3] float32 images.
  """
  folder, todo = _llff_folder(data_dir, stem, factor)
  if names is None:
    names = base.list_images(folder)
  else:
    base.require_dir(folder, 'image folder')
  paths = [os.path.join(folder, n) for n in names]
  images = [base.downsample(base.load_image(p)[..., :3], todo) for p in paths]
  return names, base.stack_same_size(images, paths)


def _llff_focal(scene: _LLFFScene, row: int, width: int) -> float:
  """The file's focal rescaled to the loaded width (mip-NeRF: f / factor)."""
  return float(scene.hwf[row, 2] * width / scene.hwf[row, 1])


class LLFF(base.Dataset):
  """LLFF layout: poses_bounds.npy and images/ (mip-NeRF's processing).

  Attributes (besides base.Dataset's):
    poses_bounds_indices: [N] row of poses_bounds.npy of each image.
    bounds: [N, 2] scaled near/far bounds of each image.
    all_camtoworlds: [R, 3, 4] every row's processed pose.
    all_bounds: [R, 2] every row's scaled bounds.
  """

  def _load(self, config: Any):
    scene = _load_llff_scene(self.data_dir)
    folder, _ = _llff_folder(self.data_dir, 'images', int(config.factor))
    names = base.list_images(folder)
    rows = scene.poses.shape[0]
    pose_path = os.path.join(self.data_dir, 'poses_bounds.npy')
    if len(names) != rows:
      raise base.DataError(
        f'{pose_path}: {rows} poses but {len(names)} images in '
        f'{os.path.join(self.data_dir, "images")}'
      )
    indices = base.holdout_indices(rows, config.llffhold, self.split, pose_path)
    indices = indices[self._kept(indices.size)]
    self.poses_bounds_indices = indices
    self.names = [names[i] for i in indices]
    self.exif_focal_length_mm = exif.focal_length_mm(
      os.path.join(folder, self.names[0])
    )
    _, self.images = _load_llff_images(
      self.data_dir, 'images', int(config.factor), self.names
    )
    self.camtoworlds = scene.poses[indices]
    self.bounds = scene.bounds[indices].astype(np.float32)
    self.all_camtoworlds = scene.poses.astype(np.float32)
    self.all_bounds = scene.bounds.astype(np.float32)
    self.focal = _llff_focal(scene, 0, self.images.shape[2])
    self.scene_scale = scene.scale
    lens_path = os.path.join(self.data_dir, LLFF_LENS_FILE)
    if os.path.isfile(lens_path):
      apertures, focus = base.parse_lens_file(
        lens_path, names, self.names, allow_unknown_focus=config.learn_focus
      )
      # Lens values are metric in the file; the loader rescaled the scene.
      self.lens_apertures = apertures * np.float32(self.scene_scale)
      self.lens_focus_dists = focus * np.float32(self.scene_scale)
    self.use_ndc = bool(config.use_ndc)
    if self.use_ndc:
      self.near, self.far = 0.0, 1.0
    else:
      self.near = float(scene.bounds.min())
      self.far = float(scene.bounds.max())

  def spiral_path(self, n_frames: int = 120) -> np.ndarray:
    """mip-NeRF's spiral render path over every pose: [n_frames, 3, 4]."""
    return camera_utils.generate_spiral_path(
      self.all_camtoworlds, self.all_bounds, n_frames
    )

  @staticmethod
  def load_defocus(config: Any) -> Optional[base.DefocusSet]:
    """Loads defocus.json and images_defocus/, or None."""
    json_path = os.path.join(config.data_dir, 'defocus.json')
    if not os.path.isfile(json_path):
      return None
    entries = base.load_json(json_path)
    if not isinstance(entries, list) or not entries:
      raise base.DataError(f'{json_path}: expected a non-empty list of entries')
    scene = _load_llff_scene(config.data_dir)
    rows = scene.poses.shape[0]
    names, pose_indices, apertures, focus_dists = [], [], [], []
    for i, entry in enumerate(entries):
      if not isinstance(entry, dict):
        raise base.DataError(f'{json_path}: entry {i} is not an object')
      for key in ('image', 'pose_index', 'aperture', 'focus_distance'):
        if key not in entry:
          raise base.DataError(f'{json_path}: entry {i} is missing "{key}"')
      index = entry['pose_index']
      if isinstance(index, bool) or not isinstance(index, int):
        raise base.DataError(
          f'{json_path}: entry {i} "pose_index" must be an integer'
        )
      if not 0 <= index < rows:
        raise base.DataError(
          f'{json_path}: entry {i} "pose_index" {index} is out of range '
          f'[0, {rows}) of poses_bounds.npy'
        )
      names.append(os.path.basename(str(entry['image'])))
      pose_indices.append(index)
      apertures.append(
        base.positive_float(
          entry['aperture'], json_path, f'entry {i} aperture', allow_zero=True
        )
      )
      focus_dists.append(
        base.positive_float(
          entry['focus_distance'], json_path, f'entry {i} focus_distance'
        )
      )
    names, images = _load_llff_images(
      config.data_dir, 'images_defocus', int(config.factor), names
    )
    pose_indices = np.array(pose_indices, dtype=np.int64)
    focal = _llff_focal(scene, int(pose_indices[0]), images.shape[2])
    near, far = (
      (0.0, 1.0)
      if config.use_ndc
      else (float(scene.bounds.min()), float(scene.bounds.max()))
    )
    return base.make_defocus_set(
      names,
      images,
      scene.poses[pose_indices],
      focal,
      np.array(apertures),
      np.array(focus_dists),
      pose_indices,
      scene_scale=scene.scale,
      near=near,
      far=far,
      use_ndc=bool(config.use_ndc),
    )
