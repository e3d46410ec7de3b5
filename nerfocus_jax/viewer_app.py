"""The browser viewer: viser controls wired to nerfocus_jax.viewer.

One ViewerApp serves one trained model on 127.0.0.1. The camera of the
client that moved last is rendered (progressively, nerfocus_jax.viewer)
and shown to every client as the scene's background image. Every control
callback is guarded: a bad request shows a message and the viewer keeps
running. Given the scene's scale (a lens_units.PhotoLens with one), the
f-number is a thin lens's at a focal length in mm and the focus distance
is also shown, and editable, in metres.
"""

from collections.abc import Callable
import functools
import math
import os
import socket
import threading
from typing import Any
from typing import Optional

import imageio.v3 as iio
import numpy as np
import viser

from nerfocus_jax import image
from nerfocus_jax import lens
from nerfocus_jax import lens_units
from nerfocus_jax import parallel
from nerfocus_jax import renderer
from nerfocus_jax import viewer
from nerfocus_jax import vis

HOST = '127.0.0.1'
KEYFRAME_FILE = 'keyframes.json'
# How long "save" waits for the full-resolution render.
SAVE_WAIT_SECONDS = 120.0


class PortInUseError(ValueError):
  """The requested port is taken (a user error: one line, exit 2)."""


def check_port_free(port: int, host: str = HOST):
  """Raises PortInUseError when host:port cannot be bound.

  viser itself would silently move to the next free port; the user asked
  for this one.

  Args:
    port: TCP port (0: any free port, always fine).
    host: address to bind.
  """
  if port == 0:
    return
  with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
    try:
      sock.bind((host, port))
    except OSError as e:
      raise PortInUseError(
        f'port {port} on {host} is in use ({e.strerror or e}); stop what '
        'holds it or pick another --port'
      ) from None


def _guarded(method: Callable) -> Callable:
  """Turns an exception in a control callback into a message."""

  @functools.wraps(method)
  def wrapped(self, *args, **kwargs):
    try:
      return method(self, *args, **kwargs)
    except Exception as e:  # noqa: BLE001  (the viewer keeps running)
      message = ' '.join(str(e).split()) or type(e).__name__
      self.say(f'error: {message}', error=True)
      return None

  return wrapped


