"""The Blender (NeRF-synthetic) layout: transforms_{split}.json, RGBA images.

Also the layout's defocus ground truth, transforms_test_defocus.json and
test_defocus/ (docs/conventions.md).
"""

from collections.abc import Callable
import os
from typing import Any
from typing import Optional

import numpy as np

from nerfocus_jax.datasets import base


def _read_transforms(path: str) -> dict[str, Any]:
  """Reads and validates a transforms_*.json file."""
  meta = base.load_frames_json(path)
  if 'camera_angle_x' not in meta:
    raise base.DataError(f'{path}: missing "camera_angle_x"')
  angle = base.positive_float(meta['camera_angle_x'], path, '"camera_angle_x"')
  if angle >= np.pi:
    raise base.DataError(f'{path}: "camera_angle_x" must be < pi, got {angle}')
  return meta


def _frame_image_path(data_dir: str, file_path: str) -> str:
  path = os.path.join(data_dir, file_path)
  if not path.lower().endswith(base.IMAGE_EXTENSIONS):
    path += '.png'
  return os.path.normpath(path)


def _load_blender_frames(
  json_path: str,
  data_dir: str,
  config: Any,
  kept: Optional[Callable[[int], np.ndarray]] = None,
) -> tuple[dict[str, Any], list[str], np.ndarray, np.ndarray, float]:
  """Loads a transforms file's frames: meta, names, images, c2ws, focal.

  kept(n), where given, picks the frames to load (the rest are not read);
  meta['frames'] is then only those.
  """
  meta = _read_transforms(json_path)
  if kept is not None:
    frames = meta['frames']
    meta = {**meta, 'frames': [frames[i] for i in kept(len(frames))]}
  frames = meta['frames']
  paths = [_frame_image_path(data_dir, f['file_path']) for f in frames]
  factor = max(int(config.factor), 1)
  images = [
    base.downsample(base.to_rgb(base.load_image(p), config.white_bkgd), factor)
    for p in paths
  ]
  images = base.stack_same_size(images, paths)
  c2ws = np.stack([np.array(f['transform_matrix'])[:3, :4] for f in frames])
  base.check_poses(c2ws, json_path, [f'frame {i}' for i in range(len(frames))])
  width = images.shape[2]
  focal = 0.5 * width / np.tan(0.5 * float(meta['camera_angle_x']))
  names = [os.path.basename(p) for p in paths]
  return meta, names, images, c2ws.astype(np.float32), focal


class Blender(base.Dataset):
  """NeRF-synthetic layout: transforms_{split}.json and RGBA images.

  RGBA is composited on white (config.white_bkgd) or black; near and far come
  from config; scene_scale is 1. Frames may carry "depth_path", a .npy z-depth
  map. config.factor > 1 downsamples by area averaging. A missing
  transforms_val.json falls back to transforms_test.json.
  """

  def _load(self, config: Any):
    if config.use_ndc:
      raise ValueError('Config.use_ndc is only supported for LLFF scenes')
    base.require_dir(self.data_dir, 'scene folder')
    json_path = os.path.join(self.data_dir, f'transforms_{self.split}.json')
    test_path = os.path.join(self.data_dir, 'transforms_test.json')
    if self.split == 'val' and not os.path.isfile(json_path):
      json_path = test_path
    meta, self.names, self.images, self.camtoworlds, self.focal = (
      _load_blender_frames(json_path, self.data_dir, config, self._kept)
    )
    self.near, self.far = config.near, config.far
    self.depths = self._load_depths(meta, json_path, config)
    lenses = [frame.get('lens') for frame in meta['frames']]
    if any(lens is not None for lens in lenses):
      self.lens_apertures, self.lens_focus_dists = base.parse_lenses(
        lenses,
        json_path,
        [f'frame {i}' for i in range(len(lenses))],
        allow_unknown_focus=config.learn_focus,
      )

  def _load_depths(
    self, meta: dict[str, Any], json_path: str, config: Any
  ) -> Optional[np.ndarray]:
    frames = meta['frames']
    if not any('depth_path' in f for f in frames):
      return None
    shape = self.images.shape[1:3]
    factor = max(int(config.factor), 1)
    depths = np.full((len(frames),) + shape, np.nan, dtype=np.float32)
    for i, frame in enumerate(frames):
      if 'depth_path' not in frame:
        continue
      path = os.path.join(self.data_dir, frame['depth_path'])
      if not path.endswith('.npy'):
        path += '.npy'
      path = os.path.normpath(path)
      if not os.path.isfile(path):
        raise base.DataError(
          f'{path}: depth file not found (frame {i} of {json_path})'
        )
      try:
        depth = np.load(path).astype(np.float32)
      except (ValueError, OSError) as e:
        raise base.DataError(f'{path}: unreadable depth map ({e})') from e
      if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
      depth = base.downsample(depth, factor) if depth.ndim == 2 else depth
      if depth.shape != shape:
        raise base.DataError(
          f'{path}: depth map shape {depth.shape} differs from the image '
          f'size {shape}'
        )
      depths[i] = depth * self.scene_scale
    return depths

  @staticmethod
  def load_defocus(config: Any) -> Optional[base.DefocusSet]:
    """Loads transforms_test_defocus.json and test_defocus/, or None."""
    json_path = os.path.join(config.data_dir, 'transforms_test_defocus.json')
    if not os.path.isfile(json_path):
      return None
    meta, names, images, c2ws, focal = _load_blender_frames(
      json_path, config.data_dir, config
    )
    apertures, focus_dists = [], []
    for i, frame in enumerate(meta['frames']):
      lens = frame.get('lens')
      if not isinstance(lens, dict):
        raise base.DataError(f'{json_path}: frame {i} is missing "lens"')
      for key in ('aperture', 'focus_distance'):
        if key not in lens:
          raise base.DataError(
            f'{json_path}: frame {i} "lens" is missing "{key}"'
          )
      apertures.append(
        base.positive_float(
          lens['aperture'], json_path, f'frame {i} aperture', allow_zero=True
        )
      )
      focus_dists.append(
        base.positive_float(
          lens['focus_distance'], json_path, f'frame {i} focus_distance'
        )
      )
    pose_indices = _match_test_frames(meta['frames'], c2ws, config.data_dir)
    return base.make_defocus_set(
      names,
      images,
      c2ws,
      focal,
      np.array(apertures),
      np.array(focus_dists),
      pose_indices,
      scene_scale=1.0,
      near=config.near,
      far=config.far,
      use_ndc=False,
    )


def _match_test_frames(
  frames: list[dict[str, Any]], c2ws: np.ndarray, data_dir: str
) -> np.ndarray:
  """Index of each defocus frame's test pose ("test_index" or same matrix)."""
  test_c2ws = None
  test_path = os.path.join(data_dir, 'transforms_test.json')
  if os.path.isfile(test_path):
    try:
      meta = _read_transforms(test_path)
      test_c2ws = np.stack(
        [
          np.array(f['transform_matrix'], np.float64)[:3, :4]
          for f in meta['frames']
        ]
      )
    except base.DataError:
      test_c2ws = None
  indices = []
  for frame, c2w in zip(frames, c2ws, strict=True):
    if isinstance(frame.get('test_index'), int):
      indices.append(frame['test_index'])
      continue
    index = -1
    if test_c2ws is not None:
      err = np.abs(test_c2ws - c2w[None]).max((1, 2))
      if err.min() < 1e-4:
        index = int(err.argmin())
    indices.append(index)
  return np.array(indices, dtype=np.int64)
