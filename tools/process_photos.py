"""A folder of photos to a COLMAP model that nerfocus_jax trains on.

Runs COLMAP through pycolmap (the colmap extra: pip install -e '.[colmap]'):
SIFT features, matching (exhaustive, or sequential for video frames) and
incremental mapping, and writes the scene the COLMAP loader reads
(gin_configs/colmap.gin):
```
scene/
  images/            the registered photos, copied as they are
  images_2/ ...      copies downscaled by each --factors (area averaging)
  sparse/0/          cameras.bin images.bin points3D.bin: the largest model
  database.db        COLMAP's features and matches
```
  python tools/process_photos.py photos/ scene/ [--camera_model=OPENCV]
      [--per_image_cameras] [--matcher=sequential] [--factors=2,4,8]
      [--focal_px=F]

Photos are read as stored (COLMAP ignores EXIF orientation; so does the
loader where the model fits the stored pixels). One camera is shared by all
photos unless --per_image_cameras. A known focal length (--focal_px, in
pixels of the photos) is kept as given instead of estimated: a narrow
capture leaves focal length and depth ambiguous. Photos the mapper cannot
place are named and left out of images/; the run fails with a one-line
message when there are too few photos, no model or too few photos in it.
"""

import argparse
from collections.abc import Callable
from collections.abc import Sequence
import dataclasses
import os
import shutil
import sys
import tempfile
import time
from typing import Any
from typing import Optional

from PIL import Image

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from nerfocus_jax.datasets import base  # noqa: E402
from nerfocus_jax.datasets import colmap  # noqa: E402

DATABASE = 'database.db'
# Structure from motion needs three photos to place more than a pair.
MIN_PHOTOS = 3
# How many unregistered photos the summary names.
NAMED_PHOTOS = 5
# COLMAP's SIFT default (SiftExtraction.peak_threshold).
SIFT_PEAK_THRESHOLD = 0.02 / 3
MATCHERS = ('exhaustive', 'sequential')
MIN_PYCOLMAP = 4


@dataclasses.dataclass(frozen=True)
class Options:
  """How the photos are processed (the flags of the same names)."""

  camera_model: str = 'OPENCV'
  per_image_cameras: bool = False
  matcher: str = 'exhaustive'
  factors: tuple[int, ...] = (2, 4, 8)
  sift_peak_threshold: float = SIFT_PEAK_THRESHOLD
  focal_px: Optional[float] = None
  min_registered_fraction: float = 0.5
  num_threads: int = -1
  seed: int = 0
  overwrite: bool = False


@dataclasses.dataclass(frozen=True)
class Result:
  """What a run produced.

  Attributes:
    registered: names of the photos in the model, sorted.
    unregistered: names of the photos left out, sorted.
    num_models: how many models the mapper produced (the largest is kept).
    num_points: 3D points of the kept model.
    reprojection_error: its mean reprojection error, pixels.
    model_dir: scene/sparse/0.
  """

  registered: list[str]
  unregistered: list[str]
  num_models: int
  num_points: int
  reprojection_error: float
  model_dir: str


def _pycolmap() -> Any:
  """The pycolmap module, or SystemExit saying how to install it."""
  try:
    import pycolmap  # noqa: PLC0415 (optional dependency, the colmap extra)
  except ImportError:
    raise SystemExit(
      "process_photos.py needs pycolmap: pip install -e '.[colmap]'"
    ) from None
  # 4.0 took the camera model from reader_options (earlier versions
  # overwrote it) and has the options classes used here.
  if int(pycolmap.__version__.split('.')[0]) < MIN_PYCOLMAP:
    raise SystemExit(
      f'process_photos.py needs pycolmap >= {MIN_PYCOLMAP}.0, found '
      f'{pycolmap.__version__}: pip install -U pycolmap'
    )
  return pycolmap


def _photos(count: int) -> str:
  """'1 photo', '2 photos'."""
  return f'{count} photo' + 's' * (count != 1)


def find_photos(photo_dir: str) -> list[str]:
  """The photo names of a folder, sorted; SystemExit for fewer than 3."""
  try:
    names = base.list_images(photo_dir)
  except base.DataError as e:
    raise SystemExit(str(e)) from None
  if len(names) < MIN_PHOTOS:
    raise SystemExit(
      f'{photo_dir}: {_photos(len(names))}; structure '
      f'from motion needs at least {MIN_PHOTOS} (better 20 or more, each '
      'overlapping the next)'
    )
  return names


