"""What the capture layouts share: a user's photos with per-image cameras.

A capture (transforms.py: nerfstudio / instant-ngp transforms.json;
colmap.py: a COLMAP sparse model) has a camera per image but, unlike the
Blender and LLFF layouts, no near/far bounds and no render path of its own:
this module derives them, the same way for both layouts. It holds
CaptureDataset (their base), the lookup of shipped downsampled copies
(factor_path: images_N/), the check for photos missing from disk
(present_photos, Config.skip_missing_images), image loading checked against
the camera and turned by the EXIF orientation where the poses were computed
on the turned photo (load_capture_image, exif.py), scene bounds from
sparse points or from the cameras alone (scene_bounds) and the render path,
an orbit or the LLFF spiral (capture_render_path), after the poses and
points are put in the run's world frame (resolve_frame: centred, up +z and
scaled by Config.capture_frame = 'auto', capture_frame.py, and recorded in
the run directory). What every layout
shares (DataError, image I/O, the LLFF hold-out split, rays, Dataset) is in
base.py.
"""

import dataclasses
import os
import sys
from typing import Any
from typing import Optional

import numpy as np

from nerfocus_jax import camera_utils
from nerfocus_jax import capture_frame
from nerfocus_jax import utils
from nerfocus_jax.datasets import base
from nerfocus_jax.datasets import exif

# Percentiles of the sparse points' depths that bound each camera's view
# (LLFF's imgs2poses uses the same 0.1 / 99.9), and the margins applied.
POINT_DEPTH_PERCENTILES = (0.1, 99.9)
NEAR_MARGIN = 0.9
FAR_MARGIN = 1.1


def factor_path(data_dir: str, rel_path: str, factor: int) -> tuple[str, int]:
  """A capture file at downsampling factor: (path, downsampling left to do).

  Captures ship downsampled copies beside the originals, COLMAP's and
  nerfstudio's ns-process-data's images_2/, images_4/, ... (and masks_N/):
  for "images/x.png" and factor N the file images_N/x.png is used where it
  exists (nothing left to do), else images/x.png with N still to do.

  Args:
    data_dir: scene folder.
    rel_path: the file's path relative to data_dir, as in the capture.
    factor: Config.factor (<= 1: full size).

  Returns:
    The normalised path and the factor still to apply by area averaging.
  """
  path = os.path.normpath(os.path.join(data_dir, rel_path))
  if factor <= 1:
    return path, 1
  rel = os.path.relpath(path, data_dir)
  parts = rel.split(os.sep)
  if len(parts) > 1:
    parts[0] = f'{parts[0]}_{factor}'
    small = os.path.join(data_dir, *parts)
    if os.path.isfile(small):
      return small, 1
  return path, factor


