"""Procedural bpy scenes with path-traced thin-lens ground truth.

Builds a small procedural scene in Blender (primitives, Suzanne, procedural
shader textures, no external assets), renders it with Cycles on the CPU and
writes it in the layouts of docs/conventions.md:

* ``--layout blender``: a NeRF-synthetic style object scene (RGBA, all in
  focus) with ``transforms_{train,val,test}.json``, the z-depth of the test
  poses (``depth_test/*.npy``) and thin-lens renders of the test poses
  (``transforms_test_defocus.json`` + ``test_defocus/``).
* ``--layout blender --train_lens random``: the same, but every training
  view is photographed through its own random thin lens (focus inside the
  visible depth range, largest circle of confusion up to
  ``--max_train_coc_px``), recorded as the frame's ``"lens"`` in
  ``transforms_train.json``; ``--eval_from`` copies the val/test splits and the
  defocus ground truth from an all-in-focus render of the same seed instead of
  rendering them again.
* ``--scene_seed N`` (N > 0): instead of the demo content, a scene drawn
  from content seed N (tools/scene_spec.py: 3-8 objects of many kinds,
  diffuse, glossy and metal materials, procedural textures down to 1-2 px,
  thin rods and wires, floor, wall and lighting), recorded under
  ``content`` in scene_info.json. The spec options ``--fine_px`` (textures
  and printed text down to 1 px), ``--labels`` (cards with printed text),
  ``--world dark|bright`` and ``--backdrop`` (object scenes: a textured
  cyclorama and ground inside the near/far bounds, the cameras on an arc in
  front of it, so almost every pixel is opaque) add
  to the drawn scene and are recorded under ``content.options``
  (tools/scene_spec.py). ``--walkaround`` draws an unbounded walk-around
  scene instead (cameras inside it looking outward, content from ~1.5 to
  ~30 units, a gradient sky): opaque RGB photos, depth 0 on the sky, and
  ``"bounded": false`` with a near and far from the rendered depths in
  scene_info.json.
* ``--height``: the image height (default: the width for object scenes,
  3/4 of it for forward-facing ones); the camera's field of view is fixed
  horizontally (``camera_angle_x``), pixels stay square.
* ``--layout llff``: a forward-facing scene with ``images/``,
  ``poses_bounds.npy``, ``cameras_c2w.npy`` and thin-lens renders of every 8th
  pose (``defocus.json`` + ``images_defocus/``).

With ``--check`` the script instead re-renders part of an already generated
scene with another seed (seed agreement PSNR) and measures the blur disk of an
out-of-focus emissive sphere against the circle-of-confusion formula; the
figures go into a JSON file (``--checks_json``).

Lens convention: ``aperture`` A is the aperture diameter in scene units and
``focus_distance`` l the depth of the focal plane; Blender gets
``aperture_fstop = (lens_mm / 1000) / A``. A point at depth z has a circle of
confusion of ``A * |l - z| / l * fx / z`` pixels in diameter.

Example:
  python tools/make_scene.py --layout blender --out_dir data/demo_blender
  python tools/make_scene.py --layout llff --out_dir data/demo_llff
  python tools/make_scene.py --layout blender --train_lens random \
    --out_dir data/demo_blender_defocused --eval_from data/demo_blender
  python tools/make_scene.py --layout blender --out_dir data/demo_blender \
    --check
"""

import argparse
import json
import math
import os
import shutil
import tempfile
import time

import bpy
import mathutils
import numpy as np
import OpenEXR
from PIL import Image
import scene_content
import scene_spec

SENSOR_WIDTH_MM = 36.0
LENS_MM = 50.0
BLENDER_RADIUS = 4.0
BLENDER_NEAR = 2.0
BLENDER_FAR = 6.0
# Lens settings of the defocus ground truth: name -> largest circle of
# confusion (pixels) over the depth range of the view.
FOCUS_NEAR = 'focus_near'
FOCUS_FAR = 'focus_far'
LARGE_APERTURE = 'large_aperture'
MAX_COC_PX = {FOCUS_NEAR: 7.0, FOCUS_FAR: 7.0, LARGE_APERTURE: 12.0}
# A walk-around scene's recommended bounds: near this fraction of the
# nearest depth any view sees, far this multiple of the farthest.
WALK_NEAR_MARGIN = 0.9
WALK_FAR_MARGIN = 1.5
# Cycles writes this depth where a ray hits nothing.
_BACKGROUND_DEPTH = 1e9
LLFF_HOLD = 8


def reset_scene() -> bpy.types.Scene:
  """Empties the Blender session and returns its scene."""
  bpy.ops.wm.read_factory_settings(use_empty=True)
  return bpy.context.scene


def configure_render(
  scene: bpy.types.Scene,
  width: int,
  height: int,
  samples: int,
  seed: int,
  transparent: bool,
  threads: int,
  glossy_bounces: int = 0,
) -> None:
  """Sets Cycles (CPU, no denoiser) and plain sRGB colour management.

  Args:
    scene: the scene to configure.
    width: image width in pixels.
    height: image height in pixels.
    samples: path-tracing samples per pixel.
    seed: Cycles sampling seed.
    transparent: transparent film (alpha 0 where no surface).
    threads: CPU threads, 0 for automatic.
    glossy_bounces: glossy bounces (0 for diffuse-only scenes); with any,
      indirect light is clamped at 10 to keep glossy fireflies out of the
      ground truth.
  """
  scene.render.engine = 'CYCLES'
  cycles = scene.cycles
  cycles.device = 'CPU'
  cycles.samples = samples
  cycles.seed = seed
  cycles.use_animated_seed = False
  cycles.use_denoising = False
  cycles.use_adaptive_sampling = False
  # A 1-pixel box filter is the pixel footprint the models assume.
  cycles.pixel_filter_type = 'BOX'
  cycles.filter_width = 1.0
  # Diffuse-only scenes: few bounces keep noise and time down.
  cycles.max_bounces = 3
  cycles.diffuse_bounces = 2
  cycles.glossy_bounces = glossy_bounces
  if glossy_bounces > 0:
    cycles.sample_clamp_indirect = 10.0
  cycles.transmission_bounces = 0
  cycles.volume_bounces = 0
  cycles.transparent_max_bounces = 4
  cycles.caustics_reflective = False
  cycles.caustics_refractive = False
  scene.render.resolution_x = width
  scene.render.resolution_y = height
  scene.render.resolution_percentage = 100
  scene.render.pixel_aspect_x = 1.0
  scene.render.pixel_aspect_y = 1.0
  scene.render.film_transparent = transparent
  scene.render.threads_mode = 'FIXED' if threads > 0 else 'AUTO'
  if threads > 0:
    scene.render.threads = threads
  scene.view_settings.view_transform = 'Standard'
  scene.view_settings.look = 'None'
  scene.view_settings.exposure = 0.0
  scene.view_settings.gamma = 1.0
  scene.display_settings.display_device = 'sRGB'
  scene.view_layers[0].use_pass_z = True


