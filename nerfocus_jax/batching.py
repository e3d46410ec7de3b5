"""What a P-training step trains on: its pixels and its blur kernel.

The training split is flattened into device-resident TrainData (every
pixel's ray, its target colour under each kernel of the bank, the mask
weights), either replicated on every device or split over the mesh
(ShardedTrainData: device d holds the pixels of images d, d + D, ...). Each
step draws its pixel indices on the host from (seed, step), so a resumed run
repeats what an uninterrupted one would have done, and its blur kernel under
jit from the kernel probabilities (annealed if configured).
"""

from collections.abc import Sequence
from typing import Any
from typing import Optional

import flax
import jax
import jax.numpy as jnp
import numpy as np

from nerfocus_jax import blur
from nerfocus_jax import configs
from nerfocus_jax import lens
from nerfocus_jax import parallel
from nerfocus_jax import utils

# A mask value at or above this marks a pixel to train on: masks are meant
# to be binary, and anti-aliased edges, JPEG noise and area downsampling
# round to the nearer side.
MASK_THRESHOLD = 0.5
# Under a blur kernel a pixel trains only where at most this fraction of the
# kernel's weight around it falls on ignored pixels (so at most 0.1% of its
# blurred target colour can come from them).
MASK_BLUR_TOL = 1e-3


@flax.struct.dataclass
class TrainData:
  """Device-resident training data for the jitted step.

  Attributes:
    rays: a Rays with batch shape [P] (every training pixel, flattened).
    images: [K, P, 3] the target colours under each of the K blur kernels.
    radius_scales: [K] cone-radius factor of each kernel.
    kernel_logits: [K] log-probabilities of the kernels.
    image_ids: [P] int32 index of each pixel's image in the training split,
      with per-image parameters (needs_image_ids); else None.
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


def probs_to_logits(probs: Any, xp: Any = np) -> Any:
  """[K] kernel probabilities -> logits (xp: numpy or jax.numpy).

  Zero probabilities get a very negative finite logit: never drawn, no NaN.
  """
  return xp.where(probs > 0, xp.log(xp.maximum(probs, 1e-30)), -1e30)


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


def _dataset_weights(dataset: Any, num_kernels: int) -> Optional[np.ndarray]:
  """[K, P] mask_loss_weights of a dataset with masks, else None."""
  masks = getattr(dataset, 'masks', None)
  if masks is None:
    return None
  masks = np.asarray(masks)
  if masks.shape != dataset.blurred_images.shape[1:4]:
    raise ValueError(
      f'masks have shape {masks.shape}, the images '
      f'{dataset.blurred_images.shape[1:4]}'
    )
  return mask_loss_weights(
    masks, dataset.blur_kernel_sizes, dataset.blur_kernel_shape
  ).reshape(num_kernels, -1)


def needs_image_ids(config: configs.Config) -> bool:
  """Whether the step needs each ray's image: per-image parameters.

  Config.learn_focus (a focus distance per image) and
  Config.per_image_exposure (a colour correction per image).
  """
  return config.learn_focus or config.per_image_exposure


def make_train_data(dataset: Any, config: configs.Config) -> TrainData:
  """Flattens a training Dataset into TrainData (host arrays).

  Args:
    dataset: a datasets.Dataset of the train split, with blurred_images
      [K, N, H, W, 3], kernel_variances [K] and, optionally, masks
      [N, H, W] (then weights come from mask_loss_weights).
    config: supplies blur_kernel_probs and needs_image_ids.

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
  if needs_image_ids(config):
    pixels = dataset.height * dataset.width
    image_ids = np.repeat(np.asarray(dataset.image_indices, np.int32), pixels)
  return TrainData(
    rays=rays,
    images=images,
    radius_scales=scales.astype(np.float32),
    kernel_logits=logits.astype(np.float32),
    image_ids=image_ids,
    weights=_dataset_weights(dataset, k),
  )


def sharded_image_blocks(mesh: Any) -> tuple[list[int], int]:
  """The image_shard argument for loading this process's training images."""
  return parallel.local_blocks(mesh), int(mesh.devices.size)