class ViewerApp:
  """A viser server showing a trained model through a thin lens."""

  def __init__(
    self,
    config: Any,
    dataset: Any,
    model: Any,
    params: Any,
    mesh: Optional[Any] = None,
    port: int = 8080,
    save_dir: Optional[str] = None,
    pose_index: int = 0,
    preview_seconds: float = 0.25,
    photo: Optional[lens_units.PhotoLens] = None,
  ):
    self.config = config
    # Photographic units only where the scene's scale is known.
    self.photo = photo if photo is not None and photo.has_scale else None
    self.dataset = dataset
    self.mesh = mesh if mesh is not None else parallel.make_mesh()
    self.num_devices = len(self.mesh.devices.flat)
    self.save_dir = save_dir or os.path.join(config.train_dir, 'view')
    self.messages = []
    self.frame = None
    self._updating = False
    self._camera_client = None
    self._lock = threading.Lock()
    self.fov_y = viewer.focal_to_fov(dataset.focal, dataset.height)
    self.base_aspect = dataset.width / dataset.height
    self.heights = sorted(
      {h for h in (dataset.height // 2, dataset.height) if h >= 16}
      | {2 * dataset.height, 4 * dataset.height}
    )
    self.full_height = dataset.height
    levels, chunks = self._levels(self.full_height)
    self.renderer = viewer.ProgressiveRenderer(
      renderer.create_render_fn(model, config),
      params,
      dataset,
      self._on_frame,
      levels,
      chunks,
      mesh=self.mesh,
      preview_seconds=preview_seconds,
      subapertures=config.render_subapertures,
    )
    c2w = dataset.camtoworlds[pose_index][:3, :4].astype(np.float64)
    self.start_c2w = c2w
    # Every level of the start view at A = 0: compiles each level's chunk
    # shape before anyone drags, and gives the default lens.
    start = viewer.View(c2w, self.fov_y, self.base_aspect, 0.0, 1.0)
    for i in range(len(levels)):
      frame = self.renderer.render_level(start, i, 0)
    aperture, focus = viewer.default_lens(frame.depth, frame.focal)
    finite = frame.depth[np.isfinite(frame.depth)]
    lo = float(finite.min()) if finite.size else 0.1
    hi = float(finite.max()) if finite.size else 10.0
    self.look_distance = focus

    check_port_free(port)
    self.server = viser.ViserServer(
      host=HOST, port=port, label='nerfocus_jax', verbose=False
    )
    if port and self.server.get_port() != port:
      self.server.stop()
      raise PortInUseError(f'port {port} on {HOST} is in use; pick another')
    self.port = self.server.get_port()
    self._setup_scene(c2w)
    self._build_gui(aperture, focus, lo, hi)
    self.server.on_client_connect(self._on_connect)
    self.server.scene.on_click()(self._on_click)

  # -- Setup.

  def _levels(self, full_height: int) -> tuple[list[int], list[int]]:
    levels = viewer.resolution_levels(full_height)
    chunks = [
      viewer.level_chunk_size(
        h, self.base_aspect, self.config.render_chunk_size, self.num_devices
      )
      for h in levels
    ]
    return levels, chunks

  def _setup_scene(self, c2w: np.ndarray):
    scene_up = np.mean(self.dataset.camtoworlds[:, :3, 1], axis=0)
    self.server.scene.set_up_direction(scene_up / np.linalg.norm(scene_up))
    camera = self.server.initial_camera
    camera.fov = self.fov_y
    camera.position = c2w[:, 3]
    camera.look_at = c2w[:, 3] - c2w[:, 2] * self.look_distance
    camera.up = c2w[:, 1]

  def _focal_controls(self, aperture: float) -> tuple:
    """The focal-length control's value, label, step and hints.

    Scene units without a scale, photographic (mm) with one.

    Returns:
      (focal_length, label, step, focal_hint, fstop_hint).
    """
    if self.photo is None:
      focal_length = max(2.0 * aperture, 1e-3)
      return (
        focal_length,
        'focal length',
        _nice(focal_length / 100),
        'Lens focal length f, scene units (f-number mode).',
        'N = f / A (with the focal length below).',
      )
    return (
      self.photo.focal_length_mm,
      'focal length (mm)',
      0.1,
      'Lens focal length, mm (f-number mode; default from '
      f'{self.photo.focal_length_source}).',
      'N of a thin lens of the focal length below focused at the focus '
      'distance: A = (f / N) s / (s - f).',
    )

  def _build_view_folder(self):
    """The View folder: depth map, resolution, test pose."""
    gui = self.server.gui
    with gui.add_folder('View'):
      self.gui_depth = gui.add_checkbox('depth map', initial_value=False)
      self.gui_resolution = gui.add_dropdown(
        'resolution',
        tuple(str(h) for h in self.heights),
        initial_value=str(self.full_height),
        hint='Image height of the finest render, pixels.',
      )
      self.gui_pose = gui.add_dropdown(
        'test pose',
        tuple(str(i) for i in range(self.dataset.size)),
        initial_value='0',
        hint='Jump to a test camera.',
      )

  def _build_gui(self, aperture: float, focus: float, lo: float, hi: float):
    gui = self.server.gui
    focal_length, focal_label, focal_step, focal_hint, fstop_hint = (
      self._focal_controls(aperture)
    )
    with gui.add_folder('Lens'):
      self.gui_mode = gui.add_dropdown(
        'aperture as',
        ('diameter', 'f-number'),
        initial_value='diameter',
        hint='Set the aperture diameter directly, or as f / N.',
      )
      self.gui_aperture = gui.add_slider(
        'aperture',
        min=0.0,
        max=_nice(4 * max(aperture, 1e-3)),
        step=_nice(max(aperture, 1e-3) / 100),
        initial_value=_round(aperture),
        hint='Aperture diameter A, scene units (0: pinhole, all sharp).',
      )
      self.gui_fstop = gui.add_slider(
        'f-number',
        min=0.5,
        max=64.0,
        step=0.1,
        initial_value=2.0,
        disabled=True,
        hint=fstop_hint,
      )
      self.gui_focal = gui.add_number(
        focal_label,
        initial_value=_round(focal_length),
        min=1e-6,
        step=focal_step,
        disabled=True,
        hint=focal_hint,
      )
      self.gui_focus = gui.add_slider(
        'focus distance',
        min=_round(0.5 * lo),
        max=_round(2.0 * hi),
        step=_nice((2.0 * hi - 0.5 * lo) / 500),
        initial_value=_round(focus),
        hint='Depth of the plane in focus along the view axis, scene units.',
      )
      self.gui_focus_m = None
      if self.photo is not None:
        self.gui_focus_m = gui.add_number(
          'focus distance (m)',
          initial_value=_round(float(self.photo.units_to_metres(focus))),
          min=1e-6,
          step=_nice(float(self.photo.units_to_metres(hi)) / 500),
          hint='The focus distance in metres (--units_per_metre).',
        )
      self.gui_click = gui.add_checkbox(
        'click to focus',
        initial_value=True,
        hint='Click the image: focus at the rendered depth of that pixel.',
      )
    self._build_view_folder()
    self.gui_save = gui.add_button(
      'save', hint=f'Write the image and a keyframe under {self.save_dir}'
    )
    self.gui_status = gui.add_markdown('starting')
    for handle in (
      self.gui_mode,
      self.gui_aperture,
      self.gui_fstop,
      self.gui_focal,
      self.gui_focus,
    ):
      handle.on_update(self._on_lens)
    if self.gui_focus_m is not None:
      self.gui_focus_m.on_update(self._on_focus_metres)
    self.gui_depth.on_update(self._on_depth_toggle)
    self.gui_resolution.on_update(self._on_resolution)
    self.gui_pose.on_update(self._on_pose)
    self.gui_save.on_click(self._on_save)
    self._sync_lens_controls()

  # -- State.

  @property
  def aperture(self) -> float:
    """The aperture diameter from the controls, scene units."""
    if self.gui_mode.value != 'f-number':
      return float(self.gui_aperture.value)
    if self.photo is None:
      return lens.fstop_to_aperture(self.gui_fstop.value, self.gui_focal.value)
    return float(
      self.photo.aperture(
        self.gui_fstop.value,
        float(self.gui_focus.value),
        'the f-number',
        focal_length_mm=self.gui_focal.value,
      )
    )

  def fstop_of(self, aperture: float, focus_dist: float) -> float:
    """The f-number the controls' focal length gives an aperture (scene units).

    A thin lens's (lens_units) where the scale is known, else f / A with
    the focal length in scene units; inf for a pinhole, NaN where undefined.
    """
    if self.photo is None:
      return viewer.aperture_to_fstop(aperture, self.gui_focal.value)
    return float(
      self.photo.fstop(
        aperture, focus_dist, focal_length_mm=self.gui_focal.value
      )
    )

  def current_view(self) -> Optional[viewer.View]:
    """The View of the client that moved last (None before one connects)."""
    client = self._camera_client
    if client is None:
      return None
    camera = client.camera
    aspect = camera.aspect if camera.image_height > 0 else self.base_aspect
    return viewer.View(
      c2w=viewer.viser_to_c2w(camera.wxyz, camera.position),
      fov_y=float(camera.fov),
      aspect=float(aspect),
      aperture=self.aperture,
      focus_dist=float(self.gui_focus.value),
    )

  def rerender(self):
    """Requests the current view (a newer request cancels older ones)."""
    view = self.current_view()
    if view is not None:
      self.renderer.request(view)

  def say(self, text: str, error: bool = False):
    """Shows a status line in the panel and on the terminal."""
    self.messages.append(text)
    print(f'view.py: {text}', flush=True)
    if hasattr(self, 'gui_status'):
      self.gui_status.content = ('**' + text + '**') if error else text

  def _sync_lens_controls(self):
    """Shows the derived value of the control not being edited."""
    self._updating = True
    try:
      fstop_mode = self.gui_mode.value == 'f-number'
      self.gui_aperture.disabled = fstop_mode
      self.gui_fstop.disabled = not fstop_mode
      self.gui_focal.disabled = not fstop_mode
      if fstop_mode:
        aperture = self.aperture
        if aperture > self.gui_aperture.max:
          self.gui_aperture.max = _nice(2 * aperture)
        self.gui_aperture.value = _round(aperture)
      else:
        fstop = self.fstop_of(
          self.gui_aperture.value, float(self.gui_focus.value)
        )
        if math.isfinite(fstop) and fstop > 0:
          self.gui_fstop.value = min(max(_round(fstop), 0.5), 64.0)
      if self.gui_focus_m is not None:
        metres = self.photo.units_to_metres(self.gui_focus.value)
        self.gui_focus_m.value = _round(float(metres))
    finally:
      self._updating = False

  # -- Callbacks.

  @_guarded
  def _on_connect(self, client: viser.ClientHandle):
    client.camera.on_update(self._on_camera)

  @_guarded
  def _on_camera(self, camera: Any):
    self._camera_client = camera.client
    self.rerender()

  @_guarded
  def _on_lens(self, _event: Any):
    if self._updating:
      return
    self._sync_lens_controls()
    self.rerender()

  @_guarded
  def _on_focus_metres(self, _event: Any):
    if self._updating:
      return
    metres = float(self.gui_focus_m.value)
    if not metres > 0:
      raise ValueError(f'the focus distance must be > 0 m, got {metres}')
    self.set_focus(
      float(self.photo.metres_to_units(metres, 'focus distance (m)'))
    )

  @_guarded
  def _on_depth_toggle(self, _event: Any):
    if self.frame is not None:
      self._show(self.frame)

  @_guarded
  def _on_resolution(self, _event: Any):
    self.full_height = int(self.gui_resolution.value)
    self.renderer.set_levels(*self._levels(self.full_height))
    self.rerender()

  @_guarded
  def _on_pose(self, _event: Any):
    c2w = self.dataset.camtoworlds[int(self.gui_pose.value)][:3, :4]
    wxyz, position = viewer.c2w_to_viser(c2w)
    for client in self.server.get_clients().values():
      with client.atomic():
        client.camera.position = position
        client.camera.wxyz = wxyz
        client.camera.up_direction = c2w[:, 1]

  @_guarded
  def _on_click(self, event: Any):
    if not self.gui_click.value:
      return
    frame = self.frame
    if frame is None:
      self.say('nothing rendered yet; click again in a moment')
      return
    height, width = frame.depth.shape
    x, y = viewer.screen_to_pixel(event.screen_pos, width, height)
    pick = viewer.focus_from_pixel(frame.depth, x, y)
    if pick is None:
      self.say(
        f'pixel ({x}, {y}) of the {width}x{height} render: no surface '
        'anywhere in the view; focus unchanged',
        error=True,
      )
      return
    self.set_focus(pick.focus_dist)
    if pick.exact:
      self.say(
        f'focus {pick.focus_dist:.4g}: the rendered depth at pixel '
        f'({x}, {y}) of the {width}x{height} render'
      )
    else:
      px, py = pick.pixel
      self.say(
        f'no surface at pixel ({x}, {y}); focus falls back to the nearest '
        f'rendered depth, {pick.focus_dist:.4g} at pixel ({px}, {py})',
        error=True,
      )

  def set_focus(self, focus_dist: float):
    """Sets the focus control (widening its range if needed) and renders."""
    if focus_dist > self.gui_focus.max:
      self.gui_focus.max = _nice(1.5 * focus_dist)
    if focus_dist < self.gui_focus.min:
      self.gui_focus.min = _round(0.5 * focus_dist)
    # No rounding: the focus is the rendered depth itself.
    self.gui_focus.value = float(focus_dist)

  @_guarded
  def _on_save(self, _event: Any):
    self.save()

  def save(self) -> tuple[str, str]:
    """Writes the full-resolution image and appends its keyframe.

    Returns:
      (png path, keyframe file path).
    """
    if not self.renderer.wait_idle(SAVE_WAIT_SECONDS):
      raise TimeoutError('the full-resolution render is still running')
    frame = self.frame
    if frame is None:
      raise ValueError('nothing rendered yet')
    os.makedirs(self.save_dir, exist_ok=True)
    keyframes = os.path.join(self.save_dir, KEYFRAME_FILE)
    index = 0
    while os.path.exists(os.path.join(self.save_dir, f'shot_{index:04d}.png')):
      index += 1
    name = f'shot_{index:04d}.png'
    png = os.path.join(self.save_dir, name)
    iio.imwrite(png, image.to8b(frame.rgb))
    extra = {}
    if self.photo is not None:
      # A record: render.py reads the scene-unit values above it.
      extra['photo'] = self.photographic(frame.view)
    entry = viewer.keyframe_entry(
      frame.view.c2w,
      frame.view.aperture,
      frame.view.focus_dist,
      image=name,
      fov_y_degrees=math.degrees(frame.view.fov_y),
      **extra,
    )
    count = viewer.append_keyframe(keyframes, entry)
    height, width = frame.depth.shape
    self.say(
      f'saved {png} ({width}x{height}) and keyframe {count} in {keyframes}'
    )
    return png, keyframes

  def photographic(self, view: viewer.View) -> dict:
    """A view's lens in photographic units (needs the scale).

    Returns:
      {"fstop" (None for a pinhole, or a focus inside the focal length),
      "focal_length_mm", "focus_distance_m", "units_per_metre"}.
    """
    fstop = self.fstop_of(view.aperture, view.focus_dist)
    return {
      'fstop': fstop if math.isfinite(fstop) else None,
      'focal_length_mm': float(self.gui_focal.value),
      'focus_distance_m': float(self.photo.units_to_metres(view.focus_dist)),
      'units_per_metre': self.photo.units_per_metre,
    }

  # -- Display.

  def display_image(self, frame: viewer.Frame) -> np.ndarray:
    """The uint8 [H, W, 3] image shown for a frame (colour or depth)."""
    if self.gui_depth.value:
      return image.to8b(vis.colorize_depth(frame.depth))
    return image.to8b(frame.rgb)

  def _show(self, frame: viewer.Frame):
    self.server.scene.set_background_image(
      self.display_image(frame), format='jpeg', jpeg_quality=92
    )

  def _on_frame(self, frame: viewer.Frame):
    with self._lock:
      self.frame = frame
    self._show(frame)
    height, width = frame.depth.shape
    levels = len(self.renderer.levels)
    state = 'done' if frame.final else 'refining'
    if frame.subapertures > 1:
      state += f', {frame.subapertures} sub-apertures'
    text = (
      f'{width}x{height} in {frame.seconds:.2f} s (level {frame.level + 1}'
      f'/{levels}, {state}); A = {frame.view.aperture:.4g}, '
      f'l = {frame.view.focus_dist:.4g}'
    )
    if self.photo is not None:
      photo = self.photographic(frame.view)
      if frame.view.aperture <= 0:
        aperture = 'pinhole'
      elif photo['fstop'] is None:
        aperture = 'no f-number (focus inside the focal length)'
      else:
        aperture = f'f/{photo["fstop"]:.3g}'
      text += (
        f' ({aperture} at {photo["focal_length_mm"]:.4g} mm, focus '
        f'{photo["focus_distance_m"]:.4g} m)'
      )
    self.gui_status.content = text

  def stop(self):
    """Stops rendering and the server."""
    self.renderer.stop()
    self.server.stop()


def _nice(x: float) -> float:
  """Rounds x up to 1, 2 or 5 times a power of ten."""
  if x <= 0:
    return 1.0
  power = 10 ** math.floor(math.log10(x))
  for m in (1, 2, 5, 10):
    if x <= m * power:
      return float(m * power)
  return float(10 * power)


def _round(x: float) -> float:
  """Rounds x to four significant digits (slider values)."""
  if x == 0 or not math.isfinite(x):
    return float(x)
  return float(round(x, 3 - int(math.floor(math.log10(abs(x))))))
