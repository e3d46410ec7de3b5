"""Cameras: pixels to rays, pixel-footprint radii, NDC and render paths.

Conventions (docs/conventions.md): camera-to-world matrices follow the
NeRF/Blender convention (the camera looks down -z, +y is up, +x is right), and
ray directions are NOT normalised: a pixel's camera-space direction is
((x + 0.5 - cx) / fx, -(y + 0.5 - cy) / fy, -1) at the pixel centre, so the
ray parameter t is the depth along the optical axis.

Real cameras (COLMAP, nerfstudio / instant-ngp transforms.json) have their own
fx, fy, cx, cy per image and may have OPENCV radial-tangential lens
distortion (k1, k2, p1, p2, k3). Rays then go through the undistorted
normalised coordinates of each pixel centre (radial_tangential_undistort).

The base cone radius with fx != fy (non-square pixels) or distortion: a
pixel's footprint at t = 1 is a dx x dy parallelogram, with dx and dy the
distances to the x- and y-neighbour's direction; the isotropic cone takes
r0 = sqrt(dx * dy) * 2 / sqrt(12), the geometric mean, which keeps the
footprint's area (the determinant of its covariance). With square pixels
and no distortion dx = dy = 1 / f and this is mip-NeRF's r0 = dx * 2 / sqrt(12).

Like multinerf's camera_utils, functions that run both in the data loader and
under jit take an `xnp` argument (numpy or jax.numpy).
"""

import types
from typing import Optional
from typing import Union

import jax
import numpy as np

Array = Union[np.ndarray, jax.Array]

# OpenCV (x right, y down, z forward) to OpenGL/NeRF (x right, y up, z back).
_CV_TO_GL = np.diag(np.array([1.0, -1.0, -1.0]))
# Distortion coefficients, in this order, of the OPENCV model (k3 last, as
# nerfstudio's FULL radial term; COLMAP's OPENCV has k3 = 0).
DISTORTION_KEYS = ('k1', 'k2', 'p1', 'p2', 'k3')


def _normalize(x: np.ndarray) -> np.ndarray:
  """Unit vector(s) along the last axis (numpy, host side)."""
  return x / np.linalg.norm(x, axis=-1, keepdims=True)


def intrinsic_matrix(
  fx: float,
  fy: float,
  cx: float,
  cy: float,
  xnp: types.ModuleType = np,
) -> Array:
  """The pinhole intrinsic matrix K (OpenCV pixel convention).

  Args:
    fx: focal length along x, pixels.
    fy: focal length along y, pixels.
    cx: principal point x, pixels (W / 2 for a centred camera).
    cy: principal point y, pixels (H / 2 for a centred camera).
    xnp: numpy or jax.numpy.

  Returns:
    [3, 3] K mapping camera coordinates to homogeneous pixel coordinates.
  """
  return xnp.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def get_pixtocam(
  focal: float, width: int, height: int, xnp: types.ModuleType = np
) -> Array:
  """The inverse intrinsic matrix of a centred pinhole camera.

  Args:
    focal: focal length, pixels (square pixels).
    width: image width, pixels.
    height: image height, pixels.
    xnp: numpy or jax.numpy.

  Returns:
    [3, 3] inverse of K = [[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]].
  """
  return xnp.linalg.inv(
    intrinsic_matrix(focal, focal, width * 0.5, height * 0.5, xnp=xnp)
  )


def intrinsics_to_pixtocams(
  fx: Array, fy: Array, cx: Array, cy: Array, xnp: types.ModuleType = np
) -> Array:
  """Inverse intrinsic matrices of (batches of) pinhole cameras.

  Args:
    fx: [...] focal lengths along x, pixels.
    fy: [...] focal lengths along y, pixels.
    cx: [...] principal points x, pixels (pixel centres at x + 0.5).
    cy: [...] principal points y, pixels.
    xnp: numpy or jax.numpy.

  Returns:
    [..., 3, 3] inverse of K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], in
    closed form (exact where K is diagonal up to cx, cy).
  """
  fx, fy, cx, cy = xnp.broadcast_arrays(
    *(xnp.asarray(v) for v in (fx, fy, cx, cy))
  )
  zero, one = xnp.zeros_like(fx), xnp.ones_like(fx)
  rows = [
    xnp.stack([1.0 / fx, zero, -cx / fx], -1),
    xnp.stack([zero, 1.0 / fy, -cy / fy], -1),
    xnp.stack([zero, zero, one], -1),
  ]
  return xnp.stack(rows, -2)


