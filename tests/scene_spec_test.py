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
