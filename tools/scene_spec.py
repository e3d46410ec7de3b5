"""Random scene content for tools/make_scene.py, drawn from a content seed.

A content seed draws a whole scene as a JSON-able spec: which objects
(primitives, Suzanne, torus knots, thin rods and wires, extruded text), how
many (3-8), their sizes, placement and occlusions, materials (diffuse, glossy
dielectric, metal) with procedural textures of several kinds and scales, the
floor, the back wall of forward-facing scenes and the lighting. The spec is
plain numpy (no Blender), so it can be tested anywhere; tools/scene_content.py
builds it in Blender, and make_scene.py records it in scene_info.json.

Texture scales are drawn as feature sizes in pixels at the training
resolution (a stripe's width, a check's side, a speckle's diameter) and
converted into the texture's own scale in object units at the object's
typical distance from the cameras. Every scene gets at least one texture with
features of 1.25-2 px, one glossy or metal surface and one thin rod or wire
(0.7-2.5 px wide), because those are what the project is judged on.

Content seed 0 is the hand-built demo content (make_scene.build_object_scene
and build_forward_scene); this module draws seeds 1 to MAX_SCENE_SEED.

Spec options (draw_scene's `options`, make_scene's flags of the same names)
add what the seeds' own draws never make: textures down to 1 px
(`fine_px`), cards with printed text (`labels`), dark or bright lighting
(`world`) and, for object scenes, opaque surroundings inside the near/far
bounds (`backdrop`). Each option draws from its own generator after the
seed's draws, so without options a seed draws exactly what it always drew.
`walkaround` (object layout) draws another kind of scene instead of the
object scene, from a generator of its own: an unbounded walk-around, the
cameras inside it looking outward at content from 1 to ~30 units away and a
sky at infinity (draw_walkaround_scene).
"""

import math

import numpy as np

MAX_SCENE_SEED = 2**31 - 1
SENSOR_WIDTH_MM = 36.0
LENS_MM = 50.0
# Object scenes: cameras on a sphere of this radius look at the origin; the
# content stays inside CONTENT_RADIUS so every surface lies in near..far.
CAMERA_RADIUS = 4.0
CONTENT_RADIUS = 1.45
# Forward-facing scenes: cameras around (0, -1, 1.2) look along +y.
FORWARD_CAMERA_Y = -1.0
# tan of half the horizontal field of view (36 mm sensor, 50 mm lens).
HALF_FOV_TAN = 0.5 * SENSOR_WIDTH_MM / LENS_MM

KINDS = (
  'cube',
  'uv_sphere',
  'ico_sphere',
  'cylinder',
  'cone',
  'torus',
  'suzanne',
  'torus_knot',
  'rod',
  'wire',
  'text',
)
PATTERNS = ('checker', 'stripes', 'rings', 'noise', 'speckles', 'solid')
SURFACES = ('diffuse', 'glossy', 'metal')
WORDS = ('FOCUS', 'LENS', 'BOKEH', 'NERF', 'JAX', 'DEPTH', 'CONE', 'BLUR')
# The finest feature size (pixels) a scene must contain, and the range
# the other textures draw from (log-uniform).
FINE_FEATURE_PX = (1.25, 2.0)
FEATURE_PX = (1.25, 24.0)
# Spec options, in the order they are applied; each has its own generator.
# New options go at the end: an option's generator is salted by its index.
OPTIONS = ('fine_px', 'labels', 'world', 'backdrop', 'walkaround')
# fine_px: the feature size (pixels) of the finest textures, which get
# features of fine_px to FINE_PX_SPREAD * fine_px.
FINE_PX_RANGE = (0.5, 1.25)
FINE_PX_SPREAD = 1.2
# How many surfaces fine_px gives its texture besides the seed's own fine
# one(s).
FINE_PX_EXTRA_PARTS = 2
MAX_LABELS = 4
# Blender's built-in font (Bfont Regular): a stem is 0.09-0.10 of the font
# size, a capital 0.68 of it high and about 0.63 wide (with its spacing),
# and lines are 1.0 apart (measured on the font's meshes).
STROKE_PER_EM = 0.09
CHAR_ADVANCE_EM = 0.63
CAP_HEIGHT_EM = 0.68
LINE_PITCH_EM = 1.0
# Printed text: the stroke width (pixels) when fine_px does not set it.
LABEL_STROKE_PX = (1.0, 1.5)
LABEL_WORDS = (
  'FOCUS',
  'LENS',
  'BOKEH',
  'NERF',
  'JAX',
  'DEPTH',
  'CONE',
  'BLUR',
  'APERTURE',
  'THIN',
  'RAY',
  'PIXEL',
  '0123',
  '4567',
  '89',
)
# world: (world strength, sun strength) ranges of dark and bright lighting;
# the seeds' own lighting draws 0.3-0.6 and 1.0-2.4.
WORLDS = {
  'dark': ((0.015, 0.03), (0.25, 0.4)),
  'bright': ((1.0, 1.3), (3.0, 3.8)),
}
# backdrop (object scenes): a textured cyclorama (a sphere of
# CYCLORAMA_RADIUS, opaque from both sides, cut open where a camera would see
# its outside) and a ground disk, both within BACKDROP_REACH of the origin,
# so every surface keeps a z-depth within CAMERA_RADIUS -/+ 2, the loader's
# near = 2 and far = 6. An opaque surface seen from behind has to surround
# the cameras, which near/far forbid, so the cameras of a backdrop scene
# stand in front of it: azimuths within BACKDROP_AZIMUTH_DEG of +x,
# elevations in BACKDROP_ELEVATION_DEG. On that arc the cut leaves about 1 %
# of the pixels of a view seeing past the backdrop's rim (the top corners of
# the highest views, tests/scene_spec_test.py).
CYCLORAMA_RADIUS = 1.95
BACKDROP_REACH = 1.97
BACKDROP_AZIMUTH_DEG = 30.0
BACKDROP_ELEVATION_DEG = (8.0, 45.0)
# A vertex is cut where some camera c sees the sphere's outside at it:
# c . p > (1 - CUT_MARGIN) |p|^2 (exactly c . p > |p|^2 on the sphere).
CUT_MARGIN = 0.02
# Views taller than MAX_BACKDROP_ASPECT times their width see over the rim.
MAX_BACKDROP_ASPECT = 1.15
# walkaround: camera centres uniform over an annulus of WALK_RING_RADIUS
# around the z axis at WALK_EYE_HEIGHT above the ground (z = 0); each looks
# away from the axis: its heading is its centre's azimuth plus up to
# WALK_YAW_OFFSET_DEG either way, pitched by WALK_PITCH_DEG. Around them,
# near objects stand WALK_NEAR_RING from the axis (about 1-3 units from the
# cameras), mid-distance ones WALK_MID_RING, large ones (blocks, towers)
# WALK_FAR_RING, and a closed ring of WALK_WALL_PANELS wall panels of
# WALK_WALL_HEIGHT at an apothem of WALK_WALL_RADIUS closes the view
# below the skyline; above it every view sees the sky (the world, at
# infinity).
WALK_RING_RADIUS = (0.3, 1.0)
WALK_EYE_HEIGHT = (1.3, 1.7)
WALK_YAW_OFFSET_DEG = 60.0
WALK_PITCH_DEG = (-10.0, 6.0)
WALK_NEAR_RING = (2.3, 3.6)
WALK_MID_RING = (5.0, 9.0)
WALK_FAR_RING = (11.0, 16.0)
WALK_WALL_PANELS = 12
WALK_WALL_RADIUS = (18.0, 24.0)
WALK_WALL_HEIGHT = (2.5, 6.0)
WALK_NUM_MID = (4, 7)
WALK_NUM_FAR = (4, 7)
WALK_FAR_KINDS = ('cube', 'cylinder', 'cone', 'uv_sphere')
# The ground's texture feature size (pixels) 3 units from the cameras.
WALK_GROUND_PX = (4.0, 24.0)


