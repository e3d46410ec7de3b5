"""Renders focus-stack videos: focus sweeps, aperture sweeps, camera paths.

  python render.py --gin_configs=... --data_dir=DIR --train_dir=DIR \
    --mode=focus_sweep|aperture_sweep|path [--pose_index=0 | --all_poses]

Lens values on the command line and in keyframe files are in the units of
the scene's files (docs/conventions.md; a capture: of its recorded frame,
capture_frame.py, metres where its scale is known): the aperture is a diameter
(--aperture) or an f-number with a focal length (--fstop --focal_length,
A = f / N). Given the scene's scale (--units_per_metre, or a capture
frame of known scale, TRAIN_DIR/capture_frame.json), they may instead
be photographic: --fstop alone is an f-number of a thin lens of
--focal_length_mm (default: the photos' EXIF, else the field of view at a
36 mm sensor width; nerfocus_jax/lens_units.py), and --focus_distance_m,
--focus_min_m, --focus_max_m are in metres. Writes
TRAIN_DIR/render/<name>.mp4, the PNG frames in TRAIN_DIR/render/<name>/ and
the per-frame lens in <name>/lens.json.
"""

import os
import sys
import warnings

from absl import app
from absl import flags
import imageio.v2 as imageio_v2
import imageio.v3 as iio
import jax
import numpy as np
import tqdm

from nerfocus_jax import camera_utils
from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import image
from nerfocus_jax import lens
from nerfocus_jax import lens_units
from nerfocus_jax import parallel
from nerfocus_jax import renderer
from nerfocus_jax import utils

configs.define_common_flags()
cli.define_distributed_flags()
cli.define_lens_unit_flags()
flags.DEFINE_enum(
  'mode',
  'focus_sweep',
  ['focus_sweep', 'aperture_sweep', 'path'],
  'What to render.',
)
flags.DEFINE_integer('pose_index', 0, 'Test-split pose to render at.')
flags.DEFINE_bool('all_poses', False, 'Render every test pose (sweeps).')
flags.DEFINE_integer('num_frames', 60, 'Frames per video.')
flags.DEFINE_float('aperture', None, 'Aperture diameter, scene file units.')
flags.DEFINE_float(
  'fstop',
  None,
  'f-number: with --focal_length A = f / N; alone, a thin lens of '
  '--focal_length_mm (needs --units_per_metre).',
)
flags.DEFINE_float('focal_length', None, 'Lens focal length, scene units.')
flags.DEFINE_float('aperture_max', None, 'aperture_sweep: largest aperture.')
flags.DEFINE_float('focus_distance', None, 'Fixed focus distance.')
flags.DEFINE_float('focus_distance_m', None, 'Fixed focus distance, metres.')
flags.DEFINE_string(
  'focus_pixel', None, 'x,y: focus at the depth seen at this pixel.'
)
flags.DEFINE_float('focus_min', None, 'Sweep start (default: scene depth).')
flags.DEFINE_float('focus_max', None, 'Sweep end (default: scene depth).')
flags.DEFINE_float('focus_min_m', None, 'Sweep start, metres.')
flags.DEFINE_float('focus_max_m', None, 'Sweep end, metres.')
flags.DEFINE_string(
  'keyframes', None, 'JSON file of keyframes (poses and lens) for path mode.'
)
flags.DEFINE_integer('fps', 30, 'Video frames per second.')
flags.DEFINE_integer('quality', 8, 'Video quality, 0 (worst) to 10 (best).')
FLAGS = flags.FLAGS

# Target largest circle of confusion of the default aperture, in pixels.
DEFAULT_MAX_COC_PX = 10.0


