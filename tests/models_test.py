"""Tests for models.py: shapes, A = 0 equivalence, extreme lens values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import datasets
from nerfocus_jax import models
from nerfocus_jax import train_utils


@pytest.fixture
def model_and_rays(debug_config):
  config = debug_config()
  test = datasets.load_dataset('test', config)
  model, state, _ = train_utils.create_train_state(
    jax.random.PRNGKey(0), test, config
  )
  rays = jax.tree.map(lambda x: x[0].reshape(-1, x.shape[-1]), test.rays)
  return model, state.params, rays


def test_output_shapes_and_levels(model_and_rays):
  model, params, rays = model_and_rays
  outs = model.apply({'params': params}, None, rays, jnp.ones((1, 1)))
  assert len(outs) == len(model.num_samples)
  n = rays.origins.shape[0]
  for out, samples in zip(outs, model.num_samples, strict=True):
    assert out['rgb'].shape == (n, 3)
    assert out['weights'].shape == (n, samples)
    assert out['tdist'].shape == (n, samples + 1)


def test_deterministic_without_rng(model_and_rays):
  model, params, rays = model_and_rays
  a = model.apply({'params': params}, None, rays, jnp.ones((1, 1)))[-1]
  b = model.apply({'params': params}, None, rays, jnp.ones((1, 1)))[-1]
  np.testing.assert_array_equal(a['rgb'], b['rgb'])


def test_lens_models_agree_at_zero_aperture(model_and_rays):
  model, params, rays = model_and_rays
  out = {}
  for lm in ('diameter_sum', 'variance_sum'):
    out[lm] = model.clone(lens_model=lm).apply(
      {'params': params}, None, rays, jnp.ones((1, 1))
    )[-1]['rgb']
  np.testing.assert_allclose(out['diameter_sum'], out['variance_sum'], 1e-6)


def test_defocus_changes_render_only_out_of_focus(model_and_rays):
  model, params, rays = model_and_rays
  sharp = model.apply({'params': params}, None, rays, jnp.ones((1, 1)))[-1]
  blurry_rays = rays.replace(
    aperture=jnp.full_like(rays.aperture, 0.5),
    focus_dist=jnp.full_like(rays.focus_dist, 3.0),
  )
  blurry = model.apply({'params': params}, None, blurry_rays, jnp.ones((1, 1)))[
    -1
  ]
  assert np.abs(np.asarray(sharp['rgb'] - blurry['rgb'])).max() > 1e-4


def test_extreme_lens_values_are_finite(model_and_rays):
  """Apertures 0 to 100x the scene size, focus from the near bound to 1e6."""
  model, params, rays = model_and_rays
  apertures = [0.0, 1e-3, 0.5, 40.0, 400.0]
  focus_dists = [2.0, 3.5, 6.0, 1e3, 1e6]
  lens_grid = np.array([(a, f) for a in apertures for f in focus_dists])
  n = rays.origins.shape[0]
  tiled = jax.tree.map(lambda x: jnp.tile(x, (len(lens_grid), 1)), rays)
  tiled = tiled.replace(
    aperture=jnp.repeat(jnp.asarray(lens_grid[:, :1], jnp.float32), n, 0),
    focus_dist=jnp.repeat(jnp.asarray(lens_grid[:, 1:], jnp.float32), n, 0),
  )
  out = model.apply({'params': params}, None, tiled, jnp.ones((1, 1)))[-1]
  for key in ('rgb', 'depth', 'acc'):
    assert np.all(np.isfinite(out[key])), key


def test_gradients_finite_with_defocus(model_and_rays):
  model, params, rays = model_and_rays
  rays = rays.replace(
    aperture=jnp.full_like(rays.aperture, 2.0),
    focus_dist=jnp.full_like(rays.focus_dist, 4.0),
  )

  def loss(p):
    out = model.apply({'params': p}, jax.random.PRNGKey(0), rays, 1.0)[-1]
    return jnp.mean(out['rgb'] ** 2)

  grads = jax.grad(loss)(params)
  assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))


def test_bad_static_options_raise(model_and_rays):
  model, params, rays = model_and_rays
  with pytest.raises(ValueError, match='Model.encoding'):
    model.clone(encoding='fourier').apply({'params': params}, None, rays, 1.0)


def test_separate_coarse_mlp_has_its_own_parameters(debug_config):
  config = debug_config(
    'Model.coarse_net_depth = 1', 'Model.coarse_net_width = 8'
  )
  test = datasets.load_dataset('test', config)
  _, state, _ = train_utils.create_train_state(
    jax.random.PRNGKey(0), test, config
  )
  assert 'coarse_mlp' in state.params and 'mlp' in state.params
  assert models.num_params(state.params['coarse_mlp']) < models.num_params(
    state.params['mlp']
  )
