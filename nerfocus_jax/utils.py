"""Ray and batch pytrees, and small file helpers."""

import json
import os
from typing import Any
from typing import Union
import uuid

import flax
import jax
import numpy as np

Array = Union[np.ndarray, jax.Array]


@flax.struct.dataclass
class Rays:
  """A bundle of rays; every field has the same leading batch shape [...].

  Directions are not normalised: in camera space a pixel's direction is
  ((x - cx) / fx, -(y - cy) / fy, -1), so the ray parameter t is the depth
  along the optical axis (docs/conventions.md). In NDC the same holds for
  the NDC ray parameter; lens values stay metric and are converted internally.

  Attributes:
    origins: [..., 3] ray origins, world units.
    directions: [..., 3] unnormalised ray directions.
    viewdirs: [..., 3] unit view directions (for the view-dependent colour).
    radii: [..., 1] pixel-footprint cone radius at t = 1 (mip-NeRF).
    near: [..., 1] near bound on t.
    far: [..., 1] far bound on t.
    aperture: [..., 1] thin-lens aperture diameter A, world units (0: pinhole).
    focus_dist: [..., 1] focus distance l along the optical axis, world units.
    ndc_near: [..., 1] metric near plane of the NDC warp, 0 when not in NDC.
    ndc_focal: [..., 1] NDC lateral scale 2 f / W per metric unit at unit
      depth, 0 when not in NDC.
  """

  origins: Any
  directions: Any
  viewdirs: Any
  radii: Any
  near: Any
  far: Any
  aperture: Any
  focus_dist: Any
  ndc_near: Any
  ndc_focal: Any


@flax.struct.dataclass
class Batch:
  """A training batch: rays and their target colours.

  Attributes:
    rays: a Rays with batch shape [batch_size].
    rgb: [batch_size, 3] target colours, or None.
  """

  rays: Rays
  rgb: Any = None


def rays_reshape(rays: Rays, shape: tuple[int, ...]) -> Rays:
  """Reshapes every field of rays to shape + (trailing dim,)."""
  return jax.tree.map(lambda x: x.reshape(shape + x.shape[-1:]), rays)


def load_json(path: str) -> Any:
  """Loads a JSON file, with a one-line error naming it on failure."""
  if not os.path.isfile(path):
    raise FileNotFoundError(f'{path}: file not found')
  try:
    with open(path) as f:
      return json.load(f)
  except json.JSONDecodeError as e:
    raise ValueError(
      f'{path}: malformed JSON ({e.msg}, line {e.lineno})'
    ) from e


def save_json(path: str, data: Any):
  """Writes data as indented JSON, atomically (write then rename).

  Each call writes its own temporary file beside path, so writers racing on
  one path (the processes of a multi-host run, eval.py beside train.py)
  never rename each other's file away; the last complete write wins.
  """
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  # A unique name, created with the umask's permissions (tempfile.mkstemp
  # would make every record owner-only).
  tmp = f'{path}.{uuid.uuid4().hex}.tmp'
  try:
    with open(tmp, 'x') as f:
      json.dump(data, f, indent=2)
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.remove(tmp)
    raise
