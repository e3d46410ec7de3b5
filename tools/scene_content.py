"""Builds a tools/scene_spec.py scene spec in Blender (bpy).

Every object gets a node material: a procedural texture on its object-space
coordinates (so a texture's scale is in scene units, whatever the object's
size) through a colour ramp into a diffuse BSDF, or a Principled BSDF for
glossy dielectrics and metals. Thin rods are cylinders; wires, torus knots
and text are curves with a bevel or an extrusion. Spec options add printed
labels (a flat text curve on a thin card), and a backdrop: a ground disk and
a cyclorama, a sphere opaque from both sides with every face cut away that
some camera would see from outside (scene_spec.cyclorama_keep), so the
cameras see only its inside. Camera and glossy rays see it; diffuse and
shadow rays ignore it (ray visibility), so the light is the world's and the
sun's as without it, at no extra cost per bounce. A walk-around scene's sky
(add_sky) is the world's colour: a gradient from the horizon to the zenith.
"""

import math

import bmesh
import bpy
import mathutils
import numpy as np
import scene_spec

# The Voronoi distance below which a speckle is drawn (cells are 1 unit of
# the scaled coordinate across): dots about 0.6 of a cell in diameter.
_SPECKLE_THRESHOLD = 0.3


def _texture_factor(nodes, links, spec, vector):
  """Adds the spec's texture node; returns its scalar output socket."""
  pattern = spec['pattern']
  if pattern in ('stripes', 'rings'):
    tex = nodes.new('ShaderNodeTexWave')
    tex.wave_type = 'BANDS' if pattern == 'stripes' else 'RINGS'
    if pattern == 'stripes':
      tex.bands_direction = spec['direction']
    else:
      tex.rings_direction = 'SPHERICAL'
    tex.wave_profile = 'SIN'
    tex.inputs['Distortion'].default_value = 0.0
    tex.inputs['Detail'].default_value = 0.0
    out = tex.outputs['Fac']
  elif pattern == 'noise':
    tex = nodes.new('ShaderNodeTexNoise')
    tex.inputs['Detail'].default_value = 4.0
    out = tex.outputs['Fac']
  elif pattern == 'speckles':
    tex = nodes.new('ShaderNodeTexVoronoi')
    tex.feature = 'F1'
    tex.inputs['Randomness'].default_value = 1.0
    out = tex.outputs['Distance']
  else:
    raise ValueError(f'unknown pattern {pattern!r}')
  tex.inputs['Scale'].default_value = spec['scale']
  links.new(vector, tex.inputs['Vector'])
  return out


def make_spec_material(name: str, spec: dict) -> bpy.types.Material:
  """Builds the material of a scene_spec material spec.

  Args:
    name: material name.
    spec: {'surface', 'roughness', 'pattern', 'scale', 'direction',
      'color1', 'color2'} (scene_spec.draw_material).

  Returns:
    The material.
  """
  material = bpy.data.materials.new(name)
  material.use_nodes = True
  nodes = material.node_tree.nodes
  links = material.node_tree.links
  nodes.clear()
  output = nodes.new('ShaderNodeOutputMaterial')
  if spec['surface'] == 'diffuse':
    bsdf = nodes.new('ShaderNodeBsdfDiffuse')
    color_input = bsdf.inputs['Color']
  else:
    bsdf = nodes.new('ShaderNodeBsdfPrincipled')
    bsdf.inputs['Roughness'].default_value = spec['roughness']
    metallic = 1.0 if spec['surface'] == 'metal' else 0.0
    bsdf.inputs['Metallic'].default_value = metallic
    color_input = bsdf.inputs['Base Color']
  links.new(bsdf.outputs['BSDF'], output.inputs['Surface'])
  rgba1 = (*spec['color1'], 1.0)
  rgba2 = (*spec['color2'], 1.0)
  if spec['pattern'] == 'solid':
    color_input.default_value = rgba1
    return material
  coords = nodes.new('ShaderNodeTexCoord')
  vector = coords.outputs['Object']
  if spec['pattern'] == 'checker':
    tex = nodes.new('ShaderNodeTexChecker')
    tex.inputs['Color1'].default_value = rgba1
    tex.inputs['Color2'].default_value = rgba2
    tex.inputs['Scale'].default_value = spec['scale']
    links.new(vector, tex.inputs['Vector'])
    links.new(tex.outputs['Color'], color_input)
    return material
  factor = _texture_factor(nodes, links, spec, vector)
  ramp = nodes.new('ShaderNodeValToRGB')
  elements = ramp.color_ramp.elements
  if spec['pattern'] == 'speckles':
    # Dots of color2 on color1: a hard step at the speckle radius.
    ramp.color_ramp.interpolation = 'CONSTANT'
    elements[0].color = rgba2
    elements[1].position = _SPECKLE_THRESHOLD
    elements[1].color = rgba1
  else:
    elements[0].color = rgba1
    elements[1].color = rgba2
  links.new(factor, ramp.inputs['Fac'])
  links.new(ramp.outputs['Color'], color_input)
  return material


