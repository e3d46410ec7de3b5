"""Renders the validation set of unseen scenes, with its checks, in one go.

  .venv_scenes/bin/python tools/make_validation_set.py
    [--out_dir data/validation] [--scenes object_1,forward_3] [--skip_checks]
    [--contact_sheet docs/validation_set.png]

Scenes drawn from content seeds (tools/scene_spec.py) in the NeRF-synthetic
layout (object_N) and the LLFF layout (forward_N), each with its thin-lens
defocus ground truth (every test pose at three lens settings, circles of
confusion up to 12 px) and the z-depth of those poses. The first four
(128 px, the seeds' own content) are the scenes the defaults were first
chosen on; the others look like the scenes users bring: 96 to 256 px,
square and not, textures and printed text down to 1 px, dark and bright
worlds, object scenes with an opaque backdrop (spec options and --height,
tools/make_scene.py). SPLITS puts every scene in `tune` (defaults are chosen
on it) or `test` (reported, never used to choose); OUT_DIR/splits.json
records the split, each scene's kinds (scene_kinds) and how it differs.

Sample counts are reduced from the demo scenes' (256 in-focus and 1024
thin-lens samples per pixel against 512 and 4096); the seed-agreement check
of each scene (written to OUT_DIR/SCENE_CHECKS.json) says whether the
path-tracing noise stays below 35 dB PSNR. The costliest new scenes (256 px,
or a backdrop that every pixel sees) have 4 test poses instead of 6.
Rendering runs under the caller's priority: start it with `nice -n 19` on a
shared machine.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
SAMPLES = 256
DEFOCUS_SAMPLES = 1024
_SPLITS_60_2_6 = ['--num_train=60', '--num_val=2', '--num_test=6']
_SPLITS_60_2_4 = ['--num_train=60', '--num_val=2', '--num_test=4']
# name -> (layout, content seed, extra flags). The pose seed is the content
# seed too, so no scene shares the demo's cameras. Seeds 5-11 were taken in
# order, not picked; the options give each the kinds it stands for.
SCENES = {
  'object_1': ('blender', 1, ['--num_train=60', '--num_val=2', '--num_test=6']),
  'object_2': ('blender', 2, ['--num_train=60', '--num_val=2', '--num_test=6']),
  'forward_3': ('llff', 3, ['--width=128']),
  'forward_4': ('llff', 4, ['--width=128']),
  'object_5': (
    'blender',
    5,
    [*_SPLITS_60_2_4, '--width=256', '--fine_px=1.0', '--labels=2'],
  ),
  'object_6': (
    'blender',
    6,
    [*_SPLITS_60_2_4, '--width=144', '--height=108', '--backdrop']
    + ['--world=dark'],
  ),
  'forward_7': (
    'llff',
    7,
    ['--width=96', '--world=bright', '--fine_px=1.0', '--labels=1'],
  ),
  'object_8': (
    'blender',
    8,
    [*_SPLITS_60_2_4, '--width=160', '--height=120', '--backdrop']
    + ['--world=bright', '--fine_px=1.0'],
  ),
  'object_9': (
    'blender',
    9,
    [*_SPLITS_60_2_6, '--width=96', '--world=dark', '--fine_px=1.0']
    + ['--labels=1'],
  ),
  'forward_10': (
    'llff',
    10,
    ['--width=256', '--world=dark', '--fine_px=1.0', '--labels=2'],
  ),
  'forward_11': ('llff', 11, ['--width=160']),
  # The unbounded walk-around (issue 28): opaque RGB photos with a sky,
  # for the scene contraction. Half the thin-lens samples and 6 test poses
  # keep it near 1,300 s of CPU (its far content makes every pixel cost).
  'walkaround_12': (
    'blender',
    12,
    ['--num_train=70', '--num_val=2', '--num_test=6', '--width=128']
    + ['--height=96', '--walkaround', '--defocus_samples=512'],
  ),
}
MIN_AGREEMENT_DB = 35.0
# The contact sheet: image height it enlarges to, the kinds it names.
SHEET_ROW_PX = 200
_SHEET_KINDS = (
  'fine_1px',
  'printed_text',
  'backdrop',
  'dark_world',
  'bright_world',
  'unbounded',
)
# The four first scenes chose the defaults, so they are tune scenes (and
# their SCENE_CHECKS.json entries keep the fields they were made with).
_FIRST_FOUR = ('object_1', 'object_2', 'forward_3', 'forward_4')
SPLITS = {
  'tune': [
    'object_1',
    'object_2',
    'forward_3',
    'forward_4',
    'object_5',
    'object_6',
    'forward_7',
  ],
  'test': ['object_8', 'object_9', 'forward_10', 'forward_11', 'walkaround_12'],
}
# Scenes no radiance field can match, and why (splits.json 'defects'): the
# benchmarks report their splits' means with and without them. None since
# the backdrop scenes' one-sided dome became a cyclorama (docs/scenes.md).
DEFECTS: dict[str, str] = {}
# How each scene differs from the others (splits.json).
NOTES = {
  'object_1': '128 px square object scene on a floor disk, white (empty) '
  'background, drawn lighting, finest textures 1.25-2 px.',
  'object_2': 'Like object_1, another seed (glossy and metal parts, text).',
  'forward_3': '128 x 96 forward-facing scene, drawn lighting, finest '
  'textures 1.25-2 px.',
  'forward_4': 'Like forward_3, another seed (three glossy objects).',
  'object_5': '256 px square object scene: stripes and checkers of '
  '1-1.2 px on several surfaces and two cards of 1 px printed text.',
  'object_6': 'Non-square (144 x 108) object scene before a textured '
  'cyclorama and ground (cameras on a 60 degree arc in front of it, almost '
  'no empty pixel), dark world.',
  'forward_7': 'Small (96 x 72) forward-facing scene, bright world, '
  '1-1.2 px textures, a card of 1 px printed text.',
  'object_8': 'Non-square (160 x 120) object scene before a textured '
  'cyclorama and ground (cameras on an arc), bright world, 1-1.2 px '
  'textures.',
  'object_9': 'Small (96 px) square object scene on white, dark world, '
  '1-1.2 px textures and a card of 1 px printed text.',
  'forward_10': 'Large (256 x 192) forward-facing scene, dark world, '
  '1-1.2 px textures and two cards of 1 px printed text.',
  'forward_11': "160 x 120 forward-facing scene with the seed's own content "
  'and lighting (no spec option): a plain control at a new size.',
  'walkaround_12': 'Unbounded 128 x 96 walk-around: cameras inside the scene '
  'looking outward all round, surfaces 1.4 to 21.5 units deep (near '
  'objects, mid-distance ones, blocks and a skyline of walls) under a '
  'gradient sky at infinity; opaque RGB, near/far in scene_info.json.',
}
# Kinds each split must have (tests/validation_data_test.py): the new
# hardest ones on both sides.
BOTH_SPLITS_KINDS = (
  'object',
  'forward',
  'square',
  'non_square',
  'object_non_square',
  'small',
  'large',
  'fine_1px',
  'printed_text',
  'backdrop',
  'dark_world',
  'bright_world',
  'glossy',
  'metal',
  'rod',
  'wire',
)
# scene_kinds' size classes, by the longer image side.
SMALL_PX = 100
LARGE_PX = 256
# A texture finer than every seed's own draws (scene_spec.FEATURE_PX).
FINE_1PX = 1.25


def scene_kinds(info: dict) -> list[str]:
  """The kinds of a scene, from its scene_info.json.

  Args:
    info: the scene's scene_info.json.

  Returns:
    Sorted kind names: layout ('object' / 'forward' / 'walk_around', the
    last also 'unbounded'), shape ('square',
    'non_square', 'object_non_square'), size ('small' up to SMALL_PX,
    'large' from LARGE_PX, else 'medium'), 'fine_1px' (a texture or printed
    text finer than FINE_1PX px), 'printed_text', 'backdrop', the world
    ('dark_world', 'bright_world', 'drawn_world'), surfaces ('glossy',
    'metal') and thin parts ('rod', 'wire').
  """
  width = info['width']
  height = info.get('height', width)
  layout = 'object' if info['layout'] == 'blender' else 'forward'
  if info['content'].get('walkaround'):
    # Not an object-centred scene: cameras inside it, looking out.
    layout = 'walk_around'
  kinds = {layout, 'square' if width == height else 'non_square'}
  if layout == 'walk_around':
    kinds.add('unbounded')
  if layout == 'object' and width != height:
    kinds.add('object_non_square')
  side = max(width, height)
  kinds.add(
    'small' if side <= SMALL_PX else 'large' if side >= LARGE_PX else 'medium'
  )
  content = info['content']
  parts = [
    content.get(k) for k in ('floor', 'wall', 'ground', 'backdrop')
  ] + content['objects']
  parts = [p for p in parts if p]
  features = [
    p['material']['feature_px']
    for p in parts
    if p['material']['pattern'] != 'solid'
  ]
  features += [p['stroke_px'] for p in parts if p['kind'] == 'label']
  if min(features) < FINE_1PX:
    kinds.add('fine_1px')
  if any(p['kind'] == 'label' for p in parts):
    kinds.add('printed_text')
  if content.get('backdrop'):
    kinds.add('backdrop')
  world = content.get('options', {}).get('world')
  kinds.add(f'{world}_world' if world else 'drawn_world')
  kinds |= {
    p['material']['surface']
    for p in parts
    if p['material']['surface'] != 'diffuse'
  }
  kinds |= {p['kind'] for p in parts if p['kind'] in ('rod', 'wire')}
  return sorted(kinds)


def write_splits(out_dir: str) -> str:
  """Writes OUT_DIR/splits.json from SPLITS, NOTES and the scene_info files.

  Args:
    out_dir: the validation set's folder.

  Returns:
    The path written.
  """
  scenes = {}
  for split, names in SPLITS.items():
    for name in names:
      info_path = os.path.join(out_dir, name, 'scene_info.json')
      with open(info_path) as f:
        info = json.load(f)
      scenes[name] = {
        'split': split,
        'layout': info['layout'],
        'size': [info['width'], info.get('height', info['width'])],
        'kinds': scene_kinds(info),
        'differs': NOTES[name],
      }
  data = {
    'about': 'tune: defaults are chosen on these scenes; test: reported, '
    'never used to choose. Kinds from tools/make_validation_set.py '
    'scene_kinds; every split has BOTH_SPLITS_KINDS.',
    **SPLITS,
    'defects': DEFECTS,
    'scenes': scenes,
  }
  path = os.path.join(out_dir, 'splits.json')
  with open(path, 'w') as f:
    json.dump(data, f, indent=2)
    f.write('\n')
  return path


def scene_flags(name: str, out_dir: str) -> list[str]:
  """The make_scene.py flags of one validation scene."""
  layout, seed, extra = SCENES[name]
  return [
    f'--layout={layout}',
    f'--scene_seed={seed}',
    f'--seed={seed}',
    f'--samples={SAMPLES}',
    f'--defocus_samples={DEFOCUS_SAMPLES}',
    f'--out_dir={os.path.join(out_dir, name)}',
    *extra,
  ]


def _run(flags: list[str]) -> tuple[float, float]:
  """Runs make_scene.py; returns its wall-clock and CPU seconds."""
  cmd = [sys.executable, os.path.join(HERE, 'make_scene.py'), *flags]
  print('+ ' + ' '.join(cmd), flush=True)
  start, cpu = time.time(), _children_cpu_s()
  subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
  return time.time() - start, _children_cpu_s() - cpu


def _children_cpu_s() -> float:
  usage = resource.getrusage(resource.RUSAGE_CHILDREN)
  return usage.ru_utime + usage.ru_stime


def _sheet_frames(out_dir: str, name: str) -> tuple[str, str]:
  """A scene's first test view and its large-aperture thin-lens frame."""
  if SCENES[name][0] == 'blender':
    return (
      os.path.join(out_dir, name, 'test', 'r_0.png'),
      os.path.join(out_dir, name, 'test_defocus', 'r_0_large_aperture.png'),
    )
  return (
    os.path.join(out_dir, name, 'images', 'image000.png'),
    os.path.join(
      out_dir, name, 'images_defocus', 'image000_large_aperture.png'
    ),
  )


