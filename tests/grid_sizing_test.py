"""Tests for grid_sizing.py: the grid's box, finest resolution and table."""

import numpy as np
import pytest

from nerfocus_jax import grid_sizing


def test_sizing_object_scene_and_ndc():
  # Cameras on a sphere of radius 4 looking at the origin (Blender layout).
  dirs = np.random.default_rng(5).normal(size=(20, 3))
  dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
  centers = 4 * dirs
  r0 = 2 / np.sqrt(12) / 100  # 100 px across a unit-focal image
  sizing = grid_sizing.sizing_from_scene(
    centers, -centers, 2.0, 6.0, r0, 'cone', False, 16, 17
  )
  np.testing.assert_allclose(sizing['box_center'], 0, atol=1e-4)
  np.testing.assert_allclose(sizing['box_half_size'], 2.0, rtol=1e-4)
  # One cell per pixel spacing (1 / 100 at unit depth) at depth 2.
  assert sizing['max_resolution'] == int(np.ceil(4 / (2 / 100)))
  assert 2 ** sizing['log2_table_size'] >= sizing['max_resolution'] ** 2 / 4
  ndc = grid_sizing.sizing_from_scene(
    centers, -centers, 0.0, 1.0, r0, 'cylinder', True, 16, 14
  )
  assert ndc['box_half_size'] == 1.0 and ndc['box_center'] == (0.0, 0.0, 0.0)
  assert ndc['max_resolution'] == int(np.ceil(2 / (np.sqrt(3) * r0)))
  assert ndc['log2_table_size'] == 14  # capped


@pytest.mark.parametrize(
  'factor, log2_entries', [(0.25, 12), (1.0, 14), (4.0, 16), (1e-6, 4)]
)
def test_table_rule_factor(factor, log2_entries):
  # 116^2 = 13,456 finest-level face vertices; T is the next power of two
  # above c times that (at least 16).
  assert grid_sizing.table_entries_for(116, factor) == 2**log2_entries
  assert grid_sizing.table_entries_for(116, factor) >= factor * 116**2


