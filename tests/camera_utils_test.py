"""Tests for camera_utils: rays (t is depth), radii, NDC and render paths."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import camera_utils


def _random_c2w(rng):
  """A random rotation (QR of a Gaussian, det +1) and translation."""
  q, r = np.linalg.qr(rng.normal(size=(3, 3)))
  q = q * np.sign(np.diag(r))[None]
  if np.linalg.det(q) < 0:
    q[:, 0] = -q[:, 0]
  return np.concatenate([q, rng.normal(size=(3, 1))], axis=1)


def test_pixtocam_inverts_intrinsics():
  pixtocam = camera_utils.get_pixtocam(50.0, 40, 30)
  k = camera_utils.intrinsic_matrix(50.0, 50.0, 20.0, 15.0)
  np.testing.assert_allclose(pixtocam @ k, np.eye(3), atol=1e-12)


@pytest.mark.parametrize('xnp', [np, jnp])
def test_t_is_depth(xnp):
  rng = np.random.default_rng(0)
  focal, width, height = 37.0, 12, 9
  c2w = _random_c2w(rng)
  pix_x, pix_y = camera_utils.pixel_coordinates(width, height)
  pixtocam = camera_utils.get_pixtocam(focal, width, height)
  origins, directions, viewdirs, _, cam_dirs = camera_utils.pixels_to_rays(
    xnp.asarray(pix_x),
    xnp.asarray(pix_y),
    xnp.asarray(pixtocam),
    xnp.asarray(c2w),
    xnp=xnp,
    return_camera_dirs=True,
  )
  origins, directions = np.asarray(origins), np.asarray(directions)
  # Camera-space direction at pixel centres, z = -1.
  np.testing.assert_allclose(
    np.asarray(cam_dirs)[..., 0], (pix_x + 0.5 - width / 2) / focal, atol=1e-6
  )
  np.testing.assert_allclose(
    np.asarray(cam_dirs)[..., 1], -(pix_y + 0.5 - height / 2) / focal, atol=1e-6
  )
  np.testing.assert_allclose(np.asarray(cam_dirs)[..., 2], -1.0)
  # A point at depth z in front of the camera is reached at t = z.
  depth = rng.uniform(0.5, 10.0, size=(height, width, 1))
  points = origins + depth * directions
  cam_points = (points - c2w[:, 3]) @ c2w[:, :3]  # world -> camera.
  np.testing.assert_allclose(-cam_points[..., 2:], depth, rtol=1e-5)
  np.testing.assert_allclose(
    np.linalg.norm(np.asarray(viewdirs), axis=-1), 1.0, atol=1e-6
  )


def test_radii_match_pixel_spacing():
  focal, width, height = 25.0, 7, 5
  rng = np.random.default_rng(1)
  origins, directions, _, radii = camera_utils.image_rays(
    _random_c2w(rng)[None], focal, width, height
  )
  assert origins.shape == directions.shape == (1, height, width, 3)
  assert radii.shape == (1, height, width, 1)
  # The x-neighbour's direction is one pixel away: dx = 1 / focal at t = 1.
  dx = np.linalg.norm(directions[:, :, 1:] - directions[:, :, :-1], axis=-1)
  np.testing.assert_allclose(dx, 1 / focal, rtol=1e-5)
  np.testing.assert_allclose(radii, 2 / np.sqrt(12) / focal, rtol=1e-5)


def test_pixels_to_rays_jit_matches_numpy():
  rng = np.random.default_rng(2)
  c2w = _random_c2w(rng)
  pixtocam = camera_utils.get_pixtocam(20.0, 6, 4)
  pix_x, pix_y = camera_utils.pixel_coordinates(6, 4)
  ref = camera_utils.pixels_to_rays(pix_x, pix_y, pixtocam, c2w)
  fn = jax.jit(
    lambda x, y, p, c: camera_utils.pixels_to_rays(x, y, p, c, xnp=jnp)
  )
  out = fn(pix_x, pix_y, pixtocam, c2w)
  for a, b in zip(ref, out, strict=True):
    np.testing.assert_allclose(np.asarray(b), a, atol=1e-6)


def _ndc_reference(o, d, focal, width, height, near):
  """Float64 NDC from the NeRF supplementary, written out per component."""
  o = np.asarray(o, np.float64)
  d = np.asarray(d, np.float64)
  t_n = -(near + o[..., 2]) / d[..., 2]
  o = o + t_n[..., None] * d
  ax, ay = -2 * focal / width, -2 * focal / height
  ndc_o = np.stack(
    [
      ax * o[..., 0] / o[..., 2],
      ay * o[..., 1] / o[..., 2],
      1 + 2 * near / o[..., 2],
    ],
    -1,
  )
  ndc_d = np.stack(
    [
      ax * (d[..., 0] / d[..., 2] - o[..., 0] / o[..., 2]),
      ay * (d[..., 1] / d[..., 2] - o[..., 1] / o[..., 2]),
      -2 * near / o[..., 2],
    ],
    -1,
  )
  return ndc_o, ndc_d


def _project_ndc(points, focal, width, height):
  """NDC of metric points directly: (ax x / z, ay y / z, 1 + 2 n / z)."""
  x, y, z = points[..., 0], points[..., 1], points[..., 2]
  return np.stack(
    [-2 * focal / width * x / z, -2 * focal / height * y / z, 1 + 2 / z], -1
  )


def test_ndc_matches_reference_and_maps_near_to_infinity():
  rng = np.random.default_rng(3)
  focal, width, height, near = 30.0, 10, 8, 1.0
  c2w = np.eye(4)[:3]
  c2w[:, 3] = [0.05, -0.03, 0.1]  # A camera near the (recentred) origin.
  origins, directions, _, _ = camera_utils.image_rays(
    c2w[None], focal, width, height
  )
  ndc_o, ndc_d = camera_utils.convert_to_ndc(
    origins, directions, focal, width, height, near=near
  )
  ref_o, ref_d = _ndc_reference(origins, directions, focal, width, height, 1.0)
  np.testing.assert_allclose(ndc_o, ref_o, rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(ndc_d, ref_d, rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(ndc_o[..., 2], -1.0, atol=1e-6)
  # t' = 0 is the near plane, t' -> 1 is infinity, and NDC points are the
  # projections of the metric points on the ray.
  t_metric = rng.uniform(1.5, 50.0, size=origins.shape[:-1] + (1,))
  points = origins + t_metric * directions
  t_ndc = 1 - (-near) / points[..., 2:]  # z' = -1 + 2 t' = 1 + 2 n / z.
  np.testing.assert_allclose(
    ndc_o + t_ndc * ndc_d,
    _project_ndc(points, focal, width, height),
    rtol=1e-4,
    atol=1e-5,
  )
  far = ndc_o + 1.0 * ndc_d
  np.testing.assert_allclose(far[..., 2], 1.0, atol=1e-6)
  jnp_o, _ = camera_utils.convert_to_ndc(
    jnp.asarray(origins),
    jnp.asarray(directions),
    focal,
    width,
    height,
    xnp=jnp,
  )
  np.testing.assert_allclose(np.asarray(jnp_o), ndc_o, atol=1e-6)
  radii = camera_utils.ndc_radii(ndc_o)
  assert radii.shape == origins.shape[:-1] + (1,)
  # Axis-aligned camera 1.1 from the near plane: NDC origins are spaced by
  # 1.1 * 2 / W (x) and 1.1 * 2 / H (y).
  np.testing.assert_allclose(
    radii, 1.1 * (0.5 * (2 / width + 2 / height)) * 2 / np.sqrt(12), rtol=1e-4
  )


def test_circle_poses_look_at_origin():
  poses = camera_utils.generate_circle_poses(8, radius=4.0, elevation_deg=30.0)
  assert poses.shape == (8, 3, 4)
  for pose in poses:
    np.testing.assert_allclose(
      pose[:, :3] @ pose[:, :3].T, np.eye(3), atol=1e-5
    )
    np.testing.assert_allclose(np.linalg.det(pose[:, :3]), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(pose[:, 3]), 4.0, rtol=1e-5)
    # The camera looks down -z at the origin, with +y roughly up (+z world).
    to_origin = -pose[:, 3] / np.linalg.norm(pose[:, 3])
    np.testing.assert_allclose(-pose[:, 2], to_origin, atol=1e-5)
    assert pose[2, 1] > 0
    np.testing.assert_allclose(pose[2, 3], 4.0 * np.sin(np.pi / 6), atol=1e-5)


def test_spiral_path_shapes_and_rotations():
  rng = np.random.default_rng(4)
  poses = np.tile(np.eye(4)[:3], (5, 1, 1))
  poses[:, :, 3] = rng.normal(scale=0.1, size=(5, 3))
  bounds = np.array([[1.3, 10.0]] * 5)
  path = camera_utils.generate_spiral_path(poses, bounds, n_frames=12)
  assert path.shape == (12, 3, 4)
  for pose in path:
    np.testing.assert_allclose(
      pose[:, :3] @ pose[:, :3].T, np.eye(3), atol=1e-5
    )
    assert pose[2, 2] > 0.9  # Still facing forward (down -z).


def test_recenter_poses_average_is_identity():
  rng = np.random.default_rng(5)
  poses = np.stack([_random_c2w(rng) for _ in range(4)])
  recentred, transform = camera_utils.recenter_poses(poses)
  np.testing.assert_allclose(
    camera_utils.poses_avg(recentred), np.eye(4)[:3], atol=1e-6
  )
  full = np.concatenate([poses, np.tile([[[0, 0, 0, 1.0]]], (4, 1, 1))], 1)
  np.testing.assert_allclose((transform @ full)[:, :3], recentred, atol=1e-12)


def test_interpolate_poses_hits_keyframes():
  rng = np.random.default_rng(6)
  keys = np.stack([_random_c2w(rng) for _ in range(3)])
  times = np.array([0.0, 1.0, 3.0])
  # 7 frames over [0, 3]: frames 0, 2 and 6 are at the keyframe times.
  path = camera_utils.interpolate_poses(keys, times, 7)
  assert path.shape == (7, 3, 4)
  for frame, key in zip((0, 2, 6), keys, strict=True):
    np.testing.assert_allclose(path[frame], key, atol=1e-5)
  for pose in path:
    np.testing.assert_allclose(
      pose[:, :3] @ pose[:, :3].T, np.eye(3), atol=1e-5
    )
  # Halfway between keyframes 1 and 2: linear translation, slerped rotation.
  np.testing.assert_allclose(path[4, :, 3], keys[1:, :, 3].mean(0), atol=1e-5)


def test_interpolate_poses_slerp_midpoint():
  angle = np.deg2rad(80.0)
  rot = np.array(
    [
      [np.cos(angle), -np.sin(angle), 0],
      [np.sin(angle), np.cos(angle), 0],
      [0, 0, 1],
    ]
  )
  keys = np.stack([np.eye(4)[:3], np.concatenate([rot, np.zeros((3, 1))], 1)])
  mid = camera_utils.interpolate_poses(keys, None, 3)[1]
  half = angle / 2
  np.testing.assert_allclose(
    mid[:2, :2],
    [[np.cos(half), -np.sin(half)], [np.sin(half), np.cos(half)]],
    atol=1e-6,
  )


def test_quaternion_round_trip():
  rng = np.random.default_rng(7)
  for _ in range(20):
    rot = _random_c2w(rng)[:, :3]
    q = camera_utils.rotation_to_quaternion(rot)
    np.testing.assert_allclose(
      camera_utils.quaternion_to_rotation(q), rot, atol=1e-10
    )


def test_interpolate_poses_rejects_bad_input():
  keys = np.tile(np.eye(4)[:3], (2, 1, 1))
  with pytest.raises(ValueError, match='strictly increasing'):
    camera_utils.interpolate_poses(keys, np.array([1.0, 1.0]), 4)
  with pytest.raises(ValueError, match='keyframe_c2ws'):
    camera_utils.interpolate_poses(np.eye(3), None, 4)


def test_intrinsics_to_pixtocams_inverts_k():
  fx, fy, cx, cy = np.array(
    [[50.0, 40.0, 20.5, 14.0], [30.0, 33.0, 9.0, 7.5]]
  ).T
  pixtocams = camera_utils.intrinsics_to_pixtocams(fx, fy, cx, cy)
  for p, args in zip(pixtocams, zip(fx, fy, cx, cy, strict=True), strict=True):
    k = camera_utils.intrinsic_matrix(*args)
    np.testing.assert_allclose(p @ k, np.eye(3), atol=1e-12)


@pytest.mark.parametrize(
  'dist',
  [(-0.2, 0.05, 0.0, 0.0, 0.0), (0.1, -0.02, 0.003, -0.004, 0.01), (0.0,) * 5],
)
def test_undistort_inverts_distort(dist):
  rng = np.random.default_rng(0)
  x, y = rng.uniform(-0.6, 0.6, size=(2, 200))
  dist = np.array(dist)
  x_d, y_d = camera_utils.radial_tangential_distort(x, y, dist)
  # An independent float64 forward model (OpenCV's formula as written).
  k1, k2, p1, p2, k3 = dist
  r2 = x * x + y * y
  radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
  np.testing.assert_allclose(
    x_d, x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), atol=1e-12
  )
  np.testing.assert_allclose(
    y_d, y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y, atol=1e-12
  )
  x_u, y_u = camera_utils.radial_tangential_undistort(x_d, y_d, dist)
  np.testing.assert_allclose(x_u, x, atol=1e-9)
  np.testing.assert_allclose(y_u, y, atol=1e-9)
  # Under jit, in float32.
  fn = jax.jit(
    lambda a, b, d: camera_utils.radial_tangential_undistort(a, b, d, xnp=jnp)
  )
  x_j, y_j = fn(
    x_d.astype(np.float32), y_d.astype(np.float32), dist.astype(np.float32)
  )
  np.testing.assert_allclose(np.asarray(x_j), x, atol=1e-5)
  np.testing.assert_allclose(np.asarray(y_j), y, atol=1e-5)


def test_non_square_pixels_radius_is_geometric_mean():
  fx, fy = 40.0, 25.0
  pixtocam = camera_utils.intrinsics_to_pixtocams(fx, fy, 6.0, 4.0)
  pix_x, pix_y = camera_utils.pixel_coordinates(12, 8)
  _, directions, _, radii = camera_utils.pixels_to_rays(
    pix_x, pix_y, pixtocam, np.eye(4)[:3]
  )
  np.testing.assert_allclose(
    directions[..., 0], (pix_x + 0.5 - 6.0) / fx, atol=1e-6
  )
  np.testing.assert_allclose(
    directions[..., 1], -(pix_y + 0.5 - 4.0) / fy, atol=1e-6
  )
  np.testing.assert_allclose(
    radii, 2 / np.sqrt(12) / np.sqrt(fx * fy), rtol=1e-5
  )
