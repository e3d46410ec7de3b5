"""Tests of the content seeds' scene specs (tools/scene_spec.py, no Blender)."""

import json
import math
import os
import sys

import numpy as np
import pytest

sys.path.insert(
  0, os.path.join(os.path.dirname(os.path.dirname(__file__)), 'tools')
)

import scene_spec  # noqa: E402

SEEDS = range(1, 41)


def _parts(spec):
  return [p for p in (spec.get('floor'), spec.get('wall')) if p] + spec[
    'objects'
  ]


@pytest.mark.parametrize('layout', ['blender', 'llff'])
def test_every_scene_has_what_the_project_is_judged_on(layout):
  width = 128
  for seed in SEEDS:
    spec = scene_spec.draw_scene(layout, seed, width)
    objects = spec['objects']
    assert 3 <= len(objects) <= 8, seed
    kinds = {o['kind'] for o in objects}
    assert kinds & {'rod', 'wire'}, seed
    materials = [p['material'] for p in _parts(spec)]
    fine = [m for m in materials if m['pattern'] != 'solid']
    assert min(m['feature_px'] for m in fine) <= 2.0, seed
    assert scene_spec.has_glossy(spec), seed
    for o in objects:
      if o['kind'] in ('rod', 'wire'):
        # Thin: at most a few pixels wide where they stand.
        assert o['radius'] < 0.05, (seed, o)
    json.dumps(spec)  # Recorded in scene_info.json as it is.


def test_seeds_draw_varied_content_deterministically():
  specs = [scene_spec.draw_scene('blender', s, 128) for s in SEEDS]
  again = [scene_spec.draw_scene('blender', s, 128) for s in SEEDS]
  assert specs == again
  kinds = {o['kind'] for s in specs for o in s['objects']}
  assert kinds == set(scene_spec.KINDS)
  patterns = {p['material']['pattern'] for s in specs for p in _parts(s)}
  assert patterns == set(scene_spec.PATTERNS)
  surfaces = {p['material']['surface'] for s in specs for p in _parts(s)}
  assert surfaces == set(scene_spec.SURFACES)
  counts = {len(s['objects']) for s in specs}
  assert len(counts) >= 4
  assert len({json.dumps(s) for s in specs}) == len(specs)


def test_object_scenes_stay_inside_near_far():
  # Cameras at radius 4 with near 2 and far 6: content within radius 2 of
  # the origin is always inside the bounds.
  for seed in SEEDS:
    spec = scene_spec.draw_object_scene(seed, 128)
    for o in spec['objects']:
      reach = np.linalg.norm(o['location']) + scene_spec._extent(o)
      assert reach <= scene_spec.CONTENT_RADIUS + 1e-4, (seed, o)  # rounding


def test_forward_objects_are_in_front_of_the_wall_and_in_view():
  for seed in SEEDS:
    spec = scene_spec.draw_forward_scene(seed, 160)
    wall_y = spec['wall']['location'][1]
    for o in spec['objects']:
      x, y, _ = o['location']
      assert 1.6 <= y < wall_y, (seed, o)
      depth = y - scene_spec.FORWARD_CAMERA_Y
      assert abs(x) <= scene_spec.HALF_FOV_TAN * depth, (seed, o)


@pytest.mark.parametrize(
  'pattern, feature', [('checker', 0.04), ('stripes', 0.02), ('noise', 0.1)]
)
def test_texture_scale_inverts_the_feature_size(pattern, feature):
  scale = scene_spec.texture_scale(pattern, feature)
  if pattern == 'checker':
    # One square per unit of the scaled coordinate.
    assert scale * feature == pytest.approx(1.0)
  elif pattern == 'stripes':
    # sin(20 p): half a period of p = coordinate * scale is one stripe.
    assert 20 * scale * feature == pytest.approx(math.pi)
  else:
    assert scale * feature == pytest.approx(0.5)


@pytest.mark.parametrize('seed', [-1, scene_spec.MAX_SCENE_SEED + 1])
def test_bad_seeds_are_one_line_errors(seed):
  with pytest.raises(scene_spec.SpecError, match='--scene_seed must be in'):
    scene_spec.check_scene_seed(seed)


def test_seed_zero_is_the_demo_and_not_drawn():
  scene_spec.check_scene_seed(0)
  with pytest.raises(scene_spec.SpecError, match='demo'):
    scene_spec.draw_scene('blender', 0, 128)
  with pytest.raises(scene_spec.SpecError, match='layout'):
    scene_spec.draw_scene('nope', 1, 128)