def _link(obj: bpy.types.Object) -> bpy.types.Object:
  bpy.context.scene.collection.objects.link(obj)
  return obj


def _tube_curve(name: str, points: np.ndarray, radius: float, cyclic: bool):
  """A poly curve through points [N, 3] with a round bevel of radius."""
  curve = bpy.data.curves.new(name, 'CURVE')
  curve.dimensions = '3D'
  curve.bevel_depth = radius
  curve.bevel_resolution = 3
  curve.use_fill_caps = True
  spline = curve.splines.new('POLY')
  spline.points.add(len(points) - 1)
  for point, co in zip(spline.points, points, strict=True):
    point.co = (*map(float, co), 1.0)
  spline.use_cyclic_u = cyclic
  return _link(bpy.data.objects.new(name, curve))


def _torus_knot_points(obj: dict, num: int = 400) -> np.ndarray:
  """Points of a (p, q) torus knot of the spec's radii."""
  phi = np.linspace(0.0, 2.0 * math.pi, num, endpoint=False)
  p, q = obj['p'], obj['q']
  big, small = obj['major_radius'], obj['major_radius'] * 0.45
  ring = big + small * np.cos(q * phi)
  return np.stack(
    [ring * np.cos(p * phi), ring * np.sin(p * phi), small * np.sin(q * phi)],
    axis=-1,
  )


def _helix_points(obj: dict, per_turn: int = 48) -> np.ndarray:
  """Points of the spec's helix spring, centred on its axis (z)."""
  num = obj['turns'] * per_turn + 1
  phi = np.linspace(0.0, 2.0 * math.pi * obj['turns'], num)
  z = np.linspace(-0.5, 0.5, num) * obj['depth']
  r = obj['coil_radius']
  return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def add_object(name: str, obj: dict) -> bpy.types.Object:
  """Adds one spec object (geometry only) and returns it."""
  kind = obj['kind']
  ops = bpy.ops.mesh
  if kind == 'cube':
    ops.primitive_cube_add(size=obj['size'])
  elif kind == 'uv_sphere':
    ops.primitive_uv_sphere_add(
      radius=obj['radius'], segments=48, ring_count=24
    )
  elif kind == 'ico_sphere':
    ops.primitive_ico_sphere_add(
      radius=obj['radius'], subdivisions=obj['subdivisions']
    )
  elif kind in ('cylinder', 'rod', 'disk'):
    ops.primitive_cylinder_add(
      vertices=16 if kind == 'rod' else 48,
      radius=obj['radius'],
      depth=obj['depth'],
    )
  elif kind == 'cone':
    ops.primitive_cone_add(
      vertices=32, radius1=obj['radius'], depth=obj['depth']
    )
  elif kind == 'torus':
    ops.primitive_torus_add(
      major_radius=obj['major_radius'], minor_radius=obj['minor_radius']
    )
  elif kind == 'suzanne':
    ops.primitive_monkey_add(size=obj['size'])
  elif kind in ('plane', 'wall'):
    ops.primitive_plane_add(size=1.0)
  elif kind == 'torus_knot':
    return _tube_curve(
      name, _torus_knot_points(obj), obj['minor_radius'], cyclic=True
    )
  elif kind == 'wire':
    return _tube_curve(name, _helix_points(obj), obj['radius'], cyclic=False)
  elif kind == 'text':
    curve = bpy.data.curves.new(name, 'FONT')
    curve.body = obj['body']
    curve.size = obj['size']
    curve.extrude = obj['extrude']
    curve.align_x = 'CENTER'
    curve.align_y = 'CENTER'
    return _link(bpy.data.objects.new(name, curve))
  elif kind == 'label':
    return _add_label(name, obj)
  elif kind == 'cyclorama':
    ops.primitive_uv_sphere_add(
      radius=obj['radius'], segments=96, ring_count=48
    )
  elif kind == 'ground':
    ops.primitive_circle_add(
      vertices=128, radius=obj['radius'], fill_type='NGON'
    )
  else:
    raise ValueError(f'unknown object kind {kind!r}')
  result = bpy.context.active_object
  result.name = name
  return result


def _add_label(name: str, obj: dict) -> bpy.types.Object:
  """A card (local x wide, y high, z thick) printed on its +z side."""
  bpy.ops.mesh.primitive_cube_add(size=1.0)
  card = bpy.context.active_object
  card.name = name
  # Scale the mesh, not the object (object-space texture coordinates).
  width, height, thickness = obj['card']
  card.data.transform(
    mathutils.Matrix.Diagonal((width, height, thickness, 1.0))
  )
  curve = bpy.data.curves.new(f'{name}_text', 'FONT')
  curve.body = '\n'.join(obj['lines'])
  curve.size = obj['text_size']
  curve.align_x = 'CENTER'
  curve.align_y = 'CENTER'
  text = _link(bpy.data.objects.new(f'{name}_text', curve))
  ink = {
    'surface': 'diffuse',
    'pattern': 'solid',
    'color1': obj['ink'],
    'color2': obj['ink'],
  }
  text.data.materials.append(make_spec_material(f'{name}_ink', ink))
  # Flat print just off the card's face, moving with the card.
  text.parent = card
  text.location = (0.0, 0.0, 0.5 * thickness + 1e-3)
  return card