def write_contact_sheet(out_dir: str, names: list[str], path: str) -> None:
  """Writes a picture of scenes: a test view and a thin-lens frame each.

  Images are composited on white and enlarged by whole factors (nearest
  neighbour, so 1 px textures stay 1 px features) to about SHEET_ROW_PX
  high; two scenes a row, each under its name, split, size and kinds.

  Args:
    out_dir: the validation set's folder.
    names: the scenes to show.
    path: the PNG to write.
  """
  # Imported here: the tests import this module without needing PIL.
  from PIL import Image
  from PIL import ImageDraw

  with open(os.path.join(out_dir, 'splits.json')) as f:
    splits = json.load(f)['scenes']
  cells = []
  for name in names:
    images = []
    for frame in _sheet_frames(out_dir, name):
      with Image.open(frame) as image:
        rgba = np.asarray(image.convert('RGBA'), np.float32) / 255.0
      rgb = rgba[..., :3] * rgba[..., 3:] + 1.0 - rgba[..., 3:]
      factor = max(1, round(SHEET_ROW_PX / rgb.shape[0]))
      rgb = rgb.repeat(factor, 0).repeat(factor, 1)
      images.append(Image.fromarray(np.round(rgb * 255).astype(np.uint8)))
    entry = splits[name]
    width, height = entry['size']
    kinds = [k for k in entry['kinds'] if k in _SHEET_KINDS]
    caption = [
      f'{name} ({entry["split"]}) {width} x {height}',
      ', '.join(kinds) or 'drawn content and lighting',
    ]
    cells.append((caption, images))
  pad, text_h = 8, 30
  cell_w = max(sum(i.width for i in imgs) + pad for _, imgs in cells)
  cell_h = max(max(i.height for i in imgs) for _, imgs in cells) + text_h
  cols = 2
  rows = -(-len(cells) // cols)
  sheet = Image.new(
    'RGB', (cols * (cell_w + pad) + pad, rows * (cell_h + pad) + pad), 'white'
  )
  draw = ImageDraw.Draw(sheet)
  for k, (caption, images) in enumerate(cells):
    x0 = pad + (k % cols) * (cell_w + pad)
    y0 = pad + (k // cols) * (cell_h + pad)
    draw.text((x0, y0), '\n'.join(caption), fill='black')
    x = x0
    for image in images:
      sheet.paste(image, (x, y0 + text_h))
      x += image.width + pad
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  sheet.save(path, optimize=True)


def main() -> None:
  """Renders (and checks) each named scene in turn."""
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument(
    '--out_dir', default=os.path.join(REPO, 'data', 'validation')
  )
  parser.add_argument('--scenes', default=','.join(SCENES))
  parser.add_argument('--skip_checks', action='store_true')
  parser.add_argument(
    '--threads', type=int, default=2, help='Render threads of make_scene.py.'
  )
  parser.add_argument(
    '--contact_sheet',
    default=os.path.join(REPO, 'docs', 'validation_set.png'),
    help='Picture of the scenes after the first four ("" for none).',
  )
  args = parser.parse_args()
  names = [n for n in args.scenes.split(',') if n]
  unknown = [n for n in names if n not in SCENES]
  if unknown:
    parser.error(f'unknown scene(s) {unknown}; known: {list(SCENES)}')
  checks_json = os.path.join(args.out_dir, 'SCENE_CHECKS.json')
  os.makedirs(args.out_dir, exist_ok=True)
  start = time.time()
  for name in names:
    scene_start = time.time()
    flags = scene_flags(name, args.out_dir) + [f'--threads={args.threads}']
    render_s = _run(flags + ['--clean'])
    print(f'{name}: rendered in {render_s[0]:.0f} s ({render_s[1]:.0f} s CPU)')
    if not args.skip_checks:
      # Seed agreement only: the aperture and depth-pass checks do not
      # depend on the scene (data/SCENE_CHECKS.json has them).
      check_s = _run(
        flags
        + ['--check', '--skip_aperture_check', f'--checks_json={checks_json}']
      )
      with open(checks_json) as f:
        checks = json.load(f)
      key = f'seed_agreement_{SCENES[name][0]}'
      checks[name] = checks.pop(key)
      if name not in _FIRST_FOUR:
        # Wall-clock seconds depend on what else ran; CPU seconds less so.
        checks[name].update(
          render_wall_s=round(render_s[0]),
          render_cpu_s=round(render_s[1]),
          check_wall_s=round(check_s[0]),
          check_cpu_s=round(check_s[1]),
        )
      with open(checks_json, 'w') as f:
        json.dump(checks, f, indent=2)
        f.write('\n')
      worst = min(
        checks[name]['in_focus_min_psnr'], checks[name]['defocus_min_psnr']
      )
      status = 'ok' if worst >= MIN_AGREEMENT_DB else 'BELOW 35 dB'
      print(f'{name}: seed agreement >= {worst:.2f} dB ({status})')
    print(f'{name}: {time.time() - scene_start:.0f} s', flush=True)
  print(f'validation set in {args.out_dir}: {time.time() - start:.0f} s')
  missing = [
    n
    for n in SCENES
    if not os.path.isfile(os.path.join(args.out_dir, n, 'scene_info.json'))
  ]
  if missing:
    print(f'splits.json not written: {missing} not rendered yet')
    return
  print(f'wrote {write_splits(args.out_dir)}')
  if args.contact_sheet:
    new = [n for n in SCENES if n not in _FIRST_FOUR]
    write_contact_sheet(args.out_dir, new, args.contact_sheet)
    print(f'wrote {args.contact_sheet}')


if __name__ == '__main__':
  main()
