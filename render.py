"""Renders focus-stack videos: focus sweeps, aperture sweeps, camera paths.

  python render.py --gin_configs=... --data_dir=DIR --train_dir=DIR \
    --mode=focus_sweep|aperture_sweep|path [--pose_index=0 | --all_poses]

Lens values on the command line and in keyframe files are metric, in the
units of the scene's files (docs/conventions.md). The aperture is a
diameter (--aperture) or an f-number with a focal length (--fstop,
--focal_length). Writes TRAIN_DIR/render/<name>.mp4, the PNG frames in
TRAIN_DIR/render/<name>/ and the per-frame lens in <name>/lens.json.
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
from nerfocus_jax import parallel
from nerfocus_jax import renderer
from nerfocus_jax import utils

configs.define_common_flags()
cli.define_distributed_flags()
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
flags.DEFINE_float('fstop', None, 'f-number (with --focal_length).')
flags.DEFINE_float('focal_length', None, 'Lens focal length, scene units.')
flags.DEFINE_float('aperture_max', None, 'aperture_sweep: largest aperture.')
flags.DEFINE_float('focus_distance', None, 'Fixed focus distance.')
flags.DEFINE_string(
  'focus_pixel', None, 'x,y: focus at the depth seen at this pixel.'
)
flags.DEFINE_float('focus_min', None, 'Sweep start (default: scene depth).')
flags.DEFINE_float('focus_max', None, 'Sweep end (default: scene depth).')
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


def choose_aperture(depth_lo, depth_hi, focal_px):
  """The aperture from the flags, else one with a visible, bounded blur.

  The default makes the circle of confusion of depth_hi, when focused at
  depth_lo, DEFAULT_MAX_COC_PX pixels wide.
  """
  if FLAGS.aperture is not None:
    return FLAGS.aperture
  if FLAGS.fstop is not None:
    if FLAGS.focal_length is None:
      raise ValueError('--fstop needs --focal_length (scene units)')
    return lens.fstop_to_aperture(FLAGS.fstop, FLAGS.focal_length)
  spread = max(depth_hi - depth_lo, 1e-6)
  return DEFAULT_MAX_COC_PX * depth_lo * depth_hi / (focal_px * spread)


def choose_focus(renderer, c2w, depth_range):
  """The fixed focus distance: flag, focus pixel, or the middle depth."""
  if FLAGS.focus_distance is not None:
    if FLAGS.focus_distance <= 0:
      raise ValueError(
        f'--focus_distance must be > 0, got {FLAGS.focus_distance}'
      )
    return FLAGS.focus_distance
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


def load_keyframes(path, test):
  """Reads a keyframe file: poses (matrix or test index) and lens values.

  Format: {"keyframes": [{"transform_matrix": 4x4 | "test_index": i,
  "aperture": A, "focus_distance": l, "time": optional}, ...]}.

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
    for key in ('aperture', 'focus_distance'):
      if key not in frame:
        raise ValueError(f'{where}: missing "{key}"')
    if frame['aperture'] < 0 or frame['focus_distance'] <= 0:
      raise ValueError(f'{where}: needs aperture >= 0 and focus_distance > 0')
    poses.append(pose)
    apertures.append(float(frame['aperture']))
    focus.append(float(frame['focus_distance']))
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


def render_sequence(renderer, name, poses, apertures, focus_dists):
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
  schedule = [
    {'frame': i, 'aperture': float(a), 'focus_distance': float(f)}
    for i, (a, f) in enumerate(zip(apertures, focus_dists, strict=True))
  ]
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
  if FLAGS.focus_pixel is not None:
    parse_focus_pixel(FLAGS.focus_pixel, test.width, test.height)
  if FLAGS.aperture is not None and FLAGS.aperture < 0:
    raise ValueError(f'--aperture must be >= 0, got {FLAGS.aperture}')
  mesh = parallel.make_mesh()
  model, params, _ = cli.load_trained_model(config, test, mesh)
  renderer = Renderer(config, test, model, params, mesh)
  n = FLAGS.num_frames

  if FLAGS.mode == 'path':
    if FLAGS.keyframes:
      poses, apertures, focus, times = load_keyframes(FLAGS.keyframes, test)
      path = camera_utils.interpolate_poses(poses, times, n)
      frame_times = np.linspace(times[0], times[-1], n)
      apertures = np.interp(frame_times, times, apertures)
      focus_dists = np.interp(frame_times, times, focus)
    else:
      path = default_path(test, n)
      lo, hi = renderer.depth_range(test.camtoworlds[0])
      lo = FLAGS.focus_min if FLAGS.focus_min is not None else lo
      hi = FLAGS.focus_max if FLAGS.focus_max is not None else hi
      aperture = choose_aperture(lo, hi, test.focal)
      # A focus pull: near to far and back over the path.
      pull = 0.5 - 0.5 * np.cos(np.linspace(0, 2 * np.pi, n))
      focus_dists = lo + (hi - lo) * pull
      apertures = np.full(n, aperture)
    render_sequence(renderer, 'path', path, apertures, focus_dists)
    return

  if not FLAGS.all_poses and not 0 <= FLAGS.pose_index < test.size:
    raise ValueError(
      f'--pose_index={FLAGS.pose_index} out of range (test split has '
      f'{test.size} poses)'
    )
  indices = range(test.size) if FLAGS.all_poses else [FLAGS.pose_index]
  for index in indices:
    c2w = test.camtoworlds[index]
    lo, hi = renderer.depth_range(c2w)
    lo = FLAGS.focus_min if FLAGS.focus_min is not None else lo
    hi = FLAGS.focus_max if FLAGS.focus_max is not None else hi
    if not 0 < lo <= hi:
      raise ValueError(f'need 0 < focus_min <= focus_max, got {lo}, {hi}')
    poses = np.repeat(c2w[None], n, 0)
    if FLAGS.mode == 'focus_sweep':
      aperture = choose_aperture(lo, hi, test.focal)
      focus_dists = np.linspace(lo, hi, n)
      apertures = np.full(n, aperture)
    else:
      focus = choose_focus(renderer, c2w, (lo, hi))
      top = FLAGS.aperture_max
      if top is None:
        top = 2 * choose_aperture(lo, hi, test.focal)
      if top < 0:
        raise ValueError(f'--aperture_max must be >= 0, got {top}')
      apertures = np.linspace(0.0, top, n)
      focus_dists = np.full(n, focus)
    render_sequence(
      renderer, f'{FLAGS.mode}_{index:03d}', poses, apertures, focus_dists
    )


if __name__ == '__main__':
  app.run(main)
