"""Tests for train_utils.py: the jitted P-training step and rendering."""

import os
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import batching
from nerfocus_jax import cli
from nerfocus_jax import datasets
from nerfocus_jax import renderer
from nerfocus_jax import train_utils
from nerfocus_jax import utils


def _setup(config):
  dataset = datasets.load_dataset('train', config)
  model, state, lr_fn = train_utils.create_train_state(
    jax.random.PRNGKey(0), dataset, config
  )
  step = train_utils.create_train_step(model, config, lr_fn)
  data = jax.device_put(batching.make_train_data(dataset, config))
  return dataset, model, state, step, data


def _indices(step, data, batch_size):
  rng = np.random.default_rng([0, step])
  return rng.integers(0, data.rays.origins.shape[0], batch_size, np.int32)


def test_two_steps_finite_and_advance(debug_config):
  config = debug_config()
  _, _, state, train_step, data = _setup(config)
  rng = jax.random.PRNGKey(1)
  for i in range(2):
    state, stats, rng = train_step(
      rng, state, data, _indices(i, data, config.batch_size)
    )
    assert np.isfinite(float(stats['loss']))
    assert int(stats['finite']) == 1
  assert int(state.step) == 2


def test_one_compiled_step_serves_every_kernel(debug_config):
  config = debug_config()
  _, _, state, train_step, data = _setup(config)
  kernels = set()
  rng = jax.random.PRNGKey(2)
  for i in range(12):
    state, stats, rng = train_step(
      rng, state, data, _indices(i, data, config.batch_size)
    )
    kernels.add(int(stats['kernel']))
  assert kernels == {0, 1}
  assert train_step._cache_size() == 1


def test_kernel_draws_follow_probabilities(debug_config):
  config = debug_config(
    'Config.blur_kernel_sizes = (1, 3, 7)',
    'Config.blur_kernel_probs = (0.6, 0.3, 0.1)',
  )
  dataset = datasets.load_dataset('train', config)
  data = batching.make_train_data(dataset, config)
  keys = jax.random.split(jax.random.PRNGKey(0), 20000)
  draws = jax.vmap(
    lambda k: jax.random.categorical(k, jnp.asarray(data.kernel_logits))
  )(keys)
  freq = np.bincount(np.asarray(draws), minlength=3) / len(keys)
  np.testing.assert_allclose(freq, [0.6, 0.3, 0.1], atol=0.015)
  # Wider kernels widen the cones; the 1x1 kernel leaves them alone.
  assert data.radius_scales[0] == 1.0
  assert np.all(np.diff(data.radius_scales) > 0)
  # The targets of kernel 0 are the images themselves.
  np.testing.assert_allclose(data.images[0], dataset.images.reshape(-1, 3))


def test_kernel_anneal_moves_probabilities(debug_config):
  config = debug_config(
    'Config.max_steps = 100',
    'Config.blur_kernel_probs = (0.5, 0.5)',
    'Config.blur_kernel_probs_final = (1.0, 0.0)',
    'Config.blur_anneal_start = 0.4',
  )
  base = jnp.log(jnp.asarray([0.5, 0.5]))
  for step, p0 in [(0, 0.5), (40, 0.5), (70, 0.75), (100, 1.0), (150, 1.0)]:
    logits = batching.kernel_logits_at(jnp.asarray(step), config, base)
    probs = jax.nn.softmax(logits)
    np.testing.assert_allclose(probs, [p0, 1 - p0], atol=1e-6)
  # The jitted step draws only kernel 0 once the anneal is over.
  _, _, state, train_step, data = _setup(config)
  state = state.replace(step=jnp.asarray(100, jnp.int32))
  indices = np.arange(config.batch_size, dtype=np.int32)
  for i in range(8):
    state, stats, _ = train_step(jax.random.PRNGKey(i), state, data, indices)
    assert int(stats['kernel']) == 0


def test_loss_falls(debug_config):
  config = debug_config('Config.max_steps = 120', 'Config.batch_size = 128')
  _, _, state, train_step, data = _setup(config)
  rng = jax.random.PRNGKey(3)
  losses = []
  for i in range(120):
    state, stats, rng = train_step(
      rng, state, data, _indices(i, data, config.batch_size)
    )
    losses.append(float(stats['mse']))
  assert np.mean(losses[-20:]) < 0.6 * np.mean(losses[:10])


def test_nonfinite_step_is_skipped(debug_config):
  config = debug_config()
  _, _, state, train_step, data = _setup(config)
  bad = data.replace(images=data.images.at[:, :].set(jnp.nan))
  params_before = jax.device_get(state.params)
  state, stats, _ = train_step(
    jax.random.PRNGKey(0), state, bad, _indices(0, data, config.batch_size)
  )
  assert int(stats['finite']) == 0
  params_after = jax.device_get(state.params)
  for a, b in zip(
    jax.tree.leaves(params_before), jax.tree.leaves(params_after), strict=True
  ):
    np.testing.assert_array_equal(a, b)
  assert int(state.step) == 1 or int(state.step) == 0