def _place(blender_obj: bpy.types.Object, obj: dict) -> None:
  """Sets location, rotation (XYZ Euler, radians) and plane size."""
  blender_obj.location = mathutils.Vector(obj['location'])
  if obj['kind'] == 'wall':
    # Upright, facing -y, unless the spec turns it (walk-around panels).
    blender_obj.rotation_euler = obj.get('rotation', (math.pi / 2, 0.0, 0.0))
  else:
    blender_obj.rotation_euler = obj.get('rotation', (0.0, 0.0, 0.0))
  if obj['kind'] in ('plane', 'wall'):
    # Scale the mesh, not the object: object-space texture coordinates
    # would stretch with an object scale.
    sx, sy = obj['size']
    blender_obj.data.transform(mathutils.Matrix.Diagonal((sx, sy, 1.0, 1.0)))


def _cut_cyclorama(blender_obj: bpy.types.Object, cameras: np.ndarray) -> None:
  """Deletes the faces with a vertex some camera sees from outside.

  The sphere is centred at the origin (scene_spec's backdrop location), so
  its mesh coordinates are world coordinates.
  """
  mesh = blender_obj.data
  points = np.array([v.co[:] for v in mesh.vertices])
  keep = scene_spec.cyclorama_keep(points, cameras)
  bm = bmesh.new()
  bm.from_mesh(mesh)
  bm.verts.ensure_lookup_table()
  cut = [f for f in bm.faces if not all(keep[v.index] for v in f.verts)]
  bmesh.ops.delete(bm, geom=cut, context='FACES')
  bm.to_mesh(mesh)
  bm.free()


def build_content(spec: dict, cameras: np.ndarray | None = None) -> None:
  """Adds the spec's floor, wall, backdrop and objects with materials.

  Args:
    spec: a scene_spec spec.
    cameras: [N, 3] centres of every camera that renders the scene; needed
      for a cyclorama backdrop, which is cut open where they would see its
      outside.
  """
  parts = [
    (key, spec.get(key)) for key in ('floor', 'wall', 'ground', 'backdrop')
  ]
  parts += [(f'obj{i}_{o["kind"]}', o) for i, o in enumerate(spec['objects'])]
  for name, obj in parts:
    if obj is None:
      continue
    blender_obj = add_object(name, obj)
    _place(blender_obj, obj)
    blender_obj.data.materials.append(make_spec_material(name, obj['material']))
    if obj['kind'] == 'cyclorama':
      if cameras is None:
        raise ValueError('a cyclorama backdrop needs the camera centres')
      _cut_cyclorama(blender_obj, cameras)
      # Only camera and glossy rays see the cyclorama.
      blender_obj.visible_diffuse = False
      blender_obj.visible_shadow = False
      blender_obj.visible_transmission = False
      blender_obj.visible_volume_scatter = False
    smooth = obj['kind'] in (
      'uv_sphere',
      'suzanne',
      'torus',
      'rod',
      'cyclorama',
    )
    if smooth and blender_obj.type == 'MESH':
      for polygon in blender_obj.data.polygons:
        polygon.use_smooth = True
    if obj['kind'] == 'suzanne':
      modifier = blender_obj.modifiers.new('subsurf', 'SUBSURF')
      modifier.levels = 2
      modifier.render_levels = 2
  bpy.context.view_layer.update()


def add_sky(world: bpy.types.World, sky: dict) -> None:
  """Turns the world's colour into the spec's horizon-to-zenith gradient.

  The world's Generated coordinate is the (unit) direction of the ray; its
  z, from 0 at the horizon to sky['zenith_z'], runs the colour from
  sky['horizon_color'] to sky['zenith_color'] (linear RGB), clamped beyond
  (below the horizon the colour is the horizon's, which the ground hides).
  The Background node keeps its strength.

  Args:
    world: the world add_lighting made (a Background node).
    sky: a walk-around spec's 'sky'.
  """
  nodes = world.node_tree.nodes
  links = world.node_tree.links
  background = nodes['Background']
  coords = nodes.new('ShaderNodeTexCoord')
  split = nodes.new('ShaderNodeSeparateXYZ')
  links.new(coords.outputs['Generated'], split.inputs['Vector'])
  height = nodes.new('ShaderNodeMapRange')
  height.clamp = True
  height.inputs['From Min'].default_value = 0.0
  height.inputs['From Max'].default_value = sky['zenith_z']
  links.new(split.outputs['Z'], height.inputs['Value'])
  ramp = nodes.new('ShaderNodeValToRGB')
  elements = ramp.color_ramp.elements
  elements[0].color = (*sky['horizon_color'], 1.0)
  elements[1].color = (*sky['zenith_color'], 1.0)
  links.new(height.outputs['Result'], ramp.inputs['Fac'])
  links.new(ramp.outputs['Color'], background.inputs['Color'])