def check_one_size(photo_dir: str, names: list[str]) -> tuple[int, int]:
  """The photos' common (width, height); SystemExit where they differ."""
  sizes = {}
  for name in names:
    with Image.open(os.path.join(photo_dir, name)) as img:
      sizes.setdefault(img.size, []).append(name)
  if len(sizes) > 1:
    counts = ', '.join(
      f'{w}x{h}: {len(n)} (e.g. {n[0]})' for (w, h), n in sizes.items()
    )
    raise SystemExit(
      f'{photo_dir}: photos of {len(sizes)} sizes ({counts}); nerfocus_jax '
      'trains on photos of one size: crop or leave out the others'
    )
  return next(iter(sizes))


def _check_output(
  photo_dir: str, scene_dir: str, factors: Sequence[int], overwrite: bool
):
  """Refuses to overwrite a scene, or to write over the photos themselves.

  With overwrite, removes what an earlier run wrote.
  """
  ours = ['images', 'sparse', DATABASE]
  ours += [f'images_{n}' for n in factors]
  if os.path.isdir(scene_dir):
    ours += [
      n
      for n in os.listdir(scene_dir)
      if n.startswith('images_') and n[7:].isdigit() and n not in ours
    ]
  found = [n for n in ours if os.path.exists(os.path.join(scene_dir, n))]
  photos = os.path.realpath(photo_dir)
  for name in found:
    path = os.path.realpath(os.path.join(scene_dir, name))
    if os.path.commonpath([photos, path]) == path:
      raise SystemExit(
        f"{photo_dir}: the photos are inside the output's {name}/, which "
        'this tool writes; give the folder they came from (the registered '
        'ones are copied to images/)'
      )
  if found and not overwrite:
    raise SystemExit(
      f'{scene_dir} already holds {", ".join(found)}: pass --overwrite to '
      'replace them, or pick another folder'
    )
  for name in found:
    path = os.path.join(scene_dir, name)
    if os.path.isdir(path):
      shutil.rmtree(path)
    else:
      os.remove(path)
  os.makedirs(scene_dir, exist_ok=True)


def known_camera_params(
  camera_model: str, focal_px: float, width: int, height: int
) -> str:
  """COLMAP's parameter string of a camera of known focal length.

  The principal point at the image centre and no distortion, as COLMAP
  starts a camera; only the focal length is the caller's.
  """
  camera = _pycolmap().Camera.create_from_model_name(
    1, camera_model, float(focal_px), width, height
  )
  return camera.params_to_string()


def extract_features(
  database: str,
  photo_dir: str,
  names: list[str],
  options: Options,
  size: tuple[int, int],
) -> int:
  """SIFT features of the photos into the database; returns their count.

  Args:
    database: the database to write.
    photo_dir: the photos' folder.
    names: the photos to read.
    options: Options; with focal_px, the camera starts from that focal
      length instead of COLMAP's guess.
    size: the photos' (width, height).
  """
  pycolmap = _pycolmap()
  reader = pycolmap.ImageReaderOptions()
  reader.camera_model = options.camera_model
  if options.focal_px is not None:
    reader.camera_params = known_camera_params(
      options.camera_model, options.focal_px, *size
    )
  extraction = pycolmap.FeatureExtractionOptions()
  extraction.num_threads = options.num_threads
  extraction.sift.peak_threshold = options.sift_peak_threshold
  mode = pycolmap.CameraMode
  pycolmap.extract_features(
    database,
    photo_dir,
    image_names=names,
    camera_mode=mode.PER_IMAGE if options.per_image_cameras else mode.SINGLE,
    reader_options=reader,
    extraction_options=extraction,
  )
  with pycolmap.Database.open(database) as db:
    return int(db.num_keypoints())