def test_render_image_chunks_match_one_call(debug_config):
  config = debug_config('Config.render_chunk_size = 100')
  dataset, model, state, _, _ = _setup(config)
  render_fn = renderer.create_render_fn(model, config)
  rays = jax.tree.map(lambda x: x[0], dataset.rays)
  chunked = renderer.render_image(render_fn, state.params, rays, 100)
  whole = renderer.render_image(render_fn, state.params, rays, 256)
  assert chunked['rgb'].shape == (16, 16, 3)
  np.testing.assert_allclose(chunked['rgb'], whole['rgb'], atol=1e-5)
  assert np.all(np.isfinite(chunked['depth']))


def test_split_pinhole_rays_render_like_the_ray(debug_config):
  """Sub-apertures of a pinhole are the ray itself: same colour on average."""
  config = debug_config()
  dataset, model, state, _, _ = _setup(config)
  rays = jax.tree.map(lambda x: x[0, :2, :3].reshape(6, -1), dataset.rays)
  rays = rays.replace(aperture=jnp.zeros_like(rays.aperture))
  split = renderer.split_rays_aperture(jax.random.PRNGKey(0), rays, 3)
  assert split.origins.shape == (6, 3, 3) and split.near.shape == (6, 3, 1)

  @jax.jit
  def render_both(params, rays, split):
    one = model.apply(params, None, rays, jnp.ones(()))[-1]['rgb']
    many = model.apply(params, None, split, jnp.ones(()))[-1]['rgb']
    return one, many

  one, many = render_both({'params': state.params}, rays, split)
  np.testing.assert_allclose(many.mean(axis=-2), one, atol=1e-5)


def _moment_render_fn(params, rays):
  """A stand-in field whose outputs are moments of the rays, [C] -> [C]."""
  del params
  return {
    'rgb': rays.origins,
    'depth': rays.directions[..., 0],
    'acc': jnp.sum(rays.origins**2, axis=-1),
  }


def test_render_image_subapertures_average_the_sub_rays():
  """Each output is the mean over the pixel's sub-aperture rays.

  Reference, from the sub-aperture geometry (lens.split_aperture): the ring
  of centres averages to the chief ray's origin, every centre lies at
  distance rho = (A / 2) sqrt((1 - 1 / K) / 2) from it, and every sub-ray
  passes through o + l d, so the directions average to d. Hence the mean
  origin is o and the mean squared origin is |o|^2 + rho^2, whatever the
  ring's turn. 5 x 7 pixels in chunks of 3 (12 rays // K = 4): the last
  chunk is padded.
  """
  rng = np.random.default_rng(0)
  shape = (5, 7)
  num_sub = 4

  def field(width, scale=1.0):
    return jnp.asarray(rng.normal(size=(*shape, width)) * scale, jnp.float32)

  directions = field(3, 0.2).at[..., 2].set(-1.0)
  aperture = jnp.asarray(rng.uniform(0.1, 0.8, (*shape, 1)), jnp.float32)
  rays = utils.Rays(
    origins=field(3),
    directions=directions,
    viewdirs=directions / jnp.linalg.norm(directions, axis=-1, keepdims=True),
    radii=jnp.full((*shape, 1), 1e-3),
    near=jnp.full((*shape, 1), 0.5),
    far=jnp.full((*shape, 1), 5.0),
    aperture=aperture,
    focus_dist=jnp.asarray(rng.uniform(1.0, 4.0, (*shape, 1)), jnp.float32),
    ndc_near=jnp.zeros((*shape, 1)),
    ndc_focal=jnp.zeros((*shape, 1)),
  )
  out = renderer.render_image(
    _moment_render_fn, None, rays, 12, num_sub=num_sub
  )
  rho = np.asarray(aperture[..., 0]) / 2 * np.sqrt((1 - 1 / num_sub) / 2)
  origins = np.asarray(rays.origins, np.float64)
  assert out['rgb'].shape == (*shape, 3) and out['acc'].shape == shape
  np.testing.assert_allclose(out['rgb'], origins, atol=1e-5)
  np.testing.assert_allclose(out['depth'], directions[..., 0], atol=1e-5)
  np.testing.assert_allclose(
    out['acc'], np.sum(origins**2, axis=-1) + rho**2, rtol=1e-5, atol=1e-5
  )
  # Without sub-apertures the mean squared origin has no ring term.
  plain = renderer.render_image(_moment_render_fn, None, rays, 12)
  assert np.all(out['acc'] - plain['acc'] > 0.5 * rho**2)
  # The same key gives the same render (no flicker between frames).
  again = renderer.render_image(
    _moment_render_fn, None, rays, 12, num_sub=num_sub
  )
  np.testing.assert_array_equal(again['acc'], out['acc'])