class Renderer:
  """Renders full images of a trained model at given poses and lens."""

  def __init__(self, config, test, model, params, mesh):
    self.config = config
    self.mesh = mesh
    self.test = test
    self.params = params
    self.render_fn = renderer.create_render_fn(model, config)
    self._pinhole_depths = {}

  def to_scene(self, value):
    """File (metric) units to the loader's scaled scene units."""
    return value * self.test.scene_scale

  def render(self, c2w, aperture, focus_dist):
    """Renders [H, W] at c2w with lens values in file units."""
    rays = self.test.pose_rays(
      c2w,
      aperture=self.to_scene(aperture),
      focus_dist=self.to_scene(focus_dist),
    )
    # Sub-aperture sampling only where there is an aperture to split.
    num_sub = self.config.render_subapertures if aperture > 0 else 1
    return renderer.render_image(
      self.render_fn,
      self.params,
      rays,
      self.config.render_chunk_size,
      mesh=self.mesh,
      num_sub=num_sub,
    )

  def metric_depth(self, out):
    """The rendered depth in file units, [H, W] (NaN where empty)."""
    depth = out['depth']
    if self.test.use_ndc:
      # NDC t' to metric depth: z = n / (1 - t'), n the warp's near plane.
      depth = datasets.NDC_NEAR / np.maximum(1 - depth, 1e-6)
    depth = depth / self.test.scene_scale
    return np.where(out['acc'] > 0.5, depth, np.nan)

  def pinhole_depth(self, c2w):
    """The A = 0 render's metric depth at a pose (rendered once per pose)."""
    key = np.asarray(c2w, np.float32).tobytes()
    if key not in self._pinhole_depths:
      self._pinhole_depths[key] = self.metric_depth(self.render(c2w, 0.0, 1.0))
    return self._pinhole_depths[key]

  def depth_range(self, c2w):
    """2nd and 98th percentiles of the A = 0 depth at a pose, file units."""
    depth = self.pinhole_depth(c2w)
    values = depth[np.isfinite(depth)]
    if values.size == 0:
      near, far = self.test.near, self.test.far
      return near / self.test.scene_scale, far / self.test.scene_scale
    return float(np.percentile(values, 2)), float(np.percentile(values, 98))


def parse_focus_pixel(text, width, height):
  """Parses 'x,y' and checks it lies inside the image."""
  try:
    x, y = (int(v) for v in text.split(','))
  except ValueError as e:
    raise ValueError(
      f'--focus_pixel must be "x,y" integers, got {text!r}'
    ) from e
  if not (0 <= x < width and 0 <= y < height):
    raise ValueError(
      f'--focus_pixel={text} is outside the {width}x{height} image'
    )
  return x, y


def distance_flag(name, photo):
  """A distance flag in scene units: --NAME, or --NAME_m in metres, or None."""
  value, metres = getattr(FLAGS, name), getattr(FLAGS, f'{name}_m')
  if metres is None:
    return value
  if value is not None:
    raise ValueError(
      f'give --{name} (scene units) or --{name}_m (metres), not both'
    )
  if metres <= 0:
    raise ValueError(f'--{name}_m must be > 0, got {metres}')
  return float(photo.metres_to_units(metres, f'--{name}_m'))


def choose_apertures(focus_dists, depth_lo, depth_hi, focal_px, photo):
  """Each frame's aperture from the flags, else one with a bounded blur.

  A photographic f-number (--fstop without --focal_length) gives the thin
  lens's aperture at each frame's focus distance (lens_units). The default
  makes the circle of confusion of depth_hi, when focused at depth_lo,
  DEFAULT_MAX_COC_PX pixels wide.

  Args:
    focus_dists: [n] the frames' focus distances, scene units.
    depth_lo: near end of the depth range, scene units.
    depth_hi: far end of the depth range, scene units.
    focal_px: focal length of the render camera, pixels.
    photo: the lens_units.PhotoLens of the flags.

  Returns:
    [n] aperture diameters, scene units.
  """
  n = len(focus_dists)
  if FLAGS.aperture is not None:
    return np.full(n, FLAGS.aperture)
  if FLAGS.fstop is not None:
    if FLAGS.focal_length is not None:
      return np.full(n, lens.fstop_to_aperture(FLAGS.fstop, FLAGS.focal_length))
    return photo.aperture(
      FLAGS.fstop, np.asarray(focus_dists), '--fstop without --focal_length'
    )
  spread = max(depth_hi - depth_lo, 1e-6)
  return np.full(
    n, DEFAULT_MAX_COC_PX * depth_lo * depth_hi / (focal_px * spread)
  )


