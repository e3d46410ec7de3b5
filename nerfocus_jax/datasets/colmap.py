"""The COLMAP layout: a sparse model and its photos, read through pycolmap.

What a COLMAP run (or nerfstudio's ns-process-data, multinerf's
local_colmap_and_resize.sh) leaves:
```
scene/
  images/ (images_2/ images_4/ ...)   the photos (and downsampled copies)
  sparse/0/cameras.bin images.bin points3D.bin   (or the .txt model)
  lens.json               optional training lenses, as in the LLFF layout
```
(sparse/ itself is also accepted where it holds the model.) Camera models:
SIMPLE_PINHOLE (f, cx, cy), PINHOLE (fx, fy, cx, cy), SIMPLE_RADIAL (f, cx,
cy, k), RADIAL (f, cx, cy, k1, k2) and OPENCV (fx, fy, cx, cy, k1, k2, p1,
p2): every image gets its own camera's intrinsics and distortion. COLMAP
stores world-to-camera poses (cam_from_world) in the OpenCV camera frame (x
right, y down, z forward); they become NeRF camera-to-world matrices (camera
looks down -z, +y up) by inverting and negating the y and z axes. Poses,
points and lens.json stay in the model's frame and units (scene_scale 1),
or go to the run's frame (Config.capture_frame, capture.resolve_frame).

Splits: images sorted by name, every Config.llffhold-th (0, 8, ...) is test
and val, the rest train. near/far and box: from the model's 3D points as
for transforms.json (capture.bounds_from_points), else from the cameras.

Every image of the model must be registered and every photo in images/ must
be in the model: otherwise a DataError names the image (never a silent
skip). Images of the model whose photo is not on disk (the file read at
Config.factor: images_N/x where it exists, else images/x) are counted and
named in a DataError; with Config.skip_missing_images they are left out as
if the model did not hold them (the split is over the others; lens.json may
still name them). Photos are read as stored, unless turning one by its EXIF
orientation makes it fit its camera (capture.load_capture_image).
"""

import os
from typing import Any

import numpy as np

from nerfocus_jax.datasets import base
from nerfocus_jax.datasets import capture
from nerfocus_jax.datasets import exif

# Parameter layouts of the supported COLMAP camera models:
# fx, fy, cx, cy, (k1, k2, p1, p2, k3) from COLMAP's params.
CAMERA_MODELS = (
  'SIMPLE_PINHOLE',
  'PINHOLE',
  'SIMPLE_RADIAL',
  'RADIAL',
  'OPENCV',
)
# COLMAP's optional training lenses file (the LLFF layout's lens.json).
LENS_FILE = 'lens.json'
# OpenCV camera axes (x right, y down, z forward) to NeRF (x right, y up,
# z back).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0])


def find_model_dir(data_dir: str) -> str:
  """sparse/0/ (or sparse/) of a scene folder, whichever holds a model."""
  base.require_dir(data_dir, 'scene folder')
  for sub in (os.path.join('sparse', '0'), 'sparse'):
    folder = os.path.join(data_dir, sub)
    for ext in ('.bin', '.txt'):
      if os.path.isfile(os.path.join(folder, 'cameras' + ext)):
        return folder
  raise base.DataError(
    f'{os.path.join(data_dir, "sparse", "0")}: no COLMAP model found '
    '(cameras/images/points3D .bin or .txt)'
  )


def _model_file(model_dir: str, stem: str) -> str:
  """The .bin or .txt file of the model, for messages."""
  for ext in ('.bin', '.txt'):
    path = os.path.join(model_dir, stem + ext)
    if os.path.isfile(path):
      return path
  return os.path.join(model_dir, stem + '.bin')


def camera_params(
  model: str, params: np.ndarray, where: str
) -> tuple[np.ndarray, np.ndarray]:
  """Intrinsics and distortion of a COLMAP camera.

  Args:
    model: COLMAP model name, e.g. 'OPENCV'.
    params: its parameter vector.
    where: file and camera, for messages.

  Returns:
    [4] (fx, fy, cx, cy) and [5] (k1, k2, p1, p2, k3), float64.

  Raises:
    DataError: an unsupported model or a wrong parameter count.
  """
  counts = {
    'SIMPLE_PINHOLE': 3,
    'PINHOLE': 4,
    'SIMPLE_RADIAL': 4,
    'RADIAL': 5,
    'OPENCV': 8,
  }
  if model not in counts:
    raise base.DataError(
      f'{where} has camera model {model}, which this loader does not handle '
      f'(supported: {", ".join(CAMERA_MODELS)}; undistort the images with '
      'colmap image_undistorter to get PINHOLE cameras)'
    )
  p = np.asarray(params, np.float64)
  if p.shape != (counts[model],):
    raise base.DataError(
      f'{where}: {model} needs {counts[model]} parameters, got {p.size}'
    )
  dist = np.zeros(5)
  if model == 'SIMPLE_PINHOLE':
    intr = [p[0], p[0], p[1], p[2]]
  elif model == 'PINHOLE':
    intr = list(p)
  elif model == 'SIMPLE_RADIAL':
    intr, dist[0] = [p[0], p[0], p[1], p[2]], p[3]
  elif model == 'RADIAL':
    intr, dist[:2] = [p[0], p[0], p[1], p[2]], p[3:5]
  else:
    intr, dist[:4] = list(p[:4]), p[4:8]
  intr = np.asarray(intr, np.float64)
  if not np.all(np.isfinite(p)) or intr[0] <= 0 or intr[1] <= 0:
    raise base.DataError(f'{where}: non-finite or non-positive parameters')
  return intr, dist