def radial_tangential_distort(
  x: Array, y: Array, distortion: Array, xnp: types.ModuleType = np
) -> tuple[Array, Array]:
  """The OPENCV lens distortion of normalised camera coordinates.

  With r^2 = x^2 + y^2 and radial = 1 + k1 r^2 + k2 r^4 + k3 r^6 (OpenCV,
  COLMAP's OPENCV model with k3 = 0):
    x_d = x radial + 2 p1 x y + p2 (r^2 + 2 x^2),
    y_d = y radial + p1 (r^2 + 2 y^2) + 2 p2 x y.

  Args:
    x: [...] undistorted x / z (OpenCV camera frame: x right, y down).
    y: [...] undistorted y / z.
    distortion: [..., 5] (k1, k2, p1, p2, k3), broadcast against x.
    xnp: numpy or jax.numpy.

  Returns:
    x_d, y_d: [...] distorted normalised coordinates.
  """
  k1, k2, p1, p2, k3 = (distortion[..., i] for i in range(5))
  r2 = x * x + y * y
  radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
  x_d = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
  y_d = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
  del xnp  # Only arithmetic: the same code serves numpy and jax.numpy.
  return x_d, y_d


def radial_tangential_undistort(
  x_d: Array,
  y_d: Array,
  distortion: Array,
  num_iters: int = 10,
  xnp: types.ModuleType = np,
) -> tuple[Array, Array]:
  """Inverts radial_tangential_distort by Newton's method.

  Starts at the distorted point and takes num_iters Newton steps on the 2x2
  system distort(x, y) = (x_d, y_d), with the analytic Jacobian (multinerf's
  _radial_and_tangential_undistort does the same). A singular Jacobian (far
  outside the calibrated field) stops the step there instead of dividing by 0.

  Args:
    x_d: [...] distorted x / z.
    y_d: [...] distorted y / z.
    distortion: [..., 5] (k1, k2, p1, p2, k3), broadcast against x_d.
    num_iters: Newton steps (static).
    xnp: numpy or jax.numpy.

  Returns:
    x, y: [...] undistorted normalised coordinates.
  """
  k1, k2, p1, p2, k3 = (distortion[..., i] for i in range(5))
  x, y = x_d, y_d
  for _ in range(num_iters):
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    # d radial / d (r^2).
    d_radial = k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3)
    fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - x_d
    fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - y_d
    fx_x = radial + 2.0 * x * x * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
    fx_y = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    fy_x = 2.0 * x * y * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    fy_y = radial + 2.0 * y * y * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
    det = fx_x * fy_y - fx_y * fy_x
    ok = xnp.abs(det) > np.finfo(np.float32).eps
    # Guarded division: where the Jacobian is singular keep the estimate.
    safe_det = xnp.where(ok, det, 1.0)
    x = x - xnp.where(ok, (fx * fy_y - fy * fx_y) / safe_det, 0.0)
    y = y - xnp.where(ok, (fy * fx_x - fx * fy_x) / safe_det, 0.0)
  return x, y


def pixel_coordinates(
  width: int, height: int, xnp: types.ModuleType = np
) -> tuple[Array, Array]:
  """Integer pixel indices of a full image.

  Args:
    width: image width, pixels.
    height: image height, pixels.
    xnp: numpy or jax.numpy.

  Returns:
    pix_x_int, pix_y_int: [height, width] int32 column and row indices.
  """
  return xnp.meshgrid(
    xnp.arange(width, dtype=xnp.int32),
    xnp.arange(height, dtype=xnp.int32),
    indexing='xy',
  )


