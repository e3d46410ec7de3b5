"""The shared base of the scene loaders: errors, image I/O, rays, Dataset.

Conventions and file layouts are fixed by docs/conventions.md. A loader
(one module per layout in this package) returns one Dataset holding the
split's images, cameras and full-image rays (unnormalised directions, so t is
depth), and for the train split the whole P-training kernel bank
(blurred_images[k] is the bank's k-th kernel applied to every image), so one
object serves every kernel variant.

What only the capture layouts (transforms.json, COLMAP) share, their bounds
and render path, is in capture.py.

Every problem with the files on disk raises DataError with a one-line message
naming the file and the problem.
"""

from collections.abc import Collection
from collections.abc import Sequence
import dataclasses
import os
from typing import Any
from typing import Optional

import imageio.v3 as iio
import numpy as np

from nerfocus_jax import blur
from nerfocus_jax import camera_utils
from nerfocus_jax import utils

SPLITS = ('train', 'val', 'test')
IMAGE_EXTENSIONS = ('.png', '.jpg', '.jpeg')
# The metric near plane of mip-NeRF's NDC warp (LLFF scenes are rescaled so
# that the nearest bound is at 1 / 0.75).
NDC_NEAR = 1.0
# A rotation whose |det| is below this is treated as singular.
SINGULAR_DET = 1e-6


class DataError(ValueError):
  """A scene file is missing or malformed; the message names the file."""


# ----------------------------------------------------------------------------
# Small file helpers.


def require_dir(path: str, what: str = 'folder') -> None:
  """Raises DataError unless path is a directory."""
  if not os.path.isdir(path):
    raise DataError(f'{path}: {what} not found')


def load_json(path: str) -> Any:
  """utils.load_json with its errors turned into DataError."""
  try:
    return utils.load_json(path)
  except (FileNotFoundError, ValueError) as e:
    raise DataError(str(e).splitlines()[0]) from e


def load_frames_json(
  path: str, matrix_shapes: tuple[tuple[int, int], ...] = ((4, 4),)
) -> dict[str, Any]:
  """Reads a transforms-style JSON object and checks its frames.

  Every frame must be an object with "file_path" and a numeric
  "transform_matrix" of one of matrix_shapes.

  Args:
    path: the JSON file.
    matrix_shapes: the accepted transform_matrix shapes.

  Returns:
    The parsed object.
  """
  meta = load_json(path)
  if not isinstance(meta, dict):
    raise DataError(
      f'{path}: expected a JSON object, got {type(meta).__name__}'
    )
  frames = meta.get('frames')
  if frames is None:
    raise DataError(f'{path}: missing "frames"')
  if not isinstance(frames, list) or not frames:
    raise DataError(f'{path}: "frames" must be a non-empty list')
  for i, frame in enumerate(frames):
    if not isinstance(frame, dict):
      raise DataError(f'{path}: frame {i} is not an object')
    for key in ('file_path', 'transform_matrix'):
      if key not in frame:
        raise DataError(f'{path}: frame {i} is missing "{key}"')
    try:
      mat = np.array(frame['transform_matrix'], dtype=np.float64)
    except (TypeError, ValueError):
      raise DataError(
        f'{path}: frame {i} "transform_matrix" is not a numeric matrix'
      ) from None
    if mat.shape not in matrix_shapes:
      raise DataError(
        f'{path}: frame {i} "transform_matrix" must be 4x4, got shape '
        f'{mat.shape}'
      )
  return meta


def load_image(path: str) -> np.ndarray:
  """Reads an image as float32 [H, W, C] in [0, 1] (C = 3 or 4)."""
  if not os.path.isfile(path):
    raise DataError(f'{path}: image file not found')
  try:
    img = iio.imread(path)
  except Exception as e:  # imageio raises many types for unreadable files.
    msg = str(e).splitlines()[0] if str(e) else type(e).__name__
    raise DataError(f'{path}: unreadable image ({msg})') from e
  if np.issubdtype(img.dtype, np.integer):
    img = img.astype(np.float32) / np.float32(np.iinfo(img.dtype).max)
  else:
    img = img.astype(np.float32)
  if img.ndim == 2:
    img = img[..., None]
  if img.ndim != 3 or img.shape[-1] not in (1, 2, 3, 4):
    raise DataError(f'{path}: unsupported image shape {img.shape}')
  if img.shape[-1] in (1, 2):
    # Grey (+ alpha): replicate the grey channel.
    img = np.concatenate([np.repeat(img[..., :1], 3, -1), img[..., 1:]], -1)
  return img


