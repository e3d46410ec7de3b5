"""Losses, the optimiser, the jitted P-training step and the render function."""

from collections.abc import Callable
from collections.abc import Sequence
import functools
import os
import sys
from typing import Any
from typing import Optional

import flax
from flax.training import train_state
import gin
import jax
from jax.experimental import multihost_utils
import jax.numpy as jnp
import numpy as np
import optax

from nerfocus_jax import blur
from nerfocus_jax import configs
from nerfocus_jax import grid
from nerfocus_jax import image
from nerfocus_jax import learned_focus
from nerfocus_jax import lens
from nerfocus_jax import math
from nerfocus_jax import models
from nerfocus_jax import parallel
from nerfocus_jax import utils


@flax.struct.dataclass
class TrainData:
  """Device-resident training data for the jitted step.

  Attributes:
    rays: a Rays with batch shape [P] (every training pixel, flattened).
    images: [K, P, 3] the target colours under each of the K blur kernels.
    radius_scales: [K] cone-radius factor of each kernel.
    kernel_logits: [K] log-probabilities of the kernels.
    image_ids: [P] int32 index of each pixel's image in the training split,
      with Config.learn_focus; else None.
    weights: [K, P] bool loss weights: pixel p trains under kernel k where
      True (mask_loss_weights), for a dataset with masks; else None (every
      pixel trains, at no extra cost).
  """

  rays: utils.Rays
  images: jax.Array
  radius_scales: jax.Array
  kernel_logits: jax.Array
  image_ids: Optional[jax.Array] = None
  weights: Optional[jax.Array] = None


def probs_to_logits(probs: Any, xp: Any = np) -> Any:
  """[K] kernel probabilities -> logits (xp: numpy or jax.numpy).

  Zero probabilities get a very negative finite logit: never drawn, no NaN.
  """
  return xp.where(probs > 0, xp.log(xp.maximum(probs, 1e-30)), -1e30)


# A mask value at or above this marks a pixel to train on: masks are meant
# to be binary, and anti-aliased edges, JPEG noise and area downsampling
# round to the nearer side.
MASK_THRESHOLD = 0.5
# Under a blur kernel a pixel trains only where at most this fraction of the
# kernel's weight around it falls on ignored pixels (so at most 0.1% of its
# blurred target colour can come from them).
MASK_BLUR_TOL = 1e-3


def mask_loss_weights(
  masks: np.ndarray, sizes: Sequence[int], shape: str = 'gaussian'
) -> np.ndarray:
  """Which pixels train under each kernel of the bank, given the masks.

  A pixel is valid where its mask is >= MASK_THRESHOLD (1 = train on it,
  0 = ignore it). A blurred target mixes every pixel under the kernel, so
  under kernel k pixel p trains only if the valid indicator blurred with
  that kernel (blur.blur_image_stack, borders reflected as the images')
  is >= 1 - MASK_BLUR_TOL at p: the kernel's support around p lies inside
  the valid region, up to taps that carry at most 0.1% of its weight in
  all. Kernel size 1 keeps exactly the valid pixels.

  Args:
    masks: [N, H, W] float mask values in [0, 1].
    sizes: [K] odd kernel sizes of the bank, pixels.
    shape: 'gaussian' or 'disk', the bank's kernel shape.

  Returns:
    [K, N, H, W] bool: True where the pixel trains under the kernel.
  """
  masks = np.asarray(masks)
  if masks.ndim != 3:
    raise ValueError(f'masks must be [N, H, W], got shape {masks.shape}')
  valid = (masks >= MASK_THRESHOLD).astype(np.float32)[..., None]
  blurred = blur.blur_image_stack(valid, sizes, shape)[..., 0]
  return blurred >= 1.0 - MASK_BLUR_TOL