# Spec options: new kinds of content on top of a seed's own draws.
ALL_OPTIONS = {
  'blender': {'fine_px': 1.0, 'labels': 2, 'world': 'dark', 'backdrop': True},
  'llff': {'fine_px': 1.0, 'labels': 2, 'world': 'bright'},
}


def _without_options(spec):
  """The spec with what the options add taken out again."""
  spec = json.loads(json.dumps(spec))
  spec.pop('options', None)
  spec.pop('backdrop', None)
  spec.pop('ground', None)
  spec['objects'] = [o for o in spec['objects'] if o['kind'] != 'label']
  return spec


@pytest.mark.parametrize('layout', ['blender', 'llff'])
@pytest.mark.parametrize('options', [None, {}, {'labels': 0}])
def test_no_options_draw_what_the_seed_always_drew(layout, options):
  for seed in (1, 3, 17):
    plain = scene_spec.draw_scene(layout, seed, 128)
    assert scene_spec.draw_scene(layout, seed, 128, options) == plain
    assert 'options' not in plain and 'backdrop' not in plain


@pytest.mark.parametrize('layout', ['blender', 'llff'])
def test_options_leave_geometry_and_placement_alone(layout):
  for seed in SEEDS:
    plain = scene_spec.draw_scene(layout, seed, 160)
    spec = scene_spec.draw_scene(layout, seed, 160, ALL_OPTIONS[layout])
    assert spec['options'] == ALL_OPTIONS[layout]
    base = _without_options(spec)
    assert len(base['objects']) == len(plain['objects'])
    for got, want in zip(base['objects'], plain['objects'], strict=True):
      got, want = dict(got), dict(want)
      got_mat, want_mat = got.pop('material'), want.pop('material')
      assert got == want, seed
      # fine_px changes a texture's pattern and size, nothing else.
      for key in ('surface', 'roughness', 'color1', 'color2', 'direction'):
        assert got_mat[key] == want_mat[key], (seed, key)
    light, plain_light = base['lighting'], plain['lighting']
    for key in ('world_color', 'sun_direction', 'sun_angle_deg'):
      assert light[key] == plain_light[key]
    json.dumps(spec)


def test_each_option_draws_from_its_own_generator():
  both = scene_spec.draw_scene('blender', 5, 128, ALL_OPTIONS['blender'])
  alone = scene_spec.draw_scene('blender', 5, 128, {'world': 'dark'})
  assert both['lighting'] == alone['lighting']
  backdrop = scene_spec.draw_scene('blender', 5, 128, {'backdrop': True})
  assert both['backdrop'] == backdrop['backdrop']
  assert both['ground'] == backdrop['ground']


@pytest.mark.parametrize('layout', ['blender', 'llff'])
@pytest.mark.parametrize('fine_px', [0.5, 1.0, 1.25])
def test_fine_px_gives_several_surfaces_features_of_that_size(layout, fine_px):
  width = 160
  for seed in SEEDS:
    spec = scene_spec.draw_scene(layout, seed, width, {'fine_px': fine_px})
    # Rods and wires keep their own textures: they are thin already.
    big = [
      p
      for p in scene_spec.scene_parts(spec)
      if p['kind'] not in ('rod', 'wire')
    ]
    fine = [
      p
      for p in big
      if p['material']['pattern'] != 'solid'
      and p['material']['feature_px'] <= scene_spec.FINE_PX_SPREAD * fine_px
    ]
    assert len(fine) >= min(3, len(big)), seed
    for p in fine:
      material = p['material']
      assert material['feature_px'] >= fine_px - 1e-3
      assert material['pattern'] in ('stripes', 'checker')
      # The scale is the feature size at the part's pixels per unit.
      ppu = scene_spec._px_per_unit(spec, width, p)
      want = scene_spec.texture_scale(
        material['pattern'], material['feature_px'] / ppu
      )
      assert material['scale'] == pytest.approx(want, rel=1e-3)