def cam_from_world_to_c2w(
  rotation: np.ndarray, translation: np.ndarray
) -> np.ndarray:
  """A COLMAP world-to-camera pose (OpenCV axes) as a NeRF c2w matrix.

  Args:
    rotation: [3, 3] R of x_cam = R x_world + t.
    translation: [3] t.

  Returns:
    [3, 4] float64 camera-to-world matrix, camera looking down -z, +y up.
  """
  rot = np.asarray(rotation, np.float64)
  centre = -rot.T @ np.asarray(translation, np.float64)
  return np.concatenate([rot.T @ _CV_TO_GL, centre[:, None]], axis=1)


def _read_reconstruction(model_dir: str) -> Any:
  """pycolmap.Reconstruction of a model folder, errors as DataError."""
  try:
    import pycolmap  # noqa: PLC0415 (optional dependency, the colmap extra)
  except ImportError:
    raise base.DataError(
      f'{model_dir}: reading a COLMAP model needs pycolmap (pip install -e '
      "'.[colmap]')"
    ) from None
  try:
    return pycolmap.Reconstruction(model_dir)
  except Exception as e:  # pycolmap raises RuntimeError/ValueError variants.
    msg = str(e).strip().splitlines()
    raise base.DataError(
      f'{model_dir}: unreadable COLMAP model ({msg[0] if msg else e!r})'
    ) from e


def _pose_of(image: Any) -> Any:
  """cam_from_world of a pycolmap Image (a method from pycolmap 3.12 on)."""
  pose = image.cam_from_world
  return pose() if callable(pose) else pose


def _is_registered(image: Any) -> bool:
  """Whether a pycolmap Image has a pose (has_pose, or registered before)."""
  if hasattr(image, 'has_pose'):
    has_pose = image.has_pose
    return bool(has_pose() if callable(has_pose) else has_pose)
  return bool(getattr(image, 'registered', True))


def _model_name(camera: Any) -> str:
  """A pycolmap Camera's model name, e.g. 'OPENCV'."""
  model = camera.model
  return getattr(model, 'name', None) or str(camera.model_name)


def _registered_images(rec: Any, images_file: str) -> list[Any]:
  """The model's images sorted by name; DataError unless all have a pose.

  Args:
    rec: the pycolmap.Reconstruction.
    images_file: the model's images.bin / .txt, for messages.

  Returns:
    [R] pycolmap Images, sorted by name.
  """
  images = sorted(rec.images.values(), key=lambda im: im.name)
  if not images:
    raise base.DataError(f'{images_file}: the model has no images')
  for im in images:
    if not _is_registered(im):
      raise base.DataError(
        f'{images_file}: image {im.name} (id {im.image_id}) is '
        'unregistered (no pose): remove it from the model or re-run the '
        'mapper'
      )
  return images


def _check_photos_in_model(data_dir: str, model_dir: str, in_model: set[str]):
  """Raises DataError for a photo in images/ that the model does not hold.

  Args:
    data_dir: scene folder.
    model_dir: the model's folder, for messages.
    in_model: the names of the model's images.
  """
  image_dir = os.path.join(data_dir, 'images')
  if not os.path.isdir(image_dir):
    # Only images_N/ shipped: present_photos checked the files read.
    return
  for name in base.list_images(image_dir):
    if name not in in_model:
      raise base.DataError(
        f'{os.path.join(image_dir, name)}: not in the COLMAP model '
        f'{model_dir} (unregistered image): remove the photo or '
        're-run the mapper'
      )