def match_features(database: str, options: Options) -> tuple[int, int]:
  """Matches and verifies photo pairs; returns (verified, tried) pairs."""
  pycolmap = _pycolmap()
  matching = pycolmap.FeatureMatchingOptions()
  matching.num_threads = options.num_threads
  verification = pycolmap.TwoViewGeometryOptions()
  verification.ransac.random_seed = options.seed
  if options.matcher == 'exhaustive':
    pycolmap.match_exhaustive(
      database, matching_options=matching, verification_options=verification
    )
  else:
    pairing = pycolmap.SequentialPairingOptions()
    pairing.num_threads = options.num_threads
    pycolmap.match_sequential(
      database,
      matching_options=matching,
      pairing_options=pairing,
      verification_options=verification,
    )
  with pycolmap.Database.open(database) as db:
    _, inliers = db.read_two_view_geometry_num_inliers()
  return sum(n > 0 for n in inliers), len(inliers)


def reconstruct(
  database: str, photo_dir: str, work_dir: str, options: Options
) -> tuple[Optional[Any], list[int]]:
  """Incremental mapping; returns the largest model and every model's size.

  Args:
    database: the database with features and matches.
    photo_dir: the photos' folder.
    work_dir: an empty folder the mapper writes its models to.
    options: Options.

  Returns:
    The pycolmap.Reconstruction with the most registered photos (ties: the
    most points), or None where the mapper made none, and the number of
    registered photos of each model, largest first.
  """
  pycolmap = _pycolmap()
  pycolmap.set_random_seed(options.seed)
  pipeline = pycolmap.IncrementalPipelineOptions()
  pipeline.num_threads = options.num_threads
  pipeline.random_seed = options.seed
  pipeline.mapper.random_seed = options.seed
  pipeline.triangulation.random_seed = options.seed
  # A known focal length stays as given; distortion is still refined.
  refine_focal = options.focal_px is None
  pipeline.ba_refine_focal_length = refine_focal
  pipeline.mapper.abs_pose_refine_focal_length = refine_focal
  models = list(
    pycolmap.incremental_mapping(
      database, photo_dir, work_dir, options=pipeline
    ).values()
  )
  models.sort(key=lambda r: (r.num_reg_images(), r.num_points3D()))
  sizes = sorted((r.num_reg_images() for r in models), reverse=True)
  return (models[-1] if models else None), sizes


def check_registered(
  num_registered: int, total: int, options: Options, num_pairs: int
):
  """SystemExit where the model holds too few of the photos.

  Args:
    num_registered: photos in the largest model (0: no model).
    total: photos given.
    options: Options (the matcher, min_registered_fraction).
    num_pairs: photo pairs with verified matches.
  """
  hint = 'try more photos, each overlapping the next'
  if options.matcher != 'exhaustive':
    hint = 'try --matcher=exhaustive or more photos'
  if num_registered == 0:
    raise SystemExit(
      f'no model: the {total} photos do not overlap enough to start one '
      f'({num_pairs} photo pairs matched); {hint}'
    )
  fraction = options.min_registered_fraction
  if num_registered < MIN_PHOTOS or num_registered < fraction * total:
    below = f'fewer than {MIN_PHOTOS}'
    if num_registered >= MIN_PHOTOS:
      below = f'under --min_registered_fraction={fraction:g}'
    raise SystemExit(
      f'only {num_registered} of {total} photos registered ({below}): the '
      f'photos may not overlap; {hint}'
    )


def downscale(src: str, dst: str, factor: int):
  """Writes a photo downscaled by an integer factor, by area averaging.

  The loader's own downsampling (Config.factor without images_N/): a crop
  to a multiple of factor, then the mean of each factor x factor block, so
  pixel centres (i + 0.5) map to (i + 0.5) * factor of the photo and the
  intrinsics scale by 1 / factor exactly. Format and EXIF are kept.

  Args:
    src: the photo.
    dst: the file to write (same format).
    factor: >= 2.
  """
  with Image.open(src) as img:
    fmt, exif = img.format, img.info.get('exif')
    if img.mode not in ('RGB', 'RGBA', 'L', 'LA'):
      img = img.convert('RGBA' if 'A' in img.getbands() else 'RGB')
    w, h = img.size[0] // factor, img.size[1] // factor
    small = img.crop((0, 0, w * factor, h * factor)).reduce(factor)
  kwargs = {'exif': exif} if exif else {}
  if fmt == 'JPEG':
    kwargs.update(quality=95, subsampling=0)
  small.save(dst, fmt, **kwargs)


