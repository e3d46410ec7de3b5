"""Rendering a trained field: the jitted render function and whole images.

create_render_fn jits one deterministic render of a chunk of rays;
render_image renders rays of any batch shape through it in fixed-size
chunks (one compiled shape, bounded memory), over a device mesh, and
optionally as the mean of sub-aperture cones (split_rays_aperture,
Config.render_subapertures). eval.py, render.py, the viewer and train.py's
eval image all render through here.
"""

from collections.abc import Callable
import functools
from typing import Any
from typing import Optional

import jax
from jax.experimental import multihost_utils
import jax.numpy as jnp
import numpy as np

from nerfocus_jax import configs
from nerfocus_jax import exposure
from nerfocus_jax import learned_focus
from nerfocus_jax import lens
from nerfocus_jax import models
from nerfocus_jax import parallel
from nerfocus_jax import utils


def split_rays_aperture(
  rng: Optional[jax.Array], rays: utils.Rays, num_sub: int
) -> utils.Rays:
  """Each ray as num_sub sub-aperture rays (lens.split_aperture).

  Args:
    rng: a PRNG key for the sub-apertures' rotation, or None.
    rays: a Rays with batch shape [...] (metric, not NDC).
    num_sub: sub-apertures per ray, static.

  Returns:
    a Rays with batch shape [..., num_sub]; fields other than the origins,
    directions, view directions and aperture are repeated.
  """
  origins, directions, aperture = lens.split_aperture(
    rng, rays.origins, rays.directions, rays.aperture, rays.focus_dist, num_sub
  )

  def repeat(x):
    return jnp.broadcast_to(
      x[..., None, :], (*x.shape[:-1], num_sub, x.shape[-1])
    )

  return jax.tree.map(repeat, rays).replace(
    origins=origins,
    directions=directions,
    viewdirs=directions / jnp.linalg.norm(directions, axis=-1, keepdims=True),
    aperture=aperture,
  )


# One compile per sub-aperture count, shared by every render_image call.
_split_rays_jit = jax.jit(split_rays_aperture, static_argnums=2)


def create_render_fn(model: models.Model, config: configs.Config) -> Callable:
  """A jitted deterministic renderer of a chunk of rays at radius scale 1.

  Args:
    model: the Model.
    config: the run configuration (disable_jit).

  Returns:
    render_fn(params, rays) -> dict of the finest level's 'rgb' [C, 3],
    'depth' [C] and 'acc' [C].
  """

  def render_fn(params, rays):
    model_params, _ = learned_focus.split_params(params)
    # Novel views show the field itself: no per-image colour correction.
    model_params, _ = exposure.split_params(model_params)
    out = model.apply({'params': model_params}, None, rays, jnp.ones((1, 1)))
    out = out[-1]
    return {'rgb': out['rgb'], 'depth': out['depth'], 'acc': out['acc']}

  if config.disable_jit:
    return render_fn
  return jax.jit(render_fn)


def _pad_slice(x: np.ndarray, start: int, stop: int, size: int) -> np.ndarray:
  """x[start:stop], padded to size rows by repeating the last row."""
  x = x[start:stop]
  if x.shape[0] < size:
    x = np.pad(x, ((0, size - x.shape[0]), (0, 0)), mode='edge')
  return x


def _render_chunk(
  render_fn: Callable,
  params: Any,
  chunk: utils.Rays,
  mesh: Optional[Any],
  num_sub: int,
  rng: Optional[jax.Array],
) -> dict[str, np.ndarray]:
  """Renders one padded chunk [C] of rays (each the mean of num_sub cones).

  Returns:
    each output [C, ...] as numpy, gathered from every process.
  """
  pixels = chunk.origins.shape[0]
  if num_sub > 1:
    split = _split_rays_jit(rng, chunk, num_sub)
    chunk = utils.rays_reshape(split, (pixels * num_sub,))
  if mesh is not None:
    chunk = parallel.shard_batch(mesh, chunk)
  out = render_fn(params, chunk)
  if jax.process_count() > 1:
    # Each process holds only its devices' rays: gather the whole chunk.
    out = multihost_utils.process_allgather(out, tiled=True)
  out = {k: np.asarray(v) for k, v in out.items()}
  if num_sub > 1:
    out = {
      k: v.reshape(pixels, num_sub, *v.shape[1:]).mean(axis=1)
      for k, v in out.items()
    }
  return out


def render_image(
  render_fn: Callable,
  params: Any,
  rays: utils.Rays,
  chunk_size: int,
  progress: Optional[Callable[[int, int], None]] = None,
  mesh: Optional[Any] = None,
  num_sub: int = 1,
  rng: Optional[jax.Array] = None,
) -> dict[str, np.ndarray]:
  """Renders rays of any batch shape in fixed-size chunks.

  The last chunk is padded to chunk_size so one compiled shape serves every
  chunk; rendering memory is set by chunk_size alone. With a mesh, each
  chunk is split over its devices (chunk_size is rounded up to a multiple
  of the device count), so N devices render N times the rays per call.

  With num_sub > 1 every ray is rendered as num_sub sub-aperture rays
  (split_rays_aperture) and each output is their mean: brute-force
  aperture sampling of a defocus render (Config.render_subapertures). A
  call then renders chunk_size // num_sub rays' sub-rays, about chunk_size
  rays. The rings' turns come from rng folded with the chunk's start, so
  the same rng gives every frame of a size the same pattern (no flicker
  in a video).

  Args:
    render_fn: from create_render_fn.
    params: model parameters (replicated over the mesh, if any).
    rays: a Rays with batch shape [...] (e.g. [H, W]); metric when
      num_sub > 1.
    chunk_size: rays per call.
    progress: optional callback(done, total).
    mesh: an optional parallel.make_mesh() mesh.
    num_sub: sub-aperture rays per ray (>= 1); 1 renders the rays as given.
    rng: PRNG key of the sub-apertures' turns (num_sub > 1); None: key 0.

  Returns:
    'rgb' [..., 3], 'depth' [...] and 'acc' [...] as numpy arrays.
  """
  if num_sub < 1:
    raise ValueError(f'num_sub must be >= 1, got {num_sub}')
  if num_sub > 1 and rng is None:
    rng = jax.random.PRNGKey(0)
  pixels = max(1, chunk_size // num_sub)
  if mesh is not None:
    pixels = parallel.round_up_chunk(pixels, mesh)
  batch_shape = rays.origins.shape[:-1]
  flat = jax.tree.map(lambda x: np.asarray(x).reshape(-1, x.shape[-1]), rays)
  total = flat.origins.shape[0]
  chunks = []
  for start in range(0, total, pixels):
    stop = min(start + pixels, total)
    n = stop - start
    chunk = jax.tree.map(
      functools.partial(_pad_slice, start=start, stop=stop, size=pixels),
      flat,
    )
    chunk_rng = None if num_sub == 1 else jax.random.fold_in(rng, start)
    out = _render_chunk(render_fn, params, chunk, mesh, num_sub, chunk_rng)
    chunks.append({k: v[:n] for k, v in out.items()})
    if progress is not None:
      progress(stop, total)
  result = {}
  for key in chunks[0]:
    value = np.concatenate([c[key] for c in chunks], axis=0)
    result[key] = value.reshape(batch_shape + value.shape[1:])
  return result
