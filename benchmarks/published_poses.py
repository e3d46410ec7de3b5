"""tools/process_photos.py on real photos against the poses published with them.

  python benchmarks/published_poses.py --photos=DIR --transforms=FILE
    [--camera_model=OPENCV] [--upsample=1] [--sift_peak_threshold=T]
    [--known_focal] [--scene=DIR]
    [--work_dir=/tmp/nerfocus_published_poses] [--name=published_poses]

Real photos have no true poses. The nearest reference is a capture
published with poses that another structure-from-motion run made, such as
instant-ngp's fox (data/nerf/fox in NVlabs/instant-ngp: 50 phone photos of
1080 x 1920 and a transforms.json that COLMAP made through its
colmap2nerf.py). The photos go through tools/process_photos.py as a user's
would (one shared camera, exhaustive matching, one thread, seed 0) and the
recovered model is compared with the published poses of the same photos
(by file name without extension).

A rendered object scene is read the same way: --photos=SCENE/train and
--transforms=SCENE/transforms_train.json (the Blender layout: extensionless
file_paths, the focal length from camera_angle_x), where the poses are
true, not another SfM run's. Renders too small for SIFT are upsampled
first (--upsample, as benchmarks/recovered_poses.py does for forward-facing
scenes); --known_focal gives the tool the true focal length (its
--focal_px), as a user with a calibrated lens would.

Reported:
* registered / total photos, 3D points, mean reprojection error, seconds;
* the recovered intrinsics against the published ones (fl_x, fl_y, cx, cy,
  k1, k2, p1, p2);
* pose differences after the Umeyama alignment of the centres
  (nerfocus_jax/pose_align.py), as benchmarks/recovered_poses.py reports
  them: rotation degrees max / mean, centre max / mean in percent of the
  RMS spread of the published centres;
* the rotation difference left after turning every recovered camera by
  the difference of the two principal points. process_photos keeps
  COLMAP's principal point at the image centre; a published one d pixels
  off it puts the optical axis atan(d / f) away, and every camera's
  rotation differs by that turn although the rays are the same.

Reuses WORK_DIR/scene when it holds a model (delete it to run the SfM
again); --scene=DIR compares a scene the tool made before instead.
Writes benchmarks/results/published_poses/NAME.json.
"""

import argparse
import dataclasses
import os
import sys
import time

import numpy as np
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import recovered_poses  # noqa: E402

from nerfocus_jax import capture_frame  # noqa: E402
from nerfocus_jax import pose_align  # noqa: E402
from nerfocus_jax import utils  # noqa: E402
from nerfocus_jax.datasets import base  # noqa: E402
from nerfocus_jax.datasets import colmap  # noqa: E402

BENCHMARK = 'published_poses'
INTRINSICS = ('fl_x', 'fl_y', 'cx', 'cy', 'k1', 'k2', 'p1', 'p2')


def _stem(path: str) -> str:
  """A photo's name without folder or extension: what frames match on."""
  return os.path.splitext(os.path.basename(path))[0]


def published_poses(
  transforms_path: str,
  photo_size: tuple[int, int] | None = None,
  upsample: int = 1,
) -> tuple[dict, dict]:
  """({photo stem: [3, 4] c2w}, {intrinsic: value}) of a transforms.json.

  Frames match photos by name without extension, so the Blender layout's
  extensionless file_paths ('./train/r_0') match too. The file's own
  fl_x, fl_y, cx, cy are in pixels of the published photos: they are
  multiplied by upsample, the photos' scale in SfM. A file with only
  camera_angle_x (the Blender layout) gives fl_x = fl_y = w / 2 /
  tan(camera_angle_x / 2) and the principal point at the centre of photos
  of photo_size (w, h), the size SfM sees.
  """
  record = utils.load_json(transforms_path)
  poses = {
    _stem(frame['file_path']): np.asarray(
      frame['transform_matrix'], np.float64
    )[:3, :4]
    for frame in record['frames']
  }
  pixels = ('fl_x', 'fl_y', 'cx', 'cy')
  intrinsics = {
    k: float(record[k]) * (upsample if k in pixels else 1)
    for k in INTRINSICS
    if k in record
  }
  if 'fl_x' not in intrinsics and 'camera_angle_x' in record and photo_size:
    w, h = photo_size
    focal = 0.5 * w / np.tan(0.5 * float(record['camera_angle_x']))
    intrinsics.update(fl_x=focal, fl_y=focal, cx=w / 2, cy=h / 2)
  return poses, intrinsics


