"""Copies a scene, varying the exposure and white balance of its train photos.

A stand-in for a phone capture whose photos differ in exposure and white
balance, made without re-rendering: each training image gets its own
exposure gain 2^s, s ~ U(-max_stops, max_stops), and per-channel white
balance gains ~ U(1 - wb, 1 + wb), applied in linear light (sRGB decode,
multiply, clip to [0, 1], encode). Test and val images, the defocus ground
truth and every pose file are copied unchanged, so a model is still scored
against the original appearance.

Layouts: Blender (transforms_train.json: the train/ frames change) and LLFF
(poses_bounds.npy: the images whose sorted index i has i % llffhold != 0
change, in images/ and any images_N/ copy). The draws are written to
OUT/exposure_variation.json (an extra file loaders ignore).

NumPy and imageio only:

  python tools/vary_exposure.py --src data/validation/forward_3 \
      --out /tmp/forward_3_exposure [--seed 0] [--max_stops 0.7] [--wb 0.15]
"""

import argparse
import json
import os
import re
import shutil
from typing import Any

import imageio.v3 as iio
import numpy as np

RECORD_FILE = 'exposure_variation.json'
IMAGE_EXTENSIONS = ('.png', '.jpg', '.jpeg')


def srgb_to_linear(srgb: np.ndarray) -> np.ndarray:
  """The sRGB decoding curve (IEC 61966-2-1) of values in [0, 1]."""
  return np.where(
    srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4
  )


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
  """The sRGB encoding curve of linear values in [0, 1]."""
  return np.where(
    linear <= 0.0031308,
    12.92 * linear,
    1.055 * np.maximum(linear, 0.0031308) ** (1 / 2.4) - 0.055,
  )


def apply_gains(img: np.ndarray, gains: np.ndarray) -> np.ndarray:
  """An integer image with its colour channels scaled in linear light.

  Args:
    img: [H, W, C] uint8 or uint16 image, C = 3 or 4 (alpha is kept).
    gains: [3] linear gains of R, G, B.

  Returns:
    [H, W, C] image of img's dtype.
  """
  top = np.iinfo(img.dtype).max
  rgb = img[..., :3].astype(np.float64) / top
  linear = np.clip(srgb_to_linear(rgb) * gains, 0.0, 1.0)
  out = img.copy()
  out[..., :3] = np.round(linear_to_srgb(linear) * top).astype(img.dtype)
  return out


def draw_gains(
  rng: np.random.Generator, num: int, max_stops: float, wb: float
) -> tuple[np.ndarray, np.ndarray]:
  """Draws num exposures (stops) and white balances ([num, 3] gains)."""
  stops = rng.uniform(-max_stops, max_stops, num)
  balance = rng.uniform(1.0 - wb, 1.0 + wb, (num, 3))
  return stops, balance


def _list_images(folder: str) -> list[str]:
  """Sorted image names in folder (the LLFF loader's order)."""
  return sorted(
    f
    for f in os.listdir(folder)
    if f.lower().endswith(IMAGE_EXTENSIONS) and not f.startswith('.')
  )


def training_images(scene: str, llffhold: int) -> list[str]:
  """Paths, relative to scene, of the training images to vary.

  Each training photo once per image folder it appears in; in LLFF the
  images/ and images_N/ copies of one photo are listed side by side so
  they get the same draw (see vary_scene).
  """
  train_json = os.path.join(scene, 'transforms_train.json')
  if os.path.isfile(train_json):
    with open(train_json) as f:
      frames = json.load(f)['frames']
    paths = []
    for frame in frames:
      stem = os.path.normpath(frame['file_path'])
      # The NeRF synthetic layout leaves the extension out.
      path = stem if os.path.splitext(stem)[1] else stem + '.png'
      if not os.path.isfile(os.path.join(scene, path)):
        raise FileNotFoundError(f'{scene}: no image {path}')
      paths.append(path)
    return paths
  if not os.path.isfile(os.path.join(scene, 'poses_bounds.npy')):
    raise ValueError(
      f'{scene}: neither transforms_train.json nor poses_bounds.npy'
    )
  folders = sorted(
    d for d in os.listdir(scene) if re.fullmatch(r'images(_\d+)?', d)
  )
  names = _list_images(os.path.join(scene, 'images'))
  train = [n for i, n in enumerate(names) if i % llffhold != 0]
  paths = []
  for name in train:
    stem = os.path.splitext(name)[0]
    for d in folders:
      paths.extend(
        os.path.join(d, n)
        for n in _list_images(os.path.join(scene, d))
        if os.path.splitext(n)[0] == stem
      )
  return paths


def _photo_key(path: str) -> str:
  """The photo a path shows (its name without folder and extension)."""
  return os.path.splitext(os.path.basename(path))[0]


def vary_scene(
  src: str,
  out: str,
  seed: int = 0,
  max_stops: float = 0.7,
  wb: float = 0.15,
  llffhold: int = 8,
) -> dict[str, Any]:
  """Copies src to out and varies its training images' exposure.

  Args:
    src: the scene folder (Blender or LLFF layout).
    out: where the copy goes (must not exist).
    seed: seed of the draws.
    max_stops: exposures are drawn from U(-max_stops, max_stops) stops.
    wb: white-balance gains are drawn from U(1 - wb, 1 + wb) per channel.
    llffhold: the LLFF holdout (Config.llffhold) that defines the test set.

  Returns:
    The record written to out/RECORD_FILE: {'seed', 'max_stops', 'wb',
    'images': [{'path', 'stops', 'white_balance', 'gains'}]}.
  """
  if os.path.exists(out):
    raise FileExistsError(f'{out} exists: give a new --out')
  shutil.copytree(src, out)
  paths = training_images(out, llffhold)
  photos = sorted({_photo_key(p) for p in paths})
  stops, balance = draw_gains(
    np.random.default_rng(seed), len(photos), max_stops, wb
  )
  gains = {
    k: 2.0**s * b for k, s, b in zip(photos, stops, balance, strict=True)
  }
  images = []
  for path in paths:
    full = os.path.join(out, path)
    photo = photos.index(_photo_key(path))
    iio.imwrite(full, apply_gains(iio.imread(full), gains[_photo_key(path)]))
    images.append(
      {
        'path': path,
        'stops': float(stops[photo]),
        'white_balance': balance[photo].tolist(),
        'gains': gains[_photo_key(path)].tolist(),
      }
    )
  record = {'seed': seed, 'max_stops': max_stops, 'wb': wb, 'images': images}
  with open(os.path.join(out, RECORD_FILE), 'w') as f:
    json.dump(record, f, indent=2)
  return record


def main():
  """Parses the flags and writes the varied copy."""
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--src', required=True, help='scene folder')
  parser.add_argument('--out', required=True, help='new scene folder')
  parser.add_argument('--seed', type=int, default=0)
  parser.add_argument('--max_stops', type=float, default=0.7)
  parser.add_argument('--wb', type=float, default=0.15)
  parser.add_argument('--llffhold', type=int, default=8)
  args = parser.parse_args()
  record = vary_scene(
    args.src, args.out, args.seed, args.max_stops, args.wb, args.llffhold
  )
  stops = [r['stops'] for r in record['images']]
  print(
    f'{args.out}: {len(record["images"])} training images varied, '
    f'{min(stops):+.2f} to {max(stops):+.2f} stops (record in '
    f'{os.path.join(args.out, RECORD_FILE)})'
  )


if __name__ == '__main__':
  main()
