"""Shared plumbing of the command-line tools.

Setup (flags to a Config, the CPU device split, the scene-sized grid, a
trained model restored, the lens in photographic units), one-line errors
and the train dir's lock.
"""

from collections.abc import Callable
import fcntl
import functools
import os
import socket
import sys
from typing import IO
from typing import Any
from typing import Optional

from absl import flags
from absl import logging
import gin
import jax
from jax.experimental import multihost_utils
import numpy as np

from nerfocus_jax import capture_frame
from nerfocus_jax import checkpoints
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import exposure
from nerfocus_jax import grid_sizing
from nerfocus_jax import learned_focus
from nerfocus_jax import lens_units
from nerfocus_jax import models
from nerfocus_jax import parallel
from nerfocus_jax import train_utils
from nerfocus_jax import utils

# The file in a train dir that train.py holds locked while it runs.
LOCK_FILE = 'train.lock'
# Where train.py records the scene-sized grid (train_dir/GRID_SIZING_FILE).
GRID_SIZING_FILE = 'grid_sizing.json'


class TrainDirBusyError(RuntimeError):
  """Another train.py holds the train dir's lock."""


# Errors a user can cause and fix: they print one line, not a traceback.
USER_ERRORS = (
  configs.ConfigError,
  datasets.DataError,
  checkpoints.CheckpointError,
  TrainDirBusyError,
  FileNotFoundError,
  ValueError,
)


def exit_on_user_error(prog: str) -> Callable:
  """Decorates an absl main: user errors exit 2 with one line on stderr."""

  def decorator(main: Callable) -> Callable:
    @functools.wraps(main)
    def wrapped(argv):
      try:
        return main(argv)
      except USER_ERRORS as e:
        message = ' '.join(str(e).split()) or type(e).__name__
        print(f'{prog}: error: {message}', file=sys.stderr)
        sys.exit(2)

    return wrapped

  return decorator


def define_distributed_flags():
  """Flags for multi-host training (jax.distributed.initialize)."""
  flags.DEFINE_string(
    'coordinator_address', None, 'host:port of process 0 (multi-host only).'
  )
  flags.DEFINE_integer('num_processes', None, 'Number of processes (hosts).')
  flags.DEFINE_integer('process_id', None, 'This process, 0..N-1.')


def define_lens_unit_flags():
  """Flags for lens settings in photographic units (lens_units.PhotoLens)."""
  flags.DEFINE_float(
    'units_per_metre',
    None,
    "Scene units (of the scene's files) per metre, e.g. 1 for a scene in "
    'metres: lets lens settings be f-numbers, mm and metres (default: the '
    "capture frame's, where its scale is known).",
  )
  flags.DEFINE_float(
    'focal_length_mm',
    None,
    "Lens focal length for f-numbers, mm (default: the photos' EXIF "
    'FocalLength, else the field of view at --sensor_width_mm).',
  )
  flags.DEFINE_float(
    'sensor_width_mm',
    lens_units.FULL_FRAME_WIDTH_MM,
    'Sensor width, mm, for the default focal length from the field of view '
    '(36: full-frame equivalent).',
  )


def photo_lens(flag_values, dataset: Any) -> lens_units.PhotoLens:
  """The photographic lens of the flags (define_lens_unit_flags).

  The focal length is --focal_length_mm, else the EXIF FocalLength of the
  dataset's photos, else the render camera's field of view at
  --sensor_width_mm.

  Args:
    flag_values: absl FLAGS with the lens unit flags.
    dataset: the loaded split new views are rendered from (focal, width,
      exif_focal_length_mm).

  Returns:
    A PhotoLens; its units_per_metre is --units_per_metre, else the
    dataset's (a capture in a frame of known scale, capture_frame.py), else
    None.
  """
  sensor_mm = flag_values.sensor_width_mm
  if sensor_mm is None or not sensor_mm > 0:
    raise ValueError(f'--sensor_width_mm must be > 0, got {sensor_mm}')
  exif_mm = getattr(dataset, 'exif_focal_length_mm', None)
  if flag_values.focal_length_mm is not None:
    focal_mm, source = flag_values.focal_length_mm, '--focal_length_mm'
  elif exif_mm is not None:
    focal_mm, source = exif_mm, "the photos' EXIF FocalLength"
  else:
    focal_mm = lens_units.focal_length_mm_from_fov(
      dataset.focal, dataset.width, sensor_mm
    )
    source = f'the field of view at a {sensor_mm:g} mm sensor width'
  return lens_units.PhotoLens(
    focal_length_mm=float(focal_mm),
    focal_length_source=source,
    units_per_metre=(
      flag_values.units_per_metre
      if flag_values.units_per_metre is not None
      else getattr(dataset, 'units_per_metre', None)
    ),
  )