@pytest.mark.parametrize('layout', ['blender', 'llff'])
@pytest.mark.parametrize('width', [96, 128, 256])
def test_labels_print_text_of_the_asked_stroke(layout, width):
  for seed in SEEDS:
    spec = scene_spec.draw_scene(
      layout, seed, width, {'labels': 3, 'fine_px': 1.0}
    )
    labels = [o for o in spec['objects'] if o['kind'] == 'label']
    assert len(labels) == 3
    for label in labels:
      assert label['stroke_px'] == 1.0
      if layout == 'blender':
        ppu = scene_spec.focal_px(width) / scene_spec.CAMERA_RADIUS
      else:
        y = label['location'][1]
        ppu = scene_spec.focal_px(width) / (y - scene_spec.FORWARD_CAMERA_Y)
      stroke = label['text_size'] * scene_spec.STROKE_PER_EM * ppu
      assert stroke == pytest.approx(1.0, rel=2e-3), (seed, label)
      lines = label['lines']
      assert 1 <= len(lines) <= 4 and len({len(t) for t in lines}) == 1
      assert all(t.strip() for t in lines) and len(lines[0]) >= 3
      # The text fits its card, and ink and card differ.
      em = label['text_size']
      card_w, card_h, _ = label['card']
      assert scene_spec.CHAR_ADVANCE_EM * em * len(lines[0]) < card_w
      assert scene_spec.CAP_HEIGHT_EM * em * len(lines) < card_h
      assert label['ink'] != label['material']['color1']
      if layout == 'blender':
        reach = np.linalg.norm(label['location']) + scene_spec._extent(label)
        assert reach <= scene_spec.CONTENT_RADIUS + 1e-4, seed
      else:
        wall_y = spec['wall']['location'][1]
        assert 1.8 <= label['location'][1] < wall_y
        assert label['location'][2] == pytest.approx(0.5 * card_h, abs=1e-4)


def test_labels_without_fine_px_draw_their_stroke():
  lo, hi = scene_spec.LABEL_STROKE_PX
  for seed in SEEDS:
    spec = scene_spec.draw_scene('llff', seed, 128, {'labels': 1})
    (label,) = [o for o in spec['objects'] if o['kind'] == 'label']
    assert lo <= label['stroke_px'] <= hi


@pytest.mark.parametrize('world', sorted(scene_spec.WORLDS))
def test_world_sets_dark_or_bright_lighting(world):
  (w_lo, w_hi), (s_lo, s_hi) = scene_spec.WORLDS[world]
  for layout in ('blender', 'llff'):
    for seed in SEEDS:
      light = scene_spec.draw_scene(layout, seed, 128, {'world': world})[
        'lighting'
      ]
      assert w_lo <= light['world_strength'] <= w_hi
      assert s_lo <= light['sun_strength'] <= s_hi
  # Dark is darker and bright brighter than every seed's own lighting.
  assert scene_spec.WORLDS['dark'][0][1] < 0.3
  assert scene_spec.WORLDS['dark'][1][1] < 1.0
  assert scene_spec.WORLDS['bright'][0][0] > 0.6
  assert scene_spec.WORLDS['bright'][1][0] > 2.4


def test_backdrop_stays_inside_near_far_and_surrounds_the_content():
  # Cameras at radius 4 look at the origin with near 2 and far 6: every
  # surface within radius 2 of the origin is inside the bounds.
  for seed in SEEDS:
    spec = scene_spec.draw_scene('blender', seed, 128, {'backdrop': True})
    cyclorama, ground = spec['backdrop'], spec['ground']
    assert cyclorama['kind'] == 'cyclorama'
    assert cyclorama['location'] == [0.0, 0.0, 0.0]
    assert scene_spec.CONTENT_RADIUS < cyclorama['radius'] < 2.0
    rim = math.hypot(ground['radius'], ground['location'][2])
    assert cyclorama['radius'] < rim <= scene_spec.BACKDROP_REACH + 1e-4 < 2.0
    # The ground is the floor disk's underside, or the floor plane.
    floor_z = scene_spec._floor_z(spec)
    if spec['floor']:
      bottom = spec['floor']['location'][2] - 0.5 * spec['floor']['depth']
      assert ground['location'][2] == pytest.approx(bottom, abs=1e-4)
    else:
      assert ground['location'][2] == pytest.approx(floor_z, abs=1e-4)
    for part in (cyclorama, ground):
      assert part['material']['surface'] == 'diffuse'
    low, high = spec['camera_arc']['elevation_deg']
    assert 0 < low < high < 90
    assert spec['camera_arc']['azimuth_deg'][0] < 0
    assert spec['camera_arc']['azimuth_deg'][1] > 0