def make_material(
  name: str,
  pattern: str,
  color1: tuple[float, float, float],
  color2: tuple[float, float, float],
  scale: float,
) -> bpy.types.Material:
  """Builds a diffuse material with a procedural colour pattern.

  Args:
    name: material name.
    pattern: 'checker', 'noise', 'wave' or 'solid'.
    color1: first linear RGB colour.
    color2: second linear RGB colour (unused for 'solid').
    scale: texture scale (generated coordinates).

  Returns:
    The material.
  """
  material = bpy.data.materials.new(name)
  material.use_nodes = True
  nodes = material.node_tree.nodes
  links = material.node_tree.links
  nodes.clear()
  output = nodes.new('ShaderNodeOutputMaterial')
  bsdf = nodes.new('ShaderNodeBsdfDiffuse')
  links.new(bsdf.outputs['BSDF'], output.inputs['Surface'])
  rgba1 = (*color1, 1.0)
  rgba2 = (*color2, 1.0)
  if pattern == 'solid':
    bsdf.inputs['Color'].default_value = rgba1
    return material
  if pattern == 'checker':
    tex = nodes.new('ShaderNodeTexChecker')
    tex.inputs['Color1'].default_value = rgba1
    tex.inputs['Color2'].default_value = rgba2
    tex.inputs['Scale'].default_value = scale
    links.new(tex.outputs['Color'], bsdf.inputs['Color'])
    return material
  if pattern == 'noise':
    tex = nodes.new('ShaderNodeTexNoise')
    tex.inputs['Scale'].default_value = scale
    tex.inputs['Detail'].default_value = 2.0
    factor = tex.outputs['Fac']
  elif pattern == 'wave':
    tex = nodes.new('ShaderNodeTexWave')
    tex.inputs['Scale'].default_value = scale
    tex.inputs['Distortion'].default_value = 2.0
    factor = tex.outputs['Fac']
  else:
    raise ValueError(f'Unknown pattern {pattern!r}.')
  ramp = nodes.new('ShaderNodeValToRGB')
  ramp.color_ramp.elements[0].color = rgba1
  ramp.color_ramp.elements[1].color = rgba2
  links.new(factor, ramp.inputs['Fac'])
  links.new(ramp.outputs['Color'], bsdf.inputs['Color'])
  return material


def _finish_object(
  material: bpy.types.Material, smooth: bool, subdivide: int = 0
) -> bpy.types.Object:
  """Assigns a material to the active object, optionally smooths it."""
  obj = bpy.context.active_object
  obj.data.materials.append(material)
  if smooth:
    for polygon in obj.data.polygons:
      polygon.use_smooth = True
  if subdivide:
    modifier = obj.modifiers.new('subsurf', 'SUBSURF')
    modifier.levels = subdivide
    modifier.render_levels = subdivide
  return obj


def add_lighting(
  scene: bpy.types.Scene,
  world_strength: float,
  sun_strength: float,
  sun_direction: tuple[float, float, float],
  sun_angle_deg: float,
  world_color: tuple[float, float, float] = (0.85, 0.9, 1.0),
) -> None:
  """Adds a uniform world light and a soft sun.

  Args:
    scene: the scene.
    world_strength: strength of the uniform (slightly blue) world light.
    sun_strength: sun irradiance.
    sun_direction: direction towards the sun (need not be normalised).
    sun_angle_deg: angular diameter of the sun; larger is softer.
    world_color: linear RGB colour of the world light.
  """
  world = bpy.data.worlds.new('world')
  scene.world = world
  world.use_nodes = True
  background = world.node_tree.nodes['Background']
  background.inputs['Color'].default_value = (*world_color, 1.0)
  background.inputs['Strength'].default_value = world_strength
  # A constant world is best sampled through the diffuse BSDF alone.
  world.cycles.sampling_method = 'NONE'
  if sun_strength <= 0:
    return
  sun_data = bpy.data.lights.new('sun', 'SUN')
  sun_data.energy = sun_strength
  sun_data.angle = math.radians(sun_angle_deg)
  sun = bpy.data.objects.new('sun', sun_data)
  scene.collection.objects.link(sun)
  # A sun shines down its local -z axis.
  sun.matrix_world = _to_blender_matrix(
    look_at(np.asarray(sun_direction, np.float64), np.zeros(3))
  )


def _to_blender_matrix(matrix: np.ndarray) -> mathutils.Matrix:
  """A 4x4 numpy matrix (row-major) as a mathutils matrix."""
  return mathutils.Matrix([list(map(float, row)) for row in matrix])


def build_object_scene() -> None:
  """Builds the object scene (fits a sphere of radius 1.3 at the origin)."""
  checker_base = make_material(
    'base', 'checker', (0.7, 0.7, 0.65), (0.12, 0.15, 0.25), 6.0
  )
  bpy.ops.mesh.primitive_cylinder_add(
    vertices=48, radius=0.95, depth=0.16, location=(0.0, 0.0, -0.62)
  )
  _finish_object(checker_base, smooth=False)

  suzanne_mat = make_material(
    'suzanne', 'wave', (0.8, 0.45, 0.12), (0.55, 0.12, 0.08), 3.0
  )
  bpy.ops.mesh.primitive_monkey_add(
    size=0.9, location=(0.0, 0.05, -0.08), rotation=(0.3, 0.0, 0.0)
  )
  _finish_object(suzanne_mat, smooth=True, subdivide=2)

  cube_mat = make_material(
    'cube', 'checker', (0.75, 0.1, 0.1), (0.8, 0.8, 0.8), 3.0
  )
  bpy.ops.mesh.primitive_cube_add(
    size=0.42, location=(0.58, -0.38, -0.33), rotation=(0.0, 0.0, 0.5)
  )
  _finish_object(cube_mat, smooth=False)

  sphere_mat = make_material(
    'sphere', 'noise', (0.1, 0.3, 0.75), (0.6, 0.75, 0.9), 6.0
  )
  bpy.ops.mesh.primitive_uv_sphere_add(
    radius=0.24, location=(-0.55, 0.45, -0.3), segments=48, ring_count=24
  )
  _finish_object(sphere_mat, smooth=True)

  torus_mat = make_material(
    'torus', 'wave', (0.15, 0.55, 0.15), (0.75, 0.8, 0.3), 4.0
  )
  bpy.ops.mesh.primitive_torus_add(
    major_radius=0.2,
    minor_radius=0.07,
    location=(-0.5, -0.5, -0.47),
    rotation=(0.0, 0.0, 0.0),
  )
  _finish_object(torus_mat, smooth=True)

  cone_mat = make_material(
    'cone', 'noise', (0.7, 0.6, 0.1), (0.35, 0.2, 0.05), 8.0
  )
  bpy.ops.mesh.primitive_cone_add(
    vertices=32, radius1=0.2, depth=0.5, location=(0.5, 0.5, -0.29)
  )
  _finish_object(cone_mat, smooth=True)


