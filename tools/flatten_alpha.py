"""Copies a Blender-layout scene with its alpha flattened into the photos.

A stand-in for photos of an object in front of a plain backdrop: every
RGBA image (train, val, test, the defocus ground truth) is composited over
white as the Blender loader does with Config.white_bkgd (rgb a + 1 - a,
in the stored sRGB values) and written back as opaque RGB, so a model
trained on the copy with Config.white_bkgd = False has to make the
backdrop itself, as it would from a camera's photos. Poses, depth files
and every JSON file are copied unchanged; scene_info.json records
"alpha_flattened": "white".

NumPy and imageio only:

  python tools/flatten_alpha.py --src data/validation/object_1 \
      --out /tmp/object_1_backdrop
"""

import argparse
import json
import os
import shutil

import imageio.v3 as iio
import numpy as np

INFO_FILE = 'scene_info.json'


def flatten(rgba: np.ndarray) -> np.ndarray:
  """uint8 [H, W, 4] composited over white -> uint8 [H, W, 3] (RGB as is)."""
  if rgba.ndim != 3 or rgba.shape[-1] not in (3, 4):
    raise ValueError(f'expected an RGB or RGBA image, got shape {rgba.shape}')
  if rgba.shape[-1] == 3:
    return rgba
  x = rgba.astype(np.float64) / 255
  rgb = x[..., :3] * x[..., 3:] + (1 - x[..., 3:])
  return np.round(rgb * 255).astype(np.uint8)


def flatten_scene(src: str, out: str) -> int:
  """Copies src to out with every PNG flattened; returns how many were.

  Raises:
    FileNotFoundError: src has no scene_info.json.
    FileExistsError: out exists.
  """
  if not os.path.isfile(os.path.join(src, INFO_FILE)):
    raise FileNotFoundError(f'{src}: no {INFO_FILE} (not a generated scene)')
  if os.path.exists(out):
    raise FileExistsError(f'{out} exists: pick another folder')
  shutil.copytree(src, out)
  count = 0
  for root, _, files in os.walk(out):
    for name in sorted(files):
      if name.lower().endswith('.png'):
        path = os.path.join(root, name)
        image = iio.imread(path)
        if image.ndim == 3 and image.shape[-1] == 4:
          iio.imwrite(path, flatten(image))
          count += 1
  info_path = os.path.join(out, INFO_FILE)
  with open(info_path) as f:
    info = json.load(f)
  info['alpha_flattened'] = 'white'
  with open(info_path, 'w') as f:
    json.dump(info, f, indent=1)
  return count


def main():
  """The command line: --src, --out."""
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--src', required=True, help='Blender-layout scene')
  parser.add_argument('--out', required=True, help='output folder (new)')
  args = parser.parse_args()
  try:
    count = flatten_scene(args.src, args.out)
  except (FileNotFoundError, FileExistsError) as e:
    raise SystemExit(str(e)) from None
  print(f'{args.out}: {count} images flattened over white')


if __name__ == '__main__':
  main()