def _arc_cameras(spec, num, seed):
  """[num, 3] centres uniform in solid angle on the spec's camera arc."""
  rng = np.random.default_rng(seed)
  low, high = np.radians(spec['camera_arc']['elevation_deg'])
  z = rng.uniform(np.sin(low), np.sin(high), num)
  azimuth = rng.uniform(*np.radians(spec['camera_arc']['azimuth_deg']), num)
  ring = np.sqrt(1.0 - z**2)
  return scene_spec.CAMERA_RADIUS * np.stack(
    [ring * np.cos(azimuth), ring * np.sin(azimuth), z], axis=-1
  )


def _view_rays(centre, width, height):
  """[H, W, 3] unit directions of a camera at centre looking at the origin."""
  forward = -centre / np.linalg.norm(centre)
  right = np.cross(forward, [0.0, 0.0, 1.0])
  right /= np.linalg.norm(right)
  up = np.cross(right, forward)
  half = scene_spec.HALF_FOV_TAN
  x = np.linspace(-half, half, width)
  y = np.linspace(-half, half, height) * height / width
  x, y = np.meshgrid(x, y)
  rays = forward + x[..., None] * right + y[..., None] * up
  return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def _sphere_hits(centre, rays, radius):
  """Entry and exit points [H, W, 3] of rays from centre through the sphere."""
  b = rays @ centre
  root = np.sqrt(np.maximum(b**2 - (centre @ centre - radius**2), 0.0))
  entry = centre + (-b - root)[..., None] * rays
  exit_ = centre + (-b + root)[..., None] * rays
  return entry, exit_


def test_cyclorama_cut_keeps_only_what_cameras_see_from_inside():
  spec = scene_spec.draw_scene('blender', 8, 160, {'backdrop': True})
  radius = spec['backdrop']['radius']
  cameras = _arc_cameras(spec, 66, seed=0)
  # A point straight behind the content stays; one facing a camera goes.
  front = radius * cameras[0] / np.linalg.norm(cameras[0])
  keep = scene_spec.cyclorama_keep(np.stack([-front, front]), cameras)
  np.testing.assert_array_equal(keep, [True, False])
  for centre in cameras[:12]:
    rays = _view_rays(centre, 40, 30)
    entry, exit_ = _sphere_hits(centre, rays, radius)
    # A camera's ray meets the sphere's outside at its entry point: that
    # is never left standing, so no kept face hides the content.
    assert not scene_spec.cyclorama_keep(entry.reshape(-1, 3), cameras).any()
    # It leaves through the inside, kept unless a camera sees it outside.
    inside = exit_.reshape(-1, 3)
    assert np.all(np.einsum('nd,d->n', inside, centre) < radius**2 + 1e-6)


def _coverage(spec, cameras, width, height, views=20):
  """Fraction of each view's rays that end on the ground or the cyclorama.

  The cyclorama is cut by every camera; the first `views` are looked through.
  """
  radius = spec['backdrop']['radius']
  ground = spec['ground']
  ground_z = ground['location'][2]
  out = []
  for centre in cameras[:views]:
    rays = _view_rays(centre, width, height)
    _, exit_ = _sphere_hits(centre, rays, radius)
    kept = scene_spec.cyclorama_keep(exit_.reshape(-1, 3), cameras)
    t_exit = np.linalg.norm(exit_ - centre, axis=-1).reshape(-1)
    t_ground = (ground_z - centre[2]) / rays[..., 2].reshape(-1)
    hit = centre + t_ground[:, None] * rays.reshape(-1, 3)
    on_ground = (
      (t_ground > 0)
      & (t_ground < t_exit)
      & (np.hypot(hit[:, 0], hit[:, 1]) < ground['radius'])
    )
    out.append(np.mean(kept | on_ground))
  return np.array(out)


def test_cyclorama_covers_almost_every_pixel_of_the_arcs_views():
  # The cut leaves a gap above the rim in the top corners of the highest
  # views: about 1 % of the pixels of a 4:3 view, fewer of a wide one.
  for seed in (6, 8):
    spec = scene_spec.draw_scene('blender', seed, 160, {'backdrop': True})
    cameras = _arc_cameras(spec, 66, seed=seed)
    cover = _coverage(spec, cameras, 80, 60)
    assert cover.mean() > 0.985 and cover.min() > 0.9, (seed, cover)
  # Taller views see more of the gap, and all-round cameras see it in
  # every view: the arc is what keeps the backdrop in the picture.
  tall = _coverage(spec, cameras, 60, 60).mean()
  assert tall < cover.mean()
  all_round = dict(
    spec, camera_arc={'azimuth_deg': [-180, 180], 'elevation_deg': [8, 45]}
  )
  ring = _arc_cameras(all_round, 66, seed=1)
  assert _coverage(all_round, ring, 40, 30, views=10).mean() < 0.8