def _fits(
  size: tuple[int, int], expected_size: tuple[int, int], div: int
) -> bool:
  """Whether an image (width, height) fits a camera's, downsampled by div.

  A shipped images_N/ copy has the full size divided by N, rounded either
  way (ffmpeg and COLMAP's image_undistorter round differently).
  """
  return all(
    got in (want // div, -(-want // div))
    for got, want in zip(size, expected_size, strict=True)
  )


def _orient_to_camera(
  img: np.ndarray,
  path: str,
  expected_size: tuple[int, int],
  div: int,
  where: str,
) -> np.ndarray:
  """A photo's pixels as stored, or turned by its EXIF orientation.

  Args:
    img: [H, W, C] the pixels as stored.
    path: the image file, for its tag and for messages.
    expected_size: (width, height) of the camera at full size.
    div: how much smaller than full size the file is (an images_N/ copy).
    where: the capture file and frame, for messages.

  Returns:
    img where it fits the camera, else img turned where that fits.

  Raises:
    DataError: neither fits.
  """
  if _fits((img.shape[1], img.shape[0]), expected_size, div):
    return img
  orientation = exif.read_orientation(path)
  turned = exif.apply_orientation(img, orientation)
  if orientation != 1 and _fits(
    (turned.shape[1], turned.shape[0]), expected_size, div
  ):
    return turned
  as_turned = ''
  if turned.shape[:2] != img.shape[:2]:
    as_turned = (
      f' ({turned.shape[1]}x{turned.shape[0]} turned by its EXIF '
      f'orientation {orientation})'
    )
  width, height = expected_size
  raise base.DataError(
    f'{path}: image size {img.shape[1]}x{img.shape[0]}{as_turned} disagrees '
    f'with the {width}x{height} camera of {where}'
    + (f' (downsampled by {div})' if div > 1 else '')
  )


def load_capture_image(
  path: str,
  todo: int,
  factor: int,
  expected_size: Optional[tuple[int, int]],
  where: str,
  white_bkgd: bool,
) -> np.ndarray:
  """Loads one capture image, checks its size and downsamples it.

  The pixels are read as stored (COLMAP's and nerfstudio's convention,
  exif.py), unless the stored array does not fit the camera and the array
  turned by the photo's EXIF orientation does: then its poses were computed
  on the turned photo, and it is turned. A photo whose turn keeps its size
  (180 degrees, a mirror, 90 degrees of a square photo) is read as stored.

  Args:
    path: image file (from factor_path).
    todo: downsampling still to do (from factor_path).
    factor: Config.factor the capture is loaded at (>= 1).
    expected_size: (width, height) at full size from the capture's
      intrinsics, or None (unchecked).
    where: the capture file and frame, for messages ('x.json: frame 3').
    white_bkgd: composite RGBA on white (else black).

  Returns:
    [H, W, 3] float32 image at the loaded resolution.

  Raises:
    DataError: unreadable, or its size disagrees with expected_size as
      stored and as turned by its EXIF orientation.
  """
  img = base.load_image(path)
  if expected_size is not None:
    div = max(factor, 1) // todo
    img = _orient_to_camera(img, path, expected_size, div, where)
  return base.downsample(base.to_rgb(img, white_bkgd), todo)


# How many of the missing photos a message names.
NAMED_MISSING = 3
# Photos a capture needs at least: one to train on and one to test.
MIN_PHOTOS = 2


def _name_missing(paths: list[str]) -> tuple[str, str]:
  """The folder of missing files and the first NAMED_MISSING in it.

  Args:
    paths: [M] the missing files (M >= 1).

  Returns:
    (folder, 'a.jpg, b.jpg, c.jpg, ...'), names relative to the folder.
  """
  folder = os.path.commonpath([os.path.dirname(p) for p in paths])
  names = [os.path.relpath(p, folder) for p in paths[:NAMED_MISSING]]
  more = ', ...' if len(paths) > NAMED_MISSING else ''
  return folder, ', '.join(names) + more


def present_photos(
  files: list[list[str]], source: str, skip_missing: bool
) -> np.ndarray:
  """The photos of a capture whose files are on disk.

  Args:
    files: [R] for each photo the capture names, the files the loader reads
      for it (the photo at Config.factor, images_N/ or images/, from
      factor_path; also the full-size photo where its size is read from it).
    source: the file that names the photos (transforms.json, images.bin),
      for messages.
    skip_missing: Config.skip_missing_images: leave out the photos with a
      missing file (saying how many, on stderr) instead of raising.

  Returns:
    [K] int indices of the photos whose files all exist, ascending.

  Raises:
    DataError: a photo is missing (unless skip_missing), every photo is
      missing, or fewer than MIN_PHOTOS are left.
  """
  missing = []
  for photo_files in files:
    absent = [f for f in photo_files if not os.path.isfile(f)]
    missing.append(absent[0] if absent else None)
  present = np.array([i for i, m in enumerate(missing) if m is None], int)
  absent = [m for m in missing if m is not None]
  if not absent:
    return present
  total = len(files)
  folder, names = _name_missing(absent)
  if not present.size:
    raise base.DataError(
      f'all {total} photos named by {source} are missing from {folder}: {names}'
    )
  summary = (
    f'{len(absent)} of {total} photos named by {source} are missing from '
    f'{folder}: {names}'
  )
  if not skip_missing:
    raise base.DataError(
      f'{summary}; set Config.skip_missing_images = True to train on the '
      f'other {present.size}'
    )
  if present.size < MIN_PHOTOS:
    raise base.DataError(
      f'{summary}; the {present.size} left is too few to train on (at least '
      f'{MIN_PHOTOS}: one to train, one to test)'
    )
  print(
    f'{source}: skipped {len(absent)} of {total} photos, missing from '
    f'{folder}: {names}; using the other {present.size}',
    file=sys.stderr,
  )
  return present


@dataclasses.dataclass
class SceneBounds:
  """near/far on t and an axis-aligned scene box, with how they were found.

  Attributes:
    near: near bound on t (depth along the optical axis), scene units.
    far: far bound on t.
    box: [2, 3] min and max corners of the scene box.
    rule: 'points' or 'cameras'.
  """

  near: float
  far: float
  box: np.ndarray
  rule: str


def bounds_from_points(
  c2ws: np.ndarray,
  intrinsics: np.ndarray,
  width: int,
  height: int,
  points: np.ndarray,
) -> Optional[SceneBounds]:
  """near/far and box from a sparse point cloud (the LLFF rule).

  Each camera's depths are those of the points in front of it (depth > 0)
  that project inside its image; its near and far are the 0.1st and 99.9th
  percentiles of them. near = 0.9 x the smallest camera near, far = 1.1 x
  the largest camera far. The box spans the 0.1st to 99.9th percentile of
  the points along each axis.

  Args:
    c2ws: [N, 3, 4] camera-to-world matrices, NeRF convention (all the
      capture's cameras, so every split gets the same bounds).
    intrinsics: [N, 4] (fx, fy, cx, cy), pixels, at full size.
    width: image width at full size, pixels.
    height: image height at full size, pixels.
    points: [P, 3] points, scene units.

  Returns:
    SceneBounds, or None where no camera sees a point.
  """
  points = np.asarray(points, np.float64).reshape(-1, 3)
  if points.shape[0] == 0:
    return None
  lo_pct, hi_pct = POINT_DEPTH_PERCENTILES
  nears, fars = [], []
  for c2w, (fx, fy, cx, cy) in zip(c2ws, intrinsics, strict=True):
    cam = (points - c2w[:3, 3]) @ c2w[:3, :3]  # World -> camera (NeRF).
    depth = -cam[:, 2]
    front = depth > 1e-9
    u = cx + fx * cam[front, 0] / depth[front]
    v = cy - fy * cam[front, 1] / depth[front]
    inside = (u >= 0) & (u <= width) & (v >= 0) & (v <= height)
    seen = depth[front][inside]
    if seen.size:
      nears.append(np.percentile(seen, lo_pct))
      fars.append(np.percentile(seen, hi_pct))
  if not nears:
    return None
  box = np.percentile(points, [lo_pct, hi_pct], axis=0)
  return SceneBounds(
    near=float(NEAR_MARGIN * min(nears)),
    far=float(FAR_MARGIN * max(fars)),
    box=box.astype(np.float32),
    rule='points',
  )


def bounds_from_cameras(c2ws: np.ndarray, where: str) -> SceneBounds:
  """near/far and box from the cameras alone (an object-centred capture).

  The scene centre c is the point nearest to every optical axis (least
  squares); with camera distances d_i = |o_i - c| the scene is taken to be
  the sphere of radius r = median(d_i) / 2 around c, so near = max(min(d_i)
  - r, 0.05 min(d_i)) and far = max(d_i) + r, and the box is c +- r. For the
  NeRF-synthetic cameras (all at distance 4 from the origin) this gives
  near 2 and far 6, the usual Blender bounds.

  Args:
    c2ws: [N, 3, 4] camera-to-world matrices, NeRF convention.
    where: the capture, for messages.

  Returns:
    SceneBounds.

  Raises:
    DataError: the optical axes do not meet (e.g. a forward-facing capture
      without points): bounds cannot be derived from the cameras.
  """
  origins = c2ws[:, :3, 3].astype(np.float64)
  centre = capture_frame.axes_centre(c2ws)
  if centre is None:
    raise base.DataError(
      f"{where}: the cameras' optical axes do not meet (a forward-facing "
      'capture?), so near/far cannot come from the cameras: add a sparse '
      'point cloud (ply_file_path / points3D)'
    )
  dists = np.linalg.norm(origins - centre, axis=-1)
  radius = 0.5 * float(np.median(dists))
  near = max(float(dists.min()) - radius, 0.05 * float(dists.min()))
  far = float(dists.max()) + radius
  box = np.stack([centre - radius, centre + radius]).astype(np.float32)
  return SceneBounds(near=near, far=far, box=box, rule='cameras')


def scene_bounds(
  c2ws: np.ndarray,
  intrinsics: np.ndarray,
  size: tuple[int, int],
  points: Optional[np.ndarray],
  where: str,
) -> SceneBounds:
  """near/far and box from the sparse points, else from the cameras.

  Args:
    c2ws: [N, 3, 4] camera-to-world matrices, NeRF convention (all the
      capture's cameras, so every split gets the same bounds).
    intrinsics: [N, 4] (fx, fy, cx, cy), pixels, at full size.
    size: (width, height) of the images at full size, pixels.
    points: [P, 3] sparse points, scene units (P may be 0), or None
      (the capture ships none).
    where: the capture, for messages.

  Returns:
    bounds_from_points where the capture has points some camera sees, else
    bounds_from_cameras.

  Raises:
    DataError: no camera sees a point and the optical axes do not meet.
  """
  bounds = None
  if points is not None:
    bounds = bounds_from_points(c2ws, intrinsics, size[0], size[1], points)
  if bounds is None:
    bounds = bounds_from_cameras(c2ws, where)
  return bounds


def capture_render_path(
  c2ws: np.ndarray, near: float, far: float, n_frames: int
) -> np.ndarray:
  """A render path for a capture in its own world frame.

  Object-centred captures (viewing directions spread by more than 30 degrees
  around their mean, axes meeting in front of the cameras) get an orbit
  around the point nearest to all optical axes, at the median camera
  distance and mean elevation, about the cameras' mean up vector.
  Forward-facing ones get the LLFF spiral (camera_utils.generate_spiral_path)
  computed in the recentred frame and mapped back.

  Args:
    c2ws: [N, 3, 4] camera-to-world matrices, NeRF convention.
    near: the capture's near bound.
    far: the capture's far bound.
    n_frames: number of poses.

  Returns:
    [n_frames, 3, 4] float32 camera-to-world matrices.
  """
  c2ws = np.asarray(c2ws, np.float64)[:, :3, :4]
  centre = capture_frame.object_centre(c2ws)
  if centre is not None:
    up = c2ws[:, :3, 1].sum(0)
    up /= max(np.linalg.norm(up), 1e-12)
    offsets = c2ws[:, :3, 3] - centre
    dists = np.linalg.norm(offsets, axis=-1)
    elevation = np.rad2deg(
      np.mean(np.arcsin(np.clip(offsets @ up / dists, -1, 1)))
    )
    return camera_utils.generate_circle_poses(
      n_frames, float(np.median(dists)), float(elevation), centre, up
    )
  recentred, transform = camera_utils.recenter_poses(c2ws)
  bounds = np.tile([near, far], (c2ws.shape[0], 1))
  path = camera_utils.generate_spiral_path(recentred, bounds, n_frames)
  bottom = np.broadcast_to([0.0, 0.0, 0.0, 1.0], (n_frames, 1, 4))
  full = np.concatenate([path.astype(np.float64), bottom], axis=1)
  return (np.linalg.inv(transform) @ full)[:, :3, :4].astype(np.float32)


# Files of a run directory that an earlier train.py left (configs.py's
# config.gin, checkpoints.py's CHECKPOINT_SUBDIR): a run trained before
# capture frames were recorded, in the capture's own frame.
EARLIER_RUN_FILES = ('config.gin', 'checkpoints')


def frame_path(train_dir: str) -> Optional[str]:
  """TRAIN_DIR/capture_frame.json, or None without a run directory."""
  if not train_dir:
    return None
  return os.path.join(train_dir, capture_frame.FRAME_FILE)


def resolve_frame(
  config: Any, c2ws: np.ndarray, points: Optional[np.ndarray], where: str
) -> capture_frame.CaptureFrame:
  """The world frame a run uses for a capture.

  The frame recorded in the run directory (train.py writes it) wins, so
  every process of a run uses the frame it was trained in. Without one, a
  run directory that an earlier train.py left (EARLIER_RUN_FILES) keeps
  the capture's own frame, whatever Config.capture_frame says; else
  Config.capture_frame decides ('auto': capture_frame.auto_frame from
  every camera of the capture, so each split gets the same frame).

  Args:
    config: the run's Config (train_dir, capture_frame, capture_scale,
      capture_scale_cameras).
    c2ws: [R, 3, 4] camera-to-world matrices of every photo loaded, NeRF
      convention, the capture's units.
    points: [P, 3] sparse points in the capture's frame, or None.
    where: the capture, for messages.

  Returns:
    The CaptureFrame.

  Raises:
    DataError: the recorded frame cannot be read, or 'auto' cannot find
      one (the cameras' up vectors cancel, a bad Config.capture_scale).
  """
  path = frame_path(config.train_dir)
  metric = str(config.capture_scale).strip().lower() == capture_frame.METRIC
  if path is not None and os.path.isfile(path):
    try:
      frame = capture_frame.frame_from_dict(utils.load_json(path), path)
    except ValueError as e:
      raise base.DataError(str(e)) from e
    if frame.num_cameras not in (0, len(c2ws)):
      print(
        f'warning: {path} was found from {frame.num_cameras} cameras, '
        f'{where} now has {len(c2ws)}: the run keeps the recorded frame',
        file=sys.stderr,
      )
    return frame
  try:
    if config.capture_frame == 'as_is':
      return capture_frame.as_is_frame(len(c2ws), metric)
    if path is not None and any(
      os.path.exists(os.path.join(config.train_dir, name))
      for name in EARLIER_RUN_FILES
    ):
      return capture_frame.as_is_frame(
        len(c2ws),
        metric,
        reason=f'{config.train_dir} was trained before capture frames were '
        'recorded',
      )
    return capture_frame.auto_frame(
      c2ws, points, config.capture_scale, config.capture_scale_cameras
    )
  except ValueError as e:
    raise base.DataError(f'{where}: {e}') from e


def reject_ndc(config: Any):
  """Raises ValueError where config asks for NDC rays (LLFF scenes only)."""
  if config.use_ndc:
    raise ValueError(
      'Config.use_ndc is only supported for LLFF scenes (poses_bounds.npy)'
    )


class CaptureDataset(base.Dataset):
  """A user's capture (transforms.json, COLMAP): shared render path, no GT.

  Subclasses set all_camtoworlds [R, 3, 4] (every image's pose) in _load,
  with the split's cameras (_set_cameras), after putting the poses and
  points in the run's frame (_frame_capture).

  Attributes (besides Dataset's): capture_frame (capture_frame.CaptureFrame),
  units_per_metre (of the run's frame, or None where the scale is unknown).
  """

  def _frame_capture(
    self,
    config: Any,
    c2ws: np.ndarray,
    points: Optional[np.ndarray],
    where: str,
  ) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """Puts the capture in the run's frame (resolve_frame).

    Sets capture_frame and units_per_metre.

    Args:
      config: the run's Config.
      c2ws: [R, 3, 4] float64 camera-to-world matrices of every image.
      points: [P, 3] sparse points, or None.
      where: the capture, for messages.

    Returns:
      c2ws and points in the run's frame (the arrays given where it is the
      capture's own).
    """
    frame = resolve_frame(config, c2ws, points, where)
    self.capture_frame = frame
    self.units_per_metre = frame.units_per_metre
    if frame.is_as_is:
      return c2ws, points
    sim = frame.similarity
    if points is not None:
      points = sim.apply_points(np.asarray(points, np.float64))
    return sim.apply_poses(c2ws), points

  def _framed_lenses(
    self, apertures: np.ndarray, focus_dists: np.ndarray
  ) -> tuple[np.ndarray, np.ndarray]:
    """A capture's recorded lens values in the run's units.

    Args:
      apertures: [N] aperture diameters, the capture's units.
      focus_dists: [N] focus distances (NaN: unknown), the capture's units.

    Returns:
      Both scaled by the frame's scale (distances scale; rotation and
      translation leave them alone), float32.
    """
    if self.capture_frame.is_as_is:
      return apertures, focus_dists
    scale = np.float32(self.capture_frame.similarity.scale)
    return (
      np.asarray(apertures, np.float32) * scale,
      np.asarray(focus_dists, np.float32) * scale,
    )

  def _set_cameras(
    self,
    c2ws: np.ndarray,
    intrinsics: np.ndarray,
    distortion: np.ndarray,
    indices: np.ndarray,
    factor: int,
  ):
    """Sets the split's cameras from those of every image of the capture.

    Sets camtoworlds, all_camtoworlds, intrinsics (at the loaded
    resolution), distortion (None where every coefficient of every image is
    0) and focal.

    Args:
      c2ws: [R, 3, 4] float64 camera-to-world matrices of every image.
      intrinsics: [R, 4] float64 (fx, fy, cx, cy) at full size, pixels.
      distortion: [R, 5] float64 OPENCV (k1, k2, p1, p2, k3).
      indices: [N] int indices of the split's images.
      factor: downsampling factor the images are loaded at (>= 1).
    """
    self.camtoworlds = c2ws[indices].astype(np.float32)
    self.all_camtoworlds = c2ws.astype(np.float32)
    self.intrinsics = (intrinsics[indices] / factor).astype(np.float32)
    self.distortion = (
      distortion[indices].astype(np.float32) if np.any(distortion) else None
    )
    self.focal = float(self.intrinsics[0, 0])

  def spiral_path(self, n_frames: int = 120) -> np.ndarray:
    """render.py's default path (--mode=path): capture_render_path.

    An orbit for object-centred captures, the LLFF spiral for forward-facing
    ones, over all the capture's cameras: [n_frames, 3, 4].
    """
    return capture_render_path(
      self.all_camtoworlds, self.near, self.far, n_frames
    )

  @staticmethod
  def load_defocus(config: Any) -> Optional[base.DefocusSet]:
    """No separate defocus ground truth: lens frames train or test as such."""
    del config
    return None
