"""Scene loaders (Blender and LLFF layouts) and the defocus ground truth.

Conventions and file layouts are fixed by shared/LENS_AND_DATA.md. A loader
returns one Dataset holding the split's images, cameras and full-image rays
(unnormalised directions, so t is depth), and for the train split the whole
P-training kernel bank (blurred_images[k] is the bank's k-th kernel applied to
every image), so one object serves every kernel variant.

Every problem with the files on disk raises DataError with a one-line message
naming the file and the problem.
"""

from collections.abc import Callable
from collections.abc import Sequence
import dataclasses
import json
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
# LLFF: optional per-image lens settings of the photos (training from
# defocused photos), {"image name": {"aperture": A, "focus_distance": l}}.
LLFF_LENS_FILE = 'lens.json'
# mip-NeRF's LLFF rescale: scale = 1 / (min bound * LLFF_BOUND_FACTOR).
LLFF_BOUND_FACTOR = 0.75
# A rotation whose |det| is below this is treated as singular.
_SINGULAR_DET = 1e-6


class DataError(ValueError):
  """A scene file is missing or malformed; the message names the file."""


# ----------------------------------------------------------------------------
# Small file helpers.


def _require_dir(path: str, what: str = 'folder') -> None:
  if not os.path.isdir(path):
    raise DataError(f'{path}: {what} not found')


def _load_json(path: str) -> Any:
  """utils.load_json with its errors turned into DataError."""
  try:
    return utils.load_json(path)
  except (FileNotFoundError, ValueError) as e:
    raise DataError(str(e).splitlines()[0]) from e


def _load_image(path: str) -> np.ndarray:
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


def _to_rgb(img: np.ndarray, white_bkgd: bool) -> np.ndarray:
  """Composites RGBA on white or black; RGB passes through."""
  if img.shape[-1] == 4:
    rgb, alpha = img[..., :3], img[..., 3:]
    return rgb * alpha + (1.0 - alpha) * float(white_bkgd)
  return img[..., :3]


def _downsample(img: np.ndarray, factor: int) -> np.ndarray:
  """Area-average downsampling by an integer factor (crops the remainder)."""
  if factor <= 1:
    return img
  h, w = img.shape[0] // factor, img.shape[1] // factor
  img = img[: h * factor, : w * factor]
  return img.reshape((h, factor, w, factor) + img.shape[2:]).mean((1, 3))


def _stack_same_size(images: list[np.ndarray], paths: list[str]) -> np.ndarray:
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


def _check_poses(c2ws: np.ndarray, path: str, labels: list[str]):
  """Raises DataError for non-finite or singular camera-to-world matrices."""
  for c2w, label in zip(c2ws, labels, strict=True):
    if not np.all(np.isfinite(c2w)):
      raise DataError(f'{path}: non-finite pose for {label}')
    if abs(np.linalg.det(c2w[:3, :3])) < _SINGULAR_DET:
      raise DataError(f'{path}: singular rotation in the pose for {label}')