def choose_focus(renderer, c2w, depth_range, photo):
  """The fixed focus distance: flag, focus pixel, or the middle depth."""
  focus = distance_flag('focus_distance', photo)
  if focus is not None:
    if focus <= 0:
      raise ValueError(f'--focus_distance must be > 0, got {focus}')
    return focus
  if FLAGS.focus_pixel is not None:
    x, y = parse_focus_pixel(
      FLAGS.focus_pixel, renderer.test.width, renderer.test.height
    )
    depth = renderer.pinhole_depth(c2w)[y, x]
    if not np.isfinite(depth):
      raise ValueError(
        f'--focus_pixel={FLAGS.focus_pixel} sees no surface (empty pixel)'
      )
    return float(depth)
  return 0.5 * (depth_range[0] + depth_range[1])


def focus_range(renderer, c2w, photo):
  """The sweep's focus range: flags (scene units or metres), else depth."""
  lo, hi = renderer.depth_range(c2w)
  lo_flag = distance_flag('focus_min', photo)
  hi_flag = distance_flag('focus_max', photo)
  return (
    lo if lo_flag is None else lo_flag,
    hi if hi_flag is None else hi_flag,
  )


def keyframe_lens(frame, where, photo):
  """A keyframe's (aperture, focus distance) in scene units.

  The aperture is "aperture" (scene units) or "fstop" (a thin lens of the
  keyframe's "focal_length_mm", else photo's); the focus distance is
  "focus_distance" (scene units) or "focus_distance_m" (metres).

  Args:
    frame: one keyframe dict.
    where: 'FILE: keyframe i', for messages.
    photo: a lens_units.PhotoLens, or None (photographic keys then fail).

  Returns:
    (aperture >= 0, focus distance > 0), scene units.
  """
  for scene_key, photo_key in (
    ('aperture', 'fstop'),
    ('focus_distance', 'focus_distance_m'),
  ):
    if scene_key in frame and photo_key in frame:
      raise ValueError(
        f'{where}: give "{scene_key}" or "{photo_key}", not both'
      )
    if scene_key not in frame and photo_key not in frame:
      raise ValueError(f'{where}: missing "{scene_key}" (or "{photo_key}")')
  if photo is None:
    for key in ('fstop', 'focus_distance_m'):
      if key in frame:
        raise lens_units.missing_scale_error(f'{where}: "{key}"')
  if 'focus_distance_m' in frame:
    metres = float(frame['focus_distance_m'])
    focus = float(photo.metres_to_units(metres, f'{where}: "focus_distance_m"'))
  else:
    focus = float(frame['focus_distance'])
  if not focus > 0:
    raise ValueError(f'{where}: needs aperture >= 0 and focus_distance > 0')
  if 'fstop' not in frame:
    aperture = float(frame['aperture'])
    if aperture < 0:
      raise ValueError(f'{where}: needs aperture >= 0 and focus_distance > 0')
    return aperture, focus
  focal_mm = frame.get('focal_length_mm')
  try:
    aperture = photo.aperture(
      float(frame['fstop']),
      focus,
      f'{where}: "fstop"',
      None if focal_mm is None else float(focal_mm),
    )
  except ValueError as e:
    message = str(e)
    raise ValueError(
      message if message.startswith(where) else f'{where}: {message}'
    ) from None
  return float(aperture), focus


