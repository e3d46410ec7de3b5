"""Exports a Blender-layout scene as a real capture would ship it.

Writes the same cameras and images as (a) a nerfstudio / instant-ngp
transforms.json scene or (b) a COLMAP text model (sparse/0/cameras.txt,
images.txt, points3D.txt) with images/, so the loaders of those layouts can
be checked against the Blender layout's rays. Optionally each exported
camera gets other intrinsics (non-square pixels, an off-centre principal
point, per-frame focal lengths) and an OPENCV radial-tangential distortion:
the images are then resampled (bilinear) into that camera, so they show
what a real lens with that calibration would have recorded.

NumPy and imageio only (no Blender, no nerfocus_jax: the conventions here
are written out independently of the loaders they test):

  python tools/export_capture.py --src data/demo_blender --out /tmp/cap \
      --layout transforms --distortion=-0.05,0.01,0.001,-0.002
  python tools/export_capture.py --src data/demo_blender --out /tmp/col \
      --layout colmap --points 2000 --downsample 2
"""

import argparse
from collections.abc import Sequence
import json
import os
from typing import Any
from typing import Optional

import imageio.v3 as iio
import numpy as np

SPLITS = ('train', 'val', 'test')
# OpenGL/NeRF camera axes (x right, y up, z back) <-> OpenCV (y down, z
# forward).
GL_TO_CV = np.diag([1.0, -1.0, -1.0])


def distort(x: np.ndarray, y: np.ndarray, dist: Sequence[float]):
  """OpenCV radial-tangential distortion of normalised coordinates.

  Args:
    x: [...] x / z (OpenCV axes).
    y: [...] y / z.
    dist: (k1, k2, p1, p2) or (k1, k2, p1, p2, k3).

  Returns:
    Distorted (x_d, y_d).
  """
  k1, k2, p1, p2, k3 = (list(dist) + [0.0])[:5]
  r2 = x * x + y * y
  radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
  x_d = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
  y_d = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
  return x_d, y_d


def undistort_fixed_point(
  x_d: np.ndarray, y_d: np.ndarray, dist: Sequence[float], iters: int = 50
):
  """Inverts distort by OpenCV's fixed-point iteration (undistortPoints).

  x = (x_d - tangential_x(x, y)) / radial(x, y), repeated: a different
  algorithm from the loaders' Newton solve, so the two check each other.
  """
  k1, k2, p1, p2, k3 = (list(dist) + [0.0])[:5]
  x, y = x_d.copy(), y_d.copy()
  for _ in range(iters):
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    x = (x_d - dx) / radial
    y = (y_d - dy) / radial
  return x, y


def bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
  """Samples img [H, W, C] at continuous pixel coordinates (centres at i+.5).

  Outside the image the nearest edge pixel is used.
  """
  h, w = img.shape[:2]
  x = np.clip(u - 0.5, 0, w - 1)
  y = np.clip(v - 0.5, 0, h - 1)
  x0 = np.clip(np.floor(x).astype(int), 0, w - 2 if w > 1 else 0)
  y0 = np.clip(np.floor(y).astype(int), 0, h - 2 if h > 1 else 0)
  x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
  fx, fy = (x - x0)[..., None], (y - y0)[..., None]
  top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
  bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
  return top * (1 - fy) + bottom * fy


def resample_to_camera(
  img: np.ndarray,
  src_focal: float,
  dst_intrinsics: Sequence[float],
  dst_size: tuple[int, int],
  dist: Optional[Sequence[float]],
) -> np.ndarray:
  """Re-photographs a centred pinhole image through another camera.

  Args:
    img: [H, W, C] float image of the source camera (focal src_focal,
      principal point at the centre, no distortion).
    src_focal: source focal length, pixels.
    dst_intrinsics: (fx, fy, cx, cy) of the new camera, pixels.
    dst_size: (width, height) of the new image.
    dist: the new camera's OPENCV (k1, k2, p1, p2), or None.

  Returns:
    [height, width, C] image: each pixel is the source colour along the ray
    the new (distorted) camera records at that pixel.
  """
  fx, fy, cx, cy = dst_intrinsics
  width, height = dst_size
  u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
  x, y = (u - cx) / fx, (v - cy) / fy
  if dist is not None and any(dist):
    x, y = undistort_fixed_point(x, y, dist)
  src_h, src_w = img.shape[:2]
  return bilinear(img, src_w / 2 + src_focal * x, src_h / 2 + src_focal * y)


