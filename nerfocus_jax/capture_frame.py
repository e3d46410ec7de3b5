"""A capture's world frame: centred, up along +z, at a known scale.

Structure from motion and phone tracking put a capture in a frame of their
own: an origin and axes set by the first photo or the tracker's start, and
(structure from motion) an arbitrary scale. auto_frame turns that into a
frame a user can reason in, as nerfstudio's auto-orient 'up' method does:

- centre: the point nearest every optical axis for an object-centred
  capture (object_centre), else the sparse points' median, else the
  cameras' mean;
- up: the mean of the cameras' up vectors (+y of each NeRF camera) turned
  to +z by the smallest rotation (up_rotation);
- scale: 1 where the capture is metric (phone tracking in metres) or its
  units are unknown (then they stay the capture's own, arbitrary ones),
  else set by one distance the user gives in metres: the median
  camera-to-centre distance, or the distance between two cameras.

The result is a pose_align.Similarity (x -> s R (x - c)) with a record of
how it was found (CaptureFrame), stored as JSON in the run directory
(frame_to_dict, frame_from_dict) so that every process of a run uses the
frame it was trained in. NumPy only, float64; poses are NeRF
camera-to-world matrices (docs/conventions.md).
"""

import dataclasses
import math
import re
from typing import Any
from typing import Optional

import numpy as np

from nerfocus_jax import pose_align

# The file in a run directory that records its capture frame.
FRAME_FILE = 'capture_frame.json'
METRES = 'metres'
CAPTURE_UNITS = 'capture units'
# Config.capture_scale for a capture whose units are metres.
METRIC = 'metric'
# Length units a distance may be given in, metres per unit.
LENGTH_UNITS = {
  'm': 1.0,
  'metre': 1.0,
  'metres': 1.0,
  'meter': 1.0,
  'meters': 1.0,
  'cm': 0.01,
  'mm': 0.001,
}
# A capture whose viewing directions spread by more than this (median angle
# to the mean direction) is object-centred.
ORBIT_SPREAD_DEG = 30.0
# Rotation checks of a recorded frame: |R^T R - I| and |det R - 1|.
_ROTATION_ATOL = 1e-6


@dataclasses.dataclass(frozen=True)
class CaptureFrame:
  """The similarity from a capture's own frame to the run's, and its record.

  Attributes:
    similarity: maps the capture's points and poses to the run's frame.
    method: 'auto' (auto_frame) or 'as_is' (the capture's own frame).
    centre: what the origin is: 'optical axes', 'points', 'cameras' or
      'none' (as_is).
    scale_from: how the scale was found, e.g. 'camera-to-subject 1.2 m',
      'a metric capture' or 'none'.
    units: METRES or CAPTURE_UNITS.
    units_per_metre: the run's units per metre (1 in metres), or None where
      the scale is unknown.
    num_cameras: the cameras the frame was found from.
    reason: why a frame is as_is where 'auto' was asked for, else ''.
  """

  similarity: pose_align.Similarity
  method: str
  centre: str
  scale_from: str
  units: str
  units_per_metre: Optional[float]
  num_cameras: int
  reason: str = ''

  @property
  def is_as_is(self) -> bool:
    """Whether poses stay exactly as the capture has them."""
    return self.method == 'as_is'

  def describe(self) -> str:
    """One line: the frame, where its up and scale came from, its units."""
    if self.units == METRES:
      units = '1 unit = 1 m'
    else:
      units = "units are the capture's own (arbitrary scene units)"
    if self.is_as_is:
      why = f' ({self.reason})' if self.reason else ''
      return f"capture frame: as is, the capture's own{why}; {units}"
    if self.scale_from == 'none':
      scale = 'no scale given'
    else:
      scale = f'scale from {self.scale_from}'
    return (
      f'capture frame: centred on the {self.centre}, up +z from '
      f'{self.num_cameras} cameras, {scale}: {units}'
    )


def identity() -> pose_align.Similarity:
  """The similarity that changes nothing."""
  return pose_align.Similarity(1.0, np.eye(3), np.zeros(3))