class SpecError(ValueError):
  """A content seed or spec option cannot be drawn."""


def focal_px(width: int) -> float:
  """Focal length in pixels of make_scene's camera at this image width."""
  return width * LENS_MM / SENSOR_WIDTH_MM


def check_scene_seed(scene_seed: int) -> None:
  """Raises SpecError unless 0 <= scene_seed <= MAX_SCENE_SEED."""
  if not 0 <= scene_seed <= MAX_SCENE_SEED:
    raise SpecError(
      f'--scene_seed must be in [0, {MAX_SCENE_SEED}], got {scene_seed}'
    )


def texture_scale(pattern: str, feature_units: float) -> float:
  """Blender texture 'Scale' giving features of this size in object units.

  From Cycles' texture definitions, with p = coordinate * scale: a checker
  square is 1 / scale wide; wave bands and rings are sin(20 p) (period
  2 pi / 20 in p), so a stripe (half a period) is pi / (20 scale) wide;
  Perlin noise has about one feature per unit of p; Voronoi cells are one
  unit of p across and the speckle threshold below makes dots about 0.6 of
  a cell in diameter.

  Args:
    pattern: one of PATTERNS.
    feature_units: the feature size in object units.

  Returns:
    The texture's scale.
  """
  if pattern == 'checker':
    return 1.0 / feature_units
  if pattern in ('stripes', 'rings'):
    return math.pi / (20.0 * feature_units)
  if pattern == 'noise':
    return 0.5 / feature_units
  if pattern == 'speckles':
    return 0.6 / feature_units
  return 1.0


def _color(rng: np.random.Generator) -> list[float]:
  """A random linear RGB colour, neither black nor white."""
  hue = rng.uniform(0.0, 1.0)
  sat = rng.uniform(0.2, 0.9)
  val = rng.uniform(0.15, 0.85)
  k = (np.array([5.0, 3.0, 1.0]) + hue * 6.0) % 6.0
  rgb = val - val * sat * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
  return [round(float(c), 4) for c in rgb]


def _contrasting_colors(rng):
  """Two colours whose luminances differ by at least 0.25."""
  while True:
    c1, c2 = _color(rng), _color(rng)
    lum = np.array([0.2126, 0.7152, 0.0722])
    if abs(float(np.dot(c1, lum) - np.dot(c2, lum))) >= 0.25:
      return c1, c2


def draw_material(
  rng: np.random.Generator,
  px_per_unit: float,
  surface: str | None = None,
  feature_px: float | None = None,
  pattern: str | None = None,
) -> dict:
  """Draws a material: surface type, texture pattern, scale and colours.

  Args:
    rng: the scene's generator.
    px_per_unit: pixels per object unit where the material is seen.
    surface: force a surface type (else 65 % diffuse, 20 % glossy, 15 %
      metal).
    feature_px: force the feature size in pixels (else log-uniform in
      FEATURE_PX).
    pattern: force a pattern (else any textured one, 10 % solid).

  Returns:
    The material spec.
  """
  if surface is None:
    surface = str(rng.choice(SURFACES, p=[0.65, 0.2, 0.15]))
  if pattern is None:
    pattern = str(rng.choice(PATTERNS, p=[0.22, 0.22, 0.1, 0.18, 0.18, 0.1]))
  if feature_px is None:
    lo, hi = np.log(FEATURE_PX)
    feature_px = float(np.exp(rng.uniform(lo, hi)))
  color1, color2 = _contrasting_colors(rng)
  roughness = {
    'diffuse': 1.0,
    'glossy': rng.uniform(0.08, 0.3),
    'metal': rng.uniform(0.12, 0.4),
  }[surface]
  return {
    'surface': surface,
    'roughness': round(float(roughness), 3),
    'pattern': pattern,
    'feature_px': round(feature_px, 3),
    'scale': round(texture_scale(pattern, feature_px / px_per_unit), 5),
    'direction': str(rng.choice(['X', 'Y', 'Z'])),
    'color1': color1,
    'color2': color2,
  }


def _extent(obj: dict) -> float:
  """Half the largest dimension of an object (units), for placement."""
  kind = obj['kind']
  if kind in ('cube',):
    return 0.87 * obj['size']
  if kind in ('uv_sphere', 'ico_sphere'):
    return obj['radius']
  if kind in ('cylinder', 'cone'):
    return max(obj['radius'], 0.5 * obj['depth'])
  if kind in ('torus', 'torus_knot'):
    return obj['major_radius'] + obj['minor_radius'] * 2
  if kind == 'suzanne':
    return 0.7 * obj['size']
  if kind in ('rod', 'wire'):
    return 0.5 * obj['depth']
  if kind == 'label':
    return 0.5 * math.hypot(obj['card'][0], obj['card'][1])
  return 0.5 * obj['size'] * len(obj['body']) * 0.6  # text