def recovered_model(model_dir: str) -> tuple[dict, dict, dict]:
  """Poses, intrinsics and a summary of a COLMAP model.

  Returns:
    {photo name: [3, 4] NeRF c2w}, {intrinsic: value} of its one camera
    (OPENCV parameter order; a single focal length counts as both), and
    {num_points, reprojection_error_px, camera_model}.
  """
  import pycolmap  # noqa: PLC0415 (the colmap extra)

  rec = pycolmap.Reconstruction(model_dir)
  poses = {}
  for image in rec.images.values():
    pose = colmap._pose_of(image).matrix()
    poses[image.name] = colmap.cam_from_world_to_c2w(pose[:, :3], pose[:, 3])
  cameras = list(rec.cameras.values())
  if len(cameras) != 1:
    raise SystemExit(f'{model_dir}: expected one camera, got {len(cameras)}')
  params = [float(p) for p in cameras[0].params]
  if len(params) == 3:  # SIMPLE_PINHOLE: f, cx, cy
    params = [params[0], params[0], params[1], params[2]]
  summary = {
    'num_points': int(rec.num_points3D()),
    'reprojection_error_px': float(rec.compute_mean_reprojection_error()),
    'camera_model': str(cameras[0].model).rsplit('.', 1)[-1],
  }
  return poses, dict(zip(INTRINSICS, params, strict=False)), summary


def principal_point_turn(
  offset_px: tuple[float, float], focal_px: float
) -> np.ndarray:
  """[3, 3] the camera-frame turn from one principal point to another.

  A principal point offset_px = (dx, dy) pixels (image x right, y down)
  from another, at focal length focal_px, puts the optical axis along
  (dx, dy, f) in OpenCV camera axes: (dx, -dy, -f) in NeRF camera axes
  (x right, y up, looking down -z). The smallest rotation that takes -z to
  it, applied on the right of a NeRF c2w rotation, turns a camera of the
  first principal point into one of the second with the same rays.
  """
  axis = np.array([offset_px[0], -offset_px[1], -focal_px], np.float64)
  # The smallest turn taking -z to the axis is the one taking +z to -axis:
  # the inverse of the one taking -axis to +z.
  return capture_frame.up_rotation(-axis).T


def compare(recovered: dict, published: dict, turn=None) -> dict:
  """pose_align errors of the photos in both, as recovered_poses gives them.

  Args:
    recovered: {name: [3, 4] c2w}.
    published: {name: [3, 4] c2w}; names match without their extensions.
    turn: [3, 3] applied on the right of every recovered rotation first.
  """
  recovered = {_stem(name): pose for name, pose in recovered.items()}
  published = {_stem(name): pose for name, pose in published.items()}
  names = sorted(set(recovered) & set(published))
  rec = np.stack([recovered[n] for n in names])
  if turn is not None:
    rec = rec.copy()
    rec[:, :, :3] = rec[:, :, :3] @ turn
  errors = pose_align.pose_errors(rec, np.stack([published[n] for n in names]))
  return {'photos': len(names), **recovered_poses.pose_summary(errors)}


def parse_args(argv=None) -> argparse.Namespace:
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--photos', required=True, help='folder of photos')
  parser.add_argument(
    '--transforms', required=True, help='the published transforms.json'
  )
  parser.add_argument('--camera_model', default='OPENCV')
  parser.add_argument(
    '--upsample',
    type=int,
    default=1,
    help='SfM runs on copies upsampled this many times (Lanczos; alpha '
    'over white), for renders too small for SIFT (default 1: the photos)',
  )
  parser.add_argument(
    '--sift_peak_threshold',
    type=float,
    default=None,
    help="process_photos' --sift_peak_threshold (default: the tool's)",
  )
  parser.add_argument(
    '--known_focal',
    action='store_true',
    help='give process_photos the published focal length (--focal_px), as '
    'a user who knows the lens would',
  )
  parser.add_argument(
    '--scene',
    default=None,
    help='a scene tools/process_photos.py already made from --photos '
    '(then no SfM runs here)',
  )
  parser.add_argument('--work_dir', default='/tmp/nerfocus_published_poses')
  parser.add_argument('--name', default=BENCHMARK)
  args = parser.parse_args(argv)
  if args.upsample < 1:
    parser.error(f'--upsample must be >= 1, got {args.upsample}')
  return args


