"""Sizing a hash grid by the scene: its box, finest resolution and table.

The rule, from explicit scene quantities (no gin, no files):
* box. NDC: the NDC cube [-1, 1]^3. Metric (object scenes, cameras facing
  inward): centred on the point nearest all optical axes (least squares),
  half side max_i |c_i - centre| - near: nothing lies nearer than `near` to
  a camera, so content towards a camera is at most that far from the
  centre. If that is not positive (cameras not around the content), the
  half side is max_i |c_i - centre| + far, the reach of every ray.
  Contracted (Model.contraction = 'mipnerf360', unbounded metric scenes,
  read in units of their foreground ball, Model.foreground_center and
  foreground_radius R): the fixed cube [-2, 2]^3 around the radius-2 ball
  that the contraction maps all of space into, whatever the cameras and
  far are. The ball is the user's, or with foreground_radius None the one
  the training cameras give (foreground_from_cameras): mip-NeRF 360's
  normalisation, every camera inside it.
* finest resolution: c cells per pixel spacing at the nearest depth in the
  box, n_max = ceil(2 h c / spacing) and at least min_resolution. At depth
  t_min = max(near, the nearest camera's distance to the box) a cone's
  spacing is s t_min (a cylinder's, in NDC, s), s the spacing at unit depth.
  Contracted, t_min = max(near, the nearest camera's distance to the
  foreground ball) and the footprint is divided by R: the contraction is
  the identity in the ball, so the foreground's finest footprint is the
  same in contracted space; outside the ball it shrinks the footprint (the
  background gets fewer cells).
  With cells_per_pixel = None (one cell per pixel), s is sqrt(3) times
  mip-NeRF's base radius (r0 = dx 2 / sqrt(12)): the mean of the two pixel
  spacings. With cells_per_pixel = c, s is the finest spacing of the
  training rays along either image axis (finest_pixel_spacing), so c = 2
  samples a texture of 1-pixel stripes at its Nyquist rate in both
  directions, also where NDC or non-square pixels make the two differ.
* table: T = 2^ceil(log2(c n_max^2)), at most 2^max_log2_table_size. A
  surface crossing the box touches about n_max^2 vertices of the finest
  level per box-face area; the table holds c entries per such vertex
  (c = table_factor; the coarser, dense levels resolve the remaining
  collisions, as in Instant-NGP). The cap bounds memory and, on a CPU, the
  step's time. The defaults (c = 4, cap 2^15) were chosen on the validation
  set: docs/experiments.md, 'The table-size rule'.
"""

import math as pymath
from typing import Any
from typing import Optional

import numpy as np

from nerfocus_jax import capture_frame
from nerfocus_jax import cones
from nerfocus_jax import contraction

# The Grid settings a sizing binds (models.Grid attributes).
SIZED_KEYS = (
  'box_center',
  'box_half_size',
  'max_resolution',
  'log2_table_size',
)


def table_entries_for(max_resolution: int, table_factor: float = 4.0) -> int:
  """The table-size rule: T = the power of two >= c n_max^2.

  Args:
    max_resolution: n_max, the finest level's cells per box side.
    table_factor: c, table entries per finest-level vertex of a box face.

  Returns:
    T, at least 16.
  """
  if not table_factor > 0:
    raise ValueError(f'grid table_factor must be > 0, got {table_factor}')
  wanted = max(table_factor * max_resolution**2, 1)
  return 2 ** max(4, pymath.ceil(pymath.log2(wanted)))


def axes_meeting_point(
  camera_centers: np.ndarray, camera_axes: np.ndarray
) -> np.ndarray:
  """The point nearest all optical axes, in the least-squares sense.

  Args:
    camera_centers: [N, 3] camera positions.
    camera_axes: [N, 3] optical axes (any length).

  Returns:
    [3] float64 point.
  """
  lhs, rhs = capture_frame.axes_normal_equations(camera_centers, camera_axes)
  # The small ridge keeps parallel axes (a single view) solvable.
  return np.linalg.solve(lhs + 1e-6 * np.eye(3), rhs)


def metric_box(
  camera_centers: np.ndarray,
  camera_axes: np.ndarray,
  near: float,
  far: float,
) -> tuple[np.ndarray, float, float]:
  """The box of a metric scene and the nearest depth in it (rule above).

  Args:
    camera_centers: [N, 3] camera positions.
    camera_axes: [N, 3] optical axes (any length).
    near: near bound on depth.
    far: far bound on depth.

  Returns:
    centre [3], half side and t_min, the nearest camera's distance to the
    (axis-aligned) box but at least near.
  """
  centers = np.asarray(camera_centers, np.float64).reshape(-1, 3)
  center = axes_meeting_point(centers, camera_axes)
  dist = np.linalg.norm(centers - center, axis=-1)
  half = float(dist.max() - near)
  if half <= 0:
    half = float(dist.max() + far)
  # Distance from each camera to the box, 0 inside it.
  outside = np.maximum(np.abs(centers - center) - half, 0.0)
  t_min = max(near, float(np.linalg.norm(outside, axis=-1).min()))
  return center, half, t_min


