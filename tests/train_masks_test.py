"""Tests for per-image masks in training (train_utils): weights and the loss."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import batching
from nerfocus_jax import blur
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import train_utils

sys.path.insert(0, os.path.join(configs.REPO_DIR, 'tools'))
import export_capture  # noqa: E402


def _blob_masks(num, height, width, seed=0):
  """[num, height, width] soft masks with ignored blobs, some at the border."""
  rng = np.random.default_rng(seed)
  masks = np.ones((num, height, width), np.float32)
  for m in masks:
    for _ in range(3):
      y, x = rng.integers(0, height), rng.integers(0, width)
      m[max(y - 1, 0) : y + 2, max(x - 2, 0) : x + 1] = 0.0
  # Soft values round to the nearer side.
  masks[:, 0, 0] = 0.4
  masks[:, -1, -1] = 0.6
  return masks


def _reference_weights(masks, size, shape):
  """Float64 loops: is the kernel weight on ignored pixels <= the tolerance?"""
  kernel = blur.make_kernel(size, shape)
  r = size // 2
  invalid = (masks < batching.MASK_THRESHOLD).astype(np.float64)
  # numpy's 'reflect' is BORDER_REFLECT_101, as the image blur's.
  padded = np.pad(invalid, ((0, 0), (r, r), (r, r)), mode='reflect')
  height, width = masks.shape[1:]
  spill = np.zeros(masks.shape)
  for i in range(size):
    for j in range(size):
      spill += kernel[i, j] * padded[:, i : i + height, j : j + width]
  return spill <= batching.MASK_BLUR_TOL


def _erode(valid, footprint):
  """True where every pixel of the footprint around it is valid."""
  r = footprint.shape[0] // 2
  padded = np.pad(valid, ((0, 0), (r, r), (r, r)), mode='reflect')
  height, width = valid.shape[1:]
  out = np.ones(valid.shape, bool)
  for i, j in zip(*np.nonzero(footprint), strict=True):
    out &= padded[:, i : i + height, j : j + width]
  return out


@pytest.mark.parametrize('shape', ['gaussian', 'disk'])
def test_mask_weights_follow_the_kernel_support(shape):
  masks = _blob_masks(3, 12, 14)
  sizes = (1, 3, 5)
  weights = batching.mask_loss_weights(masks, sizes, shape)
  assert weights.shape == (3, 3, 12, 14) and weights.dtype == bool
  valid = masks >= 0.5
  np.testing.assert_array_equal(weights[0], valid)
  assert not weights[0][:, 0, 0].any() and weights[0][:, -1, -1].all()
  for k, size in enumerate(sizes):
    np.testing.assert_array_equal(
      weights[k], _reference_weights(masks, size, shape)
    )
    # For these small kernels every tap carries more than the tolerance: a
    # pixel trains iff the kernel's whole support lies in the valid region.
    footprint = blur.make_kernel(size, shape) > 0
    np.testing.assert_array_equal(weights[k], _erode(valid, footprint))
  assert weights[2].sum() < weights[1].sum() < weights[0].sum()


def test_wide_gaussian_tolerates_negligible_taps():
  # The 7 px Gaussian's corner tap is 0.03125^2 < 1e-3: an ignored pixel
  # there spills too little into the target to drop it; the next tap in
  # does not.
  masks = np.ones((1, 15, 15), np.float32)
  masks[0, 7, 7] = 0.0
  weights = batching.mask_loss_weights(masks, (7,), 'gaussian')[0, 0]
  assert weights[4, 4] and weights[10, 10]
  assert not weights[4, 5] and not weights[7, 7]


def test_train_data_from_a_capture_with_masks(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  export_capture.export_transforms(tiny_scene, out, masks=True)
  config = configs.Config(
    data_dir=out,
    dataset_loader='transforms',
    blur_kernel_sizes=(1, 3),
    blur_kernel_probs=(0.5, 0.5),
  )
  ds = datasets.load_dataset('train', config)
  data = batching.make_train_data(ds, config)
  assert data.weights.shape == (2, ds.size * ds.height * ds.width)
  valid = ds.masks >= 0.5
  # The object's alpha: some pixels train, the background does not.
  assert 0 < valid.mean() < 1
  np.testing.assert_array_equal(data.weights[0], valid.reshape(-1))
  np.testing.assert_array_equal(
    data.weights[1], _erode(valid, np.ones((3, 3), bool)).reshape(-1)
  )
  # A wider kernel trains a subset of the narrower one's pixels.
  assert not np.any(data.weights[1] & ~data.weights[0])


def test_dataset_without_masks_has_no_weights(debug_config):
  config = debug_config()
  ds = datasets.load_dataset('train', config)
  assert ds.masks is None
  data = batching.make_train_data(ds, config)
  assert data.weights is None
  rng = np.random.default_rng(0)
  rgb, target = rng.uniform(size=(2, 64, 3)).astype(np.float32)
  np.testing.assert_allclose(
    train_utils.lossfun_mse(rgb, target, np.ones(64, bool)),
    train_utils.lossfun_mse(rgb, target),
    rtol=1e-6,
  )
  # No weighted ray at all: loss 0, not 0/0.
  assert float(train_utils.lossfun_mse(rgb, target, np.zeros(64, bool))) == 0


def _setup(config, masks=None):
  ds = datasets.load_dataset('train', config)
  ds.masks = masks
  model, state, lr_fn = train_utils.create_train_state(
    jax.random.PRNGKey(0), ds, config
  )
  data = batching.make_train_data(ds, config)
  return ds, model, state, lr_fn, data


def test_masked_pixels_get_zero_gradient(debug_config):
  config = debug_config()
  _, model, state, _, data = _setup(config)
  idx = np.random.default_rng(1).integers(0, data.images.shape[1], 64)
  rays = jax.tree.map(lambda x: jnp.asarray(x[idx]), data.rays)
  target = np.array(data.images[1, idx])
  weights = np.arange(64) % 3 != 0
  garbage = target.copy()
  garbage[~weights] = [np.nan, np.inf, 1e6]

  def loss(params, rays, target, weights):
    outputs = model.apply({'params': params}, None, rays, jnp.ones(()))
    return sum(
      train_utils.lossfun_mse(out['rgb'], target, weights) for out in outputs
    )

  grad_fn = jax.jit(jax.grad(loss))
  with_garbage = grad_fn(state.params, rays, garbage, weights)
  with_targets = grad_fn(state.params, rays, target, weights)
  kept = jax.tree.map(lambda x: x[weights], rays)
  removed = grad_fn(state.params, kept, target[weights], None)
  for a, b, c in zip(
    jax.tree.leaves(with_garbage),
    jax.tree.leaves(with_targets),
    jax.tree.leaves(removed),
    strict=True,
  ):
    assert np.all(np.isfinite(a))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a, c, rtol=2e-4, atol=1e-7)


def test_train_step_ignores_masked_targets(debug_config):
  config = debug_config()
  masks = _blob_masks(12, 16, 16, seed=3)
  _, model, state0, lr_fn, data = _setup(config, masks)
  assert data.weights.shape == data.images.shape[:2]
  # Garbage (NaN included) wherever a pixel does not train under a kernel.
  garbage = np.where(data.weights[..., None], data.images, np.nan)
  train_step = train_utils.create_train_step(model, config, lr_fn)
  # Were the weights ignored, the NaN targets would make the step non-finite.
  runs = (data, data.replace(images=garbage))
  host_state = jax.device_get(state0)
  results = []
  for run in runs:
    run = jax.device_put(run)
    # A fresh copy per run: the step donates its state.
    state = jax.device_put(host_state)
    rng, losses = jax.random.PRNGKey(1), []
    for i in range(3):
      idx = np.random.default_rng([0, i]).integers(
        0, data.images.shape[1], config.batch_size, np.int32
      )
      state, stats, rng = train_step(rng, state, run, idx)
      assert int(stats['finite']) == 1
      losses.append(float(stats['loss']))
    results.append((losses, jax.device_get(state.params)))
  (loss_a, params_a), (loss_b, params_b) = results
  assert loss_a == loss_b
  for a, b in zip(
    jax.tree.leaves(params_a), jax.tree.leaves(params_b), strict=True
  ):
    np.testing.assert_array_equal(a, b)


SHARDED_SCRIPT = textwrap.dedent(
  """
  import json, sys
  import jax, numpy as np
  from nerfocus_jax import batching, configs, datasets, parallel, train_utils

  configs.parse_gin([sys.argv[2]], [], data_dir=sys.argv[1],
                    train_dir='/tmp/unused')
  config = configs.load_config()
  mesh = parallel.make_mesh()
  full = datasets.load_dataset('train', config)
  part = datasets.load_dataset(
      'train', config, batching.sharded_image_blocks(mesh))
  masks = np.ones((full.num_split_images, 16, 16), np.float32)
  masks[:, 4:9, 5:12] = 0.0
  masks[::3, :, :6] = 0.0
  full.masks, part.masks = masks, masks[part.image_indices]
  model, state0, lr_fn = train_utils.create_train_state(
      jax.random.PRNGKey(0), full, config)
  sharded = batching.make_sharded_train_data(part, config, mesh)
  host = batching.make_train_data(full, config)
  replicated = parallel.replicate(mesh, host)
  d_count, pixels = mesh.devices.size, full.height * full.width
  # Block d holds images d, d + D, ...: its weights are those pixels'.
  weights = np.asarray(sharded.data.weights)
  per = weights.shape[1] // d_count
  for d in range(d_count):
    pix = ((np.arange(d, 12, d_count)[:, None] * pixels)
           + np.arange(pixels)).reshape(-1)
    assert np.array_equal(weights[:, d * per:d * per + pix.size],
                          host.weights[:, pix])
  step_s = train_utils.create_train_step(model, config, lr_fn, mesh)
  step_r = train_utils.create_train_step(model, config, lr_fn)
  per_dev = config.batch_size // d_count
  out = {}
  for name in ('sharded', 'replicated'):
    state = parallel.replicate(mesh, jax.device_get(state0))
    losses = []
    for i in range(3):
      local = batching.sample_sharded_indices(
          sharded, mesh, 0, i, config.batch_size)
      rng = parallel.replicate(mesh, jax.random.PRNGKey(i))
      if name == 'sharded':
        state, stats, _ = step_s(rng, state, sharded.data, local)
      else:
        loc = np.asarray(local)
        img = np.repeat(np.arange(d_count), per_dev) + d_count * (loc // pixels)
        idx = (img * pixels + loc % pixels).astype(np.int32)
        state, stats, _ = step_r(
            rng, state, replicated, parallel.shard_batch(mesh, idx))
      losses.append(float(stats['loss']))
    flat = np.concatenate([np.ravel(x) for x in
                           jax.tree.leaves(jax.device_get(state.params))])
    out[name] = {'losses': losses, 'params': flat[:2000].tolist()}
  print(json.dumps(out))
  """
)


def test_sharded_weights_train_like_replicated(tiny_scene):
  env = dict(os.environ, JAX_PLATFORMS='cpu')
  env['XLA_FLAGS'] = '--xla_force_host_platform_device_count=4'
  debug = os.path.join(configs.REPO_DIR, 'gin_configs', 'debug.gin')
  proc = subprocess.run(
    [sys.executable, '-c', SHARDED_SCRIPT, tiny_scene, debug],
    capture_output=True,
    text=True,
    env=env,
    timeout=600,
  )
  assert proc.returncode == 0, proc.stderr
  out = json.loads(proc.stdout.strip().splitlines()[-1])
  sharded, replicated = out['sharded'], out['replicated']
  np.testing.assert_allclose(sharded['losses'], replicated['losses'], 1e-5)
  np.testing.assert_allclose(
    sharded['params'], replicated['params'], rtol=1e-4, atol=1e-6
  )