def load_keyframes(path, test, photo=None):
  """Reads a keyframe file: poses (matrix or test index) and lens values.

  Format: {"keyframes": [{"transform_matrix": 4x4 | "test_index": i,
  "aperture": A | "fstop": N, "focus_distance": l | "focus_distance_m": s,
  "focal_length_mm": optional, "time": optional}, ...]}; keyframe_lens
  converts photographic values with photo.

  Returns:
    [K, 3, 4] scene-frame poses, [K] apertures, [K] focus distances, times.
  """
  data = utils.load_json(path)
  frames = data.get('keyframes') if isinstance(data, dict) else None
  if not frames or not isinstance(frames, list):
    raise ValueError(f'{path}: needs a non-empty "keyframes" list')
  poses, apertures, focus, times = [], [], [], []
  for i, frame in enumerate(frames):
    where = f'{path}: keyframe {i}'
    if 'transform_matrix' in frame:
      pose = np.asarray(frame['transform_matrix'], np.float64)
      if pose.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(pose)):
        raise ValueError(f'{where}: transform_matrix must be finite 4x4')
      pose = pose[:3, :4]
    elif 'test_index' in frame:
      index = int(frame['test_index'])
      if not 0 <= index < test.size:
        raise ValueError(f'{where}: test_index {index} out of range')
      pose = test.camtoworlds[index]
    else:
      raise ValueError(f'{where}: needs "transform_matrix" or "test_index"')
    aperture, focus_dist = keyframe_lens(frame, where, photo)
    poses.append(pose)
    apertures.append(aperture)
    focus.append(focus_dist)
    times.append(float(frame.get('time', i)))
  return np.stack(poses), np.array(apertures), np.array(focus), np.array(times)


def default_path(test, n):
  """A circle around an object scene, or the LLFF spiral."""
  if hasattr(test, 'spiral_path'):
    return test.spiral_path(n)
  positions = test.camtoworlds[:, :3, 3]
  radius = float(np.mean(np.linalg.norm(positions, axis=-1)))
  elevation = float(
    np.rad2deg(np.mean(np.arcsin(positions[:, 2] / np.maximum(radius, 1e-9))))
  )
  return camera_utils.generate_circle_poses(n, radius, elevation)


def write_video(frames, path, fps, quality):
  """Writes uint8 frames as an H.264 MP4 (imageio-ffmpeg)."""
  # imageio-ffmpeg starts ffmpeg with fork+exec, which JAX warns about; the
  # child only execs ffmpeg, so the warning does not apply.
  warnings.filterwarnings('ignore', message='os.fork')
  with imageio_v2.get_writer(
    path, fps=fps, quality=quality, macro_block_size=2
  ) as writer:
    for frame in frames:
      writer.append_data(frame)


def lens_schedule(apertures, focus_dists, photo):
  """lens.json: each frame's lens, also photographic where the scale is known.

  Args:
    apertures: [n] aperture diameters, scene units.
    focus_dists: [n] focus distances, scene units.
    photo: the lens_units.PhotoLens of the flags.

  Returns:
    A list of {"frame", "aperture", "focus_distance"} dicts, with
    "focus_distance_m", "fstop" (the thin lens's, None for a pinhole) and
    "focal_length_mm" where photo has a scale.
  """
  schedule = [
    {'frame': i, 'aperture': float(a), 'focus_distance': float(f)}
    for i, (a, f) in enumerate(zip(apertures, focus_dists, strict=True))
  ]
  if not photo.has_scale:
    return schedule
  metres = photo.units_to_metres(focus_dists)
  fstops = photo.fstop(apertures, focus_dists)
  for entry, m, fstop in zip(schedule, metres, fstops, strict=True):
    entry['focus_distance_m'] = float(m)
    entry['fstop'] = float(fstop) if np.isfinite(fstop) else None
    entry['focal_length_mm'] = photo.focal_length_mm
  return schedule


def check_lens_flags(photo):
  """Fails before the model loads on contradictory or unscaled lens flags."""
  if FLAGS.focal_length is not None and FLAGS.focal_length_mm is not None:
    raise ValueError(
      'give --focal_length (scene units) or --focal_length_mm, not both'
    )
  if FLAGS.fstop is not None and FLAGS.focal_length is None:
    photo.scale('--fstop without --focal_length')
  for name in ('focus_distance', 'focus_min', 'focus_max'):
    distance_flag(name, photo)
  if photo.has_scale:
    print(photo.describe(), file=sys.stderr)