def build_forward_scene() -> None:
  """Builds a forward-facing scene: objects before a wall, on a floor.

  The cameras look along +y from around (0, -1, 1.2); the back wall is the
  plane y = 6.5, the floor z = 0, so every pixel has a surface.
  """
  wall_mat = make_material(
    'wall', 'wave', (0.8, 0.75, 0.6), (0.35, 0.25, 0.25), 8.0
  )
  bpy.ops.mesh.primitive_plane_add(
    size=1.0, location=(0.0, 6.5, 3.0), rotation=(math.pi / 2, 0.0, 0.0)
  )
  wall = _finish_object(wall_mat, smooth=False)
  wall.scale = (16.0, 8.0, 1.0)

  floor_mat = make_material(
    'floor', 'checker', (0.6, 0.6, 0.6), (0.2, 0.22, 0.3), 10.0
  )
  bpy.ops.mesh.primitive_plane_add(size=16.0, location=(0.0, 4.0, 0.0))
  _finish_object(floor_mat, smooth=False)

  suzanne_mat = make_material(
    'suzanne', 'wave', (0.8, 0.45, 0.12), (0.55, 0.12, 0.08), 3.0
  )
  bpy.ops.mesh.primitive_monkey_add(
    size=0.8, location=(-0.35, 2.6, 0.75), rotation=(0.2, 0.0, math.pi)
  )
  _finish_object(suzanne_mat, smooth=True, subdivide=2)

  cube_mat = make_material(
    'cube', 'checker', (0.75, 0.1, 0.1), (0.8, 0.8, 0.8), 3.0
  )
  bpy.ops.mesh.primitive_cube_add(
    size=0.6, location=(0.9, 3.6, 0.3), rotation=(0.0, 0.0, 0.6)
  )
  _finish_object(cube_mat, smooth=False)

  sphere_mat = make_material(
    'sphere', 'noise', (0.1, 0.3, 0.75), (0.6, 0.75, 0.9), 5.0
  )
  bpy.ops.mesh.primitive_uv_sphere_add(
    radius=0.45, location=(-1.3, 4.8, 0.45), segments=48, ring_count=24
  )
  _finish_object(sphere_mat, smooth=True)

  cone_mat = make_material(
    'cone', 'noise', (0.7, 0.6, 0.1), (0.35, 0.2, 0.05), 8.0
  )
  bpy.ops.mesh.primitive_cone_add(
    vertices=32, radius1=0.35, depth=1.2, location=(1.6, 5.5, 0.6)
  )
  _finish_object(cone_mat, smooth=True)

  torus_mat = make_material(
    'torus', 'wave', (0.15, 0.55, 0.15), (0.75, 0.8, 0.3), 4.0
  )
  bpy.ops.mesh.primitive_torus_add(
    major_radius=0.3,
    minor_radius=0.1,
    location=(0.45, 2.1, 0.4),
    rotation=(math.pi / 2, 0.0, 0.3),
  )
  _finish_object(torus_mat, smooth=True)


def look_at(
  eye: np.ndarray, target: np.ndarray, up: tuple = (0.0, 0.0, 1.0)
) -> np.ndarray:
  """Camera-to-world matrix of a camera at eye looking at target.

  Args:
    eye: [3] camera position.
    target: [3] point on the optical axis.
    up: world up direction.

  Returns:
    [4, 4] camera-to-world matrix, columns [right, up, back, position]
    (camera looks down its -z axis, the NeRF/Blender convention).
  """
  back = eye - target
  back = back / np.linalg.norm(back)
  up = np.asarray(up, np.float64)
  if abs(np.dot(up, back)) > 0.999:
    up = np.array([0.0, 1.0, 0.0])
  right = np.cross(up, back)
  right /= np.linalg.norm(right)
  cam_up = np.cross(back, right)
  c2w = np.eye(4)
  c2w[:3, 0] = right
  c2w[:3, 1] = cam_up
  c2w[:3, 2] = back
  c2w[:3, 3] = eye
  return c2w


def hemisphere_poses(
  num: int,
  radius: float,
  rng: np.random.Generator,
  min_elevation_deg: float,
  max_elevation_deg: float = 90.0,
  azimuth_deg: tuple[float, float] = (0.0, 360.0),
) -> list[np.ndarray]:
  """Random cameras on the upper hemisphere looking at the origin.

  Args:
    num: number of cameras.
    radius: distance from the origin.
    rng: random generator.
    min_elevation_deg: lowest elevation above the horizon.
    max_elevation_deg: highest elevation (90: up to the zenith).
    azimuth_deg: (low, high) azimuth range around +z, from +x.

  Returns:
    num [4, 4] camera-to-world matrices.
  """
  # Uniform in solid angle between the two elevations.
  z_low = math.sin(math.radians(min_elevation_deg))
  z_high = math.sin(math.radians(max_elevation_deg))
  heights = rng.uniform(z_low, z_high, num)
  azimuths = rng.uniform(*np.radians(azimuth_deg), num)
  poses = []
  for height, azimuth in zip(heights, azimuths, strict=True):
    ring = math.sqrt(1.0 - height**2)
    eye = radius * np.array(
      [ring * math.cos(azimuth), ring * math.sin(azimuth), height]
    )
    poses.append(look_at(eye, np.zeros(3)))
  return poses


def forward_poses(num_x: int, num_y: int) -> list[np.ndarray]:
  """A forward-facing rig: a grid of cameras looking at a common point.

  Args:
    num_x: cameras across.
    num_y: cameras up.

  Returns:
    num_x * num_y [4, 4] camera-to-world matrices.
  """
  target = np.array([0.0, 4.0, 0.8])
  poses = []
  for height in np.linspace(1.35, 1.05, num_y):
    for offset in np.linspace(-0.45, 0.45, num_x):
      eye = np.array([offset, -1.0, height])
      poses.append(look_at(eye, target))
  return poses


def add_camera(scene: bpy.types.Scene) -> bpy.types.Object:
  """Adds the camera (horizontal sensor fit, pinhole by default)."""
  cam_data = bpy.data.cameras.new('camera')
  cam_data.sensor_fit = 'HORIZONTAL'
  cam_data.sensor_width = SENSOR_WIDTH_MM
  cam_data.lens = LENS_MM
  cam_data.clip_start = 0.05
  cam_data.clip_end = 100.0
  cam_data.dof.use_dof = False
  cam_data.dof.aperture_blades = 0
  cam_data.dof.aperture_ratio = 1.0
  cam = bpy.data.objects.new('camera', cam_data)
  scene.collection.objects.link(cam)
  scene.camera = cam
  return cam


def set_pose(cam: bpy.types.Object, c2w: np.ndarray) -> np.ndarray:
  """Places the camera and returns the matrix Blender actually stores.

  Args:
    cam: the camera object.
    c2w: [4, 4] camera-to-world matrix.

  Returns:
    [4, 4] float64 camera-to-world matrix as stored by Blender (float32
    rounded), the one the render used.
  """
  cam.matrix_world = _to_blender_matrix(c2w)
  bpy.context.view_layer.update()
  return np.array([list(row) for row in cam.matrix_world], np.float64)