def make_train_data(dataset: Any, config: configs.Config) -> TrainData:
  """Flattens a training Dataset into TrainData (host arrays).

  Args:
    dataset: a datasets.Dataset of the train split, with blurred_images
      [K, N, H, W, 3], kernel_variances [K] and, optionally, masks
      [N, H, W] (then weights come from mask_loss_weights).
    config: supplies blur_kernel_probs and learn_focus.

  Returns:
    TrainData of numpy arrays (put it on the device with jax.device_put).
  """
  rays = jax.tree.map(lambda x: x.reshape(-1, x.shape[-1]), dataset.rays)
  k = dataset.blurred_images.shape[0]
  images = dataset.blurred_images.reshape(k, -1, 3)
  logits = probs_to_logits(np.asarray(config.blur_kernel_probs, np.float64))
  scales = np.asarray(
    lens.radius_scale_from_kernel_variance(dataset.kernel_variances)
  )
  image_ids = None
  if config.learn_focus:
    pixels = dataset.height * dataset.width
    image_ids = np.repeat(np.asarray(dataset.image_indices, np.int32), pixels)
  weights = None
  masks = getattr(dataset, 'masks', None)
  if masks is not None:
    masks = np.asarray(masks)
    if masks.shape != dataset.blurred_images.shape[1:4]:
      raise ValueError(
        f'masks have shape {masks.shape}, the images '
        f'{dataset.blurred_images.shape[1:4]}'
      )
    weights = mask_loss_weights(
      masks, dataset.blur_kernel_sizes, dataset.blur_kernel_shape
    ).reshape(k, -1)
  return TrainData(
    rays=rays,
    images=images,
    radius_scales=scales.astype(np.float32),
    kernel_logits=logits.astype(np.float32),
    image_ids=image_ids,
    weights=weights,
  )


@flax.struct.dataclass
class ShardedTrainData:
  """TrainData split over the devices, and how to sample it.

  Attributes:
    data: TrainData whose pixel axis is split over the mesh's 'data' axis:
      block d (of D devices) holds the pixels of the split's images d, d + D,
      ... padded to one block length.
    valid: [D] number of real (unpadded) pixels in each block (host).
  """

  data: TrainData
  valid: np.ndarray = flax.struct.field(pytree_node=False)


def sharded_image_blocks(mesh: Any) -> tuple[list[int], int]:
  """The image_shard argument for loading this process's training images."""
  return parallel.local_blocks(mesh), int(mesh.devices.size)