def test_sizing_table_factor_and_cap():
  centers = np.array([[0.0, 0.0, 4.0], [4.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
  r0 = 2 / np.sqrt(12) / 100
  args = (centers, -centers, 2.0, 6.0, r0, 'cone', False, 16)
  small = grid_sizing.sizing_from_scene(*args, 30, table_factor=0.25)
  big = grid_sizing.sizing_from_scene(*args, 30, table_factor=4.0)
  assert small['max_resolution'] == big['max_resolution'] == 200
  assert small['log2_table_size'] == 14  # 200^2 / 4 = 10,000 -> 2^14
  assert big['log2_table_size'] == 18  # 4 * 200^2 = 160,000 -> 2^18
  capped = grid_sizing.sizing_from_scene(*args, 17, table_factor=4.0)
  assert capped['log2_table_size'] == 17
  with pytest.raises(ValueError, match='table_factor'):
    grid_sizing.sizing_from_scene(*args, 17, table_factor=0.0)


def _pinhole_rays(width, height, focal):
  """[1, H, W, 3] origins and directions (depth 1) of one camera at 0."""
  x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
  dirs = np.stack(
    [(x - width / 2) / focal, -(y - height / 2) / focal, -np.ones_like(x)], -1
  )
  return np.zeros_like(dirs)[None], dirs[None]


def test_finest_pixel_spacing_of_metric_and_ndc_rays():
  origins, dirs = _pinhole_rays(160, 120, focal=100.0)
  np.testing.assert_allclose(
    grid_sizing.finest_pixel_spacing(origins, dirs, False), 1 / 100
  )
  # NDC origins of a 160 x 120 image span [-1, 1] in x and y: pixels are
  # 2 / 160 wide and 2 / 120 high; the finer one counts.
  x, y = np.meshgrid(np.linspace(-1, 1, 161)[:-1], np.linspace(-1, 1, 121)[:-1])
  ndc = np.stack([x, y, -np.ones_like(x)], -1)[None]
  np.testing.assert_allclose(
    grid_sizing.finest_pixel_spacing(ndc, ndc, True), 2 / 160
  )
  with pytest.raises(ValueError, match='whole images'):
    grid_sizing.finest_pixel_spacing(ndc[0], ndc[0], True)


def test_two_cells_per_pixel_sample_one_pixel_stripes_at_nyquist():
  dirs = np.random.default_rng(5).normal(size=(20, 3))
  centers = 4 * dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
  r0 = 2 / np.sqrt(12) / 100
  args = (centers, -centers, 2.0, 6.0, r0, 'cone', False, 16, 15)
  one = grid_sizing.sizing_from_scene(*args)
  same = grid_sizing.sizing_from_scene(
    *args, cells_per_pixel=1.0, pixel_spacing=np.sqrt(3) * r0
  )
  two = grid_sizing.sizing_from_scene(
    *args, cells_per_pixel=2.0, pixel_spacing=np.sqrt(3) * r0
  )
  assert same['max_resolution'] == one['max_resolution'] == 200
  assert two['max_resolution'] == 400
  # The finest cell is half a pixel at the nearest depth.
  np.testing.assert_allclose(two['cell'], 0.5 * 2.0 / 100)
  assert 'cells_per_pixel' not in one and two['cells_per_pixel'] == 2.0
  # In NDC (cylinders, unit depth) the finer pixel axis rules.
  ndc = grid_sizing.sizing_from_scene(
    centers,
    -centers,
    0.0,
    1.0,
    r0,
    'cylinder',
    True,
    16,
    15,
    cells_per_pixel=2.0,
    pixel_spacing=2 / 160,
  )
  assert ndc['max_resolution'] == 320
  with pytest.raises(ValueError, match='pixel spacing'):
    grid_sizing.sizing_from_scene(*args, cells_per_pixel=2.0)


def test_contracted_sizing_uses_the_fixed_box_and_the_unit_ball():
  """Contraction: the box is [-2, 2]^3 whatever the cameras and far; the
  finest cell is the pixel footprint where the rays reach the unit ball."""
  # Off-centre cameras at distance 5 and 7 from the origin, a huge far.
  centers = np.array([[5.0, 0.0, 0.0], [0.0, 7.0, 0.0], [3.0, 3.0, 3.0]])
  r0 = 2 / np.sqrt(12) / 100  # 100 px across a unit-focal image
  args = (centers, -centers, 0.5, 1e3, r0, 'cone', False, 16, 30)
  sizing = grid_sizing.sizing_from_scene(*args, contract='mipnerf360')
  assert sizing['box_center'] == (0.0, 0.0, 0.0)
  assert sizing['box_half_size'] == 2.0
  # The nearest camera is 5 from the origin, 4 from the unit ball; cells of
  # one pixel spacing (1 / 100 at unit depth) at depth 4 over a side of 4.
  np.testing.assert_allclose(sizing['t_min'], 4.0)
  assert sizing['max_resolution'] == int(np.ceil(4 / (4 / 100)))
  assert sizing['contraction'] == 'mipnerf360'
  assert 'mipnerf360 contracted box' in grid_sizing.describe(sizing)
  # Without contraction the box is the cameras' (farthest camera - near).
  plain = grid_sizing.sizing_from_scene(*args)
  np.testing.assert_allclose(plain['box_half_size'], 7 - 0.5, rtol=1e-6)
  assert 'contraction' not in plain
  # Cameras inside the unit ball: the footprint at the near bound.
  inside = grid_sizing.sizing_from_scene(
    0.1 * centers, -centers, 0.5, 1e3, r0, 'cone', False, 16, 30,
    contract='mipnerf360',
  )  # fmt: skip
  np.testing.assert_allclose(inside['t_min'], 0.5)
  # A foreground ball of radius 2 about (1, 0, 0): the nearest camera is 4
  # from its centre, 2 from the ball; the cell of 2 / 100 in world units is
  # 1 / 100 in units of the radius, over a side of 4.
  ball = grid_sizing.sizing_from_scene(
    *args, contract='mipnerf360', foreground=((1.0, 0.0, 0.0), 2.0)
  )
  np.testing.assert_allclose(ball['t_min'], 2.0)
  np.testing.assert_allclose(ball['cell'], 0.01)
  assert ball['max_resolution'] == 400
  with pytest.raises(ValueError, match='NDC'):
    grid_sizing.sizing_from_scene(
      centers, -centers, 0.0, 1.0, r0, 'cylinder', True, 16, 14,
      contract='mipnerf360',
    )  # fmt: skip
  with pytest.raises(ValueError, match='contraction must be one of'):
    grid_sizing.sizing_from_scene(*args, contract='zipnerf')
  # A contracted sizing records its ball and binds it; a plain one neither.
  assert ball['foreground_center'] == (1.0, 0.0, 0.0)
  assert ball['foreground_radius'] == 2.0
  bindings = grid_sizing.sizing_bindings(ball)
  assert bindings['Model.foreground_center'] == (1.0, 0.0, 0.0)
  assert bindings['Model.foreground_radius'] == 2.0
  assert 'foreground ball centre (1, 0, 0), radius 2' in (
    grid_sizing.describe(ball)
  )
  assert not any(
    key.startswith('Model.') for key in grid_sizing.sizing_bindings(plain)
  )


def _look_at(centers, targets):
  """[N, 3, 4] NeRF camera-to-world matrices (the camera looks down -z)."""
  poses = []
  for center, target in zip(centers, targets, strict=True):
    back = center - target
    back = back / np.linalg.norm(back)
    right = np.cross([0.0, 0.0, 1.0], back)
    right = right / np.linalg.norm(right)
    up = np.cross(back, right)
    poses.append(np.stack([right, up, back, center], axis=-1))
  return np.asarray(poses)


def test_foreground_from_cameras_holds_every_camera():
  """The cameras' ball: centred where an orbit's axes meet, else on the
  cameras' mean, radius the farthest camera, at least near."""
  angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
  ring = np.stack([np.cos(angles), np.sin(angles), 0.3 * np.sin(3 * angles)])
  target = np.array([1.0, 2.0, 0.5])
  # An orbit of radius about 3 looking at the target.
  orbit = target + 3.0 * ring.T
  centre, radius = grid_sizing.foreground_from_cameras(
    _look_at(orbit, [target] * 12), 0.5
  )
  np.testing.assert_allclose(centre, target, atol=1e-6)
  want = np.linalg.norm(orbit - target, axis=-1).max()
  np.testing.assert_allclose(radius, want, rtol=1e-9)
  # A walk-around: cameras on a small circle looking outward. Their axes
  # meet behind them, so the centre is the cameras' mean.
  inner = np.array([0.0, 0.0, 1.5]) + 0.5 * ring.T
  centre, radius = grid_sizing.foreground_from_cameras(
    _look_at(inner, 2 * inner - np.array([0.0, 0.0, 1.5])), 0.1
  )
  np.testing.assert_allclose(centre, inner.mean(0), atol=1e-9)
  want = np.linalg.norm(inner - inner.mean(0), axis=-1).max()
  np.testing.assert_allclose(radius, want, rtol=1e-9)
  # One camera: a ball of radius near about it.
  one = _look_at(orbit[:1], [target])
  centre, radius = grid_sizing.foreground_from_cameras(one, 0.7)
  np.testing.assert_allclose(centre, orbit[0], atol=1e-12)
  assert radius == 0.7