def set_lens(cam: bpy.types.Object, aperture: float, focus_dist: float) -> None:
  """Sets the thin lens; aperture 0 is a pinhole.

  Args:
    cam: the camera object.
    aperture: aperture diameter in scene units.
    focus_dist: depth of the focal plane along the optical axis.
  """
  dof = cam.data.dof
  if aperture <= 0:
    dof.use_dof = False
    return
  dof.use_dof = True
  dof.focus_object = None
  dof.focus_distance = focus_dist
  dof.aperture_fstop = (cam.data.lens / 1000.0) / aperture


def focal_px(width: int) -> float:
  """Focal length in pixels for the module's lens and sensor."""
  return width * LENS_MM / SENSOR_WIDTH_MM


def coc_px(
  aperture: float, focus_dist: float, depth: np.ndarray, fx: float
) -> np.ndarray:
  """Circle-of-confusion diameter in pixels, A * |l - z| / l * fx / z."""
  return aperture * np.abs(focus_dist - depth) / focus_dist * fx / depth


def render(
  scene: bpy.types.Scene, png_path: str | None, rgba: bool
) -> tuple[np.ndarray, np.ndarray]:
  """Renders the scene, optionally saves an 8-bit PNG.

  Args:
    scene: the scene.
    png_path: where to save the PNG (display referred, Standard view), or
      None.
    rgba: write RGBA (else RGB).

  Returns:
    linear: [H, W, 4] float32 linear scene-referred RGBA (premultiplied).
    depth: [H, W] float32 z-depth along the optical axis, 0 where no surface.
  """
  settings = scene.render.image_settings
  with tempfile.TemporaryDirectory() as tmp:
    exr_path = os.path.join(tmp, 'render.exr')
    settings.media_type = 'MULTI_LAYER_IMAGE'
    settings.file_format = 'OPEN_EXR_MULTILAYER'
    settings.color_depth = '32'
    settings.exr_codec = 'ZIP'
    scene.render.filepath = exr_path
    bpy.ops.render.render(write_still=True)
    linear, depth = read_exr(exr_path)
  if png_path is not None:
    settings.media_type = 'IMAGE'
    settings.file_format = 'PNG'
    settings.color_mode = 'RGBA' if rgba else 'RGB'
    settings.color_depth = '8'
    settings.compression = 100
    bpy.data.images['Render Result'].save_render(png_path, scene=scene)
    _optimise_png(png_path)
  return linear, depth


def read_exr(path: str) -> tuple[np.ndarray, np.ndarray]:
  """Reads Combined and Depth from a Blender multilayer EXR.

  Args:
    path: the EXR file.

  Returns:
    linear: [H, W, 4] float32 RGBA.
    depth: [H, W] float32 z-depth, 0 where no surface.
  """
  channels = {}
  with OpenEXR.File(path, separate_channels=True) as exr:
    for part in exr.parts:
      for name, channel in part.channels.items():
        channels[name] = np.array(channel.pixels, np.float32)
  linear = np.stack(
    [channels[f'ViewLayer.Combined.{c}'] for c in 'RGBA'], axis=-1
  )
  depth = channels['ViewLayer.Depth.Z']
  depth = np.where(depth < _BACKGROUND_DEPTH, depth, 0.0).astype(np.float32)
  return linear, depth


def _optimise_png(path: str) -> None:
  """Re-saves a PNG losslessly with the smallest zlib encoding."""
  with Image.open(path) as image:
    image.load()
    image.save(path, optimize=True)


def choose_lenses(depth: np.ndarray, fx: float) -> dict[str, dict]:
  """Picks the defocus lens settings of one view from its depth map.

  Focus near/far put the focal plane on the 10th/90th percentile depth of
  the visible surfaces, the large aperture on the median. Each aperture is
  the one whose largest circle of confusion over the visible depth range is
  MAX_COC_PX of that setting.

  Args:
    depth: [H, W] z-depth, 0 where no surface.
    fx: focal length in pixels.

  Returns:
    setting name -> {'aperture': A, 'focus_distance': l}, metric.
  """
  valid = depth[depth > 0]
  z_min, z_max = float(valid.min()), float(valid.max())
  focus = {
    FOCUS_NEAR: float(np.percentile(valid, 10)),
    FOCUS_FAR: float(np.percentile(valid, 90)),
    LARGE_APERTURE: float(np.percentile(valid, 50)),
  }
  lenses = {}
  for name, focus_dist in focus.items():
    focus_dist = round(focus_dist, 3)
    # coc = A * fx * |1/z - 1/l| peaks at one end of the depth range.
    worst = max(1.0 / z_min - 1.0 / focus_dist, 1.0 / focus_dist - 1.0 / z_max)
    aperture = round(MAX_COC_PX[name] / (fx * worst), 4)
    lenses[name] = {'aperture': aperture, 'focus_distance': focus_dist}
  return lenses


def random_train_lens(
  depth: np.ndarray, fx: float, rng: np.random.Generator, max_coc_px: float
) -> dict:
  """Draws the thin lens a training view is photographed with.

  The focal plane is uniform between the 10th and 90th percentile depth of the
  visible surfaces; the aperture makes the largest circle of confusion over
  the visible depth range uniform in [max_coc_px / 3, max_coc_px].

  Args:
    depth: [H, W] z-depth, 0 where no surface.
    fx: focal length in pixels.
    rng: the lens draws' generator.
    max_coc_px: the largest circle of confusion (pixels) any view gets.

  Returns:
    {'aperture': A, 'focus_distance': l}, metric.
  """
  valid = depth[depth > 0]
  z_min, z_max = float(valid.min()), float(valid.max())
  lo, hi = np.percentile(valid, [10, 90])
  focus_dist = round(float(rng.uniform(lo, hi)), 4)
  worst = max(1.0 / z_min - 1.0 / focus_dist, 1.0 / focus_dist - 1.0 / z_max)
  coc = float(rng.uniform(max_coc_px / 3.0, max_coc_px))
  return {
    'aperture': round(coc / (fx * worst), 5),
    'focus_distance': focus_dist,
  }


def _render_train_view(
  scene, cam, args, png_path, fx, rng
) -> tuple[dict | None, np.ndarray]:
  """Renders one training view; returns its lens (None: a pinhole), depth."""
  rgba = not is_walkaround(args)
  if args.train_lens == 'none':
    set_lens(cam, 0.0, 1.0)
    _, depth = render(scene, png_path, rgba)
    return None, depth
  # A cheap pinhole pass finds the view's depth range for the lens draw.
  set_lens(cam, 0.0, 1.0)
  scene.cycles.samples = 4
  _, depth = render(scene, None, rgba)
  lens = random_train_lens(depth, fx, rng, args.max_train_coc_px)
  scene.cycles.samples = args.samples
  set_lens(cam, lens['aperture'], lens['focus_distance'])
  render(scene, png_path, rgba)
  return lens, depth


_EVAL_FILES = (
  'val',
  'test',
  'depth_test',
  'test_defocus',
  'transforms_val.json',
  'transforms_test.json',
  'transforms_test_defocus.json',
)


