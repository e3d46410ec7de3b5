"""The interactive viewer's logic, without a browser.

Camera conversion between viser (OpenCV camera frame: +z forward, +y down)
and the project's camera-to-world matrices (docs/conventions.md: the
camera looks down -z, +y up), resolution levels of the progressive render,
rendering a view in fixed-size chunks that a newer request cancels, focus
from a clicked pixel, and keyframe files that `render.py --keyframes`
reads. nerfocus_jax/viewer_app.py wires these to viser; view.py is the
driver.

Poses are in the loader's scene frame (as render.py's keyframes); lens
values (aperture diameter, focus distance) are in the units of the scene's
files, scaled by the dataset's scene_scale only when rays are made.
"""

from collections.abc import Callable
import dataclasses
import math
import os
import threading
import time
from typing import Any
from typing import Optional

import numpy as np

from nerfocus_jax import camera_utils
from nerfocus_jax import datasets
from nerfocus_jax import renderer
from nerfocus_jax import utils

# OpenCV camera axes to OpenGL/NeRF ones (and back): flip y and z.
_CV_TO_GL = np.diag([1.0, -1.0, -1.0])
# Rendered opacity above which a pixel shows a surface.
SURFACE_ACC = 0.5
# Circle of confusion of the default aperture at the near end of the view's
# depth range, pixels (the far end blurs less).
DEFAULT_NEAR_COC_PX = 4.0
# Smallest image height of a resolution level, pixels.
MIN_LEVEL_HEIGHT = 16
# Most rays per render call: a change waits for the chunk in progress, so
# this bounds the delay of the next preview (about 0.1 s for demo.gin's
# field on 2 loaded CPU cores; smaller calls were no slower per ray there).
MAX_VIEWER_CHUNK = 1024


class CancelledError(Exception):
  """A newer request made the render in progress obsolete."""


def viser_to_c2w(wxyz: np.ndarray, position: np.ndarray) -> np.ndarray:
  """A viser camera pose as a NeRF-convention camera-to-world matrix.

  Args:
    wxyz: [4] quaternion of the OpenCV camera frame in the world
      (viser's CameraHandle.wxyz).
    position: [3] camera centre, world units.

  Returns:
    [3, 4] float64 camera-to-world matrix, camera looking down -z, +y up.
  """
  rot_cv = camera_utils.quaternion_to_rotation(np.asarray(wxyz, np.float64))
  c2w = np.zeros((3, 4))
  c2w[:, :3] = rot_cv @ _CV_TO_GL
  c2w[:, 3] = np.asarray(position, np.float64)
  return c2w