def foreground_from_cameras(
  c2ws: np.ndarray, near: float
) -> contraction.Foreground:
  """A contracted scene's foreground ball, from its training cameras.

  mip-NeRF 360's normalisation: the smallest ball about the centre that
  holds every camera. The centre is where the optical axes of an
  object-centred capture meet (capture_frame.object_centre), else the
  cameras' mean (a walk-around or forward-facing capture). The radius is at
  least near, so a single camera (or cameras at one point) still gets a
  ball.

  Args:
    c2ws: [N, 3, 4] (or [N, 4, 4]) training camera-to-world matrices,
      NeRF convention, world units.
    near: near bound on depth (> 0).

  Returns:
    (centre, radius): a tuple of 3 floats and a float, world units.
  """
  c2ws = np.asarray(c2ws, np.float64)[:, :3, :4]
  centers = c2ws[:, :3, 3]
  centre = capture_frame.object_centre(c2ws)
  if centre is None:
    centre = centers.mean(0)
  radius = max(float(np.linalg.norm(centers - centre, axis=-1).max()), near)
  return tuple(float(c) for c in centre), radius


def contracted_box(
  camera_centers: np.ndarray,
  near: float,
  foreground: contraction.Foreground = contraction.UNIT_BALL,
) -> tuple[np.ndarray, float, float]:
  """The box of a contracted scene and the nearest depth in the unit ball.

  Args:
    camera_centers: [N, 3] camera positions (world units).
    near: near bound on depth.
    foreground: the contraction's unit ball in world units, (centre,
      radius) (Model.foreground_center, Model.foreground_radius).

  Returns:
    centre [3] and half side of contraction's fixed box (in units of the
    foreground radius), and t_min, the nearest camera's distance to the
    foreground ball (0 inside it) but at least near (world units).
  """
  centers = np.asarray(camera_centers, np.float64).reshape(-1, 3)
  centre, radius = np.asarray(foreground[0], np.float64), float(foreground[1])
  to_ball = np.maximum(np.linalg.norm(centers - centre, axis=-1) - radius, 0)
  t_min = max(near, float(to_ball.min()))
  center = np.asarray(contraction.CONTRACTED_BOX_CENTER, np.float64)
  return center, contraction.CONTRACTED_BOX_HALF_SIZE, t_min


def _median_step(x: np.ndarray, axis: int) -> float:
  """Median distance between neighbours of an [..., H, W, 3] grid of points."""
  steps = np.linalg.norm(np.diff(x, axis=axis), axis=-1)
  return float(np.median(steps))


def finest_pixel_spacing(
  origins: np.ndarray, directions: np.ndarray, use_ndc: bool
) -> float:
  """The finest pixel spacing of image rays at unit depth, along either axis.

  Metric rays have directions whose depth component is 1 (t is depth), so
  neighbouring directions are one pixel apart at unit depth; NDC rays of
  one camera are parallel, so their origins are.

  Args:
    origins: [N, H, W, 3] ray origins of whole images (H, W >= 2).
    directions: [N, H, W, 3] their unnormalised directions.
    use_ndc: the rays are in NDC.

  Returns:
    The smaller of the median row and column spacings (world or NDC units).
  """
  points = np.asarray(origins if use_ndc else directions, np.float64)
  if points.ndim != 4 or min(points.shape[1:3]) < 2:
    raise ValueError(
      f'pixel spacing needs [N, H, W, 3] rays of whole images, got '
      f'{points.shape}'
    )
  return min(_median_step(points, 1), _median_step(points, 2))


