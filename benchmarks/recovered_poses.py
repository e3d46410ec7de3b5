"""Training on SfM-recovered poses against training on the true ones.

  python benchmarks/recovered_poses.py [--scene=data/validation/forward_10]
    [--steps=1500] [--upsample=2] [--seed=0] [--no_metric_control]
    [--work_dir=/tmp/nerfocus_recovered_poses] [--name=recovered_poses]

Issue 28's measurement: a user's photos go through tools/process_photos.py
(pycolmap SfM) and gin_configs/colmap.gin; how much does that cost against
the true poses? The scene is a rendered forward-facing LLFF scene whose
poses are known (cameras_c2w.npy, poses_bounds.npy). All its photos go
through process_photos (so the held-out views are placed in the same frame
as the training views), upsampled --upsample times (Lanczos) first: at
256 x 192 SIFT finds too few features for accurate poses
(tests/process_photos_test.py). The camera is SIMPLE_PINHOLE, the renders'
own model, matched exhaustively on one thread, seed 0.

Reported:
* registered / total photos, mean reprojection error;
* pose errors after the Umeyama alignment of the centres
  (nerfocus_jax/pose_align.py): rotation degrees max / mean, centre error
  max / mean in percent of the scene radius (the RMS spread of the true
  centres), as tests/process_photos_test.py measures them;
* the recovered focal length (at the renders' size) against the true one;
* the same field, P-training, batch and steps trained on
  (a) 'true_ndc': the true poses, the scene's own layout config
      (gin_configs/llff_demo.gin: NDC rays, cylinders);
  (b) 'recovered': the recovered COLMAP model (gin_configs/colmap.gin:
      metric rays, cones; the COLMAP loader rejects NDC), its test views at
      their recovered poses and focal, as a user gets them;
  (c) 'true_metric' (unless --no_metric_control): the true poses with
      llff_demo.gin's rays made metric cones (Config.use_ndc = False), so
      (b) - (c) is the cost of the poses alone and (a) - (c) that of
      leaving NDC;
  each scored at A = 0 on the same held-out photos (every 8th by name in
  both layouts, checked here) by eval.py: PSNR, SSIM, LPIPS; with the CPU
  seconds (user + system) of each train.py process and its training-loop
  wall clock (TRAIN_DIR/timing.json).

Both layouts train and test on the same pixels: the COLMAP scene's
images_{upsample}/ holds the renders themselves (not a downscale of their
upsampled copies), and its runs use Config.factor = upsample, at which the
loader scales the recovered intrinsics to the renders' size. Finished runs
in --work_dir are reused (delete it after changing a config). Writes
benchmarks/results/recovered_poses/NAME.json, after every run.
"""

import argparse
import os
import resource
import sys
import time

import numpy as np
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import datasets  # noqa: E402
from nerfocus_jax import pose_align  # noqa: E402
from nerfocus_jax import utils  # noqa: E402
from nerfocus_jax.datasets import base  # noqa: E402

BENCHMARK = 'recovered_poses'
TRUE_GIN = ('gin_configs/llff_demo.gin',)
COLMAP_GIN = ('gin_configs/colmap.gin',)
# The metric control: llff_demo.gin's rays as colmap.gin casts them.
METRIC_BINDINGS = ('Config.use_ndc = False', "Model.ray_shape = 'cone'")
# tests/process_photos_test.py's options: the renders' camera model, and
# more SIFT features than COLMAP's default threshold finds on renders.
CAMERA_MODEL = 'SIMPLE_PINHOLE'
SIFT_PEAK_THRESHOLD = 0.002