def _half_height(obj: dict) -> float:
  """Half the object's height when upright (units)."""
  kind = obj['kind']
  if kind == 'cube':
    return 0.5 * obj['size']
  if kind in ('cylinder', 'cone', 'rod', 'wire'):
    return 0.5 * obj['depth']
  if kind == 'torus':
    return obj['minor_radius']
  if kind == 'text':
    return 0.4 * obj['size']
  if kind == 'label':
    return 0.5 * obj['card'][1]
  return _extent(obj)


def draw_geometry(rng: np.random.Generator, kind: str, scale: float) -> dict:
  """Draws one object's shape parameters (before placement).

  Args:
    rng: the scene's generator.
    kind: one of KINDS.
    scale: size multiplier (1 for object scenes, larger where the content
      is farther from the cameras).

  Returns:
    {'kind', shape parameters in units}.
  """
  u = rng.uniform
  obj = {'kind': kind}
  if kind == 'cube':
    obj['size'] = u(0.25, 0.5) * scale
  elif kind in ('uv_sphere', 'ico_sphere'):
    obj['radius'] = u(0.12, 0.3) * scale
    if kind == 'ico_sphere':
      obj['subdivisions'] = int(rng.integers(1, 3))
  elif kind == 'cylinder':
    obj['radius'] = u(0.08, 0.22) * scale
    obj['depth'] = u(0.2, 0.55) * scale
  elif kind == 'cone':
    obj['radius'] = u(0.12, 0.26) * scale
    obj['depth'] = u(0.3, 0.65) * scale
  elif kind == 'torus':
    obj['major_radius'] = u(0.15, 0.3) * scale
    obj['minor_radius'] = u(0.035, 0.08) * scale
  elif kind == 'suzanne':
    obj['size'] = u(0.45, 0.8) * scale
  elif kind == 'torus_knot':
    obj['p'], obj['q'] = [(2, 3), (3, 2), (2, 5), (3, 4)][rng.integers(4)]
    obj['major_radius'] = u(0.16, 0.28) * scale
    obj['minor_radius'] = u(0.025, 0.05) * scale
  elif kind == 'rod':
    obj['depth'] = u(0.7, 1.4) * scale
  elif kind == 'wire':
    # A helix spring: its tube is as thin as a rod.
    obj['depth'] = u(0.5, 1.0) * scale
    obj['coil_radius'] = u(0.06, 0.14) * scale
    obj['turns'] = int(rng.integers(3, 8))
  elif kind == 'text':
    obj['body'] = str(rng.choice(WORDS))
    obj['size'] = u(0.22, 0.4) * scale
    obj['extrude'] = u(0.02, 0.05) * scale
  else:
    raise SpecError(f'unknown object kind {kind!r}')
  return obj


def _round(value):
  """Rounds floats (also in lists) to 5 decimals for a readable spec."""
  if isinstance(value, float):
    return round(value, 5)
  if isinstance(value, (list, tuple)):
    return [_round(v) for v in value]
  return value


def _thin_radius(rng, px_per_unit):
  """A rod or wire radius whose width is 0.7-2.5 px at px_per_unit."""
  return float(rng.uniform(0.7, 2.5)) / px_per_unit / 2.0


def _draw_kinds(rng: np.random.Generator) -> list[str]:
  """3-8 object kinds, at least one of them a rod or wire."""
  count = int(rng.integers(3, 9))
  kinds = [str(rng.choice(['rod', 'wire'], p=[0.6, 0.4]))]
  others = [k for k in KINDS if k not in ('rod', 'wire')]
  weights = np.ones(len(others))
  for _ in range(count - 1):
    if rng.uniform() < 0.15:
      kinds.append('rod')
    else:
      kinds.append(str(rng.choice(others, p=weights / weights.sum())))
  rng.shuffle(kinds)
  return kinds


def _assign_materials(rng, objects, px_per_unit_fn):
  """Materials for all objects: one fine texture and one glossy at least."""
  fine = int(rng.integers(len(objects)))
  shiny_candidates = [i for i in range(len(objects)) if i != fine]
  shiny = int(rng.choice(shiny_candidates)) if shiny_candidates else fine
  for i, obj in enumerate(objects):
    ppu = px_per_unit_fn(obj)
    thin = obj['kind'] in ('rod', 'wire')
    kwargs = {}
    if i == fine and not thin:
      kwargs['feature_px'] = float(rng.uniform(*FINE_FEATURE_PX))
      kwargs['pattern'] = str(rng.choice(['checker', 'stripes', 'speckles']))
    if i == shiny:
      kwargs['surface'] = str(rng.choice(['glossy', 'metal']))
    obj['material'] = draw_material(rng, ppu, **kwargs)
  if objects[fine]['kind'] in ('rod', 'wire'):
    return True  # The floor or wall takes the fine texture instead.
  return False


def _lighting(rng: np.random.Generator, sun_y_sign: float) -> dict:
  azimuth = rng.uniform(0.0, 2.0 * math.pi)
  direction = [math.cos(azimuth), math.sin(azimuth), rng.uniform(0.7, 1.6)]
  if sun_y_sign:
    direction[1] = -abs(direction[1]) * sun_y_sign
  tint = rng.uniform(-0.1, 0.1, 3)
  return {
    'world_strength': round(float(rng.uniform(0.3, 0.6)), 3),
    'world_color': [round(float(c), 3) for c in np.clip(0.9 + tint, 0, 1)],
    'sun_strength': round(float(rng.uniform(1.0, 2.4)), 3),
    'sun_direction': [round(float(d), 3) for d in direction],
    'sun_angle_deg': round(float(rng.uniform(6.0, 30.0)), 2),
  }


