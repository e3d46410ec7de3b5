"""The grid sizing rule on images of several sizes (no training).

  python benchmarks/grid_sizing.py [--widths=96,128,160,192,256]
    [--cells_per_pixel=none,2] [--max_log2_table_size=15]

For an object scene (the generator's cameras: radius 4 around the content,
a 36 mm sensor behind a 50 mm lens, near 2, far 6) and a forward-facing one
in NDC (4:3 images), at each width: grid_sizing.sizing_from_scene's finest
resolution, the finest cell against the pixel at the nearest depth, and the
table size, under each cells-per-pixel rule ('none' is one cell per mean
pixel spacing). Writes benchmarks/results/grid_sizing/grid_sizing.json.
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

from nerfocus_jax import grid_sizing  # noqa: E402

BENCHMARK = 'grid_sizing'
# tan of half the generator's horizontal field of view (36 mm / 2 / 50 mm).
HALF_FOV_TAN = 0.36


def object_cameras(count: int = 60) -> np.ndarray:
  """[count, 3] camera centres on the upper hemisphere of radius 4."""
  rng = np.random.default_rng(0)
  dirs = rng.normal(size=(count, 3))
  dirs[:, 2] = np.abs(dirs[:, 2])
  return 4 * dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)


def sizing(layout, width, rule, max_log2_table_size):
  """One row: the sizing of a layout's scene at a width under a rule."""
  height = width if layout == 'object' else width * 3 // 4
  if layout == 'object':
    # Square pixels: the spacing at unit depth is 1 / fx along both axes.
    spacing = 2 * HALF_FOV_TAN / width
    centers = object_cameras()
    args = (centers, -centers, 2.0, 6.0, spacing / np.sqrt(3), 'cone', False)
  else:
    # NDC: 2 / W across, 2 / H down; mip-NeRF's radius is their mean.
    spacing = 2 / width
    mean = 0.5 * (2 / width + 2 / height)
    zeros = np.zeros((1, 3))
    args = (zeros, zeros + 1, 0.0, 1.0, mean / np.sqrt(3), 'cylinder', True)
  out = grid_sizing.sizing_from_scene(
    *args,
    16,
    max_log2_table_size,
    cells_per_pixel=rule,
    pixel_spacing=spacing if rule else None,
  )
  depth = out['t_min'] if layout == 'object' else 1.0
  return {
    'layout': layout,
    'width': width,
    'height': height,
    'cells_per_pixel': rule,
    'max_resolution': out['max_resolution'],
    'log2_table_size': out['log2_table_size'],
    'cells_per_finest_pixel': spacing * depth / out['cell'],
  }


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--widths', default='96,128,160,192,256')
  parser.add_argument('--cells_per_pixel', default='none,2')
  parser.add_argument('--max_log2_table_size', type=int, default=15)
  args = parser.parse_args()
  rules = [
    None if r == 'none' else float(r) for r in args.cells_per_pixel.split(',')
  ]
  rows = [
    sizing(layout, int(w), rule, args.max_log2_table_size)
    for layout in ('object', 'forward')
    for w in args.widths.split(',')
    for rule in rules
  ]
  for r in rows:
    print(r)
  common.save_report(
    os.path.join(common.results_dir(BENCHMARK), f'{BENCHMARK}.json'),
    {'max_log2_table_size': args.max_log2_table_size, 'rows': rows},
  )


if __name__ == '__main__':
  main()