def maybe_initialize_distributed(flag_values):
  """Calls jax.distributed.initialize when --coordinator_address is set."""
  if flag_values.coordinator_address is None:
    return
  if flag_values.num_processes is None or flag_values.process_id is None:
    raise configs.ConfigError(
      '--coordinator_address needs --num_processes and --process_id'
    )
  jax.distributed.initialize(
    coordinator_address=flag_values.coordinator_address,
    num_processes=flag_values.num_processes,
    process_id=flag_values.process_id,
  )


def setup_config(flag_values) -> configs.Config:
  """Common start of the drivers: quiet logs, multi-host init, the Config.

  Parses --gin_configs/--gin_bindings/--data_dir/--train_dir after
  initialising jax.distributed when --coordinator_address is given.

  Args:
    flag_values: absl FLAGS (with the distributed flags defined).

  Returns:
    The Config.
  """
  logging.set_verbosity(logging.WARNING)
  configs.parse_gin(
    flag_values.gin_configs,
    flag_values.gin_bindings,
    flag_values.data_dir,
    flag_values.train_dir,
  )
  config = configs.load_config()
  set_cpu_devices(config)
  maybe_initialize_distributed(flag_values)
  return config


def cpu_device_count(config: configs.Config) -> int:
  """How many JAX devices a CPU host is split into (see Config.cpu_devices)."""
  if config.cpu_devices > 0:
    return config.cpu_devices
  if (os.cpu_count() or 1) >= 2 and config.batch_size % 2 == 0:
    return 2
  return 1


def set_cpu_devices(config: configs.Config):
  """Splits the CPU into cpu_device_count(config) devices.

  Must run before JAX starts its backends; GPU and TPU devices are
  unaffected (the mesh uses the default backend's devices).
  """
  if 'xla_force_host_platform_device_count' in os.environ.get('XLA_FLAGS', ''):
    return
  jax.config.update('jax_num_cpu_devices', cpu_device_count(config))


def lock_train_dir(train_dir: str) -> Optional[IO[str]]:
  """Makes this process train_dir's only writer, for as long as it lives.

  An exclusive flock on train_dir/LOCK_FILE: the OS drops it when the
  process ends, however it ends (SIGKILL included), so no stale lock is
  ever left behind. The holder writes its process id and host into the
  file so that a second train.py can name it.

  Args:
    train_dir: the run directory (it must exist).

  Returns:
    The open lock file (keep it open; closing it releases the lock), or
    None where the file system does not support locks (a warning says so).

  Raises:
    TrainDirBusyError: another process holds the lock.
  """
  path = os.path.join(train_dir, LOCK_FILE)
  # 'a+' neither truncates nor fails on an existing file: the holder's pid
  # stays readable until this process owns the lock.
  lock = open(path, 'a+')
  try:
    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
  except BlockingIOError:
    lock.seek(0)
    holder = lock.read().split() or ['unknown']
    lock.close()
    where = f' on {holder[1]}' if len(holder) > 1 else ''
    raise TrainDirBusyError(
      f'{train_dir} is in use by another train.py (process {holder[0]}'
      f'{where}); wait for it to end or use another --train_dir'
    ) from None
  except OSError as e:
    lock.close()
    print(
      f'warning: cannot lock {path} ({e.strerror or e}); nothing stops a '
      'second train.py on this directory',
      file=sys.stderr,
    )
    return None
  lock.seek(0)
  lock.truncate()
  lock.write(f'{os.getpid()} {socket.gethostname()}\n')
  lock.flush()
  return lock