def c2w_to_viser(c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """The inverse of viser_to_c2w.

  Args:
    c2w: [3, 4] or [4, 4] NeRF-convention camera-to-world matrix (its
      rotation part orthonormal).

  Returns:
    wxyz [4] (w >= 0) and position [3], float64.
  """
  c2w = np.asarray(c2w, np.float64)
  rot_cv = c2w[:3, :3] @ _CV_TO_GL
  return camera_utils.rotation_to_quaternion(rot_cv), c2w[:3, 3].copy()


def fov_to_focal(fov_y: float, height: int) -> float:
  """Focal length in pixels of a vertical field of view (radians)."""
  return 0.5 * height / math.tan(0.5 * fov_y)


def focal_to_fov(focal: float, height: int) -> float:
  """Vertical field of view (radians) of a focal length in pixels."""
  return 2.0 * math.atan(0.5 * height / focal)


def aperture_to_fstop(aperture: float, focal_length: float) -> float:
  """f-number N = f / A of an aperture diameter (inf for a pinhole)."""
  return focal_length / aperture if aperture > 0 else math.inf


def resolution_levels(full_height: int, num_levels: int = 4) -> list[int]:
  """Image heights of the progressive render, coarse to fine.

  Each level halves the next one's height, down to MIN_LEVEL_HEIGHT.

  Args:
    full_height: the finest level's height, pixels.
    num_levels: the most levels.

  Returns:
    Increasing heights ending with full_height.
  """
  full_height = max(int(full_height), 1)
  levels = [full_height]
  while len(levels) < num_levels and levels[0] // 2 >= MIN_LEVEL_HEIGHT:
    levels.insert(0, levels[0] // 2)
  return levels


def level_size(height: int, aspect: float) -> tuple[int, int]:
  """(height, width) of a level for a canvas aspect ratio (width / height)."""
  return int(height), max(1, int(round(height * aspect)))


def level_chunk_size(
  height: int, aspect: float, render_chunk_size: int, num_devices: int
) -> int:
  """Rays per render call of a level: its pixel count, capped.

  One compiled program per level, whatever the canvas later does: a wider
  canvas renders in more chunks of the same shape, a narrower one pads.
  The cap is MAX_VIEWER_CHUNK, or render_chunk_size (the memory bound)
  where that is smaller.

  Args:
    height: the level's image height, pixels.
    aspect: the canvas aspect ratio the level is sized for.
    render_chunk_size: Config.render_chunk_size, the memory bound.
    num_devices: devices of the mesh (the chunk must divide by it).

  Returns:
    A multiple of num_devices, at most the cap rounded up to one.
  """
  h, w = level_size(height, aspect)
  rays = min(h * w, int(render_chunk_size), MAX_VIEWER_CHUNK)
  return -(-rays // num_devices) * num_devices


@dataclasses.dataclass(frozen=True)
class View:
  """What to render: a camera and a lens.

  Attributes:
    c2w: [3, 4] camera-to-world, scene frame, NeRF convention.
    fov_y: vertical field of view, radians.
    aspect: width / height of the canvas.
    aperture: aperture diameter, file units (0: pinhole).
    focus_dist: focus distance along the optical axis, file units.
  """

  c2w: np.ndarray
  fov_y: float
  aspect: float
  aperture: float
  focus_dist: float


@dataclasses.dataclass(frozen=True)
class Frame:
  """A rendered view at one resolution level.

  Attributes:
    view: the View rendered.
    rgb: [H, W, 3] float32 colours in [0, 1].
    depth: [H, W] metric depth along the optical axis, file units (NaN
      where no surface).
    focal: focal length of the render, pixels.
    level: index of the resolution level.
    final: whether this is the view's last frame (the finest level, or its
      sub-aperture refinement when one follows).
    seconds: render time of this level.
    subapertures: sub-aperture cones averaged per pixel (1: one cone).
  """

  view: View
  rgb: np.ndarray
  depth: np.ndarray
  focal: float
  level: int
  final: bool
  seconds: float
  subapertures: int = 1


def view_rays(
  dataset: Any, view: View, height: int, width: int
) -> tuple[utils.Rays, float]:
  """Rays of a centred pinhole camera with the dataset's bounds.

  The viewer's camera is the browser's (square pixels, centred, no
  distortion), whatever cameras took the photos.

  Args:
    dataset: a loaded Dataset (near, far, use_ndc, scene_scale).
    view: the View.
    height: image height, pixels.
    width: image width, pixels.

  Returns:
    Rays with batch shape [height, width], and the focal length in pixels.
  """
  focal = fov_to_focal(view.fov_y, height)
  scale = dataset.scene_scale
  rays = datasets.make_rays(
    np.asarray(view.c2w, np.float32)[None, :3, :4],
    height,
    width,
    focal,
    dataset.near,
    dataset.far,
    use_ndc=dataset.use_ndc,
    aperture=view.aperture * scale,
    focus_dist=view.focus_dist * scale,
  )
  return utils.rays_reshape(rays, (height, width)), focal


def metric_depth(out: dict, dataset: Any) -> np.ndarray:
  """A render's depth in file units, [H, W], NaN where no surface."""
  depth = out['depth']
  if dataset.use_ndc:
    # NDC t' to metric depth: z = n / (1 - t'), n the warp's near plane.
    depth = datasets.NDC_NEAR / np.maximum(1 - depth, 1e-6)
  depth = depth / dataset.scene_scale
  return np.where(out['acc'] > SURFACE_ACC, depth, np.nan).astype(np.float32)


def default_lens(depth: np.ndarray, focal_px: float) -> tuple[float, float]:
  """A starting aperture and focus for a view.

  Focus at the middle of the 2nd-98th percentile depth range; the aperture
  blurs its near end DEFAULT_NEAR_COC_PX pixels wide.

  Args:
    depth: [H, W] metric depth, NaN where no surface.
    focal_px: focal length of that render, pixels.

  Returns:
    (aperture, focus_dist), file units; (0, 1) where nothing is seen.
  """
  values = depth[np.isfinite(depth)]
  if values.size == 0:
    return 0.0, 1.0
  lo, hi = (float(v) for v in np.percentile(values, [2, 98]))
  focus = 0.5 * (lo + hi)
  # CoC at depth z (docs/conventions.md): A |l - z| / l * f / z pixels.
  spread = max(focus - lo, 1e-6 * focus)
  aperture = DEFAULT_NEAR_COC_PX * focus * lo / (focal_px * spread)
  return aperture, focus


def screen_to_pixel(
  screen_pos: tuple[float, float], width: int, height: int
) -> tuple[int, int]:
  """Maps viser's click position (0..1, origin top left) to a pixel index."""
  x = min(max(int(screen_pos[0] * width), 0), width - 1)
  y = min(max(int(screen_pos[1] * height), 0), height - 1)
  return x, y


@dataclasses.dataclass(frozen=True)
class FocusPick:
  """The focus distance chosen by a click.

  Attributes:
    focus_dist: the rendered depth used, file units.
    pixel: (x, y) of the pixel whose depth was used.
    clicked: (x, y) of the clicked pixel.
    exact: False where the clicked pixel shows no surface and the nearest
      pixel that does was used.
  """

  focus_dist: float
  pixel: tuple[int, int]
  clicked: tuple[int, int]
  exact: bool


def focus_from_pixel(depth: np.ndarray, x: int, y: int) -> Optional[FocusPick]:
  """The rendered depth at a pixel, or at the nearest pixel with a surface.

  Args:
    depth: [H, W] metric depth, NaN where no surface.
    x: clicked column.
    y: clicked row.

  Returns:
    A FocusPick, or None when no pixel of the render shows a surface.
  """
  height, width = depth.shape
  x = min(max(int(x), 0), width - 1)
  y = min(max(int(y), 0), height - 1)
  if np.isfinite(depth[y, x]):
    return FocusPick(float(depth[y, x]), (x, y), (x, y), True)
  rows, cols = np.nonzero(np.isfinite(depth))
  if rows.size == 0:
    return None
  nearest = int(np.argmin((rows - y) ** 2 + (cols - x) ** 2))
  px, py = int(cols[nearest]), int(rows[nearest])
  return FocusPick(float(depth[py, px]), (px, py), (x, y), False)


def keyframe_entry(
  c2w: np.ndarray, aperture: float, focus_dist: float, **extra: Any
) -> dict:
  """One keyframe of render.py's format (extra fields are ignored there)."""
  matrix = np.eye(4)
  matrix[:3, :4] = np.asarray(c2w, np.float64)[:3, :4]
  return {
    'transform_matrix': matrix.tolist(),
    'aperture': float(aperture),
    'focus_distance': float(focus_dist),
    **extra,
  }


def append_keyframe(path: str, entry: dict) -> int:
  """Appends a keyframe to a keyframe file, creating it if needed.

  The file is rewritten whole through a temporary file, so a crash never
  leaves half a JSON document.

  Args:
    path: the JSON file ({"keyframes": [...]}).
    entry: from keyframe_entry.

  Returns:
    The number of keyframes now in the file.

  Raises:
    ValueError: the existing file is not a keyframe file.
  """
  frames = []
  if os.path.exists(path):
    data = utils.load_json(path)
    if not isinstance(data, dict) or not isinstance(
      data.get('keyframes'), list
    ):
      raise ValueError(f'{path}: not a keyframe file (needs "keyframes")')
    frames = data['keyframes']
  frames.append(entry)
  utils.save_json(path, {'keyframes': frames})
  return len(frames)


class Generation:
  """A counter that every change bumps; older renders stop at a chunk end."""

  def __init__(self):
    self._value = 0
    self._lock = threading.Lock()

  def bump(self) -> int:
    """Starts a new generation and returns it."""
    with self._lock:
      self._value += 1
      return self._value

  @property
  def value(self) -> int:
    """The current generation."""
    return self._value

  def check(self, generation: int):
    """Raises CancelledError when generation is no longer the current one."""
    if generation != self._value:
      raise CancelledError()


def render_cancellable(
  render_fn: Callable,
  params: Any,
  rays: utils.Rays,
  chunk_size: int,
  is_current: Callable[[], bool],
  mesh: Optional[Any] = None,
  num_sub: int = 1,
) -> dict[str, np.ndarray]:
  """renderer.render_image that stops between chunks when superseded.

  Args:
    render_fn: from renderer.create_render_fn.
    params: model parameters.
    rays: Rays with batch shape [H, W].
    chunk_size: rays per call (fixed: one compiled shape).
    is_current: called before each chunk; False cancels.
    mesh: optional device mesh.
    num_sub: sub-aperture rays per pixel (renderer.render_image).

  Returns:
    'rgb' [H, W, 3], 'depth' [H, W], 'acc' [H, W].

  Raises:
    CancelledError: is_current() returned False.
  """

  def check(*_):
    if not is_current():
      raise CancelledError()

  check()
  return renderer.render_image(
    render_fn,
    params,
    rays,
    chunk_size,
    progress=check,
    mesh=mesh,
    num_sub=num_sub,
  )


class ProgressiveRenderer:
  """Renders the latest requested View coarse to fine on a worker thread.

  request() starts a new generation; the worker renders the preview level
  (the finest whose estimated time fits preview_seconds), then every finer
  level, handing each Frame to on_frame. A newer request cancels the
  render in progress at its next chunk boundary.
  """

  def __init__(
    self,
    render_fn: Callable,
    params: Any,
    dataset: Any,
    on_frame: Callable[[Frame], None],
    levels: list[int],
    chunk_sizes: list[int],
    mesh: Optional[Any] = None,
    preview_seconds: float = 0.25,
    subapertures: int = 1,
  ):
    if subapertures < 1:
      raise ValueError(f'subapertures must be >= 1, got {subapertures}')
    self.subapertures = subapertures
    self.render_fn = render_fn
    self.params = params
    self.dataset = dataset
    self.on_frame = on_frame
    self.levels = list(levels)
    self.chunk_sizes = list(chunk_sizes)
    self.mesh = mesh
    self.preview_seconds = preview_seconds
    self.generation = Generation()
    # Rays per second of the last renders (None until measured).
    self.rays_per_second = None
    self.last_error = None
    self._view = None
    self._idle = True
    self._cond = threading.Condition()
    self._stopped = False
    self._thread = threading.Thread(
      target=self._run, name='viewer-render', daemon=True
    )
    self._thread.start()

  def set_levels(self, levels: list[int], chunk_sizes: list[int]):
    """Changes the resolution levels (compiles new shapes when used)."""
    with self._cond:
      self.levels, self.chunk_sizes = list(levels), list(chunk_sizes)

  def request(self, view: View) -> int:
    """Asks for view; returns its generation."""
    with self._cond:
      self._view = view
      self._idle = False
      generation = self.generation.bump()
      self._cond.notify_all()
    return generation

  def wait_idle(self, timeout: float) -> bool:
    """Waits until the latest request is fully rendered (or failed)."""
    deadline = time.monotonic() + timeout
    with self._cond:
      while not self._idle and not self._stopped:
        left = deadline - time.monotonic()
        if left <= 0:
          return False
        self._cond.wait(left)
    return True

  def stop(self):
    """Stops the worker (the render in progress ends at a chunk boundary)."""
    with self._cond:
      self._stopped = True
      self.generation.bump()
      self._cond.notify_all()
    self._thread.join(timeout=30)

  def preview_level(self, aspect: float) -> int:
    """The finest level whose estimated render time fits preview_seconds."""
    if self.rays_per_second is None:
      return 0
    best = 0
    for i, height in enumerate(self.levels):
      h, w = level_size(height, aspect)
      chunks = -(-h * w // self.chunk_sizes[i])
      rays = chunks * self.chunk_sizes[i]
      if rays / self.rays_per_second <= self.preview_seconds:
        best = i
    return best

  def render_level(
    self, view: View, index: int, generation: int, num_sub: int = 1
  ) -> Frame:
    """Renders one level of view (raises CancelledError when superseded)."""
    height, width = level_size(self.levels[index], view.aspect)
    rays, focal = view_rays(self.dataset, view, height, width)
    start = time.perf_counter()
    out = render_cancellable(
      self.render_fn,
      self.params,
      rays,
      self.chunk_sizes[index],
      lambda: self.generation.value == generation,
      mesh=self.mesh,
      num_sub=num_sub,
    )
    seconds = time.perf_counter() - start
    if num_sub == 1:
      padded = -(-height * width // self.chunk_sizes[index])
      rate = padded * self.chunk_sizes[index] / max(seconds, 1e-6)
      # A running mean of the throughput picks the next preview level.
      if self.rays_per_second is None:
        self.rays_per_second = rate
      else:
        self.rays_per_second = 0.5 * (self.rays_per_second + rate)
    return Frame(
      view=view,
      rgb=np.clip(out['rgb'], 0.0, 1.0).astype(np.float32),
      depth=metric_depth(out, self.dataset),
      focal=focal,
      level=index,
      final=index == len(self.levels) - 1,
      seconds=seconds,
      subapertures=num_sub,
    )

  def _run(self):
    while True:
      with self._cond:
        while self._view is None and not self._stopped:
          self._cond.wait()
        if self._stopped:
          return
        view, self._view = self._view, None
        generation = self.generation.value
        first = self.preview_level(view.aspect)
        count = len(self.levels)
      refine = self.subapertures > 1 and view.aperture > 0
      try:
        for index in range(first, count):
          frame = self.render_level(view, index, generation)
          if refine:
            frame = dataclasses.replace(frame, final=False)
          self.generation.check(generation)
          self.on_frame(frame)
        if refine:
          frame = self.render_level(
            view, count - 1, generation, self.subapertures
          )
          self.generation.check(generation)
          self.on_frame(frame)
      except CancelledError:
        continue
      except Exception as e:  # noqa: BLE001  (the viewer keeps running)
        self.last_error = e
        print(f'view.py: render failed: {e}', flush=True)
      with self._cond:
        if self._view is None:
          self._idle = True
          self._cond.notify_all()