def as_is_frame(
  num_cameras: int, metric: bool = False, reason: str = ''
) -> CaptureFrame:
  """The capture's own frame (Config.capture_frame = 'as_is').

  Args:
    num_cameras: the capture's cameras.
    metric: the capture's units are metres.
    reason: why 'auto' was not applied, for messages ('' where not asked).

  Returns:
    A CaptureFrame with the identity similarity.
  """
  return CaptureFrame(
    similarity=identity(),
    method='as_is',
    centre='none',
    scale_from=f'a {METRIC} capture' if metric else 'none',
    units=METRES if metric else CAPTURE_UNITS,
    units_per_metre=1.0 if metric else None,
    num_cameras=int(num_cameras),
    reason=reason,
  )


def parse_length_m(text: str, what: str) -> float:
  """A length with its unit ('1.2 m', '120cm', '1200 mm') in metres.

  Args:
    text: a positive number followed by a unit of LENGTH_UNITS.
    what: the setting it comes from, for messages.

  Returns:
    The length, metres (> 0).

  Raises:
    ValueError: not a number with a known unit, or not > 0.
  """
  match = re.fullmatch(
    r'\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z]*)\s*',
    str(text),
  )
  if match is None or match.group(2).lower() not in LENGTH_UNITS:
    raise ValueError(
      f'{what} = {text!r} is not a distance this reader understands: give a '
      'number and a unit (m, cm or mm), e.g. '
      f"'1.2 m' or '120 cm', or {METRIC!r} for a capture in metres"
    )
  metres = float(match.group(1)) * LENGTH_UNITS[match.group(2).lower()]
  if not (math.isfinite(metres) and metres > 0):
    raise ValueError(f'{what} must be a distance > 0, got {text!r}')
  return metres


def axes_normal_equations(
  origins: np.ndarray, axes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
  """The least-squares system of the point nearest every optical axis.

  sum_i (I - a_i a_i^T) x = sum_i (I - a_i a_i^T) o_i, a_i the unit axes.

  Args:
    origins: [N, 3] camera positions.
    axes: [N, 3] optical axes (any length).

  Returns:
    lhs [3, 3] and rhs [3], float64.
  """
  origins = np.asarray(origins, np.float64).reshape(-1, 3)
  axes = np.asarray(axes, np.float64).reshape(-1, 3)
  axes = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
  proj = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
  return proj.sum(0), np.einsum('nij,nj->i', proj, origins)


def axes_centre(c2ws: np.ndarray) -> Optional[np.ndarray]:
  """The point nearest to every camera's optical axis (least squares).

  Args:
    c2ws: [N, 3, 4] camera-to-world matrices, NeRF convention.

  Returns:
    [3] the point, or None where the axes are (nearly) parallel.
  """
  lhs, rhs = axes_normal_equations(c2ws[:, :3, 3], -c2ws[:, :3, 2])
  eig = np.linalg.eigvalsh(lhs)
  # Near-parallel axes leave the system (nearly) singular along them.
  if eig[0] < 1e-2 * eig[-1]:
    return None
  return np.linalg.solve(lhs, rhs)


def object_centre(c2ws: np.ndarray) -> Optional[np.ndarray]:
  """The centre of an object-centred capture, or None for a forward one.

  Object-centred: the viewing directions spread by more than
  ORBIT_SPREAD_DEG around their mean, and the optical axes meet
  (axes_centre) in front of the cameras.

  Args:
    c2ws: [N, 3, 4] camera-to-world matrices, NeRF convention.

  Returns:
    [3] float64 axes_centre, or None.
  """
  c2ws = np.asarray(c2ws, np.float64)[:, :3, :4]
  backs = c2ws[:, :3, 2] / np.linalg.norm(c2ws[:, :3, 2], axis=-1)[:, None]
  mean_back = backs.sum(0)
  mean_back /= max(np.linalg.norm(mean_back), 1e-12)
  spread = np.rad2deg(np.median(np.arccos(np.clip(backs @ mean_back, -1, 1))))
  centre = axes_centre(c2ws) if spread > ORBIT_SPREAD_DEG else None
  if centre is not None:
    # The axes must meet in front of the cameras (depth > 0 along -z).
    in_front = np.mean(np.sum((centre - c2ws[:, :3, 3]) * -backs, -1)) > 0
    centre = centre if in_front else None
  return centre


def up_rotation(up: np.ndarray) -> np.ndarray:
  """The smallest rotation that turns a direction to +z.

  Rodrigues' formula about the axis up x z; where up is (anti)parallel to
  z, the identity or a half turn about x.

  Args:
    up: [3] a nonzero direction.

  Returns:
    [3, 3] float64 rotation R with R @ up / |up| = (0, 0, 1).
  """
  up = np.asarray(up, np.float64) / np.linalg.norm(up)
  z = np.array([0.0, 0.0, 1.0])
  axis = np.cross(up, z)
  sin, cos = float(np.linalg.norm(axis)), float(up @ z)
  if sin < 1e-12:
    # Any half turn about an axis normal to z is a smallest one.
    return np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
  axis /= sin
  cross = np.array(
    [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0]]
  )
  # R = I + sin(t) K + (1 - cos(t)) K^2 with t = atan2(sin, cos).
  return np.eye(3) + sin * cross + (1.0 - cos) * cross @ cross