def make_sharded_train_data(
  dataset: Any, config: configs.Config, mesh: Any
) -> ShardedTrainData:
  """Builds this process's blocks of the sharded training data.

  Args:
    dataset: the train split loaded with image_shard =
      sharded_image_blocks(mesh) (or every image).
    config: supplies blur_kernel_probs and learn_focus.
    mesh: the 'data' mesh.

  Returns:
    ShardedTrainData with global device arrays.
  """
  host = make_train_data(dataset, config)
  num_blocks = int(mesh.devices.size)
  pixels = dataset.height * dataset.width
  per_block = -(-dataset.num_split_images // num_blocks) * pixels
  image_block = np.asarray(dataset.image_indices) % num_blocks
  ray_blocks, image_blocks, id_blocks, weight_blocks = {}, {}, {}, {}
  for d in parallel.local_blocks(mesh):
    mine = np.flatnonzero(image_block == d)
    if mine.size == 0:
      raise ValueError(
        f'device {d} of {num_blocks} has no training image: load the train '
        'split with image_shard=sharded_image_blocks(mesh)'
      )
    pix = (mine[:, None] * pixels + np.arange(pixels)).reshape(-1)
    # Padding repeats the block's first pixel; it is never sampled.
    pix = np.concatenate([pix, np.full(per_block - pix.size, pix[0])])
    ray_blocks[d] = jax.tree.map(lambda x, p=pix: x[p], host.rays)
    image_blocks[d] = host.images[:, pix]
    if host.image_ids is not None:
      id_blocks[d] = host.image_ids[pix]
    if host.weights is not None:
      weight_blocks[d] = host.weights[:, pix]
  rays = jax.tree.map(
    lambda *leaves: parallel.assemble_blocks(
      mesh, dict(zip(ray_blocks, leaves, strict=True))
    ),
    *ray_blocks.values(),
  )
  images = parallel.assemble_blocks(mesh, image_blocks, axis=1)
  valid = (
    np.array(
      [
        len(range(d, dataset.num_split_images, num_blocks))
        for d in range(num_blocks)
      ]
    )
    * pixels
  )
  small = parallel.replicate(mesh, (host.radius_scales, host.kernel_logits))
  image_ids = None
  if id_blocks:
    image_ids = parallel.assemble_blocks(mesh, id_blocks)
  weights = None
  if weight_blocks:
    weights = parallel.assemble_blocks(mesh, weight_blocks, axis=1)
  return ShardedTrainData(
    data=TrainData(
      rays=rays,
      images=images,
      radius_scales=small[0],
      kernel_logits=small[1],
      image_ids=image_ids,
      weights=weights,
    ),
    valid=valid,
  )


def sample_sharded_indices(
  sharded: ShardedTrainData, mesh: Any, seed: int, step: int, batch_size: int
) -> jax.Array:
  """One step's batch: batch_size / D block-local pixel indices per device.

  Each device's draw depends on (seed, step, device position) only, so the
  batch is the same whichever process draws it and however many processes
  share the devices.

  Returns:
    [batch_size] int32 split over 'data'.
  """
  per_device = batch_size // int(mesh.devices.size)
  blocks = {
    d: np.random.default_rng([seed, step, d]).integers(
      0, sharded.valid[d], per_device, np.int32
    )
    for d in parallel.local_blocks(mesh)
  }
  return parallel.assemble_blocks(mesh, blocks)


def kernel_logits_at(
  step: jax.Array, config: configs.Config, logits: jax.Array
) -> jax.Array:
  """The blur kernels' log-probabilities at a step, annealed if configured.

  Args:
    step: the (traced) step number.
    config: blur_kernel_probs, blur_kernel_probs_final, blur_anneal_start,
      max_steps.
    logits: [K] the log-probabilities without an anneal.

  Returns:
    [K] logits; probabilities move linearly from blur_kernel_probs at step
    blur_anneal_start * max_steps to blur_kernel_probs_final at max_steps.
  """
  if config.blur_kernel_probs_final is None:
    return logits
  start = jnp.asarray(config.blur_kernel_probs, jnp.float32)
  final = jnp.asarray(config.blur_kernel_probs_final, jnp.float32)
  begin = config.blur_anneal_start * config.max_steps
  frac = (step - begin) / max(config.max_steps - begin, 1.0)
  probs = start + (final - start) * jnp.clip(frac, 0.0, 1.0)
  return probs_to_logits(probs, jnp)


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


def lossfun_mse(
  rgb: jax.Array, target: jax.Array, weights: Optional[jax.Array] = None
) -> jax.Array:
  """Mean squared error over rays and channels, optionally weighted per ray.

  Args:
    rgb: [..., 3] rendered colours.
    target: [..., 3] target colours.
    weights: optional [...] per-ray loss weights (bool or float >= 0); None:
      every ray counts once.

  Returns:
    The scalar mean over rays and channels of the squared error; with
    weights, sum(w * e) / max(sum(w), eps) with e the channel mean of a
    ray's squared error. Weight-0 rays get exactly zero gradient: their
    targets are replaced by 0 first, so even non-finite ones cannot leak in.
  """
  if weights is None:
    return jnp.mean((rgb - target) ** 2)
  weights = weights.astype(rgb.dtype)
  target = jnp.where(weights[..., None] > 0, target, 0.0)
  err = jnp.mean((rgb - target) ** 2, axis=-1)
  # A batch without any weighted ray has loss 0 (and zero gradient), not 0/0.
  total = jnp.maximum(jnp.sum(weights), jnp.finfo(jnp.float32).eps)
  return jnp.sum(weights * err) / total


def create_optimizer(
  config: configs.Config,
) -> tuple[optax.GradientTransformation, Callable[[Any], jax.Array]]:
  """Adam with mip-NeRF's warm-up and log-linear decay, and clipping.

  Args:
    config: the run configuration.

  Returns:
    The optax transformation and the learning-rate schedule.
  """
  lr_fn = functools.partial(
    math.learning_rate_decay,
    lr_init=config.lr_init,
    lr_final=config.lr_final,
    max_steps=config.max_steps,
    lr_delay_steps=config.lr_delay_steps,
    lr_delay_mult=config.lr_delay_mult,
  )
  chain = []
  if config.grad_max_val > 0:
    chain.append(optax.clip(config.grad_max_val))
  if config.grad_max_norm > 0:
    chain.append(optax.clip_by_global_norm(config.grad_max_norm))
  chain.append(
    optax.adam(
      learning_rate=lr_fn,
      b1=config.adam_beta1,
      b2=config.adam_beta2,
      eps=config.adam_eps,
    )
  )
  return optax.chain(*chain), lr_fn


# Where train.py records the scene-sized grid (train_dir/GRID_SIZING_FILE).
GRID_SIZING_FILE = 'grid_sizing.json'
# The Grid settings that configure_grid binds.
GRID_SIZED_KEYS = (
  'box_center',
  'box_half_size',
  'max_resolution',
  'log2_table_size',
)


def _gin_value(key: str, default: Any) -> Any:
  """A gin binding's value, or default where it is not bound."""
  try:
    return gin.query_parameter(key)
  except ValueError:
    return default


def configure_grid(
  config: configs.Config, dataset: Any, write: bool = False
) -> Optional[dict[str, Any]]:
  """Sizes Model.encoding = 'grid' by the scene; binds the values in gin.

  Call before the model is built. train.py computes the sizing from the
  training split (grid.sizing_from_scene states the rule), writes it to
  TRAIN_DIR/GRID_SIZING_FILE and binds Grid.box_center, box_half_size,
  max_resolution and log2_table_size, so config.gin records them; every
  later process of the run (resume, eval.py, render.py) reads that file, so
  they all build the same grid whatever split they load. Nothing happens
  for other encodings or with Grid.scene_sized = False.

  Args:
    config: the run configuration (train_dir, use_ndc).
    dataset: the training split when write, else any split (unused then).
    write: compute and record the sizing (train.py's process 0; other
      processes of a multi-host run receive process 0's values).

  Returns:
    The sizing dict bound, or None.

  Raises:
    ConfigError: not write and the run directory holds no sizing.
  """
  if _gin_value('Model.encoding', 'ipe') != 'grid':
    return None
  if not _gin_value('Grid.scene_sized', True):
    return None
  path = os.path.join(config.train_dir, GRID_SIZING_FILE)
  if os.path.isfile(path):
    sizing = utils.load_json(path)
    source = f'read from {path}'
  elif not write:
    raise configs.ConfigError(
      f'{config.train_dir} holds no {GRID_SIZING_FILE} for the scene-sized '
      'grid: run train.py first (or bind Grid.scene_sized = False)'
    )
  else:
    sizing = grid.sizing_from_scene(
      camera_centers=np.asarray(dataset.camtoworlds)[:, :3, 3],
      camera_axes=-np.asarray(dataset.camtoworlds)[:, :3, 2],
      near=float(dataset.near),
      far=float(dataset.far),
      min_radius=float(np.min(dataset.rays.radii)),
      ray_shape=_gin_value('Model.ray_shape', 'cone'),
      use_ndc=config.use_ndc,
      min_resolution=_gin_value(
        'Grid.min_resolution', models.Grid.min_resolution
      ),
      max_log2_table_size=_gin_value(
        'Grid.max_log2_table_size', models.Grid.max_log2_table_size
      ),
      table_factor=_gin_value('Grid.table_factor', models.Grid.table_factor),
    )
    if jax.process_count() > 1:
      # Sharded loads see only this process's cameras: use process 0's.
      flat = np.array(
        [*sizing['box_center'], sizing['box_half_size']]
        + [sizing['max_resolution'], sizing['log2_table_size']],
        np.float64,
      )
      flat = np.asarray(multihost_utils.broadcast_one_to_all(flat))
      sizing.update(
        box_center=tuple(float(c) for c in flat[:3]),
        box_half_size=float(flat[3]),
        max_resolution=int(flat[4]),
        log2_table_size=int(flat[5]),
      )
    if jax.process_index() == 0:
      utils.save_json(path, sizing)
    source = f'written to {path}'
  # The parsed config is locked (finalised); these bindings are part of it.
  with gin.unlock_config():
    for key in GRID_SIZED_KEYS:
      value = sizing[key]
      gin.bind_parameter(
        f'Grid.{key}', tuple(value) if key == 'box_center' else value
      )
  print(
    'grid sized by the scene (grid.sizing_from_scene): box centre '
    f'({", ".join(f"{c:.3g}" for c in sizing["box_center"])}), half side '
    f'{sizing["box_half_size"]:.4g}; finest cell '
    f'{sizing.get("cell", float("nan")):.3g} at depth '
    f'{sizing.get("t_min", float("nan")):.3g} -> max resolution '
    f'{sizing["max_resolution"]}; table 2^{sizing["log2_table_size"]} '
    f'({source})',
    file=sys.stderr,
  )
  return sizing


def create_train_state(
  rng: jax.Array,
  dataset: Any,
  config: configs.Config,
  num_focus_images: int = 0,
) -> tuple[models.Model, train_state.TrainState, Callable]:
  """Builds the model, its parameters and the optimiser state.

  Args:
    rng: a PRNG key for the initialisation.
    dataset: any Dataset (its rays trace the shapes; its near and far start
      the learned focus distances).
    config: the run configuration.
    num_focus_images: with config.learn_focus, the number of training images
      whose focus distances are learned (learned_focus.FOCUS_KEY joins the
      parameters).

  Returns:
    The model, a TrainState at step 0 and the learning-rate schedule.
  """
  model, variables = models.construct_model(rng, dataset.rays, config)
  params = variables['params']
  if config.learn_focus:
    if num_focus_images < 1:
      raise ValueError('Config.learn_focus needs num_focus_images >= 1')
    focus = learned_focus.init_params(
      num_focus_images, dataset.near, dataset.far, config.focus_lr_mult
    )
    params = learned_focus.join_params(params, jax.tree.map(jnp.asarray, focus))
  tx, lr_fn = create_optimizer(config)
  state = train_state.TrainState.create(
    apply_fn=model.apply, params=params, tx=tx
  )
  # A concrete int32 step, so the first call compiles the same program as
  # every later one (a Python 0 would be weakly typed).
  state = state.replace(step=jnp.asarray(0, jnp.int32))
  return model, state, lr_fn


def _tree_all_finite(tree: Any) -> jax.Array:
  leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree)]
  return jnp.all(jnp.stack(leaves))