def write_scene(
  rec: Any, photo_dir: str, scene_dir: str, names: list[str], factors
) -> str:
  """Writes images/, images_N/ and sparse/0/ of the registered photos."""
  model_dir = os.path.join(scene_dir, 'sparse', '0')
  os.makedirs(model_dir)
  rec.write(model_dir)
  images = os.path.join(scene_dir, 'images')
  os.makedirs(images)
  for name in names:
    shutil.copy2(os.path.join(photo_dir, name), os.path.join(images, name))
  for factor in factors:
    small = os.path.join(scene_dir, f'images_{factor}')
    os.makedirs(small)
    for name in names:
      downscale(os.path.join(images, name), os.path.join(small, name), factor)
  return model_dir


def _name_some(names: list[str]) -> str:
  """'a.jpg, b.jpg, ...': the first NAMED_PHOTOS names."""
  more = ', ...' if len(names) > NAMED_PHOTOS else ''
  return ', '.join(names[:NAMED_PHOTOS]) + more


def process_photos(
  photo_dir: str,
  scene_dir: str,
  options: Options = Options(),
  log: Callable[[str], None] = print,
) -> Result:
  """Photos to a scene folder (the module docstring); stage lines to log.

  Args:
    photo_dir: the folder of photos (.png, .jpg, .jpeg; not its subfolders).
    scene_dir: the scene folder to write.
    options: Options.
    log: where progress and the summary go, one line per call.

  Returns:
    Result.

  Raises:
    SystemExit: a one-line message for bad input (module docstring).
  """
  if options.camera_model not in colmap.CAMERA_MODELS:
    raise SystemExit(
      f'--camera_model={options.camera_model}: the loader reads '
      f'{", ".join(colmap.CAMERA_MODELS)}'
    )
  if options.matcher not in MATCHERS:
    raise SystemExit(f'--matcher must be one of {MATCHERS}')
  if any(f < 2 for f in options.factors):
    raise SystemExit(f'--factors must be integers >= 2, got {options.factors}')
  if options.focal_px is not None and not options.focal_px > 0:
    raise SystemExit(f'--focal_px must be > 0 pixels, got {options.focal_px}')
  names = find_photos(photo_dir)
  width, height = check_one_size(photo_dir, names)
  _pycolmap()
  _check_output(photo_dir, scene_dir, options.factors, options.overwrite)
  database = os.path.join(scene_dir, DATABASE)
  cameras = 'one per photo' if options.per_image_cameras else 'one shared'
  if options.focal_px is not None:
    cameras += f', focal length {options.focal_px:g} px kept'
  log(
    f'features: {len(names)} photos of {width}x{height}, '
    f'{options.camera_model} camera ({cameras}) ...'
  )
  start = time.perf_counter()
  num_features = extract_features(
    database, photo_dir, names, options, (width, height)
  )
  log(
    f'features: {num_features / len(names):.0f} SIFT features per photo '
    f'in {time.perf_counter() - start:.1f} s'
  )
  log(f'matching: {options.matcher} ...')
  start = time.perf_counter()
  verified, tried = match_features(database, options)
  log(
    f'matching: {verified} of {tried} photo pairs verified in '
    f'{time.perf_counter() - start:.1f} s'
  )
  log('mapping: incremental ...')
  start = time.perf_counter()
  with tempfile.TemporaryDirectory(dir=scene_dir) as work_dir:
    rec, sizes = reconstruct(database, photo_dir, work_dir, options)
  took = time.perf_counter() - start
  registered = sorted(im.name for im in rec.images.values()) if rec else []
  if len(sizes) > 1:
    log(
      f'mapping: {len(sizes)} models ({", ".join(map(str, sizes))} photos) '
      f'in {took:.1f} s; keeping the largest'
    )
  else:
    log(f'mapping: {_photos(len(registered))} placed in {took:.1f} s')
  check_registered(len(registered), len(names), options, verified)
  unregistered = sorted(set(names) - set(registered))
  if unregistered:
    log(
      f'{_photos(len(unregistered))} not registered, left out: '
      f'{_name_some(unregistered)}'
    )
  start = time.perf_counter()
  model_dir = write_scene(
    rec, photo_dir, scene_dir, registered, options.factors
  )
  log(
    f'written: {model_dir}, images/ and '
    f'{", ".join(f"images_{f}/" for f in options.factors) or "no copies"} in '
    f'{time.perf_counter() - start:.1f} s'
  )
  result = Result(
    registered=registered,
    unregistered=unregistered,
    num_models=len(sizes),
    num_points=int(rec.num_points3D()),
    reprojection_error=float(rec.compute_mean_reprojection_error()),
    model_dir=model_dir,
  )
  log(
    f'{len(registered)} of {len(names)} photos registered, '
    f'{result.num_points} 3D points, mean reprojection error '
    f'{result.reprojection_error:.2f} px'
  )
  return result