def pixels_to_rays(
  pix_x_int: Array,
  pix_y_int: Array,
  pixtocams: Array,
  camtoworlds: Array,
  xnp: types.ModuleType = np,
  return_camera_dirs: bool = False,
  distortion: Optional[Array] = None,
) -> tuple[Array, ...]:
  """Casts one ray through the centre of each pixel.

  Args:
    pix_x_int: [...] integer pixel columns.
    pix_y_int: [...] integer pixel rows.
    pixtocams: [..., 3, 3] (or [3, 3]) inverse intrinsics, see get_pixtocam
      and intrinsics_to_pixtocams.
    camtoworlds: [..., 3, 4] (or [3, 4]) camera-to-world matrices, NeRF
      convention.
    xnp: numpy or jax.numpy.
    return_camera_dirs: also return the camera-space directions.
    distortion: optional [..., 5] OPENCV coefficients (k1, k2, p1, p2, k3)
      of each ray's camera: the pixel's normalised coordinates are
      undistorted before they become a direction. None: no distortion.

  Returns:
    origins: [..., 3] ray origins (the camera centres), world units.
    directions: [..., 3] unnormalised world-space directions whose
      camera-space z component is -1, so t is the depth along the optical
      axis.
    viewdirs: [..., 3] unit directions.
    radii: [..., 1] base cone radius at t = 1: sqrt(dx * dy) * 2 / sqrt(12),
      with dx, dy the distances to the x- and y-neighbour's directions (the
      module docstring says why; mip-NeRF's dx * 2 / sqrt(12) for square
      pixels).
    camera_dirs: [..., 3] camera-space directions (only if
      return_camera_dirs).
  """
  batch_shape = xnp.broadcast_shapes(pix_x_int.shape, pix_y_int.shape)

  def pix_to_dir(x, y):
    # Pixel centres, in homogeneous pixel coordinates.
    return xnp.stack([x + 0.5, y + 0.5, xnp.ones_like(x)], axis=-1)

  x = xnp.broadcast_to(pix_x_int, batch_shape).astype(xnp.float32)
  y = xnp.broadcast_to(pix_y_int, batch_shape).astype(xnp.float32)
  # Stack this pixel with its x- and y-neighbours so all go through one
  # matmul.
  pixel_dirs = xnp.stack(
    [pix_to_dir(x, y), pix_to_dir(x + 1.0, y), pix_to_dir(x, y + 1.0)],
    axis=0,
  )
  pixtocams = xnp.asarray(pixtocams, dtype=xnp.float32)
  camtoworlds = xnp.asarray(camtoworlds, dtype=xnp.float32)
  camera_dirs = (pixtocams @ pixel_dirs[..., None])[..., 0]
  if distortion is not None:
    # The pixel grid samples the distorted image: undistort its normalised
    # coordinates (z = 1 here, K has a unit last row).
    dist = xnp.asarray(distortion, dtype=xnp.float32)
    x_u, y_u = radial_tangential_undistort(
      camera_dirs[..., 0], camera_dirs[..., 1], dist, xnp=xnp
    )
    camera_dirs = xnp.stack([x_u, y_u, camera_dirs[..., 2]], axis=-1)
  # OpenCV to OpenGL: the z component becomes -1 (K has a unit last row).
  camera_dirs = camera_dirs @ xnp.asarray(_CV_TO_GL, dtype=xnp.float32)
  directions_all = (camtoworlds[..., :3, :3] @ camera_dirs[..., None])[..., 0]
  directions = directions_all[0]
  origins = xnp.broadcast_to(camtoworlds[..., :3, -1], directions.shape)
  viewdirs = directions / xnp.linalg.norm(directions, axis=-1, keepdims=True)
  dx = xnp.linalg.norm(directions - directions_all[1], axis=-1)
  dy = xnp.linalg.norm(directions - directions_all[2], axis=-1)
  # Cone radius whose variance matches the pixel's box (mip-NeRF Sec. 3.1),
  # isotropic through the geometric mean of the two pixel spacings.
  radii = xnp.sqrt(dx * dy)[..., None] * 2 / np.sqrt(12)
  if return_camera_dirs:
    return origins, directions, viewdirs, radii, camera_dirs[0]
  return origins, directions, viewdirs, radii