def _size_grid_for(
  dataset: Any, config: configs.Config, model: models.Model, grid: Any
) -> dict[str, Any]:
  """grid_sizing.sizing_from_scene of a training split, shared by processes.

  Args:
    dataset: the training split (its cameras, bounds and ray radii).
    config: the run configuration (use_ndc).
    model: an unbound gin-configured models.Model (its ray_shape and
      contraction).
    grid: an unbound gin-configured models.Grid (the rule's options).

  Returns:
    The sizing dict; in a multi-process run, process 0's (sharded loads see
    only their own process's cameras).
  """
  c2w = np.asarray(dataset.camtoworlds)
  foreground = (model.foreground_center, model.foreground_radius)
  if model.contraction != 'none' and model.foreground_radius is None:
    foreground = grid_sizing.foreground_from_cameras(c2w, float(dataset.near))
  spacing = None
  if grid.cells_per_pixel is not None:
    spacing = grid_sizing.finest_pixel_spacing(
      dataset.rays.origins, dataset.rays.directions, config.use_ndc
    )
  sizing = grid_sizing.sizing_from_scene(
    camera_centers=c2w[:, :3, 3],
    camera_axes=-c2w[:, :3, 2],
    near=float(dataset.near),
    far=float(dataset.far),
    min_radius=float(np.min(dataset.rays.radii)),
    ray_shape=model.ray_shape,
    use_ndc=config.use_ndc,
    min_resolution=grid.min_resolution,
    max_log2_table_size=grid.max_log2_table_size,
    table_factor=grid.table_factor,
    cells_per_pixel=grid.cells_per_pixel,
    pixel_spacing=spacing,
    contract=model.contraction,
    foreground=foreground,
  )
  if jax.process_count() > 1:
    flat = np.array(
      [*sizing['box_center'], sizing['box_half_size']]
      + [sizing['max_resolution'], sizing['log2_table_size']]
      + [*foreground[0], foreground[1]],
      np.float64,
    )
    flat = np.asarray(multihost_utils.broadcast_one_to_all(flat))
    sizing.update(
      box_center=tuple(float(c) for c in flat[:3]),
      box_half_size=float(flat[3]),
      max_resolution=int(flat[4]),
      log2_table_size=int(flat[5]),
    )
    if 'foreground_radius' in sizing:
      sizing.update(
        foreground_center=tuple(float(c) for c in flat[6:9]),
        foreground_radius=float(flat[9]),
      )
  return sizing


def configure_grid(
  config: configs.Config, dataset: Any, write: bool = False
) -> Optional[dict[str, Any]]:
  """Sizes Model.encoding = 'grid' by the scene; binds the values in gin.

  Call before the model is built. train.py computes the sizing from the
  training split (grid_sizing states the rule), writes it to
  TRAIN_DIR/GRID_SIZING_FILE and binds grid_sizing.SIZED_KEYS, so config.gin
  records them; every later process of the run (resume, eval.py, render.py)
  reads that file, so they all build the same grid whatever split they
  load. Nothing happens for other encodings or with Grid.scene_sized =
  False.

  Args:
    config: the run configuration (train_dir, use_ndc).
    dataset: the training split when write, else any split (unused then).
    write: compute and record the sizing (train.py's process 0; other
      processes of a multi-host run receive process 0's values).

  Returns:
    The sizing dict bound, or None.

  Raises:
    ConfigError: not write and the run directory holds no sizing.
  """
  # Unbound modules carry the gin-bound settings (or the code defaults).
  model, grid = models.Model(), models.Grid()
  if model.encoding != 'grid' or not grid.scene_sized:
    return None
  path = os.path.join(config.train_dir, GRID_SIZING_FILE)
  if os.path.isfile(path):
    sizing = utils.load_json(path)
    source = f'read from {path}'
  elif not write:
    raise configs.ConfigError(
      f'{config.train_dir} holds no {GRID_SIZING_FILE} for the scene-sized '
      'grid: run train.py first (or bind Grid.scene_sized = False)'
    )
  else:
    sizing = _size_grid_for(dataset, config, model, grid)
    if jax.process_index() == 0:
      utils.save_json(path, sizing)
    source = f'written to {path}'
  # The parsed config is locked (finalised); these bindings are part of it.
  with gin.unlock_config():
    for key, value in grid_sizing.sizing_bindings(sizing).items():
      gin.bind_parameter(key, value)
  print(
    f'grid sized by the scene (grid_sizing): {grid_sizing.describe(sizing)} '
    f'({source})',
    file=sys.stderr,
  )
  return sizing