def to_rgb(img: np.ndarray, white_bkgd: bool) -> np.ndarray:
  """Composites RGBA on white or black; RGB passes through."""
  if img.shape[-1] == 4:
    rgb, alpha = img[..., :3], img[..., 3:]
    return rgb * alpha + (1.0 - alpha) * float(white_bkgd)
  return img[..., :3]


def downsample(img: np.ndarray, factor: int) -> np.ndarray:
  """Area-average downsampling by an integer factor (crops the remainder)."""
  if factor <= 1:
    return img
  h, w = img.shape[0] // factor, img.shape[1] // factor
  img = img[: h * factor, : w * factor]
  return img.reshape((h, factor, w, factor) + img.shape[2:]).mean((1, 3))


def stack_same_size(images: list[np.ndarray], paths: list[str]) -> np.ndarray:
  """Stacks images, raising DataError on the first size mismatch."""
  if not images:
    raise DataError('no images to load')
  ref = images[0].shape[:2]
  for img, path in zip(images, paths, strict=True):
    if img.shape[:2] != ref:
      raise DataError(
        f'{path}: image size {img.shape[1]}x{img.shape[0]} differs from '
        f'{ref[1]}x{ref[0]} of {paths[0]}'
      )
  return np.stack(images).astype(np.float32)


def check_poses(c2ws: np.ndarray, path: str, labels: list[str]):
  """Raises DataError for non-finite or singular camera-to-world matrices."""
  for c2w, label in zip(c2ws, labels, strict=True):
    if not np.all(np.isfinite(c2w)):
      raise DataError(f'{path}: non-finite pose for {label}')
    if abs(np.linalg.det(c2w[:3, :3])) < SINGULAR_DET:
      raise DataError(f'{path}: singular rotation in the pose for {label}')


def positive_float(
  value: Any, path: str, what: str, allow_zero: bool = False
) -> float:
  """Returns value as a float, or raises DataError unless > 0 (or >= 0)."""
  try:
    x = float(value)
  except (TypeError, ValueError):
    raise DataError(f'{path}: {what} must be a number, got {value!r}') from None
  if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
    bound = '>= 0' if allow_zero else '> 0'
    raise DataError(f'{path}: {what} must be finite and {bound}, got {x}')
  return x


def list_images(folder: str) -> list[str]:
  """Sorted image file names in a folder (the LLFF order)."""
  require_dir(folder, 'image folder')
  names = sorted(
    f
    for f in os.listdir(folder)
    if f.lower().endswith(IMAGE_EXTENSIONS) and not f.startswith('.')
  )
  if not names:
    raise DataError(f'{folder}: no images ({"/".join(IMAGE_EXTENSIONS)})')
  return names


def holdout_indices(
  num: int, llffhold: int, split: str, where: str
) -> np.ndarray:
  """Every llffhold-th image (0, llffhold, ...) is test and val, as LLFF.

  Args:
    num: number of images in the scene.
    llffhold: Config.llffhold (>= 1).
    split: 'train', 'val' or 'test'.
    where: the scene file or folder, for messages.

  Returns:
    [M] int indices of the split's images.

  Raises:
    DataError: the split would be empty.
  """
  if llffhold < 1:
    raise ValueError(f'Config.llffhold must be >= 1, got {llffhold}')
  all_indices = np.arange(num)
  i_test = all_indices[::llffhold]
  indices = i_test if split != 'train' else np.setdiff1d(all_indices, i_test)
  if indices.size == 0:
    raise DataError(
      f'{where}: the {split} split is empty ({num} images, llffhold={llffhold})'
    )
  return indices


# ----------------------------------------------------------------------------
# Rays.


