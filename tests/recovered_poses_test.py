"""benchmarks/recovered_poses.py: its cheap parts, on tiny inputs."""

import os

from bench_util import load_benchmark
from bench_util import rotation
import gin
import numpy as np
from PIL import Image
import pytest

from nerfocus_jax import pose_align

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope='module')
def bench():
  return load_benchmark('recovered_poses')


def test_pose_summary_of_a_similarity_and_one_turned_camera(bench):
  rng = np.random.default_rng(0)
  true = np.zeros((6, 3, 4))
  for i in range(6):
    true[i, :, :3] = rotation(rng.normal(size=3), rng.uniform(0, 30))
    true[i, :, 3] = rng.normal(size=3)
  # The recovered world: scaled by 4, turned and moved; camera 2 also
  # turned by 3 degrees about its own axis, which moves no centre.
  world = pose_align.Similarity(4.0, rotation([1, 2, 3], 50), np.ones(3))
  recovered = world.apply_poses(true)
  recovered[2, :, :3] = recovered[2, :, :3] @ rotation([0, 0, 1], 3.0)
  summary = bench.pose_summary(pose_align.pose_errors(recovered, true))
  np.testing.assert_allclose(summary['rotation_deg_max'], 3.0, atol=1e-6)
  np.testing.assert_allclose(summary['rotation_deg_mean'], 0.5, atol=1e-6)
  np.testing.assert_allclose(summary['centre_percent_max'], 0.0, atol=1e-6)
  np.testing.assert_allclose(summary['alignment_scale'], 0.25, rtol=1e-9)
  np.testing.assert_allclose(
    summary['scene_radius'], pose_align.scene_radius(true[:, :, 3])
  )


def test_split_matching(bench):
  bench.matched_split(['a.png', 'i.png'], ['a.png', 'i.png'], 'test')
  with pytest.raises(SystemExit, match='the test splits differ'):
    bench.matched_split(['a.png', 'i.png'], ['a.png', 'j.png'], 'test')


def test_llff_test_split_is_every_eighth_by_name(bench):
  scene = os.path.join(REPO, 'data', 'demo_llff')
  try:
    ds = bench._dataset(bench.TRUE_GIN, (), scene, 'test')
  finally:
    # The LLFF bindings (Config.use_ndc among them) must not reach the
    # tests after this one that build a Config directly.
    gin.clear_config()
  assert ds.names == ['image000.png', 'image008.png', 'image016.png']


def test_true_focal_is_the_hwf_column(bench, tmp_path):
  rows = np.zeros((3, 17))
  pose = np.zeros((3, 5))
  pose[:, 4] = (48, 64, 71.5)
  rows[:, :15] = pose.reshape(-1)
  np.save(tmp_path / 'poses_bounds.npy', rows)
  assert bench.true_focal(str(tmp_path)) == 71.5


def test_upsampled_photos_and_native_images(bench, tmp_path):
  scene, colmap_scene = tmp_path / 'scene', tmp_path / 'colmap'
  os.makedirs(scene / 'images')
  rng = np.random.default_rng(0)
  pixels = {}
  for name in ('a.png', 'b.png'):
    pixels[name] = rng.integers(0, 256, (6, 8, 4), dtype=np.uint8)
    pixels[name][..., 3] = 255
    Image.fromarray(pixels[name]).save(scene / 'images' / name)
  names = bench.write_upsampled(
    str(scene / 'images'), str(tmp_path / 'photos'), 2
  )
  assert names == ['a.png', 'b.png']
  with Image.open(tmp_path / 'photos' / 'a.png') as img:
    assert (img.size, img.mode) == ((16, 12), 'RGB')
  # Only the photos SfM registered are in the COLMAP scene's images/.
  os.makedirs(colmap_scene / 'images')
  Image.fromarray(pixels['b.png']).save(colmap_scene / 'images' / 'b.png')
  bench.write_native_images(str(scene), str(colmap_scene), 2)
  assert os.listdir(colmap_scene / 'images_2') == ['b.png']
  written = np.asarray(Image.open(colmap_scene / 'images_2' / 'b.png'))
  np.testing.assert_array_equal(written, pixels['b.png'][..., :3])


def test_upsampled_photos_put_alpha_over_white(bench, tmp_path):
  pixels = np.zeros((4, 4, 4), np.uint8)
  pixels[:2] = (10, 20, 30, 255)  # opaque top half; the rest transparent
  os.makedirs(tmp_path / 'src')
  Image.fromarray(pixels).save(tmp_path / 'src' / 'a.png')
  bench.write_upsampled(str(tmp_path / 'src'), str(tmp_path / 'out'), 1)
  out = np.asarray(Image.open(tmp_path / 'out' / 'a.png'))
  np.testing.assert_array_equal(
    out[:2], np.broadcast_to((10, 20, 30), (2, 4, 3))
  )
  np.testing.assert_array_equal(out[2:], 255)