def _positive_float(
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


def _list_images(folder: str) -> list[str]:
  """Sorted image file names in a folder (the LLFF order)."""
  _require_dir(folder, 'image folder')
  names = sorted(
    f
    for f in os.listdir(folder)
    if f.lower().endswith(IMAGE_EXTENSIONS) and not f.startswith('.')
  )
  if not names:
    raise DataError(f'{folder}: no images ({"/".join(IMAGE_EXTENSIONS)})')
  return names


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

  Returns:
    Rays of float32 numpy arrays with batch shape [N, height, width].
  """
  c2w = np.asarray(camtoworlds, dtype=np.float32)
  if c2w.ndim != 3 or c2w.shape[1:] not in ((3, 4), (4, 4)):
    raise ValueError(f'camtoworlds must be [N, 3, 4], got {c2w.shape}')
  c2w = c2w[:, :3, :4]
  origins, directions, viewdirs, radii = camera_utils.image_rays(
    c2w, focal, width, height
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
    focal: focal length, pixels.
    pixtocams: [3, 3] float32 inverse intrinsics.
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
    self._load(config)
    if not config.use_image_lens:
      self.lens_apertures = self.lens_focus_dists = None
    self.images = np.asarray(self.images, dtype=np.float32)
    self.camtoworlds = np.asarray(self.camtoworlds, dtype=np.float32)
    self.height, self.width = self.images.shape[1:3]
    self.focal = float(self.focal)
    self.near, self.far = float(self.near), float(self.far)
    self.pixtocams = camera_utils.get_pixtocam(
      self.focal, self.width, self.height
    ).astype(np.float32)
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
    if self.lens_apertures is None:
      return self.make_rays(self.camtoworlds)
    # Unknown focus distances (learn_focus) get a placeholder the train step
    # replaces.
    known = (self.lens_apertures > 0) & np.isfinite(self.lens_focus_dists)
    focus = np.where(known, self.lens_focus_dists, self.far).astype(np.float32)
    return self.make_rays(
      self.camtoworlds, aperture=self.lens_apertures, focus_dist=focus
    )

  @property
  def size(self) -> int:
    """Number of images."""
    return self.images.shape[0]

  def make_rays(self, camtoworlds: np.ndarray, **lens: Any) -> utils.Rays:
    """Full-image rays for [N, 3, 4] cameras with this dataset's settings.

    Args:
      camtoworlds: [N, 3, 4] camera-to-world matrices, scene frame.
      **lens: optional aperture / focus_dist (see the module's make_rays).

    Returns:
      Rays with batch shape [N, H, W].
    """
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


# ----------------------------------------------------------------------------
# Blender layout.


def _read_transforms(path: str) -> dict[str, Any]:
  """Reads and validates a transforms_*.json file."""
  meta = _load_json(path)
  if not isinstance(meta, dict):
    raise DataError(
      f'{path}: expected a JSON object, got {type(meta).__name__}'
    )
  if 'camera_angle_x' not in meta:
    raise DataError(f'{path}: missing "camera_angle_x"')
  angle = _positive_float(meta['camera_angle_x'], path, '"camera_angle_x"')
  if angle >= np.pi:
    raise DataError(f'{path}: "camera_angle_x" must be < pi, got {angle}')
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
    if mat.shape != (4, 4):
      raise DataError(
        f'{path}: frame {i} "transform_matrix" must be 4x4, got shape '
        f'{mat.shape}'
      )
  return meta


def _frame_image_path(data_dir: str, file_path: str) -> str:
  path = os.path.join(data_dir, file_path)
  if not path.lower().endswith(IMAGE_EXTENSIONS):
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
    _downsample(_to_rgb(_load_image(p), config.white_bkgd), factor)
    for p in paths
  ]
  images = _stack_same_size(images, paths)
  c2ws = np.stack([np.array(f['transform_matrix'])[:3, :4] for f in frames])
  _check_poses(c2ws, json_path, [f'frame {i}' for i in range(len(frames))])
  width = images.shape[2]
  focal = 0.5 * width / np.tan(0.5 * float(meta['camera_angle_x']))
  names = [os.path.basename(p) for p in paths]
  return meta, names, images, c2ws.astype(np.float32), focal


class Blender(Dataset):
  """NeRF-synthetic layout: transforms_{split}.json and RGBA images.

  RGBA is composited on white (config.white_bkgd) or black; near and far come
  from config; scene_scale is 1. Frames may carry "depth_path", a .npy z-depth
  map. config.factor > 1 downsamples by area averaging. A missing
  transforms_val.json falls back to transforms_test.json.
  """

  def _load(self, config: Any):
    if config.use_ndc:
      raise ValueError('Config.use_ndc is only supported for LLFF scenes')
    _require_dir(self.data_dir, 'scene folder')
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
      self.lens_apertures, self.lens_focus_dists = _parse_lenses(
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
        raise DataError(
          f'{path}: depth file not found (frame {i} of {json_path})'
        )
      try:
        depth = np.load(path).astype(np.float32)
      except (ValueError, OSError) as e:
        raise DataError(f'{path}: unreadable depth map ({e})') from e
      if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
      depth = _downsample(depth, factor) if depth.ndim == 2 else depth
      if depth.shape != shape:
        raise DataError(
          f'{path}: depth map shape {depth.shape} differs from the image '
          f'size {shape}'
        )
      depths[i] = depth * self.scene_scale
    return depths

  @staticmethod
  def load_defocus(config: Any) -> Optional[DefocusSet]:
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
        raise DataError(f'{json_path}: frame {i} is missing "lens"')
      for key in ('aperture', 'focus_distance'):
        if key not in lens:
          raise DataError(f'{json_path}: frame {i} "lens" is missing "{key}"')
      apertures.append(
        _positive_float(
          lens['aperture'], json_path, f'frame {i} aperture', allow_zero=True
        )
      )
      focus_dists.append(
        _positive_float(
          lens['focus_distance'], json_path, f'frame {i} focus_distance'
        )
      )
    pose_indices = _match_test_frames(meta['frames'], c2ws, config.data_dir)
    return _make_defocus_set(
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
    except DataError:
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


def _make_defocus_set(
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


# ----------------------------------------------------------------------------
# LLFF layout.


@dataclasses.dataclass
class _LLFFScene:
  """All rows of poses_bounds.npy after mip-NeRF's processing."""

  poses: np.ndarray  # [R, 3, 4] recentred, rescaled c2w (NeRF convention).
  bounds: np.ndarray  # [R, 2] scaled near/far bounds.
  hwf: np.ndarray  # [R, 3] height, width, focal as in the file.
  scale: float  # The rescale factor 1 / (bounds.min() * 0.75).


def _load_llff_scene(data_dir: str) -> _LLFFScene:
  """Reads poses_bounds.npy and applies mip-NeRF's rotate/rescale/recentre."""
  _require_dir(data_dir, 'scene folder')
  path = os.path.join(data_dir, 'poses_bounds.npy')
  if not os.path.isfile(path):
    raise DataError(f'{path}: file not found')
  try:
    arr = np.load(path)
  except (ValueError, OSError) as e:
    raise DataError(f'{path}: unreadable .npy ({e})') from e
  if arr.ndim != 2 or arr.shape[1] != 17 or arr.shape[0] < 1:
    raise DataError(
      f'{path}: expected shape [N, 17] (3x5 pose + near, far), got {arr.shape}'
    )
  arr = arr.astype(np.float64)
  if not np.all(np.isfinite(arr)):
    bad = int(np.argwhere(~np.isfinite(arr))[0, 0])
    raise DataError(f'{path}: non-finite values in row {bad}')
  poses = arr[:, :15].reshape(-1, 3, 5)
  bounds = arr[:, 15:]
  for i, pose in enumerate(poses):
    if abs(np.linalg.det(pose[:, :3])) < _SINGULAR_DET:
      raise DataError(f'{path}: singular rotation in row {i}')
  if np.any(bounds <= 0):
    bad = int(np.argwhere(np.any(bounds <= 0, axis=1))[0, 0])
    raise DataError(f'{path}: non-positive near/far bounds in row {bad}')
  if np.any(poses[:, :, 4] <= 0):
    bad = int(np.argwhere(np.any(poses[:, :, 4] <= 0, axis=1))[0, 0])
    raise DataError(f'{path}: non-positive height/width/focal in row {bad}')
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


def _llff_folder(data_dir: str, base: str, factor: int) -> tuple[str, int]:
  """The folder to read and the downsampling still left to do.

  {base}_{factor}/ if it exists (nothing left to do), else {base}/ with factor.
  """
  if factor > 1:
    folder = os.path.join(data_dir, f'{base}_{factor}')
    if os.path.isdir(folder):
      return folder, 1
    return os.path.join(data_dir, base), factor
  return os.path.join(data_dir, base), 1


def _load_llff_images(
  data_dir: str, base: str, factor: int, names: Optional[list[str]] = None
) -> tuple[list[str], np.ndarray]:
  """Loads images from {base}_{factor}/ if present, else {base}/ downsampled.

  Args:
    data_dir: scene folder.
    base: 'images' or 'images_defocus'.
    factor: downsampling factor (<= 1: full size).
    names: file names to load (default: every image, sorted).

  Returns:
    names and [N, H, W, 3] float32 images.
  """
  folder, todo = _llff_folder(data_dir, base, factor)
  if names is None:
    names = _list_images(folder)
  else:
    _require_dir(folder, 'image folder')
  paths = [os.path.join(folder, n) for n in names]
  images = [_downsample(_load_image(p)[..., :3], todo) for p in paths]
  return names, _stack_same_size(images, paths)


def _llff_focal(scene: _LLFFScene, row: int, width: int) -> float:
  """The file's focal rescaled to the loaded width (mip-NeRF: f / factor)."""
  return float(scene.hwf[row, 2] * width / scene.hwf[row, 1])


def _parse_lenses(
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
    apertures[i] = _positive_float(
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
    focus[i] = _positive_float(
      lens['focus_distance'], path, f'{label} focus_distance'
    )
  return apertures, focus


class LLFF(Dataset):
  """LLFF layout: poses_bounds.npy and images/ (mip-NeRF's processing).

  Attributes (besides Dataset's):
    poses_bounds_indices: [N] row of poses_bounds.npy of each image.
    bounds: [N, 2] scaled near/far bounds of each image.
    all_camtoworlds: [R, 3, 4] every row's processed pose.
    all_bounds: [R, 2] every row's scaled bounds.
  """

  def _load(self, config: Any):
    scene = _load_llff_scene(self.data_dir)
    folder, _ = _llff_folder(self.data_dir, 'images', int(config.factor))
    names = _list_images(folder)
    rows = scene.poses.shape[0]
    pose_path = os.path.join(self.data_dir, 'poses_bounds.npy')
    if len(names) != rows:
      raise DataError(
        f'{pose_path}: {rows} poses but {len(names)} images in '
        f'{os.path.join(self.data_dir, "images")}'
      )
    if config.llffhold < 1:
      raise ValueError(f'Config.llffhold must be >= 1, got {config.llffhold}')
    all_indices = np.arange(rows)
    i_test = all_indices[:: config.llffhold]
    i_train = np.setdiff1d(all_indices, i_test)
    indices = i_train if self.split == 'train' else i_test
    if indices.size == 0:
      raise DataError(
        f'{pose_path}: the {self.split} split is empty ({rows} images, '
        f'llffhold={config.llffhold})'
      )
    indices = indices[self._kept(indices.size)]
    self.poses_bounds_indices = indices
    self.names = [names[i] for i in indices]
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
      mapping = _load_json(lens_path)
      if not isinstance(mapping, dict):
        raise DataError(
          f'{lens_path}: expected an object mapping image names to '
          '{"aperture", "focus_distance"}'
        )
      unknown = sorted(set(mapping) - set(names))
      if unknown:
        raise DataError(f'{lens_path}: no image named {unknown[0]!r}')
      apertures, focus = _parse_lenses(
        [mapping.get(n) for n in self.names],
        lens_path,
        list(self.names),
        allow_unknown_focus=config.learn_focus,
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
  def load_defocus(config: Any) -> Optional[DefocusSet]:
    """Loads defocus.json and images_defocus/, or None."""
    json_path = os.path.join(config.data_dir, 'defocus.json')
    if not os.path.isfile(json_path):
      return None
    entries = _load_json(json_path)
    if not isinstance(entries, list) or not entries:
      raise DataError(f'{json_path}: expected a non-empty list of entries')
    scene = _load_llff_scene(config.data_dir)
    rows = scene.poses.shape[0]
    names, pose_indices, apertures, focus_dists = [], [], [], []
    for i, entry in enumerate(entries):
      if not isinstance(entry, dict):
        raise DataError(f'{json_path}: entry {i} is not an object')
      for key in ('image', 'pose_index', 'aperture', 'focus_distance'):
        if key not in entry:
          raise DataError(f'{json_path}: entry {i} is missing "{key}"')
      index = entry['pose_index']
      if isinstance(index, bool) or not isinstance(index, int):
        raise DataError(
          f'{json_path}: entry {i} "pose_index" must be an integer'
        )
      if not 0 <= index < rows:
        raise DataError(
          f'{json_path}: entry {i} "pose_index" {index} is out of range '
          f'[0, {rows}) of poses_bounds.npy'
        )
      names.append(os.path.basename(str(entry['image'])))
      pose_indices.append(index)
      apertures.append(
        _positive_float(
          entry['aperture'], json_path, f'entry {i} aperture', allow_zero=True
        )
      )
      focus_dists.append(
        _positive_float(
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
    return _make_defocus_set(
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


DATASETS = {'blender': Blender, 'llff': LLFF}


def _loader(config: Any) -> type[Dataset]:
  if config.dataset_loader not in DATASETS:
    raise ValueError(
      f'unknown dataset_loader {config.dataset_loader!r}; expected one of '
      f'{sorted(DATASETS)}'
    )
  return DATASETS[config.dataset_loader]


def load_dataset(
  split: str,
  config: Any,
  image_shard: Optional[tuple[Sequence[int], int]] = None,
) -> Dataset:
  """Loads one split of the scene at config.data_dir.

  Args:
    split: 'train', 'val' or 'test'.
    config: a configs.Config (dataset_loader, data_dir, white_bkgd, factor,
      llffhold, use_ndc, near, far, blur_kernel_sizes, blur_kernel_shape).
    image_shard: optional (blocks, num_blocks): read only the images i with
      i % num_blocks in blocks (see Dataset).

  Returns:
    The Dataset.

  Raises:
    DataError: a scene file is missing or malformed.
  """
  return _loader(config)(split, config, image_shard)


def load_defocus(config: Any) -> Optional[DefocusSet]:
  """Loads the scene's defocus ground truth, or None if it has none.

  Args:
    config: a configs.Config.

  Returns:
    The DefocusSet, lens values and rays in scaled scene units, or None.

  Raises:
    DataError: the defocus file or its images are missing or malformed.
  """
  return _loader(config).load_defocus(config)


def describe(dataset: Dataset) -> str:
  """A one-line summary of a dataset, for logs."""
  return json.dumps(
    {
      'split': dataset.split,
      'images': int(dataset.size),
      'size': [int(dataset.height), int(dataset.width)],
      'focal': round(dataset.focal, 3),
      'near': dataset.near,
      'far': dataset.far,
      'ndc': dataset.use_ndc,
      'scene_scale': dataset.scene_scale,
    }
  )
