"""The nerfstudio / instant-ngp layout: one transforms.json for a capture.

What ns-process-data (nerfstudio) and colmap2nerf.py (instant-ngp) write:
```
scene/
  transforms.json         camera intrinsics and one frame per photo
  images/ (images_2/ images_4/ ...)   the photos (and downsampled copies)
  masks/ (masks_2/ ...)   optional, per frame "mask_path"
  sparse_pc.ply           optional sparse points, "ply_file_path"
```
transforms.json: intrinsics "fl_x", "fl_y", "cx", "cy", "w", "h" (pixels;
"camera_angle_x" / "camera_angle_y" in radians where fl_x / fl_y are
absent; fl_y defaults to fl_x, cx / cy to the image centre), the OPENCV
distortion "k1", "k2", "p1", "p2" (and "k3"), "camera_model" ("OPENCV",
"PINHOLE", "SIMPLE_PINHOLE" or absent), either at the top level (shared) or
on each frame (a frame's own value wins). Each frame has "file_path"
(relative to the scene folder, with or without an image extension), a 4x4
camera-to-world "transform_matrix" in the OpenGL/NeRF convention (camera
looks down -z, +y up: nerfstudio's and instant-ngp's convention, as the
Blender layout's), optionally "mask_path" (0 = pixel to ignore) and the
"lens" record of docs/conventions.md ({"aperture": A,
"focus_distance": l}, metric, training through that lens as in the Blender
layout).

Splits: "train_filenames" / "val_filenames" / "test_filenames" lists where
the file has them (nerfstudio's explicit split; every frame must be in the
train list or in the val/test lists, and val falls back to test); else every
Config.llffhold-th frame in file order (0, 8, 16, ...) is test and val, the
rest train (the LLFF hold-out).

Photos the frames name but that are not on disk (the file read at
Config.factor: images_N/x where it exists, else the full-size one) are
counted and named in a DataError; with Config.skip_missing_images their
frames are left out as if the file did not have them (the splits are over
the others). Photos are read as stored, unless turning one by its EXIF
orientation makes it fit its "w" / "h" (capture.load_capture_image).

near/far and the scene box (attribute bounds): from the sparse point cloud
where "ply_file_path" names one (per camera the 0.1st-99.9th percentile of
the depths of the points it sees; near = 0.9 x the smallest, far = 1.1 x the
largest: capture.bounds_from_points), else from the cameras (the sphere around
the point nearest to all optical axes, radius half the median camera
distance: capture.bounds_from_cameras; near 2, far 6 for NeRF-synthetic
cameras). All frames' cameras enter, so every split has the same bounds.
Poses, points and lenses stay in the file's frame and units (scene_scale 1),
or go to the run's frame (Config.capture_frame, capture.resolve_frame).
"""

import os
from typing import Any
from typing import Optional

import numpy as np

from nerfocus_jax import camera_utils
from nerfocus_jax.datasets import base
from nerfocus_jax.datasets import capture
from nerfocus_jax.datasets import exif

TRANSFORMS_FILE = 'transforms.json'
# camera_model values this loader handles: all perspective with at most the
# OPENCV radial-tangential distortion.
CAMERA_MODELS = ('OPENCV', 'PINHOLE', 'SIMPLE_PINHOLE')
_SPLIT_KEYS = {
  'train': ('train_filenames',),
  'val': ('val_filenames', 'test_filenames'),
  'test': ('test_filenames',),
}


def _frame_value(frame: dict[str, Any], meta: dict[str, Any], key: str):
  """A frame's own value of key, else the file's shared one, else None."""
  value = frame.get(key)
  return meta.get(key) if value is None else value


def resolve_image_path(data_dir: str, file_path: str) -> str:
  """The image file of a "file_path", with or without an extension.

  Args:
    data_dir: scene folder.
    file_path: the frame's path relative to data_dir.

  Returns:
    The normalised path: file_path itself where it names an image file,
    else the first of file_path + .png / .jpg / .jpeg that exists (.png
    where none does, so the not-found message names it).
  """
  path = os.path.normpath(os.path.join(data_dir, file_path))
  if path.lower().endswith(base.IMAGE_EXTENSIONS) or os.path.isfile(path):
    return path
  for ext in base.IMAGE_EXTENSIONS + ('.PNG', '.JPG', '.JPEG'):
    if os.path.isfile(path + ext):
      return path + ext
  return path + '.png'