def copy_eval_splits(src: str, out: str, args: argparse.Namespace) -> None:
  """Copies val/test and the defocus ground truth from a render of the scene.

  The source must have been made with the same seed, width and split counts.
  """
  info_path = os.path.join(src, 'scene_info.json')
  if not os.path.isfile(info_path):
    raise SystemExit(f'--eval_from {src}: no scene_info.json there')
  with open(info_path) as f:
    info = json.load(f)
  for key in ('layout', 'seed', 'scene_seed', 'width'):
    want = 'blender' if key == 'layout' else getattr(args, key)
    # Scenes made before content seeds existed hold the demo content.
    if info.get(key, 0 if key == 'scene_seed' else None) != want:
      raise SystemExit(
        f'--eval_from {src}: its {key} is {info.get(key)!r}, not {want!r}'
      )
  for split, count in (('val', args.num_val), ('test', args.num_test)):
    with open(os.path.join(src, f'transforms_{split}.json')) as f:
      found = len(json.load(f)['frames'])
    if found != count:
      raise SystemExit(
        f'--eval_from {src}: {found} {split} frames, --num_{split} is {count}'
      )
  for name in _EVAL_FILES:
    path = os.path.join(src, name)
    if os.path.isdir(path):
      shutil.copytree(path, os.path.join(out, name), dirs_exist_ok=True)
    else:
      shutil.copy2(path, os.path.join(out, name))


def _write_json(path: str, data) -> None:
  with open(path, 'w') as f:
    json.dump(data, f, indent=2)
    f.write('\n')


def _log(message: str) -> None:
  print(f'[make_scene {time.strftime("%H:%M:%S")}] {message}', flush=True)


def content_spec(args: argparse.Namespace) -> dict | None:
  """The drawn content of args.scene_seed (None: the demo content, seed 0)."""
  if args.scene_seed == 0:
    return None
  return scene_spec.draw_scene(
    args.layout, args.scene_seed, args.width, scene_spec.options_from_args(args)
  )


def is_walkaround(args: argparse.Namespace) -> bool:
  """Whether args draw a walk-around scene (opaque RGB, a sky, unbounded)."""
  return bool(getattr(args, 'walkaround', False))


def _build(scene, args, samples, seed, height, transparent, demo_builder):
  """Configures the render and builds the demo or the drawn content."""
  spec = content_spec(args)
  glossy = 1 if spec is not None and scene_spec.has_glossy(spec) else 0
  configure_render(
    scene, args.width, height, samples, seed, transparent, args.threads, glossy
  )
  if spec is None:
    demo_builder()
    return
  cameras = camera_centres(args) if 'camera_arc' in spec else None
  scene_content.build_content(spec, cameras)
  light = spec['lighting']
  add_lighting(
    scene,
    light['world_strength'],
    light['sun_strength'],
    tuple(light['sun_direction']),
    light['sun_angle_deg'],
    tuple(light['world_color']),
  )
  if 'sky' in spec:
    scene_content.add_sky(scene.world, spec['sky'])


def setup_blender_scene(args: argparse.Namespace, samples: int, seed: int):
  """Builds the object scene; returns (scene, camera)."""
  scene = reset_scene()

  def demo():
    build_object_scene()
    add_lighting(scene, 0.45, 1.6, (0.6, -0.8, 1.4), 20.0)

  # A walk-around's photos are opaque: the sky, not a transparent film.
  transparent = not is_walkaround(args)
  _build(scene, args, samples, seed, args.height, transparent, demo)
  cam = add_camera(scene)
  return scene, cam


def blender_poses(args: argparse.Namespace) -> dict[str, list[np.ndarray]]:
  """The train/val/test poses of the object scene (fixed seed).

  A drawn scene with a backdrop puts them on its camera_arc, in front of
  the cyclorama; a walk-around scene inside it, looking outward
  (scene_spec.walkaround_poses); the others go all round.
  """
  rng = np.random.default_rng(args.seed)
  counts = {'train': args.num_train, 'val': args.num_val, 'test': args.num_test}
  spec = content_spec(args)
  walk = (spec or {}).get('walkaround')
  if walk is not None:
    return {
      split: scene_spec.walkaround_poses(count, rng, walk)
      for split, count in counts.items()
    }
  arc = (spec or {}).get('camera_arc')
  if arc is None:
    return {
      split: hemisphere_poses(count, BLENDER_RADIUS, rng, 8.0)
      for split, count in counts.items()
    }
  low, high = arc['elevation_deg']
  return {
    split: hemisphere_poses(
      count, BLENDER_RADIUS, rng, low, high, tuple(arc['azimuth_deg'])
    )
    for split, count in counts.items()
  }


def camera_centres(args: argparse.Namespace) -> np.ndarray:
  """[N, 3] centres of every camera of an object scene (all splits)."""
  poses = blender_poses(args)
  return np.array([p[:3, 3] for split in poses.values() for p in split])


def make_blender(args: argparse.Namespace) -> None:
  """Renders the NeRF-synthetic layout into args.out_dir."""
  out = args.out_dir
  scene, cam = setup_blender_scene(args, args.samples, args.seed)
  fx = focal_px(args.width)
  angle_x = cam.data.angle_x
  poses = blender_poses(args)
  if args.eval_from:
    poses = {'train': poses['train']}
  lens_rng = np.random.default_rng([args.seed, 1])
  rgba = not is_walkaround(args)
  test_lenses = []
  # The nearest and farthest surface depth any view sees (0: sky).
  seen_depths = [math.inf, 0.0]
  for split, split_poses in poses.items():
    os.makedirs(os.path.join(out, split), exist_ok=True)
    if split == 'test':
      os.makedirs(os.path.join(out, 'depth_test'), exist_ok=True)
    frames = []
    for i, c2w in enumerate(split_poses):
      name = f'r_{i}'
      png_path = os.path.join(out, split, name + '.png')
      used = set_pose(cam, c2w)
      frame = {
        'file_path': f'./{split}/{name}',
        'transform_matrix': used.tolist(),
      }
      if split == 'train':
        lens, depth = _render_train_view(
          scene, cam, args, png_path, fx, lens_rng
        )
        if lens is not None:
          frame['lens'] = lens
      else:
        set_lens(cam, 0.0, 1.0)
        _, depth = render(scene, png_path, rgba)
      surface = depth[depth > 0]
      if surface.size:
        seen_depths[0] = min(seen_depths[0], float(surface.min()))
        seen_depths[1] = max(seen_depths[1], float(surface.max()))
      if split == 'test':
        np.save(os.path.join(out, 'depth_test', name + '.npy'), depth)
        frame['depth_path'] = f'./depth_test/{name}'
        test_lenses.append(choose_lenses(depth, fx))
      frames.append(frame)
      _log(f'{split} {i + 1}/{len(split_poses)}')
    _write_json(
      os.path.join(out, f'transforms_{split}.json'),
      {'camera_angle_x': angle_x, 'frames': frames},
    )
  _write_json(
    os.path.join(out, 'scene_info.json'),
    _scene_info(args, 'blender', seen_depths),
  )
  if args.eval_from:
    copy_eval_splits(args.eval_from, out, args)
    return

  scene.cycles.samples = args.defocus_samples
  os.makedirs(os.path.join(out, 'test_defocus'), exist_ok=True)
  frames = []
  for i, (c2w, lenses) in enumerate(
    zip(poses['test'], test_lenses, strict=True)
  ):
    used = set_pose(cam, c2w)
    for setting, lens in lenses.items():
      name = f'r_{i}_{setting}'
      set_lens(cam, lens['aperture'], lens['focus_distance'])
      render(scene, os.path.join(out, 'test_defocus', name + '.png'), rgba)
      frames.append(
        {
          'file_path': f'./test_defocus/{name}',
          'transform_matrix': used.tolist(),
          'lens': lens,
          'test_index': i,
          'setting': setting,
        }
      )
      _log(f'defocus {name}')
  _write_json(
    os.path.join(out, 'transforms_test_defocus.json'),
    {'camera_angle_x': angle_x, 'frames': frames},
  )