def sizing_from_scene(
  camera_centers: np.ndarray,
  camera_axes: np.ndarray,
  near: float,
  far: float,
  min_radius: float,
  ray_shape: str,
  use_ndc: bool,
  min_resolution: int,
  max_log2_table_size: int,
  table_factor: float = 4.0,
  cells_per_pixel: Optional[float] = None,
  pixel_spacing: Optional[float] = None,
  contract: str = 'none',
  foreground: contraction.Foreground = contraction.UNIT_BALL,
) -> dict[str, Any]:
  """Sizes a grid by the scene (the module docstring states the rule).

  Args:
    camera_centers: [N, 3] camera positions (metric scenes).
    camera_axes: [N, 3] optical axes (the viewing direction, any length).
    near: near bound on depth.
    far: far bound on depth.
    min_radius: the smallest base radius r0 of the rays (NDC or metric).
    ray_shape: 'cone' or 'cylinder'.
    use_ndc: the rays are in NDC.
    min_resolution: the coarsest level's resolution.
    max_log2_table_size: the cap on log2 T.
    table_factor: c, table entries per finest-level vertex of a box face.
    cells_per_pixel: finest cells per pixel spacing (then pixel_spacing is
      needed), or None: one per mean spacing, sqrt(3) min_radius.
    pixel_spacing: finest_pixel_spacing of the training rays.
    contract: Model.contraction, one of contraction.CONTRACTIONS; other
      than 'none' it needs metric rays (not use_ndc).
    foreground: with a contraction, its unit ball in world units (centre,
      radius): the box is in units of the radius, so the finest cell is
      too.

  Returns:
    A dict with box_center (a tuple), box_half_size, max_resolution,
    log2_table_size (SIZED_KEYS), and for the log the table_factor, the
    intermediate t_min and cell (the finest cell's side) and, where given,
    cells_per_pixel, pixel_spacing and the contraction.
  """
  if ray_shape not in cones.RAY_SHAPES:
    raise ValueError(
      f'ray_shape must be one of {cones.RAY_SHAPES}, got {ray_shape!r}'
    )
  if min_radius <= 0:
    raise ValueError(f'grid sizing needs a pixel radius > 0, got {min_radius}')
  contraction.check_contraction(contract)
  if contract != 'none' and use_ndc:
    raise ValueError(
      f'contraction {contract!r} contracts metric scenes: it cannot be used '
      'with NDC rays (Config.use_ndc)'
    )
  if use_ndc:
    center, half, t_min = np.zeros(3), 1.0, 1.0
  elif contract != 'none':
    center, half, t_min = contracted_box(camera_centers, near, foreground)
  else:
    center, half, t_min = metric_box(camera_centers, camera_axes, near, far)
  if ray_shape == 'cylinder':
    t_min = 1.0
  if cells_per_pixel is None:
    cell = np.sqrt(3) * min_radius * t_min
  elif not (cells_per_pixel > 0 and pixel_spacing and pixel_spacing > 0):
    raise ValueError(
      'grid sizing needs cells_per_pixel > 0 and a pixel spacing > 0, got '
      f'{cells_per_pixel} and {pixel_spacing}'
    )
  else:
    cell = pixel_spacing * t_min / cells_per_pixel
  if contract != 'none':
    cell = cell / float(foreground[1])
  # (The relative 1e-9 keeps float noise from adding a level's cell.)
  max_res = max(min_resolution, int(np.ceil(2 * half / cell * (1 - 1e-9))))
  log2_t = int(np.log2(table_entries_for(max_res, table_factor)))
  sizing = {
    'box_center': tuple(float(c) for c in center),
    'box_half_size': float(half),
    'max_resolution': int(max_res),
    'log2_table_size': int(min(log2_t, max_log2_table_size)),
    'table_factor': float(table_factor),
    't_min': float(t_min),
    'cell': float(cell),
  }
  if cells_per_pixel is not None:
    sizing.update(cells_per_pixel=cells_per_pixel, pixel_spacing=pixel_spacing)
  if contract != 'none':
    sizing.update(
      contraction=contract,
      foreground_center=tuple(float(c) for c in foreground[0]),
      foreground_radius=float(foreground[1]),
    )
  return sizing


def sizing_bindings(sizing: dict[str, Any]) -> dict[str, Any]:
  """The gin bindings of a sizing ('Scope.name': value).

  'Grid.KEY' of SIZED_KEYS, and a contracted sizing's foreground ball
  (Model.foreground_center and Model.foreground_radius; a sizing recorded
  before the ball was binds none).
  """
  bindings = {
    f'Grid.{key}': tuple(sizing[key]) if key == 'box_center' else sizing[key]
    for key in SIZED_KEYS
  }
  if 'foreground_radius' in sizing:
    bindings['Model.foreground_center'] = tuple(sizing['foreground_center'])
    bindings['Model.foreground_radius'] = sizing['foreground_radius']
  return bindings


def describe(sizing: dict[str, Any]) -> str:
  """One line for the log: the box, the finest cell, the table, the ball."""
  contracted = sizing.get('contraction', 'none')
  ball = ''
  if 'foreground_radius' in sizing:
    centre = ', '.join(f'{c:.3g}' for c in sizing['foreground_center'])
    ball = (
      f'; foreground ball centre ({centre}), radius '
      f'{sizing["foreground_radius"]:.4g}'
    )
  return (
    ('' if contracted == 'none' else f'{contracted} contracted ')
    + 'box centre '
    f'({", ".join(f"{c:.3g}" for c in sizing["box_center"])}), half side '
    f'{sizing["box_half_size"]:.4g}; finest cell '
    f'{sizing.get("cell", float("nan")):.3g} at depth '
    f'{sizing.get("t_min", float("nan")):.3g} -> max resolution '
    f'{sizing["max_resolution"]}; table 2^{sizing["log2_table_size"]}' + ball
  )