def read_ply_points(path: str) -> np.ndarray:
  """The x, y, z of a PLY file's vertices (ASCII or binary, NumPy only).

  Args:
    path: a .ply file with a vertex element holding x, y and z properties
      (nerfstudio's sparse_pc.ply, COLMAP's points3D.ply).

  Returns:
    [P, 3] float64 points.

  Raises:
    DataError: missing, or not a PLY vertex list this reader understands.
  """
  if not os.path.isfile(path):
    raise base.DataError(f'{path}: point cloud file not found')
  types = {
    'char': 'i1', 'int8': 'i1', 'uchar': 'u1', 'uint8': 'u1',
    'short': 'i2', 'int16': 'i2', 'ushort': 'u2', 'uint16': 'u2',
    'int': 'i4', 'int32': 'i4', 'uint': 'u4', 'uint32': 'u4',
    'float': 'f4', 'float32': 'f4', 'double': 'f8', 'float64': 'f8',
  }  # fmt: skip
  with open(path, 'rb') as f:
    if f.readline().strip() != b'ply':
      raise base.DataError(f'{path}: not a PLY file')
    fmt, count, props, element = None, 0, [], None
    while True:
      line = f.readline()
      if not line:
        raise base.DataError(f'{path}: PLY header has no end_header')
      words = line.decode('ascii', 'replace').split()
      if not words:
        continue
      if words[0] == 'format':
        fmt = words[1]
      elif words[0] == 'element':
        element = words[1]
        if element == 'vertex':
          count = int(words[2])
      elif words[0] == 'property' and element == 'vertex':
        if words[1] == 'list' or words[1] not in types:
          raise base.DataError(f'{path}: unsupported vertex property {line!r}')
        props.append((words[2], types[words[1]]))
      elif words[0] == 'end_header':
        break
    names = [name for name, _ in props]
    if not {'x', 'y', 'z'} <= set(names):
      raise base.DataError(f'{path}: vertices have no x, y, z')
    if fmt == 'ascii':
      rows = [f.readline().split() for _ in range(count)]
      data = np.array(rows, dtype=np.float64).reshape(count, len(props))
      cols = [data[:, names.index(k)] for k in 'xyz']
    elif fmt in ('binary_little_endian', 'binary_big_endian'):
      order = '<' if fmt == 'binary_little_endian' else '>'
      dtype = np.dtype([(n, order + t) for n, t in props])
      raw = f.read(dtype.itemsize * count)
      if len(raw) < dtype.itemsize * count:
        raise base.DataError(f'{path}: truncated PLY vertex data')
      data = np.frombuffer(raw, dtype=dtype, count=count)
      cols = [data[k].astype(np.float64) for k in 'xyz']
    else:
      raise base.DataError(f'{path}: unknown PLY format {fmt!r}')
  points = np.stack(cols, -1)
  return points[np.all(np.isfinite(points), -1)]


def _float_or_none(value: Any, path: str, what: str) -> Optional[float]:
  """A finite float from value, None where absent; else DataError."""
  if value is None:
    return None
  try:
    x = float(value)
  except (TypeError, ValueError):
    raise base.DataError(
      f'{path}: {what} must be a number, got {value!r}'
    ) from None
  if not np.isfinite(x):
    raise base.DataError(f'{path}: {what} must be finite, got {x}')
  return x