def make_rays(
  camtoworlds: np.ndarray,
  height: int,
  width: int,
  focal: float,
  near: float,
  far: float,
  use_ndc: bool = False,
  ndc_near: float = NDC_NEAR,
  aperture: Any = 0.0,
  focus_dist: Any = None,
  pixtocams: Optional[np.ndarray] = None,
  distortion: Optional[np.ndarray] = None,
) -> utils.Rays:
  """Full-image rays for a batch of cameras, with the dataset's conventions.

  Args:
    camtoworlds: [N, 3, 4] camera-to-world matrices (for NDC: in the
      recentred, rescaled frame of the LLFF loader).
    height: image height, pixels.
    width: image width, pixels.
    focal: focal length, pixels.
    near: near bound on t (NDC: on the NDC parameter, 0).
    far: far bound on t (NDC: 1).
    use_ndc: convert the rays to mip-NeRF's NDC.
    ndc_near: metric near plane of the NDC warp.
    aperture: scalar or [N] thin-lens aperture diameters, world units.
    focus_dist: scalar or [N] focus distances, world units; None: far (a
      placeholder while the lens is off).
    pixtocams: optional [3, 3] or [N, 3, 3] inverse intrinsics of each
      camera (its own fx, fy, cx, cy); None: focal, centred, square pixels.
      Not with use_ndc.
    distortion: optional [5] or [N, 5] OPENCV coefficients (k1, k2, p1, p2,
      k3) of each camera (camera_utils.radial_tangential_undistort).

  Returns:
    Rays of float32 numpy arrays with batch shape [N, height, width].
  """
  c2w = np.asarray(camtoworlds, dtype=np.float32)
  if c2w.ndim != 3 or c2w.shape[1:] not in ((3, 4), (4, 4)):
    raise ValueError(f'camtoworlds must be [N, 3, 4], got {c2w.shape}')
  c2w = c2w[:, :3, :4]
  if use_ndc and (pixtocams is not None or distortion is not None):
    raise ValueError('NDC rays need a centred pinhole camera (focal only)')
  origins, directions, viewdirs, radii = camera_utils.image_rays(
    c2w, focal, width, height, pixtocams=pixtocams, distortion=distortion
  )
  if use_ndc:
    origins, directions = camera_utils.convert_to_ndc(
      origins, directions, focal, width, height, near=ndc_near
    )
    radii = camera_utils.ndc_radii(origins)
  batch = origins.shape[:-1]

  def per_ray(value):
    value = np.asarray(value, dtype=np.float32)
    if value.ndim == 1:
      value = value[:, None, None, None]
    return np.broadcast_to(value, batch + (1,)).astype(np.float32)

  focus_dist = far if focus_dist is None else focus_dist
  return utils.Rays(
    origins=origins.astype(np.float32),
    directions=directions.astype(np.float32),
    viewdirs=viewdirs.astype(np.float32),
    radii=radii.astype(np.float32),
    near=per_ray(near),
    far=per_ray(far),
    aperture=per_ray(aperture),
    focus_dist=per_ray(focus_dist),
    ndc_near=per_ray(ndc_near if use_ndc else 0.0),
    ndc_focal=per_ray(2.0 * focal / width if use_ndc else 0.0),
  )


# ----------------------------------------------------------------------------
# Datasets.


@dataclasses.dataclass
class DefocusSet:
  """Physically rendered defocus ground truth: images with their lens values.

  Attributes:
    names: [M] image basenames.
    images: [M, H, W, 3] float32 images in [0, 1].
    rays: Rays with batch [M, H, W], aperture and focus_dist set per frame
      (scaled scene units).
    apertures: [M] aperture diameters, scaled scene units.
    focus_dists: [M] focus distances, scaled scene units.
    apertures_file: [M] apertures as written in the file.
    focus_dists_file: [M] focus distances as written in the file.
    pose_indices: [M] int: LLFF row of poses_bounds.npy; Blender index of the
      matching test frame (the frame's "test_index", else the test frame with
      the same matrix, else -1).
    camtoworlds: [M, 3, 4] camera-to-world matrices (scene frame).
    height: image height, pixels.
    width: image width, pixels.
    focal: focal length, pixels.
    scene_scale: factor applied to the file's world units.
  """

  names: list[str]
  images: np.ndarray
  rays: utils.Rays
  apertures: np.ndarray
  focus_dists: np.ndarray
  apertures_file: np.ndarray
  focus_dists_file: np.ndarray
  pose_indices: np.ndarray
  camtoworlds: np.ndarray
  height: int
  width: int
  focal: float
  scene_scale: float