def rotation_to_quaternion(rot: np.ndarray) -> np.ndarray:
  """(w, x, y, z) of a rotation matrix (Shepperd), w >= 0."""
  m = rot
  trace = np.trace(m)
  if trace > 0:
    s = 2 * np.sqrt(1 + trace)
    q = [
      s / 4,
      (m[2, 1] - m[1, 2]) / s,
      (m[0, 2] - m[2, 0]) / s,
      (m[1, 0] - m[0, 1]) / s,
    ]
  else:
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2 * np.sqrt(1 + m[i, i] - m[j, j] - m[k, k])
    q = np.zeros(4)
    q[0] = (m[k, j] - m[j, k]) / s
    q[1 + i] = s / 4
    q[1 + j] = (m[j, i] + m[i, j]) / s
    q[1 + k] = (m[k, i] + m[i, k]) / s
  q = np.asarray(q) / np.linalg.norm(q)
  return q if q[0] >= 0 else -q


def _read_frames(src: str, splits: Sequence[str], max_frames: int):
  """The Blender scene's frames: (split, name, c2w, rgba, frame, focal)."""
  out = []
  for split in splits:
    path = os.path.join(src, f'transforms_{split}.json')
    if not os.path.isfile(path):
      continue
    with open(path) as f:
      meta = json.load(f)
    frames = meta['frames'][:max_frames] if max_frames else meta['frames']
    for frame in frames:
      img_path = os.path.normpath(os.path.join(src, frame['file_path']))
      if not img_path.lower().endswith(('.png', '.jpg', '.jpeg')):
        img_path += '.png'
      img = iio.imread(img_path).astype(np.float64) / 255.0
      width = img.shape[1]
      focal = 0.5 * width / np.tan(0.5 * float(meta['camera_angle_x']))
      name = os.path.splitext(os.path.basename(img_path))[0]
      c2w = np.array(frame['transform_matrix'], np.float64)[:3, :4]
      out.append((split, name, c2w, img, frame, focal))
  return out


def _cameras(frames, intrinsics, size):
  """Per-frame (fx, fy, cx, cy) and (width, height) of the export."""
  cams = []
  for i, (_, _, _, img, _, focal) in enumerate(frames):
    height, width = img.shape[:2]
    dst_size = tuple(size) if size else (width, height)
    if intrinsics is None:
      intr = (focal, focal, dst_size[0] / 2, dst_size[1] / 2)
    elif callable(intrinsics):
      intr = tuple(intrinsics(i, focal, dst_size))
    else:
      intr = tuple(intrinsics)
    cams.append((intr, dst_size))
  return cams


def _export_image(img, focal, intr, dst_size, dist, white_bkgd=True):
  """The frame's image in the export camera: uint8 RGB (alpha composited)."""
  rgb = img[..., :3]
  if img.shape[-1] == 4:
    rgb = rgb * img[..., 3:] + (1 - img[..., 3:]) * float(white_bkgd)
  h, w = img.shape[:2]
  same = (
    tuple(dst_size) == (w, h)
    and np.allclose(intr, (focal, focal, w / 2, h / 2))
    and not (dist is not None and any(dist))
  )
  alpha = img[..., 3:] if img.shape[-1] == 4 else np.ones_like(img[..., :1])
  if not same:
    rgb = resample_to_camera(rgb, focal, intr, dst_size, dist)
    alpha = resample_to_camera(alpha, focal, intr, dst_size, dist)
  to8 = lambda a: (np.clip(a, 0, 1) * 255).round().astype(np.uint8)  # noqa: E731
  return to8(rgb), to8(alpha[..., 0])


def _downsampled(img8: np.ndarray, factor: int) -> np.ndarray:
  """Area-average downsampling of a uint8 image (crops the remainder)."""
  h, w = img8.shape[0] // factor, img8.shape[1] // factor
  x = img8[: h * factor, : w * factor].astype(np.float64)
  x = x.reshape((h, factor, w, factor) + img8.shape[2:]).mean((1, 3))
  return x.round().astype(np.uint8)