def report_capture_frame(
  config: configs.Config, dataset: Any, write: bool = False
) -> Optional[capture_frame.CaptureFrame]:
  """Prints a capture's world frame; train.py also records it.

  The loaders put a capture (transforms.json, COLMAP) in the frame that
  datasets.capture.resolve_frame chooses: the one recorded in
  TRAIN_DIR/capture_frame.json where there is one. train.py writes that
  file (write) when the run has none, so that resume, eval.py, render.py
  and view.py load the capture in the frame it was trained in, whatever
  their Config.capture_frame says. Nothing happens for other layouts.

  Args:
    config: the run configuration (train_dir).
    dataset: a loaded split (its capture_frame, if any).
    write: record the frame where the run directory has none (train.py's
      process 0).

  Returns:
    The dataset's CaptureFrame, or None for a layout without one.
  """
  frame = getattr(dataset, 'capture_frame', None)
  if frame is None:
    return None
  path = os.path.join(config.train_dir, capture_frame.FRAME_FILE)
  if os.path.isfile(path):
    source = f'read from {path}'
  elif write:
    utils.save_json(path, capture_frame.frame_to_dict(frame))
    source = f'written to {path}'
  else:
    source = 'not recorded: no run has been trained here'
  print(f'{frame.describe()} ({source})', file=sys.stderr)
  return frame


def load_trained_model(config: configs.Config, dataset, mesh=None) -> tuple:
  """Builds the model and restores the newest readable checkpoint.

  Args:
    config: the run configuration (train_dir, seed).
    dataset: any Dataset of the scene (traces the shapes).
    mesh: if given, the parameters are restored replicated over it.

  Returns:
    (model, params, step); params are the model's own (learned focus
    distances and colour corrections, if any, are left out: renders are
    never corrected).

  Raises:
    CheckpointError: train_dir holds no readable checkpoint, or an
      incompatible one.
  """
  num_focus = 0
  if config.learn_focus:
    num_focus = checkpoints.saved_num_focus_images(config.train_dir)
  num_exposure = 0
  if config.per_image_exposure:
    num_exposure = checkpoints.saved_num_exposure_images(config.train_dir)
  configure_grid(config, dataset)
  model, state, _ = train_utils.create_train_state(
    jax.random.PRNGKey(config.seed), dataset, config, num_focus, num_exposure
  )
  checkpoints.check_compatible(
    config.train_dir,
    checkpoints.model_signature(model, num_focus, num_exposure),
  )
  if mesh is not None:
    state = parallel.replicate(mesh, state)
  # A reader: it may run beside train.py, so it never creates, deletes or
  # moves anything in the checkpoint folder.
  mgr = checkpoints.manager(config.train_dir, create=False)
  try:
    state, step = checkpoints.restore_latest(mgr, state)
  finally:
    mgr.close()
  if step is None:
    raise checkpoints.CheckpointError(
      f'{config.train_dir}: no checkpoint found; run train.py with '
      '--train_dir first'
    )
  if jax.process_index() == 0:
    print(f'using checkpoint {step} of {config.train_dir}', file=sys.stderr)
  params, _ = learned_focus.split_params(state.params)
  params, _ = exposure.split_params(params)
  return model, params, int(step)