def create_train_step(
  model: models.Model,
  config: configs.Config,
  lr_fn: Callable,
  sharded_mesh: Optional[Any] = None,
) -> Callable:
  """Builds the P-training step, jitted (unless config.disable_jit).

  Each call draws one blur kernel for the whole batch from the configured
  probabilities with the step's key, gathers the batch's target colours from
  that kernel's images and widens the cones by its radius scale. With
  config.train_subapertures > 1 each ray is rendered as that many
  sub-aperture rays (split_rays_aperture) whose colours are averaged. With
  config.learn_focus each ray's focus distance is its image's learned one
  (learned_focus.apply_to_rays), trained with the scene. With
  TrainData.weights (a dataset with masks) the loss is the mean over the
  batch weighted by the drawn kernel's weights (lossfun_mse), so ignored
  pixels give no gradient. The kernel is an array index, so one compiled
  step serves every kernel. A step whose loss or gradients are not finite
  leaves the parameters and the optimiser state unchanged (stats['finite']
  is 0 then).

  Args:
    model: the Model.
    config: the run configuration.
    lr_fn: the learning-rate schedule (for the stats).
    sharded_mesh: the mesh when data is split over it (ShardedTrainData.data,
      indices block-local, see sample_sharded_indices); None when data is
      replicated and indices index all pixels.

  Returns:
    train_step(rng, state, data, indices) -> (new_state, stats, rng), with
    data a TrainData and indices [batch_size] int32 pixel indices into it.
  """

  def gather(data, kernel, indices):
    ids = weights = None
    if sharded_mesh is not None:
      rays = parallel.gather_blocks(sharded_mesh, data.rays, indices)
      images = parallel.gather_blocks(sharded_mesh, data.images, indices, 1)
      if config.learn_focus:
        ids = parallel.gather_blocks(sharded_mesh, data.image_ids, indices)
      if data.weights is not None:
        weights = parallel.gather_blocks(
          sharded_mesh, data.weights, indices, 1
        )[kernel]
      return rays, images[kernel], ids, weights
    rays = jax.tree.map(lambda x: x[indices], data.rays)
    if config.learn_focus:
      ids = data.image_ids[indices]
    if data.weights is not None:
      weights = data.weights[kernel, indices]
    # One gather (kernel, pixel): never materialise a whole kernel slice.
    return rays, data.images[kernel, indices], ids, weights

  def train_step(rng, state, data, indices):
    rng, kernel_key, render_key = jax.random.split(rng, 3)
    logits = kernel_logits_at(state.step, config, data.kernel_logits)
    kernel = jax.random.categorical(kernel_key, logits)
    if config.learn_focus and data.image_ids is None:
      raise ValueError('Config.learn_focus needs TrainData.image_ids')
    rays, target, image_ids, weights = gather(data, kernel, indices)
    radius_scale = data.radius_scales[kernel]
    num_sub = config.train_subapertures
    split_key = None
    if num_sub > 1:
      # Split off the render key: runs without sub-apertures keep their draws.
      render_key, split_key = jax.random.split(render_key)

    def loss_fn(params):
      model_params, focus_params = learned_focus.split_params(params)
      batch = rays
      if focus_params is not None:
        batch = learned_focus.apply_to_rays(
          batch, image_ids, focus_params, config.focus_lr_mult
        )
      if num_sub > 1:
        batch = split_rays_aperture(split_key, batch, num_sub)
      outputs = model.apply(
        {'params': model_params}, render_key, batch, radius_scale
      )
      if num_sub > 1:
        # A pixel's colour is the mean over its sub-apertures.
        rgbs = [out['rgb'].mean(axis=-2) for out in outputs]
      else:
        rgbs = [out['rgb'] for out in outputs]
      losses = [lossfun_mse(rgb, target, weights) for rgb in rgbs]
      loss = losses[-1] + config.coarse_loss_mult * sum(losses[:-1])
      return loss, losses

    (loss, losses), grads = jax.value_and_grad(loss_fn, has_aux=True)(
      state.params
    )
    finite = jnp.isfinite(loss) & _tree_all_finite(grads)
    # A bad step's update is computed but discarded below, so parameters and
    # optimiser moments never see its values.
    new_state = state.apply_gradients(grads=grads)
    new_state = jax.tree.map(
      lambda new, old: jnp.where(finite, new, old), new_state, state
    )
    stats = {
      'loss': loss,
      'mse': losses[-1],
      'psnr': image.mse_to_psnr(losses[-1]),
      'kernel': kernel,
      'finite': finite.astype(jnp.int32),
      'lr': lr_fn(state.step),
    }
    return new_state, stats, rng

  if config.disable_jit:
    return train_step
  return jax.jit(train_step, donate_argnums=(1,))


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
    if num_sub > 1:
      split = _split_rays_jit(jax.random.fold_in(rng, start), chunk, num_sub)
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
    chunks.append({k: v[:n] for k, v in out.items()})
    if progress is not None:
      progress(stop, total)
  result = {}
  for key in chunks[0]:
    value = np.concatenate([c[key] for c in chunks], axis=0)
    result[key] = value.reshape(batch_shape + value.shape[1:])
  return result
