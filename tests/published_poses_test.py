"""benchmarks/published_poses.py: its cheap parts, on tiny inputs."""

import json

from bench_util import load_benchmark
from bench_util import rotation
import numpy as np
import pytest

from nerfocus_jax import pose_align


@pytest.fixture(scope='module')
def bench():
  return load_benchmark('published_poses')


def test_principal_point_turn_moves_the_axis_to_the_offset_pixel(bench):
  focal, offset = 1000.0, (15.0, -8.0)
  turn = bench.principal_point_turn(offset, focal)
  np.testing.assert_allclose(turn.T @ turn, np.eye(3), atol=1e-12)
  # The camera's -z axis turned points through pixel (dx, dy) of an OpenCV
  # image: NeRF camera axes (dx, -dy, -f).
  want = np.array([offset[0], -offset[1], -focal])
  np.testing.assert_allclose(
    turn @ np.array([0.0, 0.0, -1.0]), want / np.linalg.norm(want), atol=1e-12
  )
  angle = pose_align.rotation_angles_deg(np.eye(3), turn)
  np.testing.assert_allclose(
    angle, np.degrees(np.arctan(np.hypot(*offset) / focal)), rtol=1e-9
  )
  np.testing.assert_array_equal(
    bench.principal_point_turn((0, 0), focal), np.eye(3)
  )


def test_compare_removes_a_principal_point_turn(bench):
  rng = np.random.default_rng(1)
  published = {}
  for i in range(8):
    c2w = np.zeros((3, 4))
    c2w[:, :3] = rotation(rng.normal(size=3), rng.uniform(0, 40))
    c2w[:, 3] = rng.normal(size=3)
    published[f'{i:04d}.jpg'] = c2w
  # The recovered world is a similarity of the published one, and its
  # cameras have the principal point 12 px away: each turned by the
  # inverse of that offset's turn.
  turn = bench.principal_point_turn((12.0, 5.0), 900.0)
  world = pose_align.Similarity(0.5, rotation([1, 0, 2], 70), np.ones(3))
  recovered = {}
  for name, c2w in published.items():
    moved = world.apply_poses(c2w[None])[0]
    moved[:, :3] = moved[:, :3] @ turn.T
    recovered[name] = moved
  recovered['extra.jpg'] = np.eye(4)[:3]  # in one set only: left out
  raw = bench.compare(recovered, published)
  assert raw['photos'] == 8
  np.testing.assert_allclose(
    raw['rotation_deg_max'], np.degrees(np.arctan(13.0 / 900.0)), rtol=1e-6
  )
  assert raw['centre_percent_max'] < 1e-6
  fixed = bench.compare(recovered, published, turn)
  # (arccos near 1 resolves about 1e-6 degrees.)
  assert fixed['rotation_deg_max'] < 1e-4


def test_published_poses_reads_names_and_intrinsics(bench, tmp_path):
  frames = [
    {'file_path': f'images/{i:04d}.jpg', 'transform_matrix': np.eye(4).tolist()}
    for i in range(3)
  ]
  path = tmp_path / 'transforms.json'
  path.write_text(json.dumps({'fl_x': 100.0, 'cx': 4.0, 'frames': frames}))
  poses, intrinsics = bench.published_poses(str(path), (640, 480))
  assert sorted(poses) == ['0000', '0001', '0002']
  assert poses['0000'].shape == (3, 4)
  assert intrinsics == {'fl_x': 100.0, 'cx': 4.0}


def test_published_poses_reads_the_blender_layout(bench, tmp_path):
  # Extensionless file_paths and only camera_angle_x, as NeRF-synthetic
  # and tools/make_scene.py write them.
  rng = np.random.default_rng(0)
  frames = []
  for i in range(3):
    c2w = np.eye(4)
    c2w[:3, 3] = rng.normal(size=3)
    frames.append(
      {'file_path': f'./train/r_{i}', 'transform_matrix': c2w.tolist()}
    )
  path = tmp_path / 'transforms_train.json'
  angle = 2 * np.arctan(0.5)  # 90 px of focal length per 90 px of width
  path.write_text(json.dumps({'camera_angle_x': angle, 'frames': frames}))
  poses, intrinsics = bench.published_poses(str(path), (90, 60))
  assert sorted(poses) == ['r_0', 'r_1', 'r_2']
  np.testing.assert_allclose(
    [intrinsics[k] for k in ('fl_x', 'fl_y', 'cx', 'cy')], [90, 90, 45, 30]
  )
  # The recovered model names the photos with their extension.
  recovered = {f'{name}.png': pose for name, pose in poses.items()}
  errors = bench.compare(recovered, poses)
  assert errors['photos'] == 3
  assert errors['centre_percent_max'] < 1e-6


def test_published_pixel_intrinsics_scale_with_the_upsampling(bench, tmp_path):
  frames = [{'file_path': 'a.jpg', 'transform_matrix': np.eye(4).tolist()}]
  path = tmp_path / 'transforms.json'
  record = {'fl_x': 100.0, 'cx': 4.0, 'k1': 0.1, 'frames': frames}
  path.write_text(json.dumps(record))
  _, intrinsics = bench.published_poses(str(path), (640, 480), upsample=2)
  assert intrinsics == {'fl_x': 200.0, 'cx': 8.0, 'k1': 0.1}
