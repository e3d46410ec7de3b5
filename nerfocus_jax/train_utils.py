"""Losses, the optimiser and the jitted P-training step."""

from collections.abc import Callable
import functools
from typing import Any
from typing import Optional

from flax.training import train_state
import jax
from jax.experimental import multihost_utils
import jax.numpy as jnp
import numpy as np
import optax

from nerfocus_jax import batching
from nerfocus_jax import configs
from nerfocus_jax import exposure
from nerfocus_jax import image
from nerfocus_jax import learned_focus
from nerfocus_jax import math
from nerfocus_jax import models
from nerfocus_jax import renderer
from nerfocus_jax import stepfun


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


def create_train_state(
  rng: jax.Array,
  dataset: Any,
  config: configs.Config,
  num_focus_images: int = 0,
  num_exposure_images: int = 0,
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
    num_exposure_images: with config.per_image_exposure, the number of
      training images with a colour correction (exposure.EXPOSURE_KEY joins
      the parameters).

  Returns:
    The model, a TrainState at step 0 and the learning-rate schedule.
  """
  model, variables = models.construct_model(rng, dataset.rays, config)
  params = variables['params']
  if model.background == 'learned':
    logit = models.border_background_logit(dataset.images)
    if jax.process_count() > 1:
      # Each process holds its own images: all start from process 0's.
      logit = np.asarray(multihost_utils.broadcast_one_to_all(logit))
    params = {**params, models.BACKGROUND_KEY: jnp.asarray(logit)}
  if config.learn_focus:
    if num_focus_images < 1:
      raise ValueError('Config.learn_focus needs num_focus_images >= 1')
    focus = learned_focus.init_params(
      num_focus_images, dataset.near, dataset.far, config.focus_lr_mult
    )
    params = learned_focus.join_params(params, jax.tree.map(jnp.asarray, focus))
  if config.per_image_exposure:
    if num_exposure_images < 1:
      raise ValueError(
        'Config.per_image_exposure needs num_exposure_images >= 1'
      )
    corrections = exposure.init_params(num_exposure_images)
    params = exposure.join_params(
      params, jax.tree.map(jnp.asarray, corrections)
    )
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


def _batch_loss(
  params: Any,
  model: models.Model,
  config: configs.Config,
  batch: tuple[Any, ...],
  keys: tuple[jax.Array, Optional[jax.Array]],
  radius_scale: jax.Array,
) -> tuple[jax.Array, list[jax.Array]]:
  """The P-training loss of one gathered batch (batching.gather_batch).

  Args:
    params: the model's parameters, with the learned focus and the colour
      corrections if any.
    model: the Model.
    config: the run configuration.
    batch: rays [B], targets [B, 3], image ids [B] or None, weights [B] or
      None.
    keys: the render key and the sub-aperture key (None without them).
    radius_scale: the drawn kernel's cone-radius factor, a scalar or one
      per ray [B, 1].

  Returns:
    The total loss and the colour loss of each level with a colour (after
    the colour corrections, if any), coarse first; a proposal level adds
    config.interlevel_loss_mult times its interlevel loss against the finest
    level's weights instead; config.distortion_loss_mult > 0 adds that
    times the distortion loss of the finest level's weights in the rays'
    s-space (stepfun.normalized_distance, the first level's spacing).
  """
  rays, target, image_ids, weights = batch
  render_key, split_key = keys
  model_params, focus_params = learned_focus.split_params(params)
  model_params, exposure_params = exposure.split_params(model_params)
  if focus_params is not None:
    rays = learned_focus.apply_to_rays(
      rays, image_ids, focus_params, config.focus_lr_mult
    )
  num_sub = config.train_subapertures
  if num_sub > 1:
    rays = renderer.split_rays_aperture(split_key, rays, num_sub)
    if jnp.ndim(radius_scale) == 2:
      # Per-ray factors [B, 1] (Config.blurred_rays) for every sub-aperture.
      radius_scale = radius_scale[:, None]
  outputs = model.apply(
    {'params': model_params}, render_key, rays, radius_scale
  )
  # Proposal levels have no colour: the interlevel loss trains them.
  rgbs = [out['rgb'] for out in outputs if 'rgb' in out]
  if num_sub > 1:
    # A pixel's colour is the mean over its sub-apertures.
    rgbs = [rgb.mean(axis=-2) for rgb in rgbs]
  if exposure_params is not None:
    rgbs = [
      exposure.apply_to_rgb(rgb, image_ids, exposure_params) for rgb in rgbs
    ]
  losses = [lossfun_mse(rgb, target, weights) for rgb in rgbs]
  loss = losses[-1] + config.coarse_loss_mult * sum(losses[:-1])
  fine = outputs[-1]
  for proposal in outputs[:-1]:
    if 'rgb' not in proposal:
      with jax.named_scope('interlevel_loss'):
        loss = loss + config.interlevel_loss_mult * stepfun.lossfun_outer(
          fine['tdist'], fine['weights'], proposal['tdist'], proposal['weights']
        )
  if config.distortion_loss_mult > 0:
    with jax.named_scope('distortion_loss'):
      s = stepfun.normalized_distance(
        fine['tdist'], rays.near, rays.far, model.lindisp
      )
      loss = loss + config.distortion_loss_mult * stepfun.lossfun_distortion(
        s, fine['weights']
      )
  return loss, losses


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
  config.blurred_rays > 0 (and a blurred kernel to draw, configs.splits_batch)
  that many of the batch's rays take a kernel drawn from the blurred ones
  and the rest are sharp (batching.gather_sharp_and_blurred);
  stats['kernel'] is the blurred rays'. With
  config.train_subapertures > 1 each ray is rendered as that many
  sub-aperture rays (renderer.split_rays_aperture) whose colours are
  averaged. With config.learn_focus each ray's focus distance is its image's
  learned one (learned_focus.apply_to_rays), trained with the scene. With
  config.per_image_exposure each ray's colour is mapped by its image's
  affine colour correction (exposure.apply_to_rgb) before the loss, under
  every kernel (the correction commutes with the blur). With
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
      indices block-local, see batching.sample_sharded_indices); None when
      data is replicated and indices index all pixels.

  Returns:
    train_step(rng, state, data, indices) -> (new_state, stats, rng), with
    data a batching.TrainData and indices [batch_size] int32 pixel indices
    into it.
  """

  def train_step(rng, state, data, indices):
    rng, kernel_key, render_key = jax.random.split(rng, 3)
    logits = batching.kernel_logits_at(state.step, config, data.kernel_logits)
    with_ids = batching.needs_image_ids(config)
    if with_ids and data.image_ids is None:
      raise ValueError(
        'per-image parameters (Config.learn_focus, '
        'Config.per_image_exposure) need TrainData.image_ids: build the '
        'data with batching.make_train_data and the same config'
      )
    if configs.splits_batch(config):
      # Kernel 0 (sharp) for most rays, one blurred kernel for the rest.
      kernel = 1 + jax.random.categorical(kernel_key, logits[1:])
      batch, radius_scale = batching.gather_sharp_and_blurred(
        data, kernel, indices, config.blurred_rays, sharded_mesh, with_ids
      )
    else:
      kernel = jax.random.categorical(kernel_key, logits)
      batch = batching.gather_batch(
        data, kernel, indices, sharded_mesh, with_ids
      )
      radius_scale = data.radius_scales[kernel]
    split_key = None
    if config.train_subapertures > 1:
      # Split off the render key: runs without sub-apertures keep their draws.
      render_key, split_key = jax.random.split(render_key)
    loss_fn = functools.partial(
      _batch_loss,
      model=model,
      config=config,
      batch=batch,
      keys=(render_key, split_key),
      radius_scale=radius_scale,
    )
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