def _photo_size(photo_dir: str) -> tuple[int, int]:
  """(width, height) of the folder's first photo."""
  with Image.open(
    os.path.join(photo_dir, base.list_images(photo_dir)[0])
  ) as img:
    return img.size


def main(argv=None):
  """Runs the benchmark (module docstring)."""
  args = parse_args(argv)
  scene = os.path.join(args.work_dir, 'scene')
  model_dir = os.path.join(scene, 'sparse', '0')
  report = {
    'command': common.command_line(),
    'machine': common.machine(),
    'photos': os.path.abspath(args.photos),
    'transforms': os.path.abspath(args.transforms),
    'upsample': args.upsample,
  }
  photo_dir = args.photos
  if args.upsample > 1:
    photo_dir = os.path.join(args.work_dir, 'photos')
    recovered_poses.write_upsampled(args.photos, photo_dir, args.upsample)
  published, pub_intrinsics = published_poses(
    args.transforms, _photo_size(photo_dir), args.upsample
  )
  focal_px = None
  if args.known_focal:
    if 'fl_x' not in pub_intrinsics:
      raise SystemExit(f'{args.transforms}: no focal length for --known_focal')
    focal_px = 0.5 * (pub_intrinsics['fl_x'] + pub_intrinsics['fl_y'])
    report['known_focal_px'] = focal_px
  if args.scene:
    scene = args.scene
    model_dir = os.path.join(scene, 'sparse', '0')
  elif not os.path.isdir(model_dir):
    tool = recovered_poses._load_tool()
    options = tool.Options(
      camera_model=args.camera_model,
      num_threads=1,
      factors=(),
      overwrite=True,
      focal_px=focal_px,
    )
    if args.sift_peak_threshold is not None:
      options = dataclasses.replace(
        options, sift_peak_threshold=args.sift_peak_threshold
      )
    start = time.time()
    tool.process_photos(photo_dir, scene, options)
    report['sfm_seconds'] = time.time() - start
    report['sfm_options'] = dataclasses.asdict(options)
  report['scene'] = os.path.abspath(scene)
  recovered, rec_intrinsics, sfm = recovered_model(model_dir)
  photos = base.list_images(photo_dir)
  report['sfm'] = {
    'registered': len(recovered),
    'total': len(photos),
    'unregistered': sorted(set(photos) - set(recovered)),
    'published_frames': len(published),
    **sfm,
  }
  report['intrinsics'] = {
    'recovered': rec_intrinsics,
    'published': pub_intrinsics,
  }
  report['pose_differences'] = compare(recovered, published)
  if {'cx', 'cy'} <= set(pub_intrinsics):
    offset = (
      pub_intrinsics['cx'] - rec_intrinsics['cx'],
      pub_intrinsics['cy'] - rec_intrinsics['cy'],
    )
    turn = principal_point_turn(offset, rec_intrinsics['fl_x'])
    report['principal_point_offset_px'] = list(offset)
    report['principal_point_turn_deg'] = float(
      pose_align.rotation_angles_deg(np.eye(3), turn)
    )
    report['pose_differences_same_principal_point'] = compare(
      recovered, published, turn
    )
  print(
    f'{report["sfm"]["registered"]} of {report["sfm"]["total"]} photos '
    f'registered; against the published poses: '
    f'{report["pose_differences"]}; principal points aligned: '
    f'{report.get("pose_differences_same_principal_point")}'
  )
  out = os.path.join(common.results_dir(BENCHMARK), f'{args.name}.json')
  common.save_report(out, report)


if __name__ == '__main__':
  main()