def _write_image(out: str, rel: str, img8: np.ndarray, downsample: int):
  os.makedirs(os.path.dirname(os.path.join(out, rel)), exist_ok=True)
  iio.imwrite(os.path.join(out, rel), img8)
  if downsample > 1:
    top, rest = rel.split('/', 1)
    small = os.path.join(out, f'{top}_{downsample}', rest)
    os.makedirs(os.path.dirname(small), exist_ok=True)
    iio.imwrite(small, _downsampled(img8, downsample))


def sample_points(src: str, num: int, seed: int = 0) -> np.ndarray:
  """World points on the scene's surfaces, unprojected from its depth maps.

  Uses every frame with a "depth_path" (z-depth along the optical axis, 0
  where nothing was hit) in the Blender scene's transforms files: a stand-in
  for a structure-from-motion point cloud.

  Returns:
    [num, 3] points (fewer if the depth maps have fewer surface pixels).
  """
  rng = np.random.default_rng(seed)
  pts = []
  for split in SPLITS:
    path = os.path.join(src, f'transforms_{split}.json')
    if not os.path.isfile(path):
      continue
    with open(path) as f:
      meta = json.load(f)
    for frame in meta['frames']:
      if 'depth_path' not in frame:
        continue
      dpath = os.path.normpath(os.path.join(src, frame['depth_path']))
      depth = np.load(dpath if dpath.endswith('.npy') else dpath + '.npy')
      h, w = depth.shape[:2]
      focal = 0.5 * w / np.tan(0.5 * float(meta['camera_angle_x']))
      c2w = np.array(frame['transform_matrix'], np.float64)[:3, :4]
      v, u = np.nonzero(depth > 0)
      z = depth[v, u]
      cam = np.stack(
        [(u + 0.5 - w / 2) / focal * z, -(v + 0.5 - h / 2) / focal * z, -z], -1
      )
      pts.append(cam @ c2w[:, :3].T + c2w[:, 3])
  if not pts:
    return np.zeros((0, 3))
  pts = np.concatenate(pts)
  keep = rng.choice(len(pts), size=min(num, len(pts)), replace=False)
  return pts[np.sort(keep)]


def write_ply(path: str, points: np.ndarray):
  """An ASCII PLY of the points (nerfstudio's sparse_pc.ply)."""
  with open(path, 'w') as f:
    f.write('ply\nformat ascii 1.0\n')
    f.write(f'element vertex {len(points)}\n')
    f.write('property float x\nproperty float y\nproperty float z\n')
    f.write('end_header\n')
    for p in points:
      f.write(f'{p[0]:.7f} {p[1]:.7f} {p[2]:.7f}\n')