def image_rays(
  camtoworlds: Array,
  focal: float,
  width: int,
  height: int,
  xnp: types.ModuleType = np,
  pixtocams: Optional[Array] = None,
  distortion: Optional[Array] = None,
) -> tuple[Array, Array, Array, Array]:
  """Rays through every pixel of a batch of cameras.

  Args:
    camtoworlds: [N, 3, 4] camera-to-world matrices.
    focal: focal length, pixels (a centred camera with square pixels; unused
      where pixtocams is given).
    width: image width, pixels.
    height: image height, pixels.
    xnp: numpy or jax.numpy.
    pixtocams: optional [3, 3] or [N, 3, 3] inverse intrinsics of each
      camera (intrinsics_to_pixtocams), instead of focal.
    distortion: optional [5] or [N, 5] OPENCV coefficients of each camera.

  Returns:
    origins, directions, viewdirs: [N, height, width, 3]; radii
    [N, height, width, 1] (see pixels_to_rays).
  """
  pix_x, pix_y = pixel_coordinates(width, height, xnp=xnp)
  if pixtocams is None:
    pixtocams = get_pixtocam(focal, width, height, xnp=xnp)
  pixtocams = xnp.asarray(pixtocams)
  if pixtocams.ndim == 3:
    pixtocams = pixtocams[:, None, None]
  if distortion is not None:
    distortion = xnp.asarray(distortion)
    if distortion.ndim == 2:
      distortion = distortion[:, None, None]
  return pixels_to_rays(
    pix_x[None],
    pix_y[None],
    pixtocams,
    xnp.asarray(camtoworlds)[:, None, None],
    xnp=xnp,
    distortion=distortion,
  )


def convert_to_ndc(
  origins: Array,
  directions: Array,
  focal: float,
  width: int,
  height: int,
  near: float = 1.0,
  xnp: types.ModuleType = np,
) -> tuple[Array, Array]:
  """Converts rays to normalised device coordinates, exactly as mip-NeRF.

  The origins are first moved along their rays to the plane z = -near; then
  the NDC ray parameter t' in [0, 1] maps the near plane to infinity.

  Args:
    origins: [..., 3] ray origins in the (recentred) camera frame of the scene.
    directions: [..., 3] ray directions (any scale).
    focal: focal length, pixels.
    width: image width, pixels.
    height: image height, pixels.
    near: the metric near plane (1.0 after mip-NeRF's LLFF rescale).
    xnp: numpy or jax.numpy.

  Returns:
    ndc_origins: [..., 3] origins on the NDC near plane (z' = -1).
    ndc_directions: [..., 3] NDC directions; o' + t' d' reaches z' = 1 at
      t' = 1.
  """
  # Shift the ray origins to the near plane z = -near.
  t = -(near + origins[..., 2]) / directions[..., 2]
  origins = origins + t[..., None] * directions
  dx, dy, dz = directions[..., 0], directions[..., 1], directions[..., 2]
  ox, oy, oz = origins[..., 0], origins[..., 1], origins[..., 2]
  # The NDC projection (NeRF supplementary, Eqs. 25-26).
  o0 = -((2 * focal) / width) * (ox / oz)
  o1 = -((2 * focal) / height) * (oy / oz)
  o2 = 1 + 2 * near / oz
  d0 = -((2 * focal) / width) * (dx / dz - ox / oz)
  d1 = -((2 * focal) / height) * (dy / dz - oy / oz)
  d2 = -2 * near / oz
  ndc_origins = xnp.stack([o0, o1, o2], axis=-1)
  ndc_directions = xnp.stack([d0, d1, d2], axis=-1)
  return ndc_origins, ndc_directions