def frame_camera(
  frame: dict[str, Any],
  meta: dict[str, Any],
  image_size: tuple[int, int],
  path: str,
  label: str,
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
  """One frame's intrinsics, distortion and full-size (w, h).

  Args:
    frame: the frame's JSON object.
    meta: the file's JSON object (shared values).
    image_size: (width, height) of the frame's image file at full size, the
      fallback for absent "w" / "h".
    path: transforms.json (for messages).
    label: 'frame i' (for messages).

  Returns:
    [4] (fx, fy, cx, cy) and [5] (k1, k2, p1, p2, k3), float64, at full size,
    and (w, h).

  Raises:
    DataError: missing intrinsics, an unknown camera model, bad values.
  """
  where = label
  model = _frame_value(frame, meta, 'camera_model')
  if model is not None and model not in CAMERA_MODELS:
    raise base.DataError(
      f'{path}: {where} has camera_model {model!r}, which this loader does '
      f'not handle (supported: {", ".join(CAMERA_MODELS)})'
    )

  def value(key):
    return _float_or_none(
      _frame_value(frame, meta, key), path, f'{where} "{key}"'
    )

  width, height = value('w'), value('h')
  width = image_size[0] if width is None else int(round(width))
  height = image_size[1] if height is None else int(round(height))
  fx, fy = value('fl_x'), value('fl_y')
  if fx is None:
    angle = value('camera_angle_x')
    if angle is None:
      raise base.DataError(
        f'{path}: {where} has no intrinsics (needs "fl_x" or '
        '"camera_angle_x", on the frame or at the top level)'
      )
    if not 0 < angle < np.pi:
      raise base.DataError(
        f'{path}: {where} "camera_angle_x" must be in (0, pi)'
      )
    fx = 0.5 * width / np.tan(0.5 * angle)
  if fy is None:
    angle_y = value('camera_angle_y')
    fy = fx if angle_y is None else 0.5 * height / np.tan(0.5 * angle_y)
  cx, cy = value('cx'), value('cy')
  cx = 0.5 * width if cx is None else cx
  cy = 0.5 * height if cy is None else cy
  if fx <= 0 or fy <= 0:
    raise base.DataError(f'{path}: {where} focal lengths must be > 0')
  dist = [value(k) or 0.0 for k in camera_utils.DISTORTION_KEYS]
  if (value('k4') or 0.0) != 0.0:
    raise base.DataError(
      f'{path}: {where} has "k4" (a fisheye or FULL_OPENCV term), which this '
      'loader does not handle'
    )
  if model in ('PINHOLE', 'SIMPLE_PINHOLE') and any(dist):
    raise base.DataError(
      f'{path}: {where} has distortion coefficients but camera_model {model}'
    )
  return (
    np.array([fx, fy, cx, cy], np.float64),
    np.array(dist, np.float64),
    (width, height),
  )


def _read_meta(path: str) -> dict[str, Any]:
  """Reads transforms.json and checks its frames' required keys."""
  return base.load_frames_json(path, matrix_shapes=((4, 4), (3, 4)))


def _split_indices(
  meta: dict[str, Any],
  data_dir: str,
  path: str,
  split: str,
  llffhold: int,
  labels: list[str],
  num_skipped: int = 0,
) -> np.ndarray:
  """The frames of a split: explicit lists where present, else llffhold.

  Args:
    meta: the file's JSON object, its "frames" those loaded.
    data_dir: scene folder.
    path: transforms.json, for messages.
    split: 'train', 'val' or 'test'.
    llffhold: Config.llffhold.
    labels: [R] 'frame i' of each frame (i: in the file), for messages.
    num_skipped: how many frames present_photos left out, for messages.

  Returns:
    [N] int indices into meta["frames"].
  """
  frames = meta['frames']
  if not any(k in meta for k in ('train_filenames', 'test_filenames')):
    return base.holdout_indices(len(frames), llffhold, split, path)
  norm = [
    os.path.normpath(os.path.join(data_dir, str(f['file_path'])))
    for f in frames
  ]
  lists = {}
  for key in ('train_filenames', 'val_filenames', 'test_filenames'):
    if key in meta:
      if not isinstance(meta[key], list):
        raise base.DataError(f'{path}: "{key}" must be a list of file paths')
      lists[key] = {
        os.path.normpath(os.path.join(data_dir, str(n))) for n in meta[key]
      }
  listed = set().union(*lists.values())
  for i, name in enumerate(norm):
    # Names may be listed with or without the extension.
    if name not in listed and os.path.splitext(name)[0] not in {
      os.path.splitext(n)[0] for n in listed
    }:
      raise base.DataError(
        f'{path}: {labels[i]} ({frames[i]["file_path"]}) is in none of the '
        'split lists (train_filenames / val_filenames / test_filenames)'
      )
  key = next((k for k in _SPLIT_KEYS[split] if k in lists), None)
  if key is None:
    raise base.DataError(f'{path}: no "{_SPLIT_KEYS[split][0]}" list')
  stems = {os.path.splitext(n)[0] for n in lists[key]}
  indices = np.array(
    [
      i
      for i, n in enumerate(norm)
      if n in lists[key] or os.path.splitext(n)[0] in stems
    ],
    dtype=np.int64,
  )
  if indices.size == 0:
    skipped = (
      f' once the {num_skipped} missing photos are skipped'
      if num_skipped
      else ''
    )
    raise base.DataError(
      f'{path}: the {split} split ("{key}") is empty{skipped}'
    )
  return indices


def _frame_cameras(
  meta: dict[str, Any], paths: list[str], path: str, labels: list[str]
) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int]]]:
  """Every frame's camera (frame_camera), at full size.

  Bounds use all the capture's cameras, so every frame's is read; an image
  file is read for its size only where "w" / "h" are absent.

  Args:
    meta: the file's JSON object.
    paths: [R] each frame's image file at full size.
    path: transforms.json, for messages.
    labels: [R] 'frame i', for messages.

  Returns:
    [R, 4] intrinsics (fx, fy, cx, cy) in pixels and [R, 5] distortion (k1,
    k2, p1, p2, k3), float64, and [R] (width, height).
  """
  cams = []
  for frame, img_path, label in zip(meta['frames'], paths, labels, strict=True):
    size = (0, 0)
    if _frame_value(frame, meta, 'w') is None or (
      _frame_value(frame, meta, 'h') is None
    ):
      img = base.load_image(img_path)
      size = (img.shape[1], img.shape[0])
    cams.append(frame_camera(frame, meta, size, path, label))
  intrinsics = np.stack([c[0] for c in cams])
  distortion = np.stack([c[1] for c in cams])
  return intrinsics, distortion, [c[2] for c in cams]