@pytest.mark.parametrize(
  'layout, options, match',
  [
    ('blender', {'nope': 1}, 'unknown spec option'),
    ('blender', {'fine_px': 0.2}, 'fine_px must be in'),
    ('blender', {'fine_px': 2.0}, 'fine_px must be in'),
    ('llff', {'labels': -1}, 'labels must be'),
    ('llff', {'labels': scene_spec.MAX_LABELS + 1}, 'labels must be'),
    ('llff', {'labels': 1.5}, 'labels must be'),
    ('llff', {'world': 'grey'}, 'world must be one of'),
    ('llff', {'backdrop': True}, 'backdrop is for object scenes'),
  ],
)
def test_bad_options_are_one_line_errors(layout, options, match):
  with pytest.raises(scene_spec.SpecError, match=match):
    scene_spec.draw_scene(layout, 1, 128, options)


def test_option_flags_round_trip():
  import argparse

  parser = argparse.ArgumentParser()
  scene_spec.add_option_flags(parser)
  args = parser.parse_args([])
  assert scene_spec.options_from_args(args) == {}
  args = parser.parse_args(
    ['--fine_px=1', '--labels=2', '--world=dark', '--backdrop']
  )
  assert scene_spec.options_from_args(args) == ALL_OPTIONS['blender']
  spec = scene_spec.draw_scene(
    'blender', 3, 128, scene_spec.options_from_args(args)
  )
  assert spec['options'] == ALL_OPTIONS['blender']


# The walk-around option: an unbounded scene around outward-looking cameras.
WALK = {'walkaround': True}


def _walk_cameras(spec, num, seed):
  return scene_spec.walkaround_poses(
    num, np.random.default_rng(seed), spec['walkaround']
  )


@pytest.mark.parametrize('seed', [12, 3, 40])
def test_walkaround_cameras_stand_inside_and_look_outward(seed):
  spec = scene_spec.draw_scene('blender', seed, 128, WALK)
  walk = spec['walkaround']
  poses = _walk_cameras(spec, 70, seed)
  headings = []
  for c2w in poses:
    np.testing.assert_allclose(
      c2w[:3, :3].T @ c2w[:3, :3], np.eye(3), atol=1e-9
    )
    eye, forward = c2w[:3, 3], -c2w[:3, 2]
    radius = math.hypot(eye[0], eye[1])
    lo, hi = walk['ring_radius']
    assert lo - 1e-9 <= radius <= hi + 1e-9
    assert walk['eye_height'][0] <= eye[2] <= walk['eye_height'][1]
    # Away from the axis: the heading is within the yaw offset of the
    # centre's azimuth, so the axis (at eye height) is behind the camera.
    cos = forward[:2] @ eye[:2] / (np.linalg.norm(forward[:2]) * radius)
    assert cos >= math.cos(math.radians(walk['yaw_offset_deg'])) - 1e-9
    axis_point = np.array([0.0, 0.0, eye[2]])
    assert (axis_point - eye) @ forward < 0
    pitch = math.degrees(math.asin(forward[2]))
    assert walk['pitch_deg'][0] - 1e-6 <= pitch <= walk['pitch_deg'][1] + 1e-6
    # No roll: the camera's right axis is horizontal.
    assert abs(c2w[2, 0]) < 1e-9
    headings.append(math.atan2(forward[1], forward[0]))
  # Varied directions, all round: no 60 degree sector without a view.
  degrees = np.sort(np.degrees(headings) % 360)
  gaps = np.diff(np.append(degrees, degrees[0] + 360))
  assert gaps.max() < 60, gaps.max()
  # Even 6 test views go all round (stratified azimuths).
  test = _walk_cameras(spec, 6, seed + 1)
  azimuths = np.sort([math.atan2(p[1, 3], p[0, 3]) for p in test])
  assert np.diff(np.degrees(azimuths)).max() < 2 * 60 + 1e-6