def ndc_radii(ndc_origins: Array, xnp: types.ModuleType = np) -> Array:
  """Base radii of NDC rays from an image grid of NDC origins (mip-NeRF).

  In NDC the rays of a camera at the origin are parallel, so mip-NeRF takes
  the pixel footprint from the spacing of the NDC origins: the mean of the
  distances to the row and column neighbours, times 2 / sqrt(12).

  Args:
    ndc_origins: [..., H, W, 3] NDC origins of full images (H, W >= 2).
    xnp: numpy or jax.numpy.

  Returns:
    [..., H, W, 1] radii.
  """
  mat = ndc_origins
  # Distances to the next row and the next column, the last one repeated.
  d_rows = xnp.sqrt(
    xnp.sum((mat[..., :-1, :, :] - mat[..., 1:, :, :]) ** 2, -1)
  )
  d_rows = xnp.concatenate([d_rows, d_rows[..., -2:-1, :]], axis=-2)
  d_cols = xnp.sqrt(
    xnp.sum((mat[..., :, :-1, :] - mat[..., :, 1:, :]) ** 2, -1)
  )
  d_cols = xnp.concatenate([d_cols, d_cols[..., :, -2:-1]], axis=-1)
  # Halfway between the circles inscribed in and circumscribing the pixel.
  return (0.5 * (d_rows + d_cols))[..., None] * 2 / np.sqrt(12)


def look_at(
  position: np.ndarray,
  target: np.ndarray,
  up: np.ndarray,
) -> np.ndarray:
  """A NeRF-convention camera-to-world matrix looking from position at target.

  Args:
    position: [3] camera centre, world units.
    target: [3] point the camera looks at.
    up: [3] approximate world up direction.

  Returns:
    [3, 4] camera-to-world matrix: -z looks at target, +y close to up.
  """
  position = np.asarray(position, dtype=np.float64)
  back = _normalize(position - np.asarray(target, dtype=np.float64))
  return viewmatrix(back, np.asarray(up, dtype=np.float64), position)


def viewmatrix(
  lookdir_back: np.ndarray, up: np.ndarray, position: np.ndarray
) -> np.ndarray:
  """A camera-to-world matrix from its back (+z) axis, up and centre (LLFF).

  Args:
    lookdir_back: [3] the camera's +z axis (opposite the viewing direction).
    up: [3] approximate +y axis.
    position: [3] camera centre.

  Returns:
    [3, 4] camera-to-world matrix.
  """
  vec2 = _normalize(lookdir_back)
  vec0 = _normalize(np.cross(up, vec2))
  vec1 = _normalize(np.cross(vec2, vec0))
  return np.stack([vec0, vec1, vec2, position], axis=1)


def poses_avg(poses: np.ndarray) -> np.ndarray:
  """The average pose (mip-NeRF/LLFF poses_avg).

  Args:
    poses: [N, 3, >=4] camera-to-world matrices.

  Returns:
    [3, 4] mean centre with the normalised summed back and up axes.
  """
  center = poses[:, :3, 3].mean(0)
  vec2 = _normalize(poses[:, :3, 2].sum(0))
  up = poses[:, :3, 1].sum(0)
  return viewmatrix(vec2, up, center)