def draw_object_scene(scene_seed: int, width: int) -> dict:
  """Draws an object scene that fits a sphere of CONTENT_RADIUS.

  Objects stand on a textured disk (70 % of scenes) or on its plane without
  one, some float above it; rods lean at random angles. Placement is
  uniform over a disk, so objects occlude each other from many views.

  Args:
    scene_seed: the content seed, 1..MAX_SCENE_SEED.
    width: training image width in pixels (for texture feature sizes).

  Returns:
    The scene spec.
  """
  check_scene_seed(scene_seed)
  if scene_seed == 0:
    raise SpecError('content seed 0 is the hand-built demo scene')
  rng = np.random.default_rng([scene_seed, 2024])
  ppu = focal_px(width) / CAMERA_RADIUS
  floor_z = float(rng.uniform(-0.7, -0.45))
  floor = None
  if rng.uniform() < 0.7:
    floor = {
      'kind': 'disk',
      'radius': float(rng.uniform(0.95, 1.25)),
      'depth': 0.1,
      'location': [0.0, 0.0, floor_z - 0.05],
    }
  objects = []
  for kind in _draw_kinds(rng):
    obj = draw_geometry(rng, kind, 1.25)
    if kind in ('rod', 'wire'):
      obj['radius'] = _thin_radius(rng, ppu)
    extent = _extent(obj)
    radius = float(np.sqrt(rng.uniform()) * 0.75)
    angle = rng.uniform(0.0, 2.0 * math.pi)
    x, y = radius * math.cos(angle), radius * math.sin(angle)
    if kind == 'rod':
      tilt = rng.uniform(0.0, 1.2)
      rotation = [tilt, 0.0, rng.uniform(0.0, 2.0 * math.pi)]
      z = floor_z + 0.5 * obj['depth'] * math.cos(tilt)
    elif rng.uniform() < 0.25:
      rotation = list(rng.uniform(0.0, 2.0 * math.pi, 3))
      z = float(rng.uniform(-0.2, 0.45))
    else:
      rotation = [0.0, 0.0, rng.uniform(0.0, 2.0 * math.pi)]
      if kind == 'text':
        rotation[0] = math.pi / 2
      z = floor_z + _half_height(obj)
    # Keep everything inside the content sphere (near..far for all views).
    centre = np.array([x, y, z])
    reach = np.linalg.norm(centre) + extent
    if reach > CONTENT_RADIUS:
      centre *= max(CONTENT_RADIUS - extent, 0.0) / np.linalg.norm(centre)
    obj['location'] = list(centre)
    obj['rotation'] = rotation
    objects.append(obj)
  fine_on_floor = _assign_materials(rng, objects, lambda _: ppu)
  if floor is not None:
    floor['material'] = draw_material(
      rng,
      ppu,
      surface='diffuse',
      feature_px=float(rng.uniform(*FINE_FEATURE_PX))
      if fine_on_floor
      else None,
      pattern='checker' if fine_on_floor else None,
    )
  elif fine_on_floor:
    # No floor: give the first non-thin object the fine texture.
    for obj in objects:
      if obj['kind'] not in ('rod', 'wire'):
        obj['material'] = draw_material(
          rng, ppu, feature_px=float(rng.uniform(*FINE_FEATURE_PX))
        )
        break
  spec = {
    'scene_seed': scene_seed,
    'layout': 'blender',
    'floor': floor,
    'objects': objects,
    'lighting': _lighting(rng, 0.0),
  }
  return _round_spec(spec)


def draw_forward_scene(scene_seed: int, width: int) -> dict:
  """Draws a forward-facing scene: objects between the cameras and a wall.

  The cameras sit around (0, -1, 1.2) looking along +y (make_scene's
  forward rig); the floor is z = 0 and a back wall at y = wall_y fills the
  rest of every view, so every pixel sees a surface. Objects are placed at
  depths from 2.6 units to just before the wall, inside the common field of
  view; poles (rods) stand on the floor.

  Args:
    scene_seed: the content seed, 1..MAX_SCENE_SEED.
    width: training image width in pixels.

  Returns:
    The scene spec.
  """
  check_scene_seed(scene_seed)
  if scene_seed == 0:
    raise SpecError('content seed 0 is the hand-built demo scene')
  rng = np.random.default_rng([scene_seed, 2025])
  fx = focal_px(width)
  wall_y = float(rng.uniform(5.5, 8.0))

  def ppu_at(y):
    return fx / (y - FORWARD_CAMERA_Y)

  objects = []
  for kind in _draw_kinds(rng):
    y = float(rng.uniform(1.6, wall_y - 0.9))
    scale = 1.6 * (y - FORWARD_CAMERA_Y) / 4.0
    obj = draw_geometry(rng, kind, scale)
    if kind in ('rod', 'wire'):
      obj['radius'] = _thin_radius(rng, ppu_at(y))
    half_width = 0.8 * HALF_FOV_TAN * (y - FORWARD_CAMERA_Y)
    x = float(rng.uniform(-half_width, half_width))
    if kind == 'rod':
      obj['depth'] = float(rng.uniform(1.0, 2.0))
      rotation = [rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), 0.0]
      z = 0.5 * obj['depth']
    elif rng.uniform() < 0.3:
      rotation = list(rng.uniform(0.0, 2.0 * math.pi, 3))
      z = float(rng.uniform(0.5, 1.4))
    else:
      rotation = [0.0, 0.0, rng.uniform(0.0, 2.0 * math.pi)]
      if kind == 'text':
        rotation = [math.pi / 2, 0.0, rng.uniform(-0.5, 0.5)]
      z = _half_height(obj)
    obj['location'] = [x, y, z]
    obj['rotation'] = rotation
    objects.append(obj)
  fine_on_wall = _assign_materials(
    rng, objects, lambda o: ppu_at(o['location'][1])
  )
  wall = {
    'kind': 'wall',
    'location': [0.0, wall_y, 3.0],
    'size': [24.0, 10.0],
    'material': draw_material(
      rng,
      ppu_at(wall_y),
      surface='diffuse',
      feature_px=float(rng.uniform(*FINE_FEATURE_PX)) if fine_on_wall else None,
    ),
  }
  floor = {
    'kind': 'plane',
    'location': [0.0, 4.0, 0.0],
    'size': [24.0, 24.0],
    'material': draw_material(rng, ppu_at(3.0), surface='diffuse'),
  }
  spec = {
    'scene_seed': scene_seed,
    'layout': 'llff',
    'floor': floor,
    'wall': wall,
    'objects': objects,
    'lighting': _lighting(rng, 1.0),
  }
  return _round_spec(spec)


def _walk_ppu(fx: float, distance: float) -> float:
  """Pixels per unit at a distance from the walk-around's cameras."""
  return fx / distance