def _scene_info(
  args: argparse.Namespace, layout: str, seen_depths=None
) -> dict:
  """Generation parameters, for reproducibility.

  seen_depths: [nearest, farthest] surface depth the rendered views saw
  (a walk-around scene's near and far come from it).
  """
  info = {
    'layout': layout,
    'generator': 'tools/make_scene.py',
    'blender_version': bpy.app.version_string,
    'lens_mm': LENS_MM,
    'sensor_width_mm': SENSOR_WIDTH_MM,
    'width': args.width,
    'samples': args.samples,
    'defocus_samples': args.defocus_samples,
    'seed': args.seed,
    'pixel_filter': 'box 1px',
    'denoiser': None,
    'view_transform': 'Standard',
    'max_coc_px': MAX_COC_PX,
    'train_lens': args.train_lens,
    'scene_seed': args.scene_seed,
    'content': content_spec(args) or 'demo (make_scene.build_*_scene)',
  }
  if args.train_lens != 'none':
    info['max_train_coc_px'] = args.max_train_coc_px
  if args.eval_from:
    info['eval_from'] = args.eval_from
  if layout == 'blender' and is_walkaround(args):
    # Unbounded: near a little inside the nearest surface any view saw,
    # far well beyond the farthest (the skyline's walls); the sky has no
    # depth (0 in depth_test/, as every 'no surface' pixel of the project).
    nearest, farthest = seen_depths
    info.update(
      bounded=False,
      near=round(WALK_NEAR_MARGIN * nearest, 3),
      far=round(WALK_FAR_MARGIN * farthest, 1),
      nearest_depth=round(nearest, 4),
      farthest_depth=round(farthest, 4),
      sky_depth=0.0,
      opaque=True,
    )
    info['height'] = args.height
  elif layout == 'blender':
    info.update(
      camera_radius=BLENDER_RADIUS, near=BLENDER_NEAR, far=BLENDER_FAR
    )
  if layout == 'blender':
    if args.height != args.width:
      info['height'] = args.height
  else:
    info.update(height=args.height, llff_hold=LLFF_HOLD)
  return info


def _llff_height(width: int) -> int:
  return width * 3 // 4


def setup_llff_scene(args: argparse.Namespace, samples: int, seed: int):
  """Builds the forward-facing scene; returns (scene, camera)."""
  scene = reset_scene()

  def demo():
    build_forward_scene()
    add_lighting(scene, 0.45, 1.6, (-0.5, -1.0, 1.2), 20.0)

  _build(scene, args, samples, seed, args.height, False, demo)
  cam = add_camera(scene)
  return scene, cam


def make_llff(args: argparse.Namespace) -> None:
  """Renders the LLFF layout into args.out_dir."""
  out = args.out_dir
  width, height = args.width, args.height
  scene, cam = setup_llff_scene(args, args.samples, args.seed)
  fx = focal_px(width)
  os.makedirs(os.path.join(out, 'images'), exist_ok=True)
  os.makedirs(os.path.join(out, 'images_defocus'), exist_ok=True)
  os.makedirs(os.path.join(out, 'depth'), exist_ok=True)
  c2ws, rows, lenses = [], [], {}
  poses = forward_poses(5, 4)
  for i, c2w in enumerate(poses):
    used = set_pose(cam, c2w)
    set_lens(cam, 0.0, 1.0)
    name = f'image{i:03d}.png'
    _, depth = render(scene, os.path.join(out, 'images', name), False)
    valid = depth[depth > 0]
    if valid.size != depth.size:
      raise ValueError(f'{name}: some pixels see no surface.')
    c2ws.append(used)
    rows.append(
      llff_row(used, height, width, fx, 0.9 * valid.min(), 1.1 * valid.max())
    )
    if i % LLFF_HOLD == 0:
      lenses[i] = choose_lenses(depth, fx)
      np.save(os.path.join(out, 'depth', f'image{i:03d}.npy'), depth)
    _log(f'llff {i + 1}/{len(poses)}')
  np.save(os.path.join(out, 'poses_bounds.npy'), np.stack(rows))
  np.save(os.path.join(out, 'cameras_c2w.npy'), np.stack(c2ws))

  scene.cycles.samples = args.defocus_samples
  entries = []
  for i, pose_lenses in lenses.items():
    set_pose(cam, c2ws[i])
    for setting, lens in pose_lenses.items():
      name = f'image{i:03d}_{setting}.png'
      set_lens(cam, lens['aperture'], lens['focus_distance'])
      render(scene, os.path.join(out, 'images_defocus', name), False)
      entries.append(
        {
          'image': name,
          'pose_index': i,
          'aperture': lens['aperture'],
          'focus_distance': lens['focus_distance'],
          'setting': setting,
        }
      )
      _log(f'defocus {name}')
  _write_json(os.path.join(out, 'defocus.json'), entries)
  _write_json(os.path.join(out, 'scene_info.json'), _scene_info(args, 'llff'))


def llff_row(
  c2w: np.ndarray,
  height: int,
  width: int,
  focal: float,
  near: float,
  far: float,
) -> np.ndarray:
  """One row of poses_bounds.npy.

  Args:
    c2w: [4, 4] camera-to-world, columns [right, up, back, position].
    height: image height in pixels.
    width: image width in pixels.
    focal: focal length in pixels.
    near: nearest depth bound.
    far: farthest depth bound.

  Returns:
    [17] float64: the 3x5 [down, right, back, position, hwf] matrix
    flattened row-major, then near and far.
  """
  right, up, back, position = (c2w[:3, k] for k in range(4))
  mat = np.stack(
    [-up, right, back, position, np.array([height, width, focal])], axis=1
  )
  return np.concatenate([mat.reshape(-1), [near, far]]).astype(np.float64)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
  """PSNR in dB of two images with values in [0, 1]."""
  mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
  return float('inf') if mse == 0 else -10.0 * math.log10(mse)