def export_transforms(
  src: str,
  out: str,
  splits: Sequence[str] = ('train', 'test'),
  max_frames: int = 0,
  intrinsics: Any = None,
  size: Optional[tuple[int, int]] = None,
  distortion: Optional[Sequence[float]] = None,
  per_frame: bool = False,
  with_extension: bool = True,
  split_lists: bool = True,
  masks: bool = False,
  num_points: int = 0,
  downsample: int = 1,
) -> list[dict[str, Any]]:
  """Writes out/transforms.json and out/images/ from a Blender-layout scene.

  Args:
    src: the Blender-layout scene.
    out: output folder.
    splits: which of the scene's splits to export (in this order).
    max_frames: at most this many frames per split (0: all).
    intrinsics: None (the Blender camera), (fx, fy, cx, cy) for every frame,
      or a function (frame index, Blender focal, (w, h)) -> (fx, fy, cx, cy).
    size: (width, height) of the exported images (default: the source's).
    distortion: OPENCV (k1, k2, p1, p2) applied to every exported image.
    per_frame: write the intrinsics on every frame instead of at the top.
    with_extension: file_path with ".png" (else without, as NeRF-synthetic).
    split_lists: write train_filenames / val_filenames / test_filenames
      reproducing the source splits (else the loader's llffhold applies).
    masks: write masks/ from the alpha channel and each frame's mask_path.
    num_points: write sparse_pc.ply with this many points from the scene's
      depth maps (ply_file_path).
    downsample: also write images_N/ (and masks_N/) at this factor.

  Returns:
    The exported frames: dicts with split, name, file (relative path),
    c2w [3, 4], intrinsics (fx, fy, cx, cy), size (w, h).
  """
  frames = _read_frames(src, splits, max_frames)
  cams = _cameras(frames, intrinsics, size)
  os.makedirs(out, exist_ok=True)
  meta: dict[str, Any] = {'camera_model': 'OPENCV', 'frames': []}
  keys = ('fl_x', 'fl_y', 'cx', 'cy')
  dist = list(distortion) if distortion is not None else [0.0] * 4
  dist_keys = dict(zip(('k1', 'k2', 'p1', 'p2'), dist, strict=True))
  if not per_frame:
    intr0, size0 = cams[0]
    meta.update(dict(zip(keys, intr0, strict=True)))
    meta.update(w=size0[0], h=size0[1], **dist_keys)
  exported, lists = [], {s: [] for s in SPLITS}
  for (split, name, c2w, img, frame, focal), (intr, dst_size) in zip(
    frames, cams, strict=True
  ):
    rel = f'images/{split}_{name}.png'
    rgb8, alpha8 = _export_image(img, focal, intr, dst_size, distortion)
    _write_image(out, rel, rgb8, downsample)
    file_path = rel if with_extension else rel[: -len('.png')]
    c2w4 = np.concatenate([c2w, [[0, 0, 0, 1]]])
    entry: dict[str, Any] = {
      'file_path': file_path,
      'transform_matrix': c2w4.tolist(),
    }
    if per_frame:
      entry.update(dict(zip(keys, intr, strict=True)))
      entry.update(w=dst_size[0], h=dst_size[1], **dist_keys)
    if masks:
      mask_rel = f'masks/{split}_{name}.png'
      _write_image(out, mask_rel, alpha8, downsample)
      entry['mask_path'] = mask_rel
    if 'lens' in frame:
      entry['lens'] = frame['lens']
    meta['frames'].append(entry)
    lists[split].append(file_path)
    exported.append(
      dict(
        split=split,
        name=name,
        file=rel,
        c2w=c2w,
        intrinsics=intr,
        size=dst_size,
      )  # fmt: skip
    )
  if split_lists:
    for split in SPLITS:
      if lists[split]:
        meta[f'{split}_filenames'] = lists[split]
  if num_points:
    write_ply(
      os.path.join(out, 'sparse_pc.ply'), sample_points(src, num_points)
    )
    meta['ply_file_path'] = 'sparse_pc.ply'
  with open(os.path.join(out, 'transforms.json'), 'w') as f:
    json.dump(meta, f, indent=1)
  return exported