def _walk_stand(rng, obj, distance, azimuth, may_float):
  """Places a walk-around object on the ground (or floating), facing in."""
  facing = azimuth - math.pi / 2  # A wall's or text's front towards the axis.
  if obj['kind'] == 'rod':
    rotation = [rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), 0.0]
    z = 0.5 * obj['depth']
  elif may_float and rng.uniform() < 0.3:
    rotation = list(rng.uniform(0.0, 2.0 * math.pi, 3))
    z = float(rng.uniform(0.6, 1.9))
  else:
    rotation = [0.0, 0.0, rng.uniform(0.0, 2.0 * math.pi)]
    if obj['kind'] == 'text':
      rotation = [math.pi / 2, 0.0, facing + rng.uniform(-0.4, 0.4)]
    z = _half_height(obj)
  obj['location'] = [
    distance * math.cos(azimuth),
    distance * math.sin(azimuth),
    z,
  ]
  obj['rotation'] = rotation
  return obj


def _stratified_azimuths(rng, count):
  """Azimuths (radians) of count things, one in each of count sectors."""
  phase = rng.uniform(0.0, 2.0 * math.pi)
  jitter = rng.uniform(0.15, 0.85, count)
  return phase + 2.0 * math.pi * (np.arange(count) + jitter) / count


def draw_walkaround_scene(scene_seed: int, width: int) -> dict:
  """Draws an unbounded walk-around scene (the `walkaround` option).

  The cameras stand near the z axis and look outward (walkaround_poses).
  Around them, at every azimuth: near objects (two _draw_kinds draws, so a
  rod or wire at least) on a ring WALK_NEAR_RING from the axis, mid-distance
  objects on WALK_MID_RING, large blocks and towers on WALK_FAR_RING, all
  on a textured ground disk, and a closed ring of wall panels of random
  heights (a skyline) at WALK_WALL_RADIUS; above the skyline every view
  sees the sky, a horizon-to-zenith gradient of the world at infinity that
  also lights the scene with the sun. Sizes grow with distance, so every
  ring is seen at a similar scale in pixels; texture feature sizes are drawn
  in pixels at each object's distance from the axis. The draws come from a
  generator of their own (the option's), so the seed's object scene is
  unchanged.

  Args:
    scene_seed: the content seed, 1..MAX_SCENE_SEED.
    width: training image width in pixels.

  Returns:
    The scene spec ('layout' 'blender', with 'walkaround' (the camera
    region, for walkaround_poses), 'ground', 'objects' (walls included,
    kind 'wall' with a 'rotation'), 'sky' and 'lighting').
  """
  check_scene_seed(scene_seed)
  if scene_seed == 0:
    raise SpecError('content seed 0 is the hand-built demo scene')
  rng = np.random.default_rng(
    [scene_seed, 2024, 1 + OPTIONS.index('walkaround')]
  )
  fx = focal_px(width)
  objects = []
  near_kinds = _draw_kinds(rng) + _draw_kinds(rng)
  for kind, azimuth in zip(
    near_kinds, _stratified_azimuths(rng, len(near_kinds)), strict=True
  ):
    distance = float(rng.uniform(*WALK_NEAR_RING))
    obj = draw_geometry(rng, kind, 0.55 * distance)
    if kind in ('rod', 'wire'):
      obj['radius'] = _thin_radius(rng, _walk_ppu(fx, distance))
    objects.append(_walk_stand(rng, obj, distance, azimuth, True))
  num_mid = int(rng.integers(WALK_NUM_MID[0], WALK_NUM_MID[1] + 1))
  others = [k for k in KINDS if k != 'wire']
  for azimuth in _stratified_azimuths(rng, num_mid):
    distance = float(rng.uniform(*WALK_MID_RING))
    kind = str(rng.choice(others))
    obj = draw_geometry(rng, kind, 0.55 * distance)
    if kind == 'rod':
      obj['radius'] = _thin_radius(rng, _walk_ppu(fx, distance))
    objects.append(_walk_stand(rng, obj, distance, azimuth, False))

  def ppu_of(obj):
    return _walk_ppu(fx, math.hypot(*obj['location'][:2]))

  if _assign_materials(rng, objects, ppu_of):
    # The fine texture fell on a rod or wire: the first solid object takes
    # it (not the ground, which would alias all the way to the walls).
    for obj in objects:
      if obj['kind'] not in ('rod', 'wire'):
        obj['material'] = draw_material(
          rng, ppu_of(obj), feature_px=float(rng.uniform(*FINE_FEATURE_PX))
        )
        break
  num_far = int(rng.integers(WALK_NUM_FAR[0], WALK_NUM_FAR[1] + 1))
  for azimuth in _stratified_azimuths(rng, num_far):
    distance = float(rng.uniform(*WALK_FAR_RING))
    obj = draw_geometry(rng, str(rng.choice(WALK_FAR_KINDS)), 0.5 * distance)
    obj = _walk_stand(rng, obj, distance, azimuth, False)
    obj['material'] = draw_material(
      rng, _walk_ppu(fx, distance), surface='diffuse'
    )
    objects.append(obj)
  wall_radius = float(rng.uniform(*WALK_WALL_RADIUS))
  # Panels meet at the polygon's corners; 2 % wider, they overlap there.
  panel_width = 2.04 * wall_radius * math.tan(math.pi / WALK_WALL_PANELS)
  phase = rng.uniform(0.0, 2.0 * math.pi)
  for k in range(WALK_WALL_PANELS):
    azimuth = phase + 2.0 * math.pi * k / WALK_WALL_PANELS
    height = float(rng.uniform(*WALK_WALL_HEIGHT))
    objects.append(
      {
        'kind': 'wall',
        'size': [panel_width, height],
        'location': [
          wall_radius * math.cos(azimuth),
          wall_radius * math.sin(azimuth),
          0.5 * height,
        ],
        # A plane turned upright faces -y; the yaw turns it to the axis.
        'rotation': [math.pi / 2, 0.0, azimuth - math.pi / 2],
        'material': draw_material(
          rng, _walk_ppu(fx, wall_radius), surface='diffuse'
        ),
      }
    )
  corner = wall_radius / math.cos(math.pi / WALK_WALL_PANELS)
  ground = {
    'kind': 'ground',
    'radius': round(corner + 2.0, 5),
    'location': [0.0, 0.0, 0.0],
    # Seen from 1.5 units to the walls: features of WALK_GROUND_PX at 3.
    'material': draw_material(
      rng,
      _walk_ppu(fx, 3.0),
      surface='diffuse',
      feature_px=float(np.exp(rng.uniform(*np.log(WALK_GROUND_PX)))),
    ),
  }
  lighting = _lighting(rng, 0.0)
  jitter = rng.uniform(-1.0, 1.0, 6)
  horizon = np.array([0.55, 0.66, 0.82]) + 0.05 * jitter[:3]
  zenith = np.array([0.14, 0.28, 0.62]) + 0.04 * jitter[3:]
  sky = {
    'horizon_color': [round(float(c), 3) for c in horizon],
    'zenith_color': [round(float(c), 3) for c in zenith],
    # The direction's z at which the gradient reaches the zenith colour.
    'zenith_z': 0.5,
  }
  # The sky is the world: its strength lights the scene, its horizon colour
  # stands for the world colour (the gradient replaces it).
  lighting['world_strength'] = round(float(rng.uniform(0.85, 1.1)), 3)
  lighting['world_color'] = sky['horizon_color']
  spec = {
    'scene_seed': scene_seed,
    'layout': 'blender',
    'floor': None,
    'ground': ground,
    'objects': objects,
    'sky': sky,
    'lighting': lighting,
    'walkaround': {
      'ring_radius': list(WALK_RING_RADIUS),
      'eye_height': list(WALK_EYE_HEIGHT),
      'yaw_offset_deg': WALK_YAW_OFFSET_DEG,
      'pitch_deg': list(WALK_PITCH_DEG),
      'wall_radius': round(wall_radius, 5),
      'wall_corner_radius': round(corner, 5),
    },
  }
  return _round_spec(spec)