class Dataset:
  """One split of a scene: images, cameras, rays and the blurred-image bank.

  Attributes:
    split: 'train', 'val' or 'test'.
    names: [N] image basenames.
    images: [N, H, W, 3] float32 in [0, 1].
    height: image height, pixels.
    width: image width, pixels.
    focal: focal length, pixels (loaders with per-image intrinsics: fx of
      render_intrinsics).
    pixtocams: [3, 3] float32 inverse intrinsics, or [N, 3, 3], one per image
      (loaders with per-image intrinsics).
    intrinsics: [N, 4] float32 (fx, fy, cx, cy) per image, pixels, or None
      (one centred camera of focal length focal).
    distortion: [N, 5] float32 OPENCV (k1, k2, p1, p2, k3) per image, or
      None (no distortion).
    render_intrinsics: [4] float32 (fx, fy, cx, cy) of the camera that
      make_rays and pose_rays use for new poses (undistorted), or None
      (focal, centred).
    camtoworlds: [N, 3, 4] float32 camera-to-world matrices (scene frame).
    near: near bound on t (NDC: 0).
    far: far bound on t (NDC: 1).
    use_ndc: whether the rays are in NDC.
    scene_scale: factor by which the loader scaled the file's world units.
    depths: [N, H, W] float32 z-depths (scaled units, NaN where a frame has
      none) or None.
    rays: Rays of numpy arrays with batch shape [N, H, W].
    blur_kernel_sizes: [K] kernel sizes of the bank, pixels.
    blur_kernel_shape: 'gaussian' or 'disk'.
    kernel_variances: [K] float32 per-axis kernel variances, px^2.
    blurred_images: [K, N, H, W, 3] float32 (train split), else None.
    masks: [N, H, W] float32 per-image masks in [0, 1] (1 = train on the
      pixel, 0 = ignore it; train_utils.mask_loss_weights), or None (every
      pixel trains). Set by loaders whose layout has masks.
    exif_focal_length_mm: the EXIF FocalLength (mm) of the split's first
      photo, whose camera new poses use, or None (no EXIF; Blender layout).
    num_split_images: number of images in the whole split (also those an
      image_shard left out).
    image_indices: [N] index of each loaded image within the whole split.
  """

  def __init__(
    self,
    split: str,
    config: Any,
    image_shard: Optional[tuple[Sequence[int], int]] = None,
  ):
    """Loads a split of the scene at config.data_dir.

    Args:
      split: 'train', 'val' or 'test'.
      config: a configs.Config.
      image_shard: (blocks, num_blocks) to read only the images i of the split
        with i % num_blocks in blocks (one process's share of a data-parallel
        run); None reads every image.

    Raises:
      DataError: a scene file is missing or malformed, or the shard is empty.
    """
    if split not in SPLITS:
      raise ValueError(f'split must be one of {SPLITS}, got {split!r}')
    self._image_shard = image_shard
    self.num_split_images = 0
    self.image_indices = None
    self.split = split
    self.data_dir = config.data_dir
    self.use_ndc = False
    self.scene_scale = 1.0
    self.depths = None
    self.lens_apertures = None
    self.lens_focus_dists = None
    self.intrinsics = None
    self.distortion = None
    self.render_intrinsics = None
    self.masks = None
    self.exif_focal_length_mm = None
    self._load(config)
    if not config.use_image_lens:
      self.lens_apertures = self.lens_focus_dists = None
    self.images = np.asarray(self.images, dtype=np.float32)
    self.camtoworlds = np.asarray(self.camtoworlds, dtype=np.float32)
    self.height, self.width = self.images.shape[1:3]
    self.near, self.far = float(self.near), float(self.far)
    if self.intrinsics is None:
      self.focal = float(self.focal)
      self.pixtocams = camera_utils.get_pixtocam(
        self.focal, self.width, self.height
      ).astype(np.float32)
    else:
      # Per-image cameras (transforms.json, COLMAP).
      self.intrinsics = np.asarray(self.intrinsics, np.float32)
      if self.render_intrinsics is None:
        self.render_intrinsics = self.intrinsics[0]
      self.render_intrinsics = np.asarray(self.render_intrinsics, np.float32)
      self.focal = float(self.render_intrinsics[0])
      self.pixtocams = camera_utils.intrinsics_to_pixtocams(
        *self.intrinsics.T.astype(np.float64)
      ).astype(np.float32)
      if self.distortion is not None:
        self.distortion = np.asarray(self.distortion, np.float32)
    self.rays = self._image_rays()
    self.blur_kernel_sizes = tuple(int(s) for s in config.blur_kernel_sizes)
    self.blur_kernel_shape = config.blur_kernel_shape
    self.kernel_variances = blur.kernel_variances(
      self.blur_kernel_sizes, self.blur_kernel_shape
    )
    self.blurred_images = None
    if split == 'train':
      self.blurred_images = blur.blur_image_stack(
        self.images, self.blur_kernel_sizes, self.blur_kernel_shape
      )

  def _load(self, config: Any):
    """Sets names, images, camtoworlds, focal, near, far (subclasses)."""
    raise NotImplementedError

  def _kept(self, num_images: int) -> np.ndarray:
    """Indices of the split's images to read, given how many it has."""
    self.num_split_images = num_images
    indices = np.arange(num_images)
    if self._image_shard is not None:
      blocks, num_blocks = self._image_shard
      indices = indices[np.isin(indices % num_blocks, list(blocks))]
      if indices.size == 0:
        raise DataError(
          f'{self.data_dir}: the {self.split} split has {num_images} images, '
          f'too few to give one to each of {num_blocks} devices'
        )
    self.image_indices = indices
    return indices

  def _image_rays(self) -> utils.Rays:
    """The images' rays, through each image's lens where it has one.

    Images photographed with a known thin lens (lens_apertures > 0) get rays
    that carry that lens, so training renders them defocused; the others are
    pinholes (aperture 0), as are all images with Config.use_image_lens False.
    """
    cameras = {}
    if self.intrinsics is not None:
      # Each image through its own camera (intrinsics and distortion).
      cameras = {'pixtocams': self.pixtocams, 'distortion': self.distortion}
    if self.lens_apertures is None:
      return self.make_rays(self.camtoworlds, **cameras)
    # Unknown focus distances (learn_focus) get a placeholder the train step
    # replaces.
    known = (self.lens_apertures > 0) & np.isfinite(self.lens_focus_dists)
    focus = np.where(known, self.lens_focus_dists, self.far).astype(np.float32)
    return self.make_rays(
      self.camtoworlds,
      aperture=self.lens_apertures,
      focus_dist=focus,
      **cameras,
    )

  @property
  def size(self) -> int:
    """Number of images."""
    return self.images.shape[0]

  def make_rays(self, camtoworlds: np.ndarray, **lens: Any) -> utils.Rays:
    """Full-image rays for [N, 3, 4] cameras with this dataset's settings.

    New poses get the render camera (render_intrinsics, no distortion) where
    the loader has per-image intrinsics.

    Args:
      camtoworlds: [N, 3, 4] camera-to-world matrices, scene frame.
      **lens: optional aperture / focus_dist (see the module's make_rays),
        and pixtocams / distortion to override the render camera.

    Returns:
      Rays with batch shape [N, H, W].
    """
    if self.render_intrinsics is not None and 'pixtocams' not in lens:
      lens['pixtocams'] = camera_utils.intrinsics_to_pixtocams(
        *self.render_intrinsics.astype(np.float64)
      ).astype(np.float32)
    return make_rays(
      camtoworlds,
      self.height,
      self.width,
      self.focal,
      self.near,
      self.far,
      use_ndc=self.use_ndc,
      **lens,
    )

  def pose_rays(self, c2w: np.ndarray, **lens: Any) -> utils.Rays:
    """Rays of one [3, 4] pose (batch [H, W]) or of [N, 3, 4] poses."""
    c2w = np.asarray(c2w)
    if c2w.ndim == 2:
      rays = self.make_rays(c2w[None], **lens)
      return utils.rays_reshape(rays, (self.height, self.width))
    return self.make_rays(c2w, **lens)