def _block_pixels(dataset: Any, num_blocks: int, d: int) -> np.ndarray:
  """[per_block] flat pixel indices (into this process's TrainData) of block d.

  Block d holds the pixels of the split's images d, d + D, ...; padding
  repeats the block's first pixel, which is never sampled.
  """
  pixels = dataset.height * dataset.width
  per_block = -(-dataset.num_split_images // num_blocks) * pixels
  image_block = np.asarray(dataset.image_indices) % num_blocks
  mine = np.flatnonzero(image_block == d)
  if mine.size == 0:
    raise ValueError(
      f'device {d} of {num_blocks} has no training image: load the train '
      'split with image_shard=sharded_image_blocks(mesh)'
    )
  pix = (mine[:, None] * pixels + np.arange(pixels)).reshape(-1)
  return np.concatenate([pix, np.full(per_block - pix.size, pix[0])])


def make_sharded_train_data(
  dataset: Any, config: configs.Config, mesh: Any
) -> ShardedTrainData:
  """Builds this process's blocks of the sharded training data.

  Args:
    dataset: the train split loaded with image_shard =
      sharded_image_blocks(mesh) (or every image).
    config: supplies blur_kernel_probs and needs_image_ids.
    mesh: the 'data' mesh.

  Returns:
    ShardedTrainData with global device arrays.
  """
  host = make_train_data(dataset, config)
  num_blocks = int(mesh.devices.size)
  blocks = {
    d: _block_pixels(dataset, num_blocks, d)
    for d in parallel.local_blocks(mesh)
  }

  def assemble(leaf, axis=0):
    """Leaf's blocks (pixel axis `axis`) as one global array, or None."""
    if leaf is None:
      return None
    parts = {d: np.take(leaf, pix, axis=axis) for d, pix in blocks.items()}
    return parallel.assemble_blocks(mesh, parts, axis=axis)

  valid = (
    np.array(
      [
        len(range(d, dataset.num_split_images, num_blocks))
        for d in range(num_blocks)
      ]
    )
    * dataset.height
    * dataset.width
  )
  small = parallel.replicate(mesh, (host.radius_scales, host.kernel_logits))
  return ShardedTrainData(
    data=TrainData(
      rays=jax.tree.map(assemble, host.rays),
      images=assemble(host.images, axis=1),
      radius_scales=small[0],
      kernel_logits=small[1],
      image_ids=assemble(host.image_ids),
      weights=assemble(host.weights, axis=1),
    ),
    valid=valid,
  )


def sample_indices(
  seed: int, step: int, num_pixels: int, batch_size: int
) -> np.ndarray:
  """One step's batch of pixel indices into replicated TrainData.

  Returns:
    [batch_size] int32, drawn from (seed, step) only.
  """
  host_rng = np.random.default_rng([seed, step])
  return host_rng.integers(0, num_pixels, batch_size, np.int32)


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


def gather_batch(
  data: TrainData,
  kernel: jax.Array,
  indices: jax.Array,
  sharded_mesh: Optional[Any] = None,
  with_image_ids: bool = False,
) -> tuple[utils.Rays, jax.Array, Optional[jax.Array], Optional[jax.Array]]:
  """The batch's rays and targets under the drawn kernel (under jit).

  Args:
    data: the TrainData (ShardedTrainData.data when sharded).
    kernel: the drawn kernel's index, an int32 scalar.
    indices: [B] int32 pixel indices (block-local when sharded).
    sharded_mesh: the mesh when data is split over it, else None.
    with_image_ids: gather each pixel's image index too.

  Returns:
    rays (batch shape [B]), target colours [B, 3], image ids [B] (or None)
    and loss weights [B] (or None).
  """
  ids = weights = None
  if sharded_mesh is not None:
    rays = parallel.gather_blocks(sharded_mesh, data.rays, indices)
    images = parallel.gather_blocks(sharded_mesh, data.images, indices, 1)
    if with_image_ids:
      ids = parallel.gather_blocks(sharded_mesh, data.image_ids, indices)
    if data.weights is not None:
      weights = parallel.gather_blocks(sharded_mesh, data.weights, indices, 1)[
        kernel
      ]
    return rays, images[kernel], ids, weights
  rays = jax.tree.map(lambda x: x[indices], data.rays)
  if with_image_ids:
    ids = data.image_ids[indices]
  if data.weights is not None:
    weights = data.weights[kernel, indices]
  # One gather (kernel, pixel): never materialise a whole kernel slice.
  return rays, data.images[kernel, indices], ids, weights


def _leading_indices(
  indices: jax.Array, count: int, sharded_mesh: Optional[Any]
) -> jax.Array:
  """The first count of a batch's pixel indices, [count].

  When sharded the first count / D of every device's block-local share,
  so they stay block-local and split over the devices as before.
  """
  if sharded_mesh is None:
    return indices[:count]
  devices = int(sharded_mesh.devices.size)
  if count % devices:
    raise ValueError(
      f'{count} rays (Config.blurred_rays and the rest of the batch) do '
      f'not divide over the {devices} devices the training pixels are '
      'sharded over'
    )
  return indices.reshape(devices, -1)[:, : count // devices].reshape(-1)


def gather_sharp_and_blurred(
  data: TrainData,
  kernel: jax.Array,
  indices: jax.Array,
  count: int,
  sharded_mesh: Optional[Any] = None,
  with_image_ids: bool = False,
) -> tuple[tuple, jax.Array]:
  """A batch of sharp rays and count rays under a blurred kernel (under jit).

  The first B - count pixels under kernel 0 (the sharp images), then the
  first count of them again under the drawn kernel, with each ray's
  cone-radius factor. When sharded, "first" is each device's first share.

  Args:
    data: the TrainData (ShardedTrainData.data when sharded).
    kernel: the blurred kernel's index (>= 1), an int32 scalar.
    indices: [B] int32 pixel indices (block-local when sharded).
    count: how many blurred rays (static, 0 < count < B).
    sharded_mesh: the mesh when data is split over it, else None.
    with_image_ids: gather each pixel's image index too.

  Returns:
    gather_batch's (rays, targets, image ids, weights) with batch shape
    [B], and the radius factors [B, 1].
  """
  num_sharp = indices.shape[0] - count
  sharp_px = _leading_indices(indices, num_sharp, sharded_mesh)
  sharp = gather_batch(data, 0, sharp_px, sharded_mesh, with_image_ids)
  blurred_px = _leading_indices(indices, count, sharded_mesh)
  blurred = gather_batch(data, kernel, blurred_px, sharded_mesh, with_image_ids)
  batch = jax.tree.map(
    lambda a, b: jnp.concatenate([a, b], axis=0), sharp, blurred
  )
  scales = jnp.concatenate(
    [
      jnp.broadcast_to(data.radius_scales[0], (num_sharp, 1)),
      jnp.broadcast_to(data.radius_scales[kernel], (count, 1)),
    ]
  )
  return batch, scales