def walkaround_poses(
  num: int, rng: np.random.Generator, walk: dict
) -> list[np.ndarray]:
  """Cameras of a walk-around scene: inside it, looking outward.

  Centres are uniform over the annulus walk['ring_radius'] around the z
  axis (azimuths stratified, one in each of num equal sectors, so the
  views go all round), at a height in walk['eye_height']; each heads along
  its centre's azimuth plus up to walk['yaw_offset_deg'] either way, so it
  looks away from the axis, pitched by walk['pitch_deg'], with no roll.

  Args:
    num: number of cameras.
    rng: random generator.
    walk: a walk-around spec's 'walkaround' entry.

  Returns:
    num [4, 4] camera-to-world matrices, columns [right, up, back, centre]
    (the camera looks down its -z axis).
  """
  lo, hi = walk['ring_radius']
  radii = np.sqrt(rng.uniform(lo**2, hi**2, num))
  azimuths = 2.0 * math.pi * (np.arange(num) + rng.uniform(0, 1, num)) / num
  heights = rng.uniform(*walk['eye_height'], num)
  offset = walk['yaw_offset_deg']
  yaws = azimuths + np.radians(rng.uniform(-offset, offset, num))
  pitches = np.radians(rng.uniform(*walk['pitch_deg'], num))
  poses = []
  for radius, azimuth, height, yaw, pitch in zip(
    radii, azimuths, heights, yaws, pitches, strict=True
  ):
    eye = np.array(
      [radius * math.cos(azimuth), radius * math.sin(azimuth), height]
    )
    back = -np.array(
      [
        math.cos(pitch) * math.cos(yaw),
        math.cos(pitch) * math.sin(yaw),
        math.sin(pitch),
      ]
    )
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    c2w = np.eye(4)
    c2w[:3, 0] = right
    c2w[:3, 1] = np.cross(back, right)
    c2w[:3, 2] = back
    c2w[:3, 3] = eye
    poses.append(c2w)
  return poses


def _round_spec(spec):
  """Rounds every float of the spec's objects (a readable scene_info)."""
  for obj in [spec.get('floor'), spec.get('wall')] + spec['objects']:
    if obj is None:
      continue
    for key, value in obj.items():
      if key != 'material':
        obj[key] = _round(value)
  return spec


def draw_scene(
  layout: str, scene_seed: int, width: int, options: dict | None = None
) -> dict:
  """The spec for layout 'blender' (object) or 'llff' (forward-facing).

  Args:
    layout: 'blender' or 'llff'.
    scene_seed: the content seed, 1..MAX_SCENE_SEED.
    width: training image width in pixels.
    options: spec options (OPTIONS; check_options says what each takes).
      None or {} draws the seed's scene as it always was; otherwise the
      options are applied to it and recorded under 'options'.

  Returns:
    The scene spec.
  """
  options = check_options(layout, options)
  if options.get('walkaround'):
    spec = draw_walkaround_scene(scene_seed, width)
  elif layout == 'blender':
    spec = draw_object_scene(scene_seed, width)
  elif layout == 'llff':
    spec = draw_forward_scene(scene_seed, width)
  else:
    raise SpecError(f'unknown layout {layout!r}')
  if options:
    _apply_options(spec, width, options)
  return spec


def scene_parts(spec: dict) -> list[dict]:
  """Every surface of a spec: floor, wall, ground, backdrop, objects."""
  parts = [spec.get(k) for k in ('floor', 'wall', 'ground', 'backdrop')]
  return [p for p in parts if p] + spec['objects']


def has_glossy(spec: dict) -> bool:
  """Whether any surface of the spec is glossy or metal."""
  return any(p['material']['surface'] != 'diffuse' for p in scene_parts(spec))


