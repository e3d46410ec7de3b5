"""Similarity alignment of recovered camera poses to reference poses.

Structure from motion recovers poses up to a similarity (scale, rotation,
translation) of the world: before recovered poses can be compared with the
true ones (or put in a chosen frame), that similarity is estimated from the
camera centres by Umeyama's least-squares method (S. Umeyama, "Least-squares
estimation of transformation parameters between two point patterns", IEEE
PAMI 13(4), 1991). NumPy only, float64; poses are NeRF camera-to-world
matrices (docs/conventions.md).
"""

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Similarity:
  """x -> scale * rotation @ x + translation.

  Attributes:
    scale: > 0.
    rotation: [3, 3] proper rotation (determinant +1).
    translation: [3].
  """

  scale: float
  rotation: np.ndarray
  translation: np.ndarray

  def apply_points(self, points: np.ndarray) -> np.ndarray:
    """[..., 3] points mapped by the similarity."""
    return self.scale * points @ self.rotation.T + self.translation

  def apply_poses(self, c2ws: np.ndarray) -> np.ndarray:
    """[..., 3, 4] camera-to-world matrices mapped by the similarity.

    The camera axes turn with the world and keep unit length; the centres
    move as points.
    """
    rot = self.rotation @ c2ws[..., :3, :3]
    centres = self.apply_points(c2ws[..., :3, 3])
    return np.concatenate([rot, centres[..., None]], -1)


def umeyama(source: np.ndarray, target: np.ndarray) -> Similarity:
  """The similarity that best maps source points onto target points.

  Minimises sum |target_i - (s R source_i + t)|^2 (Umeyama 1991, eqs. 40-42),
  with R a proper rotation (a reflection is never returned).

  Args:
    source: [N, 3] points, N >= 3 and not all on one line.
    target: [N, 3] corresponding points.

  Returns:
    The Similarity.

  Raises:
    ValueError: shapes that differ or are not [N >= 3, 3], or source points
      that all coincide.
  """
  src = np.asarray(source, np.float64)
  dst = np.asarray(target, np.float64)
  if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
    raise ValueError(
      f'umeyama needs two [N, 3] arrays, got {src.shape} and {dst.shape}'
    )
  if src.shape[0] < 3:
    raise ValueError(f'umeyama needs at least 3 points, got {src.shape[0]}')
  mean_src, mean_dst = src.mean(0), dst.mean(0)
  src_c, dst_c = src - mean_src, dst - mean_dst
  var_src = np.mean(np.sum(src_c**2, -1))
  if var_src <= np.finfo(np.float64).tiny:
    raise ValueError('umeyama: the source points all coincide')
  cov = dst_c.T @ src_c / src.shape[0]
  u, sing, vt = np.linalg.svd(cov)
  # Flip the weakest axis where the best orthogonal map is a reflection.
  sign = np.ones(3)
  if np.linalg.det(u @ vt) < 0:
    sign[2] = -1.0
  rotation = (u * sign) @ vt
  scale = float(np.sum(sing * sign) / var_src)
  return Similarity(scale, rotation, mean_dst - scale * rotation @ mean_src)


def rotation_angles_deg(rot_a: np.ndarray, rot_b: np.ndarray) -> np.ndarray:
  """The angle of the rotation between each pair of rotations.

  Args:
    rot_a: [..., 3, 3] rotations.
    rot_b: [..., 3, 3] rotations.

  Returns:
    [...] angles of rot_a^T rot_b, degrees in [0, 180].
  """
  trace = np.einsum('...ji,...ji->...', rot_a, rot_b)
  # Round-off can push the cosine just outside [-1, 1].
  return np.degrees(np.arccos(np.clip((trace - 1) / 2, -1.0, 1.0)))


def scene_radius(centres: np.ndarray) -> float:
  """RMS distance of camera centres [N, 3] from their mean."""
  centres = np.asarray(centres, np.float64)
  return float(np.sqrt(np.mean(np.sum((centres - centres.mean(0)) ** 2, -1))))


@dataclasses.dataclass(frozen=True)
class PoseErrors:
  """Errors of recovered poses after their Umeyama alignment.

  Attributes:
    rotation_deg: [N] angle between each aligned and true camera rotation.
    centre: [N] distance between each aligned and true camera centre, in
      the true poses' units.
    radius: the true centres' scene_radius.
    alignment: the Similarity from recovered to true world.
  """

  rotation_deg: np.ndarray
  centre: np.ndarray
  radius: float
  alignment: Similarity

  @property
  def centre_percent(self) -> np.ndarray:
    """[N] centre errors in percent of the scene radius."""
    return 100 * self.centre / self.radius


def pose_errors(recovered: np.ndarray, true: np.ndarray) -> PoseErrors:
  """Aligns recovered poses to true ones by their centres; the errors left.

  Args:
    recovered: [N, 3, 4] (or [N, 4, 4]) camera-to-world matrices in any
      similarity frame, NeRF axes.
    true: [N, 3, 4] (or [N, 4, 4]) the same cameras' true poses, NeRF axes.

  Returns:
    PoseErrors.
  """
  recovered = np.asarray(recovered, np.float64)[..., :3, :4]
  true = np.asarray(true, np.float64)[..., :3, :4]
  alignment = umeyama(recovered[:, :3, 3], true[:, :3, 3])
  aligned = alignment.apply_poses(recovered)
  return PoseErrors(
    rotation_deg=rotation_angles_deg(aligned[:, :3, :3], true[:, :3, :3]),
    centre=np.linalg.norm(aligned[:, :3, 3] - true[:, :3, 3], axis=-1),
    radius=scene_radius(true[:, :3, 3]),
    alignment=alignment,
  )