def test_render_image_subapertures_of_a_pinhole_match_one_cone(debug_config):
  """With A = 0 the sub-rays are the ray: the model renders the same image."""
  config = debug_config()
  dataset, model, state, _, _ = _setup(config)
  render_fn = renderer.create_render_fn(model, config)
  rays = jax.tree.map(lambda x: x[0], dataset.rays)
  rays = rays.replace(aperture=jnp.zeros_like(rays.aperture))
  one = renderer.render_image(render_fn, state.params, rays, 96)
  many = renderer.render_image(render_fn, state.params, rays, 96, num_sub=3)
  np.testing.assert_allclose(many['rgb'], one['rgb'], atol=1e-5)
  np.testing.assert_allclose(many['acc'], one['acc'], atol=1e-5)


@pytest.mark.parametrize('blurred_rays', [0, 4])
def test_step_with_subapertures_trains(debug_config, blurred_rays):
  """Sub-aperture rays train, also with per-ray radius factors
  (Config.blurred_rays), which every sub-aperture of a ray shares."""
  config = debug_config(
    'Config.train_subapertures = 2',
    'Config.use_image_lens = True',
    f'Config.blurred_rays = {blurred_rays}',
  )
  _, _, state, train_step, data = _setup(config)
  data = data.replace(
    rays=data.rays.replace(aperture=jnp.full_like(data.rays.aperture, 0.2))
  )
  rng = jax.random.PRNGKey(1)
  for i in range(2):
    state, stats, rng = train_step(
      rng, state, data, _indices(i, data, config.batch_size)
    )
    assert int(stats['finite']) == 1
  assert int(state.step) == 2


def test_configure_grid_only_acts_for_a_scene_sized_grid(debug_config):
  config = debug_config()
  dataset = datasets.load_dataset('train', config)
  assert cli.configure_grid(config, dataset, write=True) is None
  config = debug_config("Model.encoding = 'grid'", 'Grid.scene_sized = False')
  assert cli.configure_grid(config, dataset, write=True) is None
  assert not os.path.exists(
    os.path.join(config.train_dir, cli.GRID_SIZING_FILE)
  )


def test_sharp_and_blurred_batch_gathers_both_kernels(debug_config):
  """gather_sharp_and_blurred: the batch's first B - count pixels under
  kernel 0, then its first count pixels again under the drawn kernel, with
  each ray's radius factor; when sharded "first" is each device's first."""
  config = debug_config(
    'Config.blur_kernel_sizes = (1, 3, 7)',
    'Config.blur_kernel_probs = (0.6, 0.3, 0.1)',
  )
  dataset = datasets.load_dataset('train', config)
  data = batching.make_train_data(dataset, config)
  indices = jnp.asarray(_indices(0, data, 8))
  (rays, target, _, weights), scales = batching.gather_sharp_and_blurred(
    data, jnp.asarray(2), indices, 2
  )
  images = np.asarray(data.images)
  want = np.concatenate([images[0, indices[:6]], images[2, indices[:2]]])
  np.testing.assert_array_equal(target, want)
  np.testing.assert_array_equal(
    rays.origins,
    np.asarray(data.rays.origins)[np.r_[indices[:6], indices[:2]]],
  )
  assert weights is None
  radius = np.asarray(data.radius_scales)
  np.testing.assert_array_equal(scales[:, 0], [radius[0]] * 6 + [radius[2]] * 2)
  mesh = types.SimpleNamespace(devices=np.zeros(2))
  picked = batching._leading_indices(jnp.arange(8), 4, mesh)
  np.testing.assert_array_equal(picked, [0, 1, 4, 5])
  with pytest.raises(ValueError, match='not divide over the 2 devices'):
    batching._leading_indices(jnp.arange(8), 3, mesh)


def test_step_with_blurred_rays_keeps_the_batch_sharp(debug_config):
  """Config.blurred_rays: the step's loss is the batch loss of the sharp
  rays plus the blurred ones under a blurred kernel, which it always draws
  (never kernel 0); the step trains."""
  config = debug_config(
    'Config.blur_kernel_sizes = (1, 3, 7)',
    'Config.blur_kernel_probs = (0.6, 0.3, 0.1)',
    'Config.blurred_rays = 4',
  )
  _, model, state, train_step, data = _setup(config)
  indices = jnp.asarray(_indices(0, data, config.batch_size))
  _, kernel_key, render_key = jax.random.split(jax.random.PRNGKey(0), 3)
  kernel = 1 + jax.random.categorical(kernel_key, data.kernel_logits[1:])
  batch, scales = batching.gather_sharp_and_blurred(data, kernel, indices, 4)
  assert batch[1].shape == (config.batch_size, 3)
  np.testing.assert_array_equal(scales[:-4], 1.0)
  assert np.all(np.asarray(scales[-4:]) > 1)
  want, _ = train_utils._batch_loss(
    state.params, model, config, batch, (render_key, None), scales
  )
  # The step donates its state: the reference is computed first.
  state, stats, _ = train_step(jax.random.PRNGKey(0), state, data, indices)
  np.testing.assert_allclose(stats['loss'], want, rtol=1e-4)
  kernels = {int(stats['kernel'])}
  for i in range(1, 12):
    state, stats, _ = train_step(jax.random.PRNGKey(i), state, data, indices)
    assert int(stats['finite']) == 1
    kernels.add(int(stats['kernel']))
  assert kernels == {1, 2}