def check_options(layout: str, options: dict | None) -> dict:
  """Validates spec options; returns them without the unset ones.

  Args:
    layout: 'blender' or 'llff'.
    options: {'fine_px': float in FINE_PX_RANGE, 'labels': int in
      0..MAX_LABELS, 'world': 'dark' | 'bright', 'backdrop': bool (object
      scenes only), 'walkaround': bool (object layout; with world only)};
      None, absent keys, 0 labels and backdrop or walkaround False mean
      unset.

  Returns:
    The set options, in OPTIONS order.

  Raises:
    SpecError: an unknown option or a value out of range.
  """
  options = dict(options or {})
  unknown = sorted(set(options) - set(OPTIONS))
  if unknown:
    raise SpecError(f'unknown spec option(s) {unknown}; known: {OPTIONS}')
  out = {}
  fine_px = options.get('fine_px')
  if fine_px is not None:
    lo, hi = FINE_PX_RANGE
    if not lo <= float(fine_px) <= hi:
      raise SpecError(f'fine_px must be in [{lo}, {hi}] px, got {fine_px}')
    out['fine_px'] = float(fine_px)
  labels = options.get('labels') or 0
  if labels:
    if int(labels) != labels or not 0 <= labels <= MAX_LABELS:
      raise SpecError(f'labels must be 0..{MAX_LABELS}, got {labels}')
    out['labels'] = int(labels)
  world = options.get('world')
  if world is not None:
    if world not in WORLDS:
      raise SpecError(f'world must be one of {sorted(WORLDS)}, got {world!r}')
    out['world'] = world
  if options.get('backdrop'):
    if layout != 'blender':
      raise SpecError(
        'backdrop is for object scenes (forward-facing ones have a wall)'
      )
    out['backdrop'] = True
  if options.get('walkaround'):
    if layout != 'blender':
      raise SpecError('walkaround is a scene of the blender layout')
    clash = sorted(set(out) - {'world'})
    if clash:
      raise SpecError(
        f'walkaround draws its own scene; it takes no {clash} (only world)'
      )
    out['walkaround'] = True
  return out


def _option_rng(spec: dict, option: str) -> np.random.Generator:
  """The generator of one option: independent of the seed's draws."""
  salt = 2024 if spec['layout'] == 'blender' else 2025
  return np.random.default_rng(
    [spec['scene_seed'], salt, 1 + OPTIONS.index(option)]
  )


def _floor_z(spec: dict) -> float:
  """The height objects of an object scene stand at (its first draw)."""
  rng = np.random.default_rng([spec['scene_seed'], 2024])
  return float(rng.uniform(-0.7, -0.45))


def _px_per_unit(spec: dict, width: int, part: dict) -> float:
  """Pixels per unit where a part is seen, as its own draw used."""
  fx = focal_px(width)
  if spec['layout'] == 'blender':
    return fx / CAMERA_RADIUS
  if part is spec.get('floor'):
    y = 3.0
  else:
    y = part['location'][1]
  return fx / (y - FORWARD_CAMERA_Y)


def _is_fine(material: dict) -> bool:
  return (
    material['pattern'] != 'solid'
    and material['feature_px'] <= FINE_FEATURE_PX[1]
  )


def _apply_fine_px(spec: dict, width: int, fine_px: float) -> None:
  """Gives the seed's fine textures and a few more features of ~fine_px."""
  rng = _option_rng(spec, 'fine_px')
  candidates = [
    p
    for p in scene_parts(spec)
    if p['kind'] not in ('rod', 'wire', 'label', 'cyclorama', 'ground')
  ]
  targets = [p for p in candidates if _is_fine(p['material'])]
  others = [p for p in candidates if not _is_fine(p['material'])]
  count = min(FINE_PX_EXTRA_PARTS, len(others))
  for i in rng.choice(len(others), size=count, replace=False):
    targets.append(others[int(i)])
  for part in targets:
    material = part['material']
    pattern = str(rng.choice(['stripes', 'checker']))
    feature = float(rng.uniform(fine_px, FINE_PX_SPREAD * fine_px))
    ppu = _px_per_unit(spec, width, part)
    material.update(
      pattern=pattern,
      feature_px=round(feature, 3),
      scale=round(texture_scale(pattern, feature / ppu), 5),
    )


def _label_lines(rng: np.random.Generator, chars: int, lines: int):
  """Lines of random words, each exactly `chars` characters long."""
  out = []
  for _ in range(lines):
    line = str(rng.choice(LABEL_WORDS))
    while len(line) < chars:
      line += ' ' + str(rng.choice(LABEL_WORDS))
    out.append(line[:chars].strip().ljust(chars)[:chars])
  return out


def draw_label(rng: np.random.Generator, ppu: float, stroke_px: float) -> dict:
  """Draws a card with lines of printed text (before placement).

  The text's font size makes its strokes stroke_px wide at ppu pixels per
  unit; as many characters as fit 0.6 units (3 at least) and 2-4 lines, as
  many as fit 0.45 units (1 at least), are printed on it, with margins of
  about half a font size.

  Args:
    rng: the option's generator.
    ppu: pixels per unit where the card stands.
    stroke_px: the stroke width of the text, pixels.

  Returns:
    {'kind': 'label', 'lines', 'text_size' (font size, units), 'stroke_px',
    'card' [width, height, thickness] (units), 'material' (the card's),
    'ink' (the text's linear RGB)}.
  """
  em = stroke_px / (STROKE_PER_EM * ppu)
  chars = int(np.clip(0.6 / (CHAR_ADVANCE_EM * em), 3, 14))
  fit = 1 + int((0.45 - CAP_HEIGHT_EM * em) / (LINE_PITCH_EM * em))
  lines = int(min(rng.integers(2, 5), max(fit, 1)))
  card_w = CHAR_ADVANCE_EM * em * chars + 1.0 * em
  card_h = LINE_PITCH_EM * em * (lines - 1) + CAP_HEIGHT_EM * em + 0.8 * em
  surface = str(rng.choice(['diffuse', 'glossy']))
  material = draw_material(rng, ppu, surface=surface, pattern='solid')
  lum = np.array([0.2126, 0.7152, 0.0722])
  paper, ink = material['color1'], material['color2']
  if np.dot(paper, lum) < np.dot(ink, lum):
    paper, ink = ink, paper
  material['color1'], material['color2'] = paper, ink
  return {
    'kind': 'label',
    'lines': _label_lines(rng, chars, lines),
    'text_size': em,
    'stroke_px': round(float(stroke_px), 3),
    'card': [card_w, card_h, 0.02],
    'material': material,
    'ink': ink,
  }