class Transforms(capture.CaptureDataset):
  """nerfstudio / instant-ngp transforms.json (see the module docstring).

  Attributes (besides Dataset's): intrinsics [N, 4], distortion [N, 5] or
  None, render_intrinsics [4] (the split's first camera, for new poses),
  masks [N, H, W] float32 in [0, 1] (1 = use the pixel) or None,
  frame_indices [N] (each image's frame in transforms.json), bounds
  (capture.SceneBounds: near, far, box, rule), all_camtoworlds [R, 3, 4] (the
  pose of every frame with a photo, for spiral_path).
  """

  def _load(self, config: Any):
    capture.reject_ndc(config)
    base.require_dir(self.data_dir, 'scene folder')
    path = os.path.join(self.data_dir, TRANSFORMS_FILE)
    meta = _read_meta(path)
    factor = max(int(config.factor), 1)
    paths = [
      resolve_image_path(self.data_dir, str(f['file_path']))
      for f in meta['frames']
    ]
    # Frames whose photo is missing are left out (skip_missing_images) as
    # if the file did not have them; ids keeps their numbers in the file.
    ids = capture.present_photos(
      [
        self._files_read(f, meta, p, factor)
        for f, p in zip(meta['frames'], paths, strict=True)
      ],
      path,
      config.skip_missing_images,
    )
    num_skipped = len(paths) - ids.size
    frames = [meta['frames'][i] for i in ids]
    meta = dict(meta, frames=frames)
    paths = [paths[i] for i in ids]
    labels = [f'frame {i}' for i in ids]
    c2ws = np.stack(
      [np.array(f['transform_matrix'], np.float64)[:3, :4] for f in frames]
    )
    base.check_poses(c2ws, path, labels)
    intrinsics, distortion, sizes = _frame_cameras(meta, paths, path, labels)
    indices = _split_indices(
      meta,
      self.data_dir,
      path,
      self.split,
      config.llffhold,
      labels,
      num_skipped,
    )
    indices = indices[self._kept(indices.size)]
    self.frame_indices = ids[indices]
    self.images, self.masks = self._load_frames(
      frames,
      paths,
      sizes,
      indices,
      factor,
      [labels[i] for i in indices],
      path,
      config.white_bkgd,
    )
    self.names = [os.path.basename(paths[i]) for i in indices]
    self.exif_focal_length_mm = exif.focal_length_mm(paths[indices[0]])
    ply = meta.get('ply_file_path')
    points = None
    if ply is not None:
      points = read_ply_points(os.path.join(self.data_dir, str(ply)))
    c2ws, points = self._frame_capture(config, c2ws, points, path)
    self._set_cameras(c2ws, intrinsics, distortion, indices, factor)
    # Bounds from the sparse points, else the cameras (module docstring).
    self.bounds = capture.scene_bounds(c2ws, intrinsics, sizes[0], points, path)
    self.near, self.far = self.bounds.near, self.bounds.far
    lenses = [frames[i].get('lens') for i in indices]
    if any(lens is not None for lens in lenses):
      self.lens_apertures, self.lens_focus_dists = self._framed_lenses(
        *base.parse_lenses(
          lenses,
          path,
          [labels[i] for i in indices],
          allow_unknown_focus=config.learn_focus,
        )
      )

  def _files_read(
    self,
    frame: dict[str, Any],
    meta: dict[str, Any],
    img_path: str,
    factor: int,
  ) -> list[str]:
    """The image files the loader reads for a frame (capture.present_photos).

    Args:
      frame: the frame's JSON object.
      meta: the file's JSON object.
      img_path: the frame's image file at full size (resolve_image_path).
      factor: downsampling factor the images are loaded at (>= 1).

    Returns:
      The file read at factor (images_N/ where it has the frame's copy), and
      the full-size one where the camera's "w" / "h" come from it.
    """
    read, _ = capture.factor_path(
      self.data_dir, os.path.relpath(img_path, self.data_dir), factor
    )
    files = [read]
    no_size = any(_frame_value(frame, meta, k) is None for k in ('w', 'h'))
    if no_size and read != img_path:
      files.append(img_path)
    return files

  def _load_frames(
    self,
    frames: list[dict[str, Any]],
    paths: list[str],
    sizes: list[tuple[int, int]],
    indices: np.ndarray,
    factor: int,
    labels: list[str],
    path: str,
    white_bkgd: bool,
  ) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """The split's images and masks, at the loaded resolution.

    Args:
      frames: [R] the frame objects loaded (those with a photo on disk).
      paths: [R] each frame's image file at full size.
      sizes: [R] (width, height) of each frame's camera at full size.
      indices: [N] int indices into frames of the split's frames.
      factor: downsampling factor the images are loaded at (>= 1).
      labels: [N] 'frame i' of the split's frames (i: in the file), for
        messages.
      path: transforms.json, for messages.
      white_bkgd: composite RGBA images on white (else black).

    Returns:
      [N, H, W, 3] float32 images in [0, 1], and [N, H, W] float32 masks in
      [0, 1] (all ones for a frame without "mask_path"), or None where no
      frame of the split has a mask.
    """
    images, masks = [], []
    for i, label in zip(indices, labels, strict=True):
      where = f'{path} {label}'
      img_path, todo = capture.factor_path(
        self.data_dir, os.path.relpath(paths[i], self.data_dir), factor
      )
      images.append(
        capture.load_capture_image(
          img_path, todo, factor, sizes[i], where, white_bkgd
        )
      )
      mask = None
      if frames[i].get('mask_path') is not None:
        mask_path, todo = capture.factor_path(
          self.data_dir, str(frames[i]['mask_path']), factor
        )
        mask = capture.load_capture_image(
          mask_path, todo, factor, sizes[i], where, False
        )[..., 0]
      masks.append(mask)
    images = base.stack_same_size(images, [paths[i] for i in indices])
    if all(m is None for m in masks):
      return images, None
    ones = np.ones(images.shape[1:3], np.float32)
    masks = [ones if m is None else m for m in masks]
    return images, np.stack(masks).astype(np.float32)