def _factors(text: str) -> tuple[int, ...]:
  """'2,4,8' -> (2, 4, 8); '' -> ()."""
  try:
    return tuple(int(f) for f in text.split(',') if f.strip())
  except ValueError:
    raise argparse.ArgumentTypeError(
      f'expected integers like 2,4,8, got {text!r}'
    ) from None


def parse_args(argv: Optional[Sequence[str]] = None) -> argparse.Namespace:
  """The command line (module docstring)."""
  parser = argparse.ArgumentParser(
    description='A folder of photos to a COLMAP scene (images/, sparse/0/, '
    'images_N/) for gin_configs/colmap.gin.'
  )
  parser.add_argument('photos', help='folder of photos (.png/.jpg/.jpeg)')
  parser.add_argument('scene', help='scene folder to write')
  defaults = Options()
  parser.add_argument(
    '--camera_model',
    default=defaults.camera_model,
    choices=colmap.CAMERA_MODELS,
    help='COLMAP camera model (default: OPENCV, with radial-tangential '
    'distortion)',
  )
  parser.add_argument(
    '--per_image_cameras',
    action='store_true',
    help='a camera per photo (zoom, several cameras) instead of one shared',
  )
  parser.add_argument(
    '--matcher',
    default=defaults.matcher,
    choices=MATCHERS,
    help='exhaustive: every pair (default); sequential: each photo with the '
    'next ones in name order (video frames)',
  )
  parser.add_argument(
    '--factors',
    type=_factors,
    default=defaults.factors,
    help='write images_N/ for these N (default 2,4,8; "" for none)',
  )
  parser.add_argument(
    '--sift_peak_threshold',
    type=float,
    default=defaults.sift_peak_threshold,
    help="SIFT contrast threshold (default COLMAP's 0.0067); lower finds "
    'more features in dark or small photos',
  )
  parser.add_argument(
    '--focal_px',
    type=float,
    default=None,
    help='a known focal length, in pixels of the photos as stored (from a '
    'calibration, or EXIF focal mm x width px / sensor width mm): bundle '
    'adjustment keeps it instead of estimating it, which a narrow capture '
    'cannot do well (default: estimated)',
  )
  parser.add_argument(
    '--min_registered_fraction',
    type=float,
    default=defaults.min_registered_fraction,
    help='fail unless this share of the photos is registered (default 0.5)',
  )
  parser.add_argument(
    '--num_threads', type=int, default=-1, help='CPU threads (-1: all)'
  )
  parser.add_argument('--seed', type=int, default=0, help='random seed')
  parser.add_argument(
    '--overwrite',
    action='store_true',
    help='replace images/, images_N/, sparse/ and database.db of the scene',
  )
  parser.add_argument(
    '--verbose', action='store_true', help="show COLMAP's own log"
  )
  return parser.parse_args(argv)


def main(argv: Optional[Sequence[str]] = None):
  """Parses the command line and processes the photos."""
  args = parse_args(argv)
  if not args.verbose:
    # glog's levels: 0 info, 1 warning, 2 error.
    _pycolmap().logging.minloglevel = 2
  options = Options(
    camera_model=args.camera_model,
    per_image_cameras=args.per_image_cameras,
    matcher=args.matcher,
    factors=args.factors,
    sift_peak_threshold=args.sift_peak_threshold,
    focal_px=args.focal_px,
    min_registered_fraction=args.min_registered_fraction,
    num_threads=args.num_threads,
    seed=args.seed,
    overwrite=args.overwrite,
  )
  process_photos(args.photos, args.scene, options)


if __name__ == '__main__':
  main()