def export_colmap(
  src: str,
  out: str,
  splits: Sequence[str] = ('train', 'test'),
  max_frames: int = 0,
  intrinsics: Any = None,
  size: Optional[tuple[int, int]] = None,
  distortion: Optional[Sequence[float]] = None,
  model: Optional[str] = None,
  num_points: int = 0,
  downsample: int = 1,
) -> list[dict[str, Any]]:
  """Writes a COLMAP text model (sparse/0) and images/ from a Blender scene.

  Cameras are world-to-camera in OpenCV axes: R = (c2w_R diag(1,-1,-1))^T,
  t = -R o. Frames with equal intrinsics share one camera.

  Args:
    src: the Blender-layout scene.
    out: output folder.
    splits: as for export_transforms.
    max_frames: as for export_transforms.
    intrinsics: as for export_transforms.
    size: as for export_transforms.
    distortion: as for export_transforms (SIMPLE_RADIAL keeps k1, RADIAL
      k1 and k2).
    model: COLMAP camera model to write: default PINHOLE (OPENCV with a
      distortion); SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL need fx == fy.
    num_points: points3D.txt gets this many points from the depth maps.
    downsample: also write images_N/ at this factor.

  Returns:
    The exported frames, as export_transforms.
  """
  frames = _read_frames(src, splits, max_frames)
  cams = _cameras(frames, intrinsics, size)
  dist = list(distortion) if distortion is not None else [0.0] * 4
  if model is None:
    model = 'OPENCV' if any(dist) else 'PINHOLE'
  sparse = os.path.join(out, 'sparse', '0')
  os.makedirs(sparse, exist_ok=True)
  camera_ids: dict[tuple, int] = {}
  cam_lines, image_lines, exported = [], [], []
  for i, ((split, name, c2w, img, frame, focal), (intr, dst_size)) in enumerate(
    zip(frames, cams, strict=True)
  ):
    del frame
    key = (tuple(np.round(intr, 9)), tuple(dst_size))
    if key not in camera_ids:
      camera_ids[key] = len(camera_ids) + 1
      fx, fy, cx, cy = intr
      params = {
        'PINHOLE': [fx, fy, cx, cy],
        'SIMPLE_PINHOLE': [fx, cx, cy],
        'SIMPLE_RADIAL': [fx, cx, cy, dist[0]],
        'RADIAL': [fx, cx, cy, dist[0], dist[1]],
        'OPENCV': [fx, fy, cx, cy, *dist],
      }[model]
      cam_lines.append(
        f'{camera_ids[key]} {model} {dst_size[0]} {dst_size[1]} '
        + ' '.join(f'{p:.17g}' for p in params)
      )
    rel = f'images/{split}_{name}.png'
    rgb8, _ = _export_image(img, focal, intr, dst_size, distortion)
    _write_image(out, rel, rgb8, downsample)
    rot_cv = c2w[:, :3] @ GL_TO_CV
    rot_w2c = rot_cv.T
    t = -rot_w2c @ c2w[:, 3]
    q = rotation_to_quaternion(rot_w2c)
    image_lines.append(
      f'{i + 1} '
      + ' '.join(f'{v:.17g}' for v in (*q, *t))
      + f' {camera_ids[key]} {split}_{name}.png'
    )
    image_lines.append('')
    exported.append(
      dict(
        split=split,
        name=name,
        file=rel,
        c2w=c2w,
        intrinsics=intr,
        size=dst_size,
      )  # fmt: skip
    )
  with open(os.path.join(sparse, 'cameras.txt'), 'w') as f:
    f.write('# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n')
    f.write('\n'.join(cam_lines) + '\n')
  with open(os.path.join(sparse, 'images.txt'), 'w') as f:
    f.write('# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n')
    f.write('# POINTS2D[] as (X, Y, POINT3D_ID)\n')
    f.write('\n'.join(image_lines) + '\n')
  points = sample_points(src, num_points) if num_points else np.zeros((0, 3))
  with open(os.path.join(sparse, 'points3D.txt'), 'w') as f:
    f.write('# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]\n')
    for j, p in enumerate(points):
      f.write(f'{j + 1} {p[0]:.9g} {p[1]:.9g} {p[2]:.9g} 128 128 128 0.5\n')
  return exported


def main(argv: Optional[Sequence[str]] = None):
  """Command line: see the module docstring."""
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--src', required=True, help='Blender-layout scene')
  parser.add_argument('--out', required=True, help='output folder')
  parser.add_argument(
    '--layout', choices=('transforms', 'colmap'), required=True
  )
  parser.add_argument('--splits', default='train,test')
  parser.add_argument('--max_frames', type=int, default=0)
  parser.add_argument(
    '--distortion', default='', help='k1,k2,p1,p2 (OPENCV), resampled in'
  )
  parser.add_argument(
    '--intrinsics', default='', help='fx,fy,cx,cy of every exported camera'
  )
  parser.add_argument('--points', type=int, default=0)
  parser.add_argument('--downsample', type=int, default=1)
  args = parser.parse_args(argv)
  dist = (
    [float(v) for v in args.distortion.split(',')] if args.distortion else None
  )
  intr = (
    [float(v) for v in args.intrinsics.split(',')] if args.intrinsics else None
  )
  kwargs = dict(
    splits=args.splits.split(','),
    max_frames=args.max_frames,
    intrinsics=intr,
    distortion=dist,
    num_points=args.points,
    downsample=args.downsample,
  )
  if args.layout == 'transforms':
    frames = export_transforms(args.src, args.out, **kwargs)
  else:
    frames = export_colmap(args.src, args.out, **kwargs)
  print(f'{args.out}: {len(frames)} frames ({args.layout})')


if __name__ == '__main__':
  main()