def _load_tool():
  """tools/process_photos.py as a module (tools/ is not a package)."""
  import importlib.util  # noqa: PLC0415

  path = os.path.join(common.REPO, 'tools', 'process_photos.py')
  spec = importlib.util.spec_from_file_location('process_photos', path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


def write_upsampled(src_dir: str, photo_dir: str, upsample: int) -> list[str]:
  """The photos of src_dir, upsampled (Lanczos) into photo_dir; their names.

  A photo with alpha is put over white first, as a photo of the object
  before a white backdrop would show it.
  """
  names = base.list_images(src_dir)
  os.makedirs(photo_dir, exist_ok=True)
  for name in names:
    with Image.open(os.path.join(src_dir, name)) as img:
      if 'A' in img.getbands():
        rgba = img.convert('RGBA')
        img = Image.new('RGB', rgba.size, (255, 255, 255))
        img.paste(rgba, mask=rgba.getchannel('A'))
      else:
        img = img.convert('RGB')
      size = (img.width * upsample, img.height * upsample)
      img.resize(size, Image.LANCZOS).save(os.path.join(photo_dir, name))
  return names


def write_native_images(scene: str, colmap_scene: str, upsample: int):
  """Puts the renders themselves in colmap_scene/images_{upsample}/.

  So Config.factor = upsample trains on the pixels the true-pose runs do.
  """
  folder = os.path.join(colmap_scene, f'images_{upsample}')
  os.makedirs(folder, exist_ok=True)
  for name in base.list_images(os.path.join(colmap_scene, 'images')):
    with Image.open(os.path.join(scene, 'images', name)) as img:
      img.convert('RGB').save(os.path.join(folder, name))


def pose_summary(errors: pose_align.PoseErrors) -> dict:
  """The numbers of PoseErrors a report gives."""
  return {
    'rotation_deg_max': float(errors.rotation_deg.max()),
    'rotation_deg_mean': float(errors.rotation_deg.mean()),
    'centre_percent_max': float(errors.centre_percent.max()),
    'centre_percent_mean': float(errors.centre_percent.mean()),
    'scene_radius': errors.radius,
    'alignment_scale': errors.alignment.scale,
  }


def _dataset(gin_files, bindings, data_dir, split):
  configs.parse_gin(
    [os.path.join(common.REPO, g) for g in gin_files],
    list(bindings),
    data_dir=data_dir,
  )
  return datasets.load_dataset(split, configs.load_config())


def matched_split(names_a: list[str], names_b: list[str], what: str):
  """SystemExit unless two layouts' splits hold the same photos, in order."""
  if list(names_a) != list(names_b):
    raise SystemExit(
      f'the {what} splits differ: {list(names_a)} against {list(names_b)}'
    )


def loaded_poses(gin_files, bindings, data_dir) -> dict:
  """{name: [3, 4] c2w} of every photo, as a loader reads them."""
  poses = {}
  for split in ('train', 'test'):
    ds = _dataset(gin_files, bindings, data_dir, split)
    poses.update(zip(ds.names, ds.camtoworlds, strict=True))
  return poses


def recovered_focal(model_dir: str, upsample: int) -> float:
  """The model's (one) focal length in pixels of the renders' size."""
  import pycolmap  # noqa: PLC0415 (the colmap extra)

  rec = pycolmap.Reconstruction(model_dir)
  focals = [cam.params[0] for cam in rec.cameras.values()]
  if len(focals) != 1:
    raise SystemExit(f'{model_dir}: expected one camera, got {len(focals)}')
  return float(focals[0]) / upsample


def true_focal(scene: str) -> float:
  """The focal length in pixels of poses_bounds.npy (its hwf column)."""
  rows = np.load(os.path.join(scene, 'poses_bounds.npy'))
  return float(rows[0, :15].reshape(3, 5)[2, 4])


def train_and_eval(name, gin_files, bindings, data_dir, work_dir, steps):
  """Trains (or reuses) WORK_DIR/name for steps, scores it at A = 0."""
  train_dir = os.path.join(work_dir, name)
  if common.has_checkpoint(train_dir) and (
    not common.trained_to(train_dir, steps)
    or common.trained_to(train_dir, steps + 1)
  ):
    raise SystemExit(
      f'{train_dir} holds a run of other than {steps} steps: remove it or '
      'use another --work_dir'
    )
  bindings = list(bindings) + [
    f'Config.max_steps = {steps}',
    'Config.eval_every = 0',
  ]
  before = resource.getrusage(resource.RUSAGE_CHILDREN)
  seconds = common.train(
    gin_files, bindings, data_dir, train_dir, log=train_dir + '.log'
  )
  after = resource.getrusage(resource.RUSAGE_CHILDREN)
  cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
  metrics = common.run_eval(gin_files, bindings, data_dir, train_dir)
  result = {
    'gin_configs': list(gin_files),
    'gin_bindings': bindings,
    'data_dir': os.path.relpath(data_dir, common.REPO)
    if data_dir.startswith(common.REPO)
    else data_dir,
    'steps': metrics['step'],
    'psnr': metrics['psnr'],
    'ssim': metrics['ssim'],
    'lpips': metrics.get('lpips'),
    'per_image': {
      im['name']: {'psnr': im['psnr'], 'ssim': im['ssim']}
      for im in metrics['per_image']
    },
    # NaN: a reused run, whose train.py this process did not time.
    'train_cpu_seconds': cpu if not np.isnan(seconds) else float('nan'),
    'train_wall_seconds': seconds,
    'loop_seconds': common.loop_seconds(train_dir),
  }
  print(f'{name}: {result}', flush=True)
  return result


def parse_args(argv=None) -> argparse.Namespace:
  """The flags (module docstring)."""
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument(
    '--scene', default=os.path.join('data', 'validation', 'forward_10')
  )
  parser.add_argument('--steps', type=int, default=1500)
  parser.add_argument('--upsample', type=int, default=2)
  parser.add_argument(
    '--seed', type=int, default=0, help='Config.seed of every run.'
  )
  parser.add_argument(
    '--no_metric_control',
    action='store_true',
    help='Skip the true_metric control run.',
  )
  parser.add_argument('--work_dir', default='/tmp/nerfocus_recovered_poses')
  parser.add_argument('--name', default=BENCHMARK)
  return parser.parse_args(argv)


def main(argv=None):
  """Runs the benchmark (module docstring)."""
  args = parse_args(argv)
  scene = os.path.join(common.REPO, args.scene)
  if common.scene_layout(scene) != 'llff':
    raise SystemExit(f'{args.scene}: needs a forward-facing LLFF scene')
  os.makedirs(args.work_dir, exist_ok=True)
  out = os.path.join(common.results_dir(BENCHMARK), f'{args.name}.json')
  report = {'scene': args.scene, 'steps': args.steps}
  report['upsample'] = args.upsample
  seed = (f'Config.seed = {args.seed}',) if args.seed else ()

  # 1. Poses from the photos.
  colmap_scene = os.path.join(args.work_dir, 'colmap_scene')
  names = base.list_images(os.path.join(scene, 'images'))
  if not os.path.isdir(os.path.join(colmap_scene, 'sparse')):
    photos = os.path.join(args.work_dir, 'photos')
    write_upsampled(os.path.join(scene, 'images'), photos, args.upsample)
    tool = _load_tool()
    options = tool.Options(
      camera_model=CAMERA_MODEL,
      sift_peak_threshold=SIFT_PEAK_THRESHOLD,
      num_threads=1,
      factors=(),
      overwrite=True,
    )
    start = time.time()
    result = tool.process_photos(photos, colmap_scene, options)
    report['sfm'] = {
      'registered': len(result.registered),
      'total': len(names),
      'unregistered': result.unregistered,
      'num_points': result.num_points,
      'reprojection_error_px': result.reprojection_error,
      'seconds': time.time() - start,
      'options': {
        'camera_model': CAMERA_MODEL,
        'sift_peak_threshold': SIFT_PEAK_THRESHOLD,
        'matcher': options.matcher,
        'num_threads': 1,
        'seed': options.seed,
      },
    }
    utils.save_json(os.path.join(args.work_dir, 'sfm.json'), report['sfm'])
    write_native_images(scene, colmap_scene, args.upsample)
  else:
    report['sfm'] = utils.load_json(os.path.join(args.work_dir, 'sfm.json'))
  if report['sfm']['registered'] != len(names):
    raise SystemExit(
      f'{report["sfm"]["registered"]} of {len(names)} photos registered: '
      'the test split would differ between the layouts'
    )
  factor = (f'Config.factor = {args.upsample}',)
  poses = loaded_poses(COLMAP_GIN, factor, colmap_scene)
  true = np.load(os.path.join(scene, 'cameras_c2w.npy'))
  errors = pose_align.pose_errors(
    np.stack([poses[n] for n in names]), true[:, :3, :4]
  )
  report['pose_errors'] = pose_summary(errors)
  model_dir = os.path.join(colmap_scene, 'sparse', '0')
  focal = recovered_focal(model_dir, args.upsample)
  report['focal_px'] = {
    'recovered': focal,
    'true': true_focal(scene),
    'ratio': focal / true_focal(scene),
  }
  print(f'poses: {report["pose_errors"]}, focal: {report["focal_px"]}')

  # 2. The held-out photos must be the same in both layouts.
  test_names = {
    'llff': _dataset(TRUE_GIN, (), scene, 'test').names,
    'colmap': _dataset(COLMAP_GIN, factor, colmap_scene, 'test').names,
  }
  matched_split(test_names['llff'], test_names['colmap'], 'test')
  report['test_images'] = list(test_names['llff'])
  common.save_report(out, report)

  # 3. Training and A = 0 scores.
  runs = [
    ('true_ndc', TRUE_GIN, (), scene),
    ('recovered', COLMAP_GIN, factor, colmap_scene),
  ]
  if not args.no_metric_control:
    runs.append(('true_metric', TRUE_GIN, METRIC_BINDINGS, scene))
  report['runs'] = {}
  for name, gin_files, bindings, data_dir in runs:
    report['runs'][name] = train_and_eval(
      name, gin_files, bindings + seed, data_dir, args.work_dir, args.steps
    )
    gaps = {}
    for other in ('true_ndc', 'true_metric'):
      if other in report['runs'] and 'recovered' in report['runs']:
        for metric in ('psnr', 'ssim'):
          gaps[f'{metric}_{other}_minus_recovered'] = (
            report['runs'][other][metric] - report['runs']['recovered'][metric]
          )
    report['gaps'] = gaps
    common.save_report(out, report)
  print(f'wrote {out}: gaps {report["gaps"]}')


if __name__ == '__main__':
  main()