def _read_png(path: str) -> np.ndarray:
  with Image.open(path) as image:
    return np.asarray(image, np.float64) / 255.0


def _agreement(shipped: str, rerendered: str, label: str) -> dict:
  """PSNRs of two renders of the same image with different seeds.

  For RGBA images 'psnr' is on RGB composited over white (what a NeRF loader
  with a white background sees); 'psnr_rgba' compares the raw 8-bit RGBA,
  where barely covered pixels (alpha rounding to 0) may have arbitrary
  straight-alpha colours; 'psnr_foreground' is over the pixels with alpha > 0
  in either render.

  Args:
    shipped: path of the shipped PNG.
    rerendered: path of the re-rendered PNG.
    label: the image's name in the report.

  Returns:
    A dict with the image name and the PSNRs in dB.
  """
  a, b = _read_png(shipped), _read_png(rerendered)
  result = {'image': label}
  if a.shape[-1] != 4:
    result['psnr'] = psnr(a, b)
    return result
  mask = (a[..., 3] > 0) | (b[..., 3] > 0)
  on_white_a = a[..., :3] * a[..., 3:] + 1.0 - a[..., 3:]
  on_white_b = b[..., :3] * b[..., 3:] + 1.0 - b[..., 3:]
  result['psnr'] = psnr(on_white_a, on_white_b)
  result['psnr_rgba'] = psnr(a, b)
  result['psnr_foreground'] = psnr(on_white_a[mask], on_white_b[mask])
  return result


def check_seeds(args: argparse.Namespace) -> dict:
  """Re-renders part of the scene in args.out_dir with seed + 1.

  Args:
    args: the flags (the scene must have been generated with the same ones).

  Returns:
    {'in_focus': [...], 'defocus': [...]} per-image PSNRs and their minima.
  """
  out = args.out_dir
  other = args.seed + 1
  results = {'in_focus': [], 'defocus': []}
  with tempfile.TemporaryDirectory() as tmp:
    if args.layout == 'blender':
      scene, cam = setup_blender_scene(args, args.samples, other)
      with open(os.path.join(out, 'transforms_test_defocus.json')) as f:
        defocus = json.load(f)['frames']
      jobs = []
      for split, index in [('train', 0), ('test', 0), ('test', 1)]:
        with open(os.path.join(out, f'transforms_{split}.json')) as f:
          frame = json.load(f)['frames'][index]
        jobs.append(('in_focus', frame, None))
      for frame in defocus:
        if frame['test_index'] < 2:
          jobs.append(('defocus', frame, frame['lens']))
      for kind, frame, lens in jobs:
        path = os.path.join(out, frame['file_path'] + '.png')
        tmp_path = os.path.join(tmp, os.path.basename(path))
        _render_check(scene, cam, args, kind, frame['transform_matrix'], lens)
        render(scene, tmp_path, not is_walkaround(args))
        results[kind].append(
          _agreement(path, tmp_path, frame['file_path'] + '.png')
        )
    else:
      scene, cam = setup_llff_scene(args, args.samples, other)
      c2ws = np.load(os.path.join(out, 'cameras_c2w.npy'))
      with open(os.path.join(out, 'defocus.json')) as f:
        defocus = json.load(f)
      jobs = [('in_focus', 'images/image000.png', 0, None)]
      for entry in defocus:
        if entry['pose_index'] < LLFF_HOLD:
          jobs.append(
            (
              'defocus',
              'images_defocus/' + entry['image'],
              entry['pose_index'],
              entry,
            )
          )
      for kind, rel, index, lens in jobs:
        path = os.path.join(out, rel)
        tmp_path = os.path.join(tmp, os.path.basename(rel))
        _render_check(scene, cam, args, kind, c2ws[index], lens)
        render(scene, tmp_path, False)
        results[kind].append(_agreement(path, tmp_path, rel))
  for kind in ('in_focus', 'defocus'):
    results[f'{kind}_min_psnr'] = min(r['psnr'] for r in results[kind])
  results['seeds'] = [args.seed, other]
  results['samples'] = args.samples
  results['defocus_samples'] = args.defocus_samples
  return results


def _render_check(scene, cam, args, kind, c2w, lens) -> None:
  """Sets pose, lens and sample count for one seed-agreement render."""
  set_pose(cam, np.asarray(c2w, np.float64))
  if kind == 'in_focus':
    scene.cycles.samples = args.samples
    set_lens(cam, 0.0, 1.0)
  else:
    scene.cycles.samples = args.defocus_samples
    set_lens(cam, lens['aperture'], lens['focus_distance'])


def _second_moment(image: np.ndarray) -> float:
  """Mean per-axis variance of an intensity image's distribution (px^2)."""
  weights = image / image.sum()
  ys, xs = np.mgrid[: image.shape[0], : image.shape[1]].astype(np.float64)
  mean_x, mean_y = (weights * xs).sum(), (weights * ys).sum()
  var_x = (weights * (xs - mean_x) ** 2).sum()
  var_y = (weights * (ys - mean_y) ** 2).sum()
  return 0.5 * (var_x + var_y)


def check_aperture(args: argparse.Namespace) -> dict:
  """Measures Blender's blur disk against A * |l - z| / l * fx / z.

  A small emissive sphere on the optical axis is rendered against black in
  focus and out of focus. Blur convolves the in-focus image with a uniform
  disk of diameter D, whose per-axis variance is D^2 / 16, so
  D = 4 * sqrt(var_defocused - var_in_focus).

  Args:
    args: the flags (threads).

  Returns:
    The cases with predicted and measured diameters and relative errors.
  """
  size, radius = 192, 0.015
  cases = [
    {'depth': 4.0, 'focus_distance': 2.5, 'aperture': 0.25},
    {'depth': 2.0, 'focus_distance': 4.0, 'aperture': 0.2},
    {'depth': 3.0, 'focus_distance': 2.0, 'aperture': 0.15},
    {'depth': 5.0, 'focus_distance': 3.0, 'aperture': 0.4},
  ]
  fx = focal_px(size)
  results = []
  for case in cases:
    scene = reset_scene()
    configure_render(scene, size, size, 256, args.seed, False, args.threads)
    add_lighting(scene, 0.0, 0.0, (0.0, 0.0, 1.0), 0.0)
    emit = bpy.data.materials.new('emit')
    emit.use_nodes = True
    nodes = emit.node_tree.nodes
    nodes.clear()
    emission = nodes.new('ShaderNodeEmission')
    emission.inputs['Strength'].default_value = 1.0
    output = nodes.new('ShaderNodeOutputMaterial')
    emit.node_tree.links.new(
      emission.outputs['Emission'], output.inputs['Surface']
    )
    bpy.ops.mesh.primitive_uv_sphere_add(
      radius=radius, location=(0.0, 0.0, -case['depth'])
    )
    _finish_object(emit, smooth=True)
    cam = add_camera(scene)
    set_pose(cam, np.eye(4))
    set_lens(cam, 0.0, 1.0)
    sharp, _ = render(scene, None, False)
    set_lens(cam, case['aperture'], case['focus_distance'])
    blurred, _ = render(scene, None, False)
    var_sharp = _second_moment(sharp[..., :3].sum(-1))
    var_blur = _second_moment(blurred[..., :3].sum(-1))
    measured = 4.0 * math.sqrt(max(var_blur - var_sharp, 0.0))
    predicted = float(
      coc_px(case['aperture'], case['focus_distance'], case['depth'], fx)
    )
    results.append(
      {
        **case,
        'predicted_diameter_px': predicted,
        'measured_diameter_px': measured,
        'relative_error': (measured - predicted) / predicted,
        'in_focus_std_px': math.sqrt(var_sharp),
      }
    )
    _log(f'aperture check {results[-1]}')
  return {
    'image_size': size,
    'focal_px': fx,
    'sphere_radius': radius,
    'cases': results,
    'max_abs_relative_error': max(abs(r['relative_error']) for r in results),
  }