def make_defocus_set(
  names: list[str],
  images: np.ndarray,
  c2ws: np.ndarray,
  focal: float,
  apertures_file: np.ndarray,
  focus_dists_file: np.ndarray,
  pose_indices: np.ndarray,
  scene_scale: float,
  near: float,
  far: float,
  use_ndc: bool,
) -> DefocusSet:
  """Builds a DefocusSet, scaling the file's lens values by scene_scale."""
  apertures = (apertures_file * scene_scale).astype(np.float32)
  focus_dists = (focus_dists_file * scene_scale).astype(np.float32)
  height, width = images.shape[1:3]
  rays = make_rays(
    c2ws,
    height,
    width,
    focal,
    near,
    far,
    use_ndc=use_ndc,
    aperture=apertures,
    focus_dist=focus_dists,
  )
  return DefocusSet(
    names=names,
    images=images.astype(np.float32),
    rays=rays,
    apertures=apertures,
    focus_dists=focus_dists,
    apertures_file=np.asarray(apertures_file, np.float32),
    focus_dists_file=np.asarray(focus_dists_file, np.float32),
    pose_indices=np.asarray(pose_indices, np.int64),
    camtoworlds=np.asarray(c2ws, np.float32),
    height=int(height),
    width=int(width),
    focal=float(focal),
    scene_scale=float(scene_scale),
  )