def _mean_up(c2ws: np.ndarray) -> np.ndarray:
  """The unit mean of the cameras' up vectors; ValueError if they cancel."""
  ups = c2ws[:, :3, 1] / np.linalg.norm(c2ws[:, :3, 1], axis=-1)[:, None]
  up = ups.mean(0)
  if np.linalg.norm(up) < 1e-3:
    raise ValueError(
      "the cameras' up vectors cancel out (as many upside down as upright): "
      "no up for Config.capture_frame = 'auto'; use 'as_is'"
    )
  return up / np.linalg.norm(up)


def _centre(
  c2ws: np.ndarray, points: Optional[np.ndarray]
) -> tuple[np.ndarray, str]:
  """The capture's centre and what it is (see the module docstring)."""
  centre = object_centre(c2ws)
  if centre is not None:
    return centre, 'optical axes'
  if points is not None and len(points):
    return np.median(points, axis=0), 'points'
  return c2ws[:, :3, 3].mean(0), 'cameras'


def _scale(
  origins: np.ndarray,
  centre: np.ndarray,
  scale: str,
  scale_cameras: tuple[int, ...],
) -> tuple[float, str, bool]:
  """The scale factor, how it was found, and whether it gives metres.

  Args:
    origins: [N, 3] camera centres, the capture's units.
    centre: [3] the capture's centre.
    scale: Config.capture_scale.
    scale_cameras: Config.capture_scale_cameras.

  Returns:
    (factor to the run's units, 'scale_from' text, whether in metres).
  """
  scale = str(scale).strip()
  cams = tuple(scale_cameras)
  if cams and (not scale or scale.lower() == METRIC):
    raise ValueError(
      'Config.capture_scale_cameras needs Config.capture_scale = their '
      "distance, e.g. '0.3 m'"
    )
  if not scale:
    return 1.0, 'none', False
  if scale.lower() == METRIC:
    return 1.0, f'a {METRIC} capture', True
  metres = parse_length_m(scale, 'Config.capture_scale')
  num = origins.shape[0]
  if cams:
    if len(cams) != 2 or any(not 0 <= int(i) < num for i in cams):
      raise ValueError(
        f'Config.capture_scale_cameras = {cams} must be two indices of the '
        f"capture's {num} cameras (0 to {num - 1})"
      )
    i, j = int(cams[0]), int(cams[1])
    dist = float(np.linalg.norm(origins[i] - origins[j]))
    what = f'cameras {i} and {j} {scale} apart'
    where = f'cameras {i} and {j} are at the same place'
  else:
    dist = float(np.median(np.linalg.norm(origins - centre, axis=-1)))
    what = f'camera-to-subject {scale}'
    where = 'the cameras are at the centre'
  if not dist > 1e-12 * max(1.0, float(np.abs(origins).max())):
    raise ValueError(f'Config.capture_scale = {scale!r}: {where}')
  return metres / dist, what, True


