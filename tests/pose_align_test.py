"""Umeyama alignment and pose errors (nerfocus_jax/pose_align.py)."""

import numpy as np
import pytest

from nerfocus_jax import pose_align


def _random_rotation(rng):
  q, r = np.linalg.qr(rng.normal(size=(3, 3)))
  q = q * np.sign(np.diag(r))
  return q * np.linalg.det(q)


def _random_poses(rng, n):
  rot = np.stack([_random_rotation(rng) for _ in range(n)])
  return np.concatenate([rot, rng.normal(size=(n, 3, 1)) * 3], -1)


def test_umeyama_recovers_a_similarity():
  rng = np.random.default_rng(0)
  src = rng.normal(size=(20, 3))
  rot = _random_rotation(rng)
  dst = 2.5 * src @ rot.T + np.array([1.0, -2.0, 0.5])
  sim = pose_align.umeyama(src, dst)
  assert sim.scale == pytest.approx(2.5, rel=1e-12)
  np.testing.assert_allclose(sim.rotation, rot, atol=1e-12)
  np.testing.assert_allclose(sim.apply_points(src), dst, atol=1e-12)


def test_umeyama_never_reflects():
  rng = np.random.default_rng(1)
  src = rng.normal(size=(10, 3))
  mirrored = src * np.array([1.0, 1.0, -1.0])
  sim = pose_align.umeyama(src, mirrored)
  assert np.linalg.det(sim.rotation) == pytest.approx(1.0)


@pytest.mark.parametrize(
  'src, dst, match',
  [
    (np.zeros((4, 2)), np.zeros((4, 2)), r'\[N, 3\]'),
    (np.zeros((2, 3)), np.zeros((2, 3)), 'at least 3'),
    (np.ones((5, 3)), np.zeros((5, 3)), 'coincide'),
  ],
)
def test_umeyama_bad_input(src, dst, match):
  with pytest.raises(ValueError, match=match):
    pose_align.umeyama(src, dst)


def test_pose_errors_zero_after_a_similarity():
  rng = np.random.default_rng(2)
  true = _random_poses(rng, 12)
  world = pose_align.Similarity(
    0.3, _random_rotation(rng), np.array([5.0, 0.0, -1.0])
  )
  errors = pose_align.pose_errors(world.apply_poses(true), true)
  np.testing.assert_allclose(errors.rotation_deg, 0, atol=1e-5)
  np.testing.assert_allclose(errors.centre_percent, 0, atol=1e-9)
  assert errors.alignment.scale == pytest.approx(1 / 0.3)


def test_pose_errors_measure_a_perturbation():
  rng = np.random.default_rng(3)
  true = _random_poses(rng, 8)
  turned = true.copy()
  angle = np.radians(0.7)
  turn = np.array(
    [
      [np.cos(angle), -np.sin(angle), 0.0],
      [np.sin(angle), np.cos(angle), 0.0],
      [0.0, 0.0, 1.0],
    ]
  )
  # Turning one camera about its own centre leaves the alignment alone.
  turned[0, :3, :3] = true[0, :3, :3] @ turn
  errors = pose_align.pose_errors(turned, true)
  np.testing.assert_allclose(errors.rotation_deg[0], 0.7, atol=1e-9)
  np.testing.assert_allclose(errors.rotation_deg[1:], 0, atol=1e-5)
  radius = np.sqrt(
    np.mean(np.sum((true[:, :, 3] - true[:, :, 3].mean(0)) ** 2, -1))
  )
  assert errors.radius == pytest.approx(radius)