def render_sequence(renderer, name, poses, apertures, focus_dists, photo):
  """Renders and writes one video with its frames and lens schedule."""
  out_dir = os.path.join(renderer.config.train_dir, 'render', name)
  # Every process renders every frame (the rays are split over all
  # devices); process 0 writes.
  writes = jax.process_index() == 0
  os.makedirs(out_dir, exist_ok=True)
  frames = []
  for i in tqdm.trange(len(poses), desc=name, file=sys.stderr):
    out = renderer.render(poses[i], apertures[i], focus_dists[i])
    frame = image.to8b(np.clip(out['rgb'], 0, 1))
    if writes:
      iio.imwrite(os.path.join(out_dir, f'frame_{i:04d}.png'), frame)
    frames.append(frame)
  if not writes:
    return
  schedule = lens_schedule(apertures, focus_dists, photo)
  utils.save_json(os.path.join(out_dir, 'lens.json'), schedule)
  video = os.path.join(renderer.config.train_dir, 'render', f'{name}.mp4')
  write_video(frames, video, FLAGS.fps, FLAGS.quality)
  print(f'wrote {video} and {len(frames)} frames in {out_dir}')


@cli.exit_on_user_error('render.py')
def main(argv):
  """Renders the requested videos."""
  del argv
  if FLAGS.num_frames < 1:
    raise ValueError(f'--num_frames must be >= 1, got {FLAGS.num_frames}')
  if not 0 <= FLAGS.quality <= 10:
    raise ValueError(f'--quality must be in [0, 10], got {FLAGS.quality}')
  config = cli.setup_config(FLAGS)
  test = datasets.load_dataset('test', config)
  cli.report_capture_frame(config, test)
  if FLAGS.focus_pixel is not None:
    parse_focus_pixel(FLAGS.focus_pixel, test.width, test.height)
  if FLAGS.aperture is not None and FLAGS.aperture < 0:
    raise ValueError(f'--aperture must be >= 0, got {FLAGS.aperture}')
  photo = cli.photo_lens(FLAGS, test)
  check_lens_flags(photo)
  mesh = parallel.make_mesh()
  model, params, _ = cli.load_trained_model(config, test, mesh)
  renderer = Renderer(config, test, model, params, mesh)
  n = FLAGS.num_frames

  if FLAGS.mode == 'path':
    if FLAGS.keyframes:
      poses, apertures, focus, times = load_keyframes(
        FLAGS.keyframes, test, photo
      )
      path = camera_utils.interpolate_poses(poses, times, n)
      frame_times = np.linspace(times[0], times[-1], n)
      apertures = np.interp(frame_times, times, apertures)
      focus_dists = np.interp(frame_times, times, focus)
    else:
      path = default_path(test, n)
      lo, hi = focus_range(renderer, test.camtoworlds[0], photo)
      # A focus pull: near to far and back over the path.
      pull = 0.5 - 0.5 * np.cos(np.linspace(0, 2 * np.pi, n))
      focus_dists = lo + (hi - lo) * pull
      apertures = choose_apertures(focus_dists, lo, hi, test.focal, photo)
    render_sequence(renderer, 'path', path, apertures, focus_dists, photo)
    return

  if not FLAGS.all_poses and not 0 <= FLAGS.pose_index < test.size:
    raise ValueError(
      f'--pose_index={FLAGS.pose_index} out of range (test split has '
      f'{test.size} poses)'
    )
  indices = range(test.size) if FLAGS.all_poses else [FLAGS.pose_index]
  for index in indices:
    c2w = test.camtoworlds[index]
    lo, hi = focus_range(renderer, c2w, photo)
    if not 0 < lo <= hi:
      raise ValueError(f'need 0 < focus_min <= focus_max, got {lo}, {hi}')
    poses = np.repeat(c2w[None], n, 0)
    if FLAGS.mode == 'focus_sweep':
      focus_dists = np.linspace(lo, hi, n)
      apertures = choose_apertures(focus_dists, lo, hi, test.focal, photo)
    else:
      focus = choose_focus(renderer, c2w, (lo, hi), photo)
      top = FLAGS.aperture_max
      if top is None:
        top = 2 * choose_apertures([focus], lo, hi, test.focal, photo)[0]
      if top < 0:
        raise ValueError(f'--aperture_max must be >= 0, got {top}')
      apertures = np.linspace(0.0, top, n)
      focus_dists = np.full(n, focus)
    render_sequence(
      renderer,
      f'{FLAGS.mode}_{index:03d}',
      poses,
      apertures,
      focus_dists,
      photo,
    )


if __name__ == '__main__':
  app.run(main)