def auto_frame(
  c2ws: np.ndarray,
  points: Optional[np.ndarray] = None,
  scale: str = '',
  scale_cameras: tuple[int, ...] = (),
) -> CaptureFrame:
  """The capture centred, its mean camera up turned to +z, and scaled.

  Args:
    c2ws: [N, 3, 4] camera-to-world matrices, NeRF convention, the
      capture's units.
    points: [P, 3] sparse points (P may be 0), or None.
    scale: '' (keep the capture's units), METRIC (they are metres), or a
      distance with its unit (parse_length_m): the median camera-to-centre
      distance, or with scale_cameras the distance between those cameras.
    scale_cameras: () or two camera indices (into c2ws).

  Returns:
    The CaptureFrame; its similarity maps x to s R (x - centre).

  Raises:
    ValueError: the up vectors cancel, a distance not understood or not
      > 0, camera indices out of range, or coincident cameras.
  """
  c2ws = np.asarray(c2ws, np.float64)[:, :3, :4]
  if points is not None:
    points = np.asarray(points, np.float64).reshape(-1, 3)
  centre, centre_rule = _centre(c2ws, points)
  rotation = up_rotation(_mean_up(c2ws))
  factor, scale_from, metric = _scale(
    c2ws[:, :3, 3], centre, scale, scale_cameras
  )
  return CaptureFrame(
    similarity=pose_align.Similarity(
      factor, rotation, -factor * rotation @ centre
    ),
    method='auto',
    centre=centre_rule,
    scale_from=scale_from,
    units=METRES if metric else CAPTURE_UNITS,
    units_per_metre=1.0 if metric else None,
    num_cameras=c2ws.shape[0],
  )


def frame_to_dict(frame: CaptureFrame) -> dict[str, Any]:
  """The JSON record of a frame (frame_from_dict reads it back)."""
  sim = frame.similarity
  return {
    'method': frame.method,
    'centre': frame.centre,
    'scale_from': frame.scale_from,
    'units': frame.units,
    'units_per_metre': frame.units_per_metre,
    'num_cameras': frame.num_cameras,
    'reason': frame.reason,
    'scale': float(sim.scale),
    'rotation': np.asarray(sim.rotation, np.float64).tolist(),
    'translation': np.asarray(sim.translation, np.float64).tolist(),
    'description': frame.describe(),
  }


def frame_from_dict(record: Any, where: str) -> CaptureFrame:
  """A CaptureFrame from its JSON record, checked.

  Args:
    record: the dict frame_to_dict wrote.
    where: the file it came from, for messages.

  Returns:
    The CaptureFrame.

  Raises:
    ValueError: a missing key, or a scale, rotation or translation that is
      not a similarity.
  """
  keys = ('method', 'units', 'scale', 'rotation', 'translation')
  if not isinstance(record, dict) or any(k not in record for k in keys):
    raise ValueError(
      f'{where}: not a capture frame record (needs {", ".join(keys)})'
    )
  try:
    scale = float(record['scale'])
    rotation = np.asarray(record['rotation'], np.float64)
    translation = np.asarray(record['translation'], np.float64)
  except (TypeError, ValueError):
    raise ValueError(
      f'{where}: scale, rotation or translation not numbers'
    ) from None
  proper = (
    rotation.shape == (3, 3)
    and np.all(np.isfinite(rotation))
    and np.allclose(rotation.T @ rotation, np.eye(3), atol=_ROTATION_ATOL)
    and abs(np.linalg.det(rotation) - 1.0) < _ROTATION_ATOL
  )
  if not (math.isfinite(scale) and scale > 0) or not proper:
    raise ValueError(f'{where}: scale not > 0 or rotation not a rotation')
  if translation.shape != (3,) or not np.all(np.isfinite(translation)):
    raise ValueError(f'{where}: translation is not 3 finite numbers')
  if record['method'] not in ('auto', 'as_is') or record['units'] not in (
    METRES,
    CAPTURE_UNITS,
  ):
    raise ValueError(f'{where}: unknown method or units')
  upm = record.get('units_per_metre')
  return CaptureFrame(
    similarity=pose_align.Similarity(scale, rotation, translation),
    method=str(record['method']),
    centre=str(record.get('centre', 'none')),
    scale_from=str(record.get('scale_from', 'none')),
    units=str(record['units']),
    units_per_metre=None if upm is None else float(upm),
    num_cameras=int(record.get('num_cameras', 0)),
    reason=str(record.get('reason', '')),
  )
