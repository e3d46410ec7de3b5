"""Scene loaders, one module per layout, and the defocus ground truth.

Conventions and file layouts are fixed by docs/conventions.md. base.py
holds what every layout shares (DataError, image I/O, make_rays, Dataset,
DefocusSet); capture.py what the two capture layouts share (per-image
cameras, the hold-out split, bounds, render path); blender.py, llff.py,
transforms.py (nerfstudio / instant-ngp transforms.json) and colmap.py
(COLMAP sparse models) hold one layout each. Every problem with
the files on disk raises DataError with a one-line message naming the file
and the problem.
"""

from collections.abc import Sequence
import json
from typing import Any
from typing import Optional

from nerfocus_jax.datasets import base
from nerfocus_jax.datasets import blender
from nerfocus_jax.datasets import colmap
from nerfocus_jax.datasets import llff
from nerfocus_jax.datasets import transforms

# The names other code uses, re-exported so that `datasets.X` keeps working
# for every X of the former single-module datasets.py.
DataError = base.DataError
Dataset = base.Dataset
DefocusSet = base.DefocusSet
IMAGE_EXTENSIONS = base.IMAGE_EXTENSIONS
NDC_NEAR = base.NDC_NEAR
SPLITS = base.SPLITS
make_rays = base.make_rays
Blender = blender.Blender
LLFF = llff.LLFF
LLFF_BOUND_FACTOR = llff.LLFF_BOUND_FACTOR
LLFF_LENS_FILE = llff.LLFF_LENS_FILE
Transforms = transforms.Transforms
Colmap = colmap.Colmap

DATASETS: dict[str, type[Dataset]] = {
  'blender': Blender,
  'llff': LLFF,
  'transforms': Transforms,
  'colmap': Colmap,
}


def _loader(config: Any) -> type[Dataset]:
  if config.dataset_loader not in DATASETS:
    raise ValueError(
      f'unknown dataset_loader {config.dataset_loader!r}; expected one of '
      f'{sorted(DATASETS)}'
    )
  return DATASETS[config.dataset_loader]


def load_dataset(
  split: str,
  config: Any,
  image_shard: Optional[tuple[Sequence[int], int]] = None,
) -> Dataset:
  """Loads one split of the scene at config.data_dir.

  Args:
    split: 'train', 'val' or 'test'.
    config: a configs.Config (dataset_loader, data_dir, white_bkgd, factor,
      llffhold, use_ndc, near, far, blur_kernel_sizes, blur_kernel_shape).
    image_shard: optional (blocks, num_blocks): read only the images i with
      i % num_blocks in blocks (see Dataset).

  Returns:
    The Dataset.

  Raises:
    DataError: a scene file is missing or malformed.
  """
  return _loader(config)(split, config, image_shard)


def load_defocus(config: Any) -> Optional[DefocusSet]:
  """Loads the scene's defocus ground truth, or None if it has none.

  Args:
    config: a configs.Config.

  Returns:
    The DefocusSet, lens values and rays in scaled scene units, or None.

  Raises:
    DataError: the defocus file or its images are missing or malformed.
  """
  return _loader(config).load_defocus(config)


def describe(dataset: Dataset) -> str:
  """A one-line summary of a dataset, for logs."""
  return json.dumps(
    {
      'split': dataset.split,
      'images': int(dataset.size),
      'size': [int(dataset.height), int(dataset.width)],
      'focal': round(dataset.focal, 3),
      'near': dataset.near,
      'far': dataset.far,
      'ndc': dataset.use_ndc,
      'scene_scale': dataset.scene_scale,
    }
  )