def recenter_poses(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Moves the average pose to the identity (mip-NeRF recenter_poses).

  Args:
    poses: [N, 3, >=4] camera-to-world matrices; extra columns are kept.

  Returns:
    recentred: poses with [:, :3, :4] replaced by inv(avg) @ pose.
    transform: [4, 4] the applied world transform inv(avg).
  """
  bottom = np.array([[0.0, 0.0, 0.0, 1.0]])
  c2w = np.concatenate([poses_avg(poses), bottom], 0)
  transform = np.linalg.inv(c2w)
  full = np.concatenate(
    [poses[:, :3, :4], np.broadcast_to(bottom, (poses.shape[0], 1, 4))], 1
  )
  out = np.array(poses, copy=True)
  out[:, :3, :4] = (transform @ full)[:, :3, :4]
  return out, transform


def generate_circle_poses(
  n: int,
  radius: float,
  elevation_deg: float = 30.0,
  target: Optional[np.ndarray] = None,
  up: Optional[np.ndarray] = None,
  start_deg: float = 0.0,
) -> np.ndarray:
  """Cameras on a horizontal circle, all looking at its centre.

  For object (Blender) scenes, whose up axis is +z.

  Args:
    n: number of poses.
    radius: distance from the camera centres to target, world units.
    elevation_deg: elevation of the cameras above the target, degrees.
    target: [3] the point looked at (default: the origin).
    up: [3] world up (default: +z, as in the NeRF synthetic scenes).
    start_deg: azimuth of the first camera, degrees.

  Returns:
    [n, 3, 4] float32 camera-to-world matrices (NeRF convention).
  """
  target = np.zeros(3) if target is None else np.asarray(target, np.float64)
  up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, np.float64)
  up = _normalize(up)
  # An orthonormal basis (e1, e2) of the plane orthogonal to up.
  helper = np.array([1.0, 0.0, 0.0])
  if abs(np.dot(helper, up)) > 0.9:
    helper = np.array([0.0, 1.0, 0.0])
  e1 = _normalize(helper - np.dot(helper, up) * up)
  e2 = np.cross(up, e1)
  elev = np.deg2rad(elevation_deg)
  poses = []
  for azim in np.deg2rad(start_deg) + np.linspace(0, 2 * np.pi, n + 1)[:-1]:
    offset = np.cos(elev) * (np.cos(azim) * e1 + np.sin(azim) * e2)
    offset = radius * (offset + np.sin(elev) * up)
    poses.append(look_at(target + offset, target, up))
  return np.stack(poses).astype(np.float32)


def generate_spiral_path(
  poses: np.ndarray,
  bounds: np.ndarray,
  n_frames: int = 120,
  n_rots: int = 2,
  zrate: float = 0.5,
) -> np.ndarray:
  """The LLFF spiral render path (mip-NeRF _generate_spiral_poses).

  Args:
    poses: [N, 3, >=4] recentred camera-to-world matrices.
    bounds: [N, 2] near/far scene bounds in the same (scaled) units.
    n_frames: number of poses.
    n_rots: number of turns of the spiral.
    zrate: frequency of the motion along the viewing axis, per turn.

  Returns:
    [n_frames, 3, 4] float32 camera-to-world matrices.
  """
  c2w = poses_avg(poses)
  up = _normalize(poses[:, :3, 1].sum(0))
  # A focus depth between the nearest and a far depth (harmonic weights).
  close_depth, inf_depth = bounds.min() * 0.9, bounds.max() * 5.0
  dt = 0.75
  focal = 1.0 / ((1.0 - dt) / close_depth + dt / inf_depth)
  rads = np.percentile(np.abs(poses[:, :3, 3]), 90, 0)
  rads = np.concatenate([rads, [1.0]])
  render_poses = []
  for theta in np.linspace(0.0, 2.0 * np.pi * n_rots, n_frames + 1)[:-1]:
    local = np.array(
      [np.cos(theta), -np.sin(theta), -np.sin(theta * zrate), 1.0]
    )
    center = c2w[:3, :4] @ (local * rads)
    back = _normalize(center - c2w[:3, :4] @ np.array([0, 0, -focal, 1.0]))
    render_poses.append(viewmatrix(back, up, center))
  return np.stack(render_poses).astype(np.float32)


def rotation_to_quaternion(rot: np.ndarray) -> np.ndarray:
  """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method).

  Args:
    rot: [3, 3] rotation matrix.

  Returns:
    [4] unit quaternion with w >= 0.
  """
  m = np.asarray(rot, dtype=np.float64)
  trace = np.trace(m)
  if trace > 0:
    s = 2.0 * np.sqrt(1.0 + trace)
    q = [
      0.25 * s,
      (m[2, 1] - m[1, 2]) / s,
      (m[0, 2] - m[2, 0]) / s,
      (m[1, 0] - m[0, 1]) / s,
    ]
  else:
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
    q = np.zeros(4)
    q[0] = (m[k, j] - m[j, k]) / s
    q[1 + i] = 0.25 * s
    q[1 + j] = (m[j, i] + m[i, j]) / s
    q[1 + k] = (m[k, i] + m[i, k]) / s
  q = np.asarray(q, dtype=np.float64)
  q = q / np.linalg.norm(q)
  return q if q[0] >= 0 else -q


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
  """Rotation matrix of a quaternion (w, x, y, z).

  Args:
    q: [4] quaternion (normalised here).

  Returns:
    [3, 3] rotation matrix.
  """
  w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
  return np.array(
    [
      [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
  )


def _slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
  """Spherical linear interpolation of unit quaternions, u in [0, 1]."""
  dot = float(np.dot(q0, q1))
  if dot < 0:
    # Take the short way round: q and -q are the same rotation.
    q1, dot = -q1, -dot
  if dot > 1 - 1e-9:
    q = q0 + u * (q1 - q0)
    return q / np.linalg.norm(q)
  theta = np.arccos(np.clip(dot, -1.0, 1.0))
  return (np.sin((1 - u) * theta) * q0 + np.sin(u * theta) * q1) / np.sin(theta)


def interpolate_poses(
  keyframe_c2ws: np.ndarray,
  times: Optional[np.ndarray],
  n_frames: int,
) -> np.ndarray:
  """Interpolates camera-to-world matrices between keyframes.

  Rotations are slerped (quaternions), translations interpolated linearly;
  frame i is at time times[0] + i * (times[-1] - times[0]) / (n_frames - 1),
  so the first and last frames are the first and last keyframes.

  Args:
    keyframe_c2ws: [K, 3 or 4, 4] keyframe camera-to-world matrices, K >= 1.
    times: [K] strictly increasing keyframe times, or None for 0, 1, ...
    n_frames: number of output poses (>= 1).

  Returns:
    [n_frames, 3, 4] float32 camera-to-world matrices.

  Raises:
    ValueError: bad shapes, too few frames or non-increasing times.
  """
  keys = np.asarray(keyframe_c2ws, dtype=np.float64)
  if keys.ndim != 3 or keys.shape[1] not in (3, 4) or keys.shape[2] != 4:
    raise ValueError(f'keyframe_c2ws must be [K, 3|4, 4], got {keys.shape}')
  if n_frames < 1 or keys.shape[0] < 1:
    raise ValueError(
      f'need n_frames >= 1 and >= 1 keyframe, got {n_frames}, {keys.shape[0]}'
    )
  num_keys = keys.shape[0]
  times = np.arange(num_keys, dtype=np.float64) if times is None else times
  times = np.asarray(times, dtype=np.float64)
  if times.shape != (num_keys,) or np.any(np.diff(times) <= 0):
    raise ValueError(
      f'times must be [{num_keys}] strictly increasing, got {times.tolist()}'
    )
  if num_keys == 1:
    return np.repeat(keys[None, 0, :3, :4], n_frames, 0).astype(np.float32)
  quats = [rotation_to_quaternion(k[:3, :3]) for k in keys]
  out = []
  for t in np.linspace(times[0], times[-1], n_frames):
    i = int(
      np.clip(np.searchsorted(times, t, side='right') - 1, 0, num_keys - 2)
    )
    u = float(np.clip((t - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0))
    rot = quaternion_to_rotation(_slerp(quats[i], quats[i + 1], u))
    pos = (1 - u) * keys[i, :3, 3] + u * keys[i + 1, :3, 3]
    out.append(np.concatenate([rot, pos[:, None]], axis=1))
  return np.stack(out).astype(np.float32)