def check_depth(args: argparse.Namespace) -> dict:
  """Checks that the depth pass is z-depth along the optical axis.

  A plane facing the camera at distance d has z-depth d at every pixel, while
  the distance along the ray grows to d / cos(angle) towards the corners.

  Args:
    args: the flags (width, threads, seed).

  Returns:
    The plane distance, the depth range read back and the ray distance at
    the image corner for comparison.
  """
  distance = 3.0
  scene = reset_scene()
  configure_render(
    scene, args.width, args.width, 16, args.seed, True, args.threads
  )
  add_lighting(scene, 1.0, 0.0, (0.0, 0.0, 1.0), 0.0)
  bpy.ops.mesh.primitive_plane_add(size=20.0, location=(0.0, 0.0, -distance))
  _finish_object(
    make_material('plane', 'solid', (0.5, 0.5, 0.5), (0, 0, 0), 1), False
  )
  cam = add_camera(scene)
  set_pose(cam, np.eye(4))
  _, depth = render(scene, None, True)
  half = 0.5 * args.width / focal_px(args.width)
  corner_ray_distance = distance * math.sqrt(1.0 + 2.0 * half**2)
  result = {
    'plane_distance': distance,
    'depth_min': float(depth.min()),
    'depth_max': float(depth.max()),
    'ray_distance_at_corner': corner_ray_distance,
    'max_abs_error': float(np.abs(depth - distance).max()),
  }
  _log(f'depth check {result}')
  return result


def run_checks(args: argparse.Namespace) -> None:
  """Writes seed agreement, aperture and depth figures to args.checks_json."""
  checks = {}
  if os.path.exists(args.checks_json):
    with open(args.checks_json) as f:
      checks = json.load(f)
  start = time.time()
  if not args.skip_seed_check:
    checks[f'seed_agreement_{args.layout}'] = check_seeds(args)
  if not args.skip_aperture_check:
    checks['aperture'] = check_aperture(args)
    checks['depth_pass'] = check_depth(args)
  checks['generator'] = 'tools/make_scene.py --check'
  checks['blender_version'] = bpy.app.version_string
  _write_json(args.checks_json, checks)
  _log(f'checks done in {time.time() - start:.0f}s -> {args.checks_json}')


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
  """Parses the command line."""
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--layout', choices=['blender', 'llff'], required=True)
  parser.add_argument('--out_dir', required=True)
  parser.add_argument(
    '--width', type=int, default=None, help='128 (blender) / 160 (llff).'
  )
  parser.add_argument(
    '--height',
    type=int,
    default=None,
    help='The width (blender) / 3/4 of it (llff).',
  )
  parser.add_argument('--num_train', type=int, default=100)
  parser.add_argument('--num_val', type=int, default=12)
  parser.add_argument('--num_test', type=int, default=8)
  parser.add_argument('--samples', type=int, default=512)
  parser.add_argument('--defocus_samples', type=int, default=4096)
  parser.add_argument('--seed', type=int, default=0)
  parser.add_argument(
    '--scene_seed',
    type=int,
    default=0,
    help='Content seed: 0 is the demo content, others draw a new scene.',
  )
  parser.add_argument('--threads', type=int, default=2)
  parser.add_argument('--clean', action='store_true', help='Empty out_dir.')
  parser.add_argument(
    '--train_lens',
    choices=['none', 'random'],
    default='none',
    help='random: photograph each training view through a random thin lens.',
  )
  parser.add_argument('--max_train_coc_px', type=float, default=10.0)
  parser.add_argument(
    '--eval_from',
    default=None,
    help='Copy val/test and the defocus ground truth from this render.',
  )
  parser.add_argument(
    '--check',
    action='store_true',
    help='Measure seed agreement on out_dir and the aperture convention.',
  )
  parser.add_argument('--checks_json', default='data/SCENE_CHECKS.json')
  parser.add_argument(
    '--skip_aperture_check',
    action='store_true',
    help='Skip the aperture and depth-pass checks.',
  )
  parser.add_argument('--skip_seed_check', action='store_true')
  scene_spec.add_option_flags(parser)
  args = parser.parse_args(argv)
  if args.layout != 'blender' and (args.train_lens != 'none' or args.eval_from):
    parser.error('--train_lens and --eval_from need --layout blender')
  if args.max_train_coc_px <= 0:
    parser.error('--max_train_coc_px must be positive')
  try:
    scene_spec.check_scene_seed(args.scene_seed)
  except scene_spec.SpecError as e:
    parser.error(str(e))
  if args.width is None:
    args.width = 128 if args.layout == 'blender' else 160
  if args.height is None:
    args.height = (
      args.width if args.layout == 'blender' else _llff_height(args.width)
    )
  if min(args.width, args.height) < 8:
    parser.error('--width and --height must be at least 8 px')
  options = scene_spec.options_from_args(args)
  if options and args.scene_seed == 0:
    parser.error(
      'spec options (--fine_px, --labels, --world, --backdrop, '
      '--walkaround) need a '
      '--scene_seed > 0 (seed 0 is the hand-built demo content)'
    )
  try:
    scene_spec.check_options(args.layout, options)
  except scene_spec.SpecError as e:
    parser.error(str(e))
  aspect = args.height / args.width
  if args.backdrop and aspect > scene_spec.MAX_BACKDROP_ASPECT:
    parser.error(
      f'--backdrop covers views up to a height of '
      f'{scene_spec.MAX_BACKDROP_ASPECT} x the width, got {aspect:.3f}'
    )
  return args


def main(argv: list[str] | None = None) -> None:
  """Generates a scene, or checks one."""
  args = parse_args(argv)
  start = time.time()
  if args.check:
    run_checks(args)
    return
  if args.clean and os.path.isdir(args.out_dir):
    shutil.rmtree(args.out_dir)
  os.makedirs(args.out_dir, exist_ok=True)
  if args.layout == 'blender':
    make_blender(args)
  else:
    make_llff(args)
  _log(f'{args.layout} scene done in {time.time() - start:.0f}s')


if __name__ == '__main__':
  main()