def parse_lenses(
  lenses: list[Any],
  path: str,
  labels: list[str],
  allow_unknown_focus: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
  """Per-image lens settings; None entries are pinholes.

  Args:
    lenses: one {"aperture", "focus_distance"} dict or None per image.
    path: the file they come from (for messages).
    labels: one label per image (for messages).
    allow_unknown_focus: accept lenses without "focus_distance"
      (Config.learn_focus).

  Returns:
    apertures [N] (0 for pinholes) and focus distances [N] (0 for pinholes,
    NaN where "focus_distance" is omitted or null: unknown, see
    Config.learn_focus), float32, in the file's units.
  """
  apertures = np.zeros(len(lenses), np.float32)
  focus = np.zeros(len(lenses), np.float32)
  for i, (lens, label) in enumerate(zip(lenses, labels, strict=True)):
    if lens is None:
      continue
    if not isinstance(lens, dict):
      raise DataError(f'{path}: {label} "lens" must be an object')
    if 'aperture' not in lens:
      raise DataError(f'{path}: {label} "lens" is missing "aperture"')
    apertures[i] = positive_float(
      lens['aperture'], path, f'{label} aperture', allow_zero=True
    )
    if lens.get('focus_distance') is None:
      if not allow_unknown_focus:
        raise DataError(
          f'{path}: {label} "lens" is missing "focus_distance" (record it, '
          'or set Config.learn_focus = True to learn it)'
        )
      focus[i] = np.nan
      continue
    focus[i] = positive_float(
      lens['focus_distance'], path, f'{label} focus_distance'
    )
  return apertures, focus


def parse_lens_file(
  path: str,
  known_names: Collection[str],
  names: list[str],
  allow_unknown_focus: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
  """Per-image lens settings from a lens.json (LLFF and COLMAP layouts).

  Args:
    path: the JSON file: an object mapping image names to {"aperture",
      "focus_distance"}; the images it omits are pinholes.
    known_names: every image name of the scene (the file may name no other).
    names: the split's image names, in order.
    allow_unknown_focus: accept lenses without "focus_distance"
      (Config.learn_focus).

  Returns:
    apertures [N] and focus distances [N] of the split's images, float32, in
    the file's units (see parse_lenses).

  Raises:
    DataError: the file is not such an object or names an unknown image.
  """
  mapping = load_json(path)
  if not isinstance(mapping, dict):
    raise DataError(
      f'{path}: expected an object mapping image names to '
      '{"aperture", "focus_distance"}'
    )
  unknown = sorted(set(mapping) - set(known_names))
  if unknown:
    raise DataError(f'{path}: no image named {unknown[0]!r}')
  return parse_lenses(
    [mapping.get(n) for n in names],
    path,
    list(names),
    allow_unknown_focus=allow_unknown_focus,
  )