@pytest.mark.parametrize('seed', [12, 3, 40])
def test_walkaround_content_lies_at_several_depths_inside_its_walls(seed):
  spec = scene_spec.draw_scene('blender', seed, 128, WALK)
  walk = spec['walkaround']
  walls = [o for o in spec['objects'] if o['kind'] == 'wall']
  others = [o for o in spec['objects'] if o['kind'] != 'wall']
  ranges = {
    'near': scene_spec.WALK_NEAR_RING,
    'mid': scene_spec.WALK_MID_RING,
    'far': scene_spec.WALK_FAR_RING,
  }
  counts = dict.fromkeys(ranges, 0)
  for o in others:
    distance = math.hypot(*o['location'][:2])
    ring = [k for k, (lo, hi) in ranges.items() if lo <= distance <= hi]
    assert ring, (seed, o)
    counts[ring[0]] += 1
    # Clear of the cameras' annulus, inside the walls.
    extent = scene_spec._extent(o)
    assert distance - extent > walk['ring_radius'][1] + 0.5, (seed, o)
    assert distance + extent < walk['wall_radius'], (seed, o)
  assert counts['near'] >= 6 and counts['mid'] >= 4 and counts['far'] >= 4
  # A closed ring of panels: each spans its side of the polygon.
  num = scene_spec.WALK_WALL_PANELS
  assert len(walls) == num
  side = 2 * walk['wall_radius'] * math.tan(math.pi / num)
  for wall in walls:
    x, y, z = wall['location']
    assert math.hypot(x, y) == pytest.approx(walk['wall_radius'], abs=1e-3)
    assert wall['size'][0] > side
    assert z == pytest.approx(0.5 * wall['size'][1], abs=1e-4)
    # Facing the axis: the upright plane's normal (turned from -y).
    yaw = wall['rotation'][2]
    normal = np.array([math.sin(yaw), -math.cos(yaw)])
    assert normal @ np.array([x, y]) < -0.99 * math.hypot(x, y)
  # The ground runs under the walls' corners; the far walls stand 10-40
  # units from the cameras.
  corner = walk['wall_corner_radius']
  assert spec['ground']['radius'] > corner
  assert 10.0 <= walk['wall_radius'] and corner + 1.0 <= 40.0


@pytest.mark.parametrize('seed', [12, 3, 40])
def test_walkaround_sky_is_a_blue_gradient_and_content_what_we_judge(seed):
  spec = scene_spec.draw_scene('blender', seed, 128, WALK)
  sky = spec['sky']
  for color in (sky['horizon_color'], sky['zenith_color']):
    # Blue, neither white nor black.
    assert color[2] > color[0] + 0.15 and 0.3 < max(color) < 0.95
  assert sum(sky['zenith_color']) < sum(sky['horizon_color'])
  assert spec['lighting']['world_color'] == sky['horizon_color']
  kinds = {o['kind'] for o in spec['objects']}
  assert kinds & {'rod', 'wire'}
  fine = [
    p['material']['feature_px']
    for p in scene_spec.scene_parts(spec)
    if p['material']['pattern'] != 'solid'
  ]
  assert min(fine) <= 2.0
  assert scene_spec.has_glossy(spec)
  assert spec['floor'] is None and spec['options'] == WALK
  json.dumps(spec)


def test_walkaround_draws_its_own_scene_and_leaves_the_seeds_alone():
  plain = scene_spec.draw_scene('blender', 12, 128)
  walk = scene_spec.draw_scene('blender', 12, 128, WALK)
  assert walk != plain and 'walkaround' not in plain
  assert scene_spec.draw_scene('blender', 12, 128, WALK) == walk
  assert scene_spec.draw_scene('blender', 12, 128) == plain
  # world is the one option it takes; it sets the sky's strength.
  dark = scene_spec.draw_scene('blender', 12, 128, {**WALK, 'world': 'dark'})
  assert dark['objects'] == walk['objects']
  assert dark['lighting']['world_strength'] < 0.05


@pytest.mark.parametrize(
  'layout, options, match',
  [
    ('llff', WALK, 'walkaround is a scene of the blender layout'),
    ('blender', {**WALK, 'backdrop': True}, 'walkaround draws its own'),
    ('blender', {**WALK, 'fine_px': 1.0}, 'walkaround draws its own'),
    ('blender', {**WALK, 'labels': 1}, 'walkaround draws its own'),
  ],
)
def test_bad_walkaround_options_are_one_line_errors(layout, options, match):
  with pytest.raises(scene_spec.SpecError, match=match):
    scene_spec.draw_scene(layout, 1, 128, options)


def test_walkaround_flag_round_trips():
  import argparse

  parser = argparse.ArgumentParser()
  scene_spec.add_option_flags(parser)
  args = parser.parse_args(['--walkaround'])
  assert scene_spec.options_from_args(args) == WALK