def _image_cameras(
  rec: Any, images: list[Any], cameras_file: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, int]]]:
  """Every image's pose and camera, at full size.

  Args:
    rec: the pycolmap.Reconstruction.
    images: [R] its pycolmap Images.
    cameras_file: the model's cameras.bin / .txt, for messages.

  Returns:
    [R, 3, 4] NeRF camera-to-world matrices, [R, 4] intrinsics (fx, fy, cx,
    cy) in pixels and [R, 5] distortion (k1, k2, p1, p2, k3), float64, and
    [R] (width, height) of each image's camera.
  """
  c2ws, intrinsics, distortion, sizes = [], [], [], []
  for im in images:
    camera = rec.cameras[im.camera_id]
    intr, dist = camera_params(
      _model_name(camera),
      np.asarray(camera.params),
      f'{cameras_file}: camera {im.camera_id} (image {im.name})',
    )
    pose = _pose_of(im)
    c2ws.append(
      cam_from_world_to_c2w(
        pose.rotation.matrix(), np.asarray(pose.translation)
      )
    )
    intrinsics.append(intr)
    distortion.append(dist)
    sizes.append((int(camera.width), int(camera.height)))
  return np.stack(c2ws), np.stack(intrinsics), np.stack(distortion), sizes


class Colmap(capture.CaptureDataset):
  """A COLMAP sparse model and images/ (see the module docstring).

  Attributes (besides Dataset's): intrinsics [N, 4], distortion [N, 5] or
  None, render_intrinsics [4], camera_ids [N] (COLMAP camera of each image),
  bounds (capture.SceneBounds), model_dir, all_camtoworlds [R, 3, 4] (the
  pose of every image with a photo, for spiral_path).
  """

  def _load(self, config: Any):
    capture.reject_ndc(config)
    self.model_dir = find_model_dir(self.data_dir)
    rec = _read_reconstruction(self.model_dir)
    images_file = _model_file(self.model_dir, 'images')
    cameras_file = _model_file(self.model_dir, 'cameras')
    images = _registered_images(rec, images_file)
    in_model = {im.name for im in images}
    factor = max(int(config.factor), 1)
    present = capture.present_photos(
      [[self._photo_path(im.name, factor)[0]] for im in images],
      images_file,
      config.skip_missing_images,
    )
    images = [images[i] for i in present]
    _check_photos_in_model(self.data_dir, self.model_dir, in_model)
    c2ws, intrinsics, distortion, sizes = _image_cameras(
      rec, images, cameras_file
    )
    base.check_poses(c2ws, images_file, [f'image {im.name}' for im in images])
    indices = base.holdout_indices(
      len(images), config.llffhold, self.split, self.model_dir
    )
    indices = indices[self._kept(indices.size)]
    self.images = self._load_photos(
      images, sizes, indices, factor, cameras_file, config.white_bkgd
    )
    self.names = [images[i].name for i in indices]
    self.exif_focal_length_mm = exif.focal_length_mm(
      os.path.join(self.data_dir, 'images', self.names[0])
    )
    self.camera_ids = np.array([images[i].camera_id for i in indices])
    points = np.array([p.xyz for p in rec.points3D.values()], np.float64)
    c2ws, points = self._frame_capture(config, c2ws, points, self.model_dir)
    self._set_cameras(c2ws, intrinsics, distortion, indices, factor)
    self.bounds = capture.scene_bounds(
      c2ws, intrinsics, sizes[0], points, self.model_dir
    )
    self.near, self.far = self.bounds.near, self.bounds.far
    lens_path = os.path.join(self.data_dir, LENS_FILE)
    if os.path.isfile(lens_path):
      self.lens_apertures, self.lens_focus_dists = self._framed_lenses(
        *base.parse_lens_file(
          lens_path,
          in_model,
          self.names,
          allow_unknown_focus=config.learn_focus,
        )
      )

  def _photo_path(self, name: str, factor: int) -> tuple[str, int]:
    """The file of a model image read at factor (capture.factor_path)."""
    return capture.factor_path(
      self.data_dir, os.path.join('images', name), factor
    )

  def _load_photos(
    self,
    images: list[Any],
    sizes: list[tuple[int, int]],
    indices: np.ndarray,
    factor: int,
    cameras_file: str,
    white_bkgd: bool,
  ) -> np.ndarray:
    """The split's photos from images/ (or images_N/), at the loaded size.

    Args:
      images: [R] the pycolmap Images loaded (those with a photo on disk),
        sorted by name.
      sizes: [R] (width, height) of each image's camera at full size.
      indices: [N] int indices of the split's images.
      factor: downsampling factor the images are loaded at (>= 1).
      cameras_file: the model's cameras.bin / .txt, for messages.
      white_bkgd: composite RGBA photos on white (else black).

    Returns:
      [N, H, W, 3] float32 images in [0, 1].
    """
    loaded, paths = [], []
    for i in indices:
      path, todo = self._photo_path(images[i].name, factor)
      where = f'{cameras_file} camera {images[i].camera_id} ({images[i].name})'
      loaded.append(
        capture.load_capture_image(
          path, todo, factor, sizes[i], where, white_bkgd
        )
      )
      paths.append(path)
    return base.stack_same_size(loaded, paths)
