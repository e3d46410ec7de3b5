"""A tiny analytic scene in Blender layout, ray traced in NumPy, for tests."""

import json
import os
import subprocess
import sys

import gin
import imageio.v3 as iio
import numpy as np
from PIL import Image

from nerfocus_jax import configs
from nerfocus_jax import datasets

CAMERA_ANGLE_X = 0.69
# The EXIF tag number of the orientation.
EXIF_ORIENTATION = 0x0112


def _look_at_c2w(position: np.ndarray) -> np.ndarray:
  """Camera-to-world looking at the origin (camera -z forward, +y up)."""
  back = position / np.linalg.norm(position)
  right = np.cross([0.0, 0.0, 1.0], back)
  right /= np.linalg.norm(right)
  up = np.cross(back, right)
  c2w = np.eye(4)
  c2w[:3, :3] = np.stack([right, up, back], 1)
  c2w[:3, 3] = position
  return c2w


def _render_sphere(c2w: np.ndarray, size: int):
  """RGBA image and z-depth of a textured unit sphere."""
  focal = 0.5 * size / np.tan(0.5 * CAMERA_ANGLE_X)
  x, y = np.meshgrid(
    np.arange(size) + 0.5, np.arange(size) + 0.5, indexing='xy'
  )
  dirs_cam = np.stack(
    [(x - size / 2) / focal, -(y - size / 2) / focal, -np.ones_like(x)], -1
  )
  dirs = dirs_cam @ c2w[:3, :3].T
  origin = c2w[:3, 3]
  # Solve |o + t d| = 1 for the nearest t (t is depth: d_cam.z = -1).
  a = np.sum(dirs**2, -1)
  b = 2 * np.sum(dirs * origin, -1)
  c = np.sum(origin**2) - 1.0
  disc = b**2 - 4 * a * c
  hit = disc > 0
  t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
  p = origin + t[..., None] * dirs
  rgb = 0.5 + 0.4 * np.sin(
    np.stack([3 * p[..., 0], 2 * p[..., 1], 4 * p[..., 2]], -1)
  )
  rgba = np.concatenate([rgb * hit[..., None], hit[..., None]], -1)
  depth = np.where(hit, t, 0.0)
  return rgba, depth.astype(np.float32)


def make_tiny_blender_scene(
  path: str, size: int = 16, n_train: int = 12, n_test: int = 2
) -> str:
  """Writes a small Blender-layout scene with defocus 'ground truth'.

  The defocus frames reuse the all-in-focus renders: they exercise the file
  format and the evaluation path, not the physics.

  Args:
    path: output folder.
    size: image width and height, pixels.
    n_train: number of training views.
    n_test: number of test (and val) views.

  Returns:
    path.
  """
  rng = np.random.default_rng(0)
  splits = {'train': n_train, 'val': n_test, 'test': n_test}
  for split, count in splits.items():
    os.makedirs(os.path.join(path, split), exist_ok=True)
    frames = []
    for i in range(count):
      theta = rng.uniform(0, 2 * np.pi)
      phi = rng.uniform(0.2, 1.2)
      pos = 4.0 * np.array(
        [np.cos(theta) * np.cos(phi), np.sin(theta) * np.cos(phi), np.sin(phi)]
      )
      c2w = _look_at_c2w(pos)
      rgba, depth = _render_sphere(c2w, size)
      name = f'r_{i}'
      iio.imwrite(
        os.path.join(path, split, name + '.png'),
        (rgba * 255).round().astype(np.uint8),
      )
      frame = {
        'file_path': f'./{split}/{name}',
        'transform_matrix': c2w.tolist(),
      }
      if split == 'test':
        os.makedirs(os.path.join(path, 'depth_test'), exist_ok=True)
        np.save(os.path.join(path, 'depth_test', name + '.npy'), depth)
        frame['depth_path'] = f'./depth_test/{name}'
      frames.append(frame)
    with open(os.path.join(path, f'transforms_{split}.json'), 'w') as f:
      json.dump({'camera_angle_x': CAMERA_ANGLE_X, 'frames': frames}, f)
    if split == 'test':
      os.makedirs(os.path.join(path, 'test_defocus'), exist_ok=True)
      defocus_frames = []
      for i, frame in enumerate(frames):
        src = os.path.join(path, 'test', f'r_{i}.png')
        dst = os.path.join(path, 'test_defocus', f'r_{i}_near.png')
        iio.imwrite(dst, iio.imread(src))
        defocus_frames.append(
          dict(
            frame,
            file_path=f'./test_defocus/r_{i}_near',
            lens={'aperture': 0.1, 'focus_distance': 3.0},
            test_index=i,
          )
        )
      with open(os.path.join(path, 'transforms_test_defocus.json'), 'w') as f:
        json.dump(
          {'camera_angle_x': CAMERA_ANGLE_X, 'frames': defocus_frames}, f
        )
  return path


def plain_config(data_dir, **kwargs):
  """A Config of data_dir without P-training (one sharp kernel).

  gin is cleared first: Config is configurable, so bindings that an
  earlier test in the same process parsed (Config.white_bkgd = False from
  backdrop.gin, say) would otherwise set its other fields.
  """
  gin.clear_config()
  kwargs.setdefault('blur_kernel_sizes', (1,))
  kwargs.setdefault('blur_kernel_probs', (1.0,))
  return configs.Config(data_dir=str(data_dir), **kwargs)


def load_split(loader, data_dir, split='test', **kwargs):
  """A split of data_dir read by the named loader, under plain_config."""
  return datasets.load_dataset(
    split, plain_config(data_dir, dataset_loader=loader, **kwargs)
  )


def gradient_image(width, height):
  """uint8 [height, width, 3] smooth and without symmetry: red grows to the
  right, green downwards, blue along the diagonal (JPEG keeps it within a
  few levels, and any turn or mirror of it differs)."""
  x, y = np.meshgrid(np.linspace(0, 1, width), np.linspace(0, 1, height))
  rgb = np.stack([0.1 + 0.8 * x, 0.1 + 0.8 * y, 0.5 + 0.3 * (x - y)], -1)
  return (rgb * 255).round().astype(np.uint8)


def write_tagged_jpeg(path, stored, orientation):
  """Writes uint8 [H, W, 3] pixels as stored in a JPEG whose EXIF
  orientation tag says how to turn them for display."""
  img = Image.fromarray(np.ascontiguousarray(stored))
  tags = img.getexif()
  tags[EXIF_ORIENTATION] = orientation
  img.save(path, 'JPEG', exif=tags, quality=100, subsampling=0)


def run_cli(script: str, *flags: str) -> subprocess.CompletedProcess:
  """Runs one of the repository's CLIs (train.py, eval.py, render.py) in a
  fresh CPU process with these flags; its stdout and stderr are kept."""
  return subprocess.run(
    [sys.executable, os.path.join(configs.REPO_DIR, script), *flags],
    capture_output=True,
    text=True,
    env=dict(os.environ, JAX_PLATFORMS='cpu'),
    timeout=600,
    check=False,
  )