def _apply_labels(spec: dict, width: int, count: int, fine_px) -> None:
  """Adds `count` printed-text cards standing on the floor."""
  rng = _option_rng(spec, 'labels')
  fx = focal_px(width)
  for _ in range(count):
    drawn_stroke = float(rng.uniform(*LABEL_STROKE_PX))
    stroke = fine_px if fine_px is not None else drawn_stroke
    if spec['layout'] == 'blender':
      ppu = fx / CAMERA_RADIUS
      label = draw_label(rng, ppu, stroke)
      radius = float(np.sqrt(rng.uniform()) * 0.7)
      angle = float(rng.uniform(0.0, 2.0 * math.pi))
      # Upright (local y up), printed side (local +z) facing outwards.
      yaw = angle + math.pi / 2 + float(rng.uniform(-0.4, 0.4))
      half_h = 0.5 * label['card'][1]
      centre = np.array(
        [
          radius * math.cos(angle),
          radius * math.sin(angle),
          _floor_z(spec) + half_h,
        ]
      )
      extent = _extent(label)
      reach = np.linalg.norm(centre) + extent
      if reach > CONTENT_RADIUS:
        centre *= max(CONTENT_RADIUS - extent, 0.0) / np.linalg.norm(centre)
      location = list(centre)
    else:
      wall_y = spec['wall']['location'][1]
      y = float(rng.uniform(1.8, wall_y - 1.0))
      label = draw_label(rng, fx / (y - FORWARD_CAMERA_Y), stroke)
      half_width = 0.6 * HALF_FOV_TAN * (y - FORWARD_CAMERA_Y)
      x = float(rng.uniform(-half_width, half_width))
      # Facing the cameras (printed side towards -y).
      yaw = float(rng.uniform(-0.4, 0.4))
      location = [x, y, 0.5 * label['card'][1]]
    label['location'] = location
    label['rotation'] = [math.pi / 2, 0.0, yaw]
    for key in ('text_size', 'card', 'location', 'rotation'):
      label[key] = _round(
        [float(v) for v in label[key]]
        if isinstance(label[key], list)
        else float(label[key])
      )
    spec['objects'].append(label)


def _apply_world(spec: dict, world: str) -> None:
  """Replaces the world and sun strengths by a dark or bright pair."""
  rng = _option_rng(spec, 'world')
  world_range, sun_range = WORLDS[world]
  spec['lighting']['world_strength'] = round(
    float(rng.uniform(*world_range)), 3
  )
  spec['lighting']['sun_strength'] = round(float(rng.uniform(*sun_range)), 3)


def _apply_backdrop(spec: dict, width: int) -> None:
  """Adds a textured cyclorama, a ground disk and the cameras' arc."""
  rng = _option_rng(spec, 'backdrop')
  fx = focal_px(width)
  ground_z = _floor_z(spec) - (0.1 if spec.get('floor') else 0.0)
  # The cyclorama's inner side is seen 4 to 6 units away, mostly far.
  spec['backdrop'] = {
    'kind': 'cyclorama',
    'radius': CYCLORAMA_RADIUS,
    'location': [0.0, 0.0, 0.0],
    'material': draw_material(rng, fx / 5.5, surface='diffuse'),
  }
  spec['ground'] = {
    'kind': 'ground',
    'radius': round(math.sqrt(BACKDROP_REACH**2 - ground_z**2), 5),
    'location': [0.0, 0.0, round(ground_z, 5)],
    'material': draw_material(rng, fx / CAMERA_RADIUS, surface='diffuse'),
  }
  spec['camera_arc'] = {
    'azimuth_deg': [-BACKDROP_AZIMUTH_DEG, BACKDROP_AZIMUTH_DEG],
    'elevation_deg': list(BACKDROP_ELEVATION_DEG),
  }


def cyclorama_keep(
  points: np.ndarray, cameras: np.ndarray, margin: float = CUT_MARGIN
) -> np.ndarray:
  """Which points of an origin-centred sphere no camera sees from outside.

  A camera at c sees the outside of a sphere centred at the origin at its
  point p iff c . p > |p|^2; cutting those points (with a margin, for the
  mesh's flat faces) leaves a surface every camera sees from inside only, so
  it can be opaque from both sides and still never hide the content.

  Args:
    points: [N, 3] points on the sphere (the mesh's vertices).
    cameras: [M, 3] camera centres.
    margin: the fraction of |p|^2 kept clear.

  Returns:
    [N] bool, True where the point stays.
  """
  points = np.asarray(points, np.float64)
  reach = np.asarray(cameras, np.float64) @ points.T
  return reach.max(axis=0) < (1.0 - margin) * np.sum(points**2, axis=-1)


def _apply_options(spec: dict, width: int, options: dict) -> None:
  """Applies checked spec options to a drawn spec, in OPTIONS order."""
  if 'fine_px' in options:
    _apply_fine_px(spec, width, options['fine_px'])
  if 'labels' in options:
    _apply_labels(spec, width, options['labels'], options.get('fine_px'))
  if 'world' in options:
    _apply_world(spec, options['world'])
  if options.get('backdrop'):
    _apply_backdrop(spec, width)
  # walkaround is not applied here: draw_scene drew its scene instead.
  spec['options'] = dict(options)


def add_option_flags(parser) -> None:
  """Adds the spec options as flags of an argparse parser."""
  parser.add_argument(
    '--fine_px',
    type=float,
    default=None,
    help='Spec option: the finest textures and printed text get features '
    f'of this many pixels ({FINE_PX_RANGE[0]}-{FINE_PX_RANGE[1]}).',
  )
  parser.add_argument(
    '--labels',
    type=int,
    default=0,
    help=f'Spec option: cards with printed text (0-{MAX_LABELS}).',
  )
  parser.add_argument(
    '--world',
    choices=sorted(WORLDS),
    default=None,
    help='Spec option: dark or bright lighting instead of the drawn one.',
  )
  parser.add_argument(
    '--backdrop',
    action='store_true',
    help='Spec option (object scenes): a textured cyclorama and ground '
    'inside the near/far bounds, with the cameras on an arc in front of it, '
    'so almost no pixel is empty.',
  )
  parser.add_argument(
    '--walkaround',
    action='store_true',
    help='Spec option (object layout): an unbounded walk-around scene '
    'instead of the object scene: cameras inside it looking outward, '
    'content from 1 to ~30 units away, a sky at infinity, opaque RGB.',
  )


def options_from_args(args) -> dict:
  """The spec options of parsed add_option_flags flags (unset left out)."""
  options = {}
  if args.fine_px is not None:
    options['fine_px'] = args.fine_px
  if args.labels:
    options['labels'] = args.labels
  if args.world is not None:
    options['world'] = args.world
  if args.backdrop:
    options['backdrop'] = True
  if getattr(args, 'walkaround', False):
    options['walkaround'] = True
  return options
