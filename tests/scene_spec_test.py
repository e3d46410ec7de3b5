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
    dome, ground = spec['backdrop'], spec['ground']
    assert dome['kind'] == 'dome' and dome['location'] == [0.0, 0.0, 0.0]
    assert scene_spec.CONTENT_RADIUS < dome['radius'] < 2.0
    rim = math.hypot(ground['radius'], ground['location'][2])
    assert dome['radius'] < rim <= scene_spec.BACKDROP_REACH + 1e-4 < 2.0
    # The ground is the floor disk's underside, or the floor plane.
    floor_z = scene_spec._floor_z(spec)
    if spec['floor']:
      bottom = spec['floor']['location'][2] - 0.5 * spec['floor']['depth']
      assert ground['location'][2] == pytest.approx(bottom, abs=1e-4)
    else:
      assert ground['location'][2] == pytest.approx(floor_z, abs=1e-4)
    for part in (dome, ground):
      assert part['material']['surface'] == 'diffuse'


def test_backdrop_fills_views_up_to_its_aspect():
  # The corner ray of a view (horizontal fit, 36 mm / 50 mm) passes within
  # the dome's radius of the origin up to MAX_BACKDROP_ASPECT.
  tan_half = scene_spec.HALF_FOV_TAN
  aspect = scene_spec.MAX_BACKDROP_ASPECT
  corner = math.atan(tan_half * math.hypot(1.0, aspect))
  closest = scene_spec.CAMERA_RADIUS * math.sin(corner)
  assert closest < scene_spec.DOME_RADIUS * math.cos(math.pi / 48)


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
