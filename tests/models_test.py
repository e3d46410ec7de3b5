"""Tests for models.py: shapes, A = 0 equivalence, extreme lens values."""

import dataclasses
import json
import os
import types

from flax import linen as nn
import gin
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import batching
from nerfocus_jax import checkpoints
from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import grid
from nerfocus_jax import models
from nerfocus_jax import train_utils
from nerfocus_jax import utils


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


_GRID_BINDINGS = (
  "Model.encoding = 'grid'",
  'Grid.num_levels = 3',
  'Grid.min_resolution = 4',
  'Grid.max_log2_table_size = 10',
  'MLP.net_depth = 1',
)


def _grid_state(config, dataset, write=True):
  cli.configure_grid(config, dataset, write=write)
  return train_utils.create_train_state(jax.random.PRNGKey(0), dataset, config)


def test_grid_trains_with_a_lens_and_subapertures(debug_config):
  """Grid steps are finite with A > 0 rays split into sub-apertures."""
  config = debug_config(
    *_GRID_BINDINGS, 'Config.train_subapertures = 2', 'Config.adam_eps = 1e-15'
  )
  dataset = datasets.load_dataset('train', config)
  model, state, lr_fn = _grid_state(config, dataset)
  assert 'grid' in state.params
  step = train_utils.create_train_step(model, config, lr_fn)
  data = jax.device_put(batching.make_train_data(dataset, config))
  data = data.replace(
    rays=data.rays.replace(aperture=jnp.full_like(data.rays.aperture, 0.3))
  )
  rng = jax.random.PRNGKey(1)
  table = np.asarray(state.params['grid']['table'])
  for i in range(3):
    indices = np.random.default_rng(i).integers(
      0, data.rays.origins.shape[0], config.batch_size, np.int32
    )
    state, stats, rng = step(rng, state, data, indices)
    assert int(stats['finite']) == 1 and np.isfinite(float(stats['loss']))
  assert int(state.step) == 3
  # The table learns (Adam with eps 1e-15 moves touched entries by ~lr).
  assert np.abs(np.asarray(state.params['grid']['table']) - table).max() > 1e-4


def test_grid_sizing_recorded_and_reused(debug_config):
  config = debug_config(*_GRID_BINDINGS)
  train = datasets.load_dataset('train', config)
  test = datasets.load_dataset('test', config)
  with pytest.raises(configs.ConfigError, match='grid_sizing.json'):
    cli.configure_grid(config, test)
  sizing = cli.configure_grid(config, train, write=True)
  assert os.path.isfile(os.path.join(config.train_dir, cli.GRID_SIZING_FILE))
  assert gin.query_parameter('Grid.max_resolution') == sizing['max_resolution']
  # eval.py and render.py load the test split and read the same sizing.
  again = cli.configure_grid(config, test)
  assert again == json.loads(json.dumps(sizing))
  # The checkpoint signature tells the grid from the MLP.
  grid_model, _, _ = train_utils.create_train_state(
    jax.random.PRNGKey(0), test, config
  )
  a = checkpoints.model_signature(grid_model)
  ipe = debug_config()
  ipe_model, _, _ = train_utils.create_train_state(
    jax.random.PRNGKey(0), test, ipe
  )
  b = checkpoints.model_signature(ipe_model)
  assert a['Model.encoding'] != b['Model.encoding']
  assert a['Grid.num_levels'] == '3' and b['Grid.num_levels'] == 'default'


def test_grid_table_factor_binding_sizes_the_table(debug_config):
  bindings = (*_GRID_BINDINGS, 'Grid.max_log2_table_size = 30')
  sizes = []
  for factor in (0.25, 4.0):
    config = debug_config(*bindings, f'Grid.table_factor = {factor}')
    os.makedirs(config.train_dir, exist_ok=True)
    path = os.path.join(config.train_dir, cli.GRID_SIZING_FILE)
    if os.path.isfile(path):
      os.remove(path)
    train = datasets.load_dataset('train', config)
    sizes.append(cli.configure_grid(config, train, write=True))
  assert sizes[0]['max_resolution'] == sizes[1]['max_resolution']
  # 16 times the entries per face vertex: four more bits of table.
  assert sizes[1]['log2_table_size'] == sizes[0]['log2_table_size'] + 4
  assert (
    gin.query_parameter('Grid.log2_table_size') == sizes[1]['log2_table_size']
  )


def test_grid_cells_per_pixel_binding_refines_the_finest_level(debug_config):
  """Grid.cells_per_pixel = 2 halves the finest cell against one per pixel
  (on the tiny scene's square pixels the two spacings agree)."""
  sizes = []
  for extra in ((), ('Grid.cells_per_pixel = 2.0',)):
    config = debug_config(*_GRID_BINDINGS, 'Grid.min_resolution = 1', *extra)
    os.makedirs(config.train_dir, exist_ok=True)
    path = os.path.join(config.train_dir, cli.GRID_SIZING_FILE)
    if os.path.isfile(path):
      os.remove(path)
    train = datasets.load_dataset('train', config)
    sizes.append(cli.configure_grid(config, train, write=True))
  np.testing.assert_allclose(sizes[1]['cell'], sizes[0]['cell'] / 2, rtol=1e-4)
  assert sizes[1]['max_resolution'] >= 2 * sizes[0]['max_resolution'] - 1


def _ndc_rays(n):
  """Forward-facing NDC rays: origins on the z = -1 plane, s in [0, 1]."""
  rng = np.random.default_rng(0)
  xy = rng.uniform(-0.8, 0.8, (n, 2)).astype(np.float32)
  origins = np.concatenate([xy, -np.ones((n, 1), np.float32)], -1)
  directions = np.concatenate([-0.1 * xy, 2 * np.ones((n, 1))], -1)
  directions = directions.astype(np.float32)
  ones = np.ones((n, 1), np.float32)
  return utils.Rays(
    origins=origins,
    directions=directions,
    viewdirs=directions / np.linalg.norm(directions, axis=-1, keepdims=True),
    radii=ones * 0.01,
    near=ones * 0.0,
    far=ones,
    aperture=ones * 0.05,
    focus_dist=ones * 3.0,
    ndc_near=ones,
    ndc_focal=ones * 2.0,
  )


def test_grid_renders_ndc_rays_with_finite_gradients(debug_config):
  config = debug_config(
    *_GRID_BINDINGS,
    'Grid.scene_sized = False',
    'Grid.box_half_size = 1.0',
    'Grid.max_resolution = 16',
    'Grid.log2_table_size = 10',
    "Model.ray_shape = 'cylinder'",
  )
  rays = jax.tree.map(jnp.asarray, _ndc_rays(32))
  model, state, _ = train_utils.create_train_state(
    jax.random.PRNGKey(0), types.SimpleNamespace(rays=rays), config
  )

  @jax.jit
  def loss_and_grad(params):
    def loss(p):
      outs = model.apply({'params': p}, jax.random.PRNGKey(0), rays, 1.0)
      return jnp.mean(outs[-1]['rgb'] ** 2) + jnp.mean(outs[-1]['acc'])

    return jax.value_and_grad(loss)(params)

  value, grads = loss_and_grad(state.params)
  assert np.isfinite(float(value))
  assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))
  assert float(jnp.abs(grads['grid']['table']).max()) > 0


def test_grid_that_cannot_fit_is_a_one_line_error(debug_config):
  config = debug_config(
    *_GRID_BINDINGS, 'Grid.scene_sized = False', 'Grid.log2_table_size = 40'
  )
  test = datasets.load_dataset('test', config)
  with pytest.raises(ValueError, match='Grid: grid log2_table_size'):
    train_utils.create_train_state(jax.random.PRNGKey(0), test, config)


# A small, unsized grid whose table starts far from zero, so that its
# readings differ visibly between the variants compared below.
_SMALL_GRID_BINDINGS = (
  *_GRID_BINDINGS,
  'Grid.scene_sized = False',
  'Grid.max_resolution = 32',
  'Grid.log2_table_size = 10',
  'Grid.init_range = 0.5',
)


def _variant_renders(debug_config, variants, aperture=0.2):
  """Renders of grid variants that share the first variant's parameters.

  Args:
    debug_config: the fixture.
    variants: {name: extra gin bindings}.
    aperture: the aperture of the 'lens' batch.

  Returns:
    {name: {'sharp', 'kernel', 'lens': [N, 3] rgb}}: a sharp batch, the
    same rays with a blur kernel's radius scale of 2, and with an aperture.
  """
  renders = {}
  params = None
  for name, extra in variants.items():
    config = debug_config(*_SMALL_GRID_BINDINGS, *extra)
    test = datasets.load_dataset('test', config)
    model, state, _ = train_utils.create_train_state(
      jax.random.PRNGKey(0), test, config
    )
    params = state.params if params is None else params
    rays = jax.tree.map(
      lambda x: x[0, ::4, ::4].reshape(-1, x.shape[-1]), test.rays
    )
    lensed = rays.replace(aperture=jnp.full_like(rays.aperture, aperture))

    def rgb(r, scale, model=model, params=params):
      out = model.apply(
        {'params': params}, jax.random.PRNGKey(3), r, jnp.full((1, 1), scale)
      )
      return np.asarray(out[-1]['rgb'])

    renders[name] = {
      'sharp': rgb(rays, 1.0),
      'kernel': rgb(rays, 2.0),
      'lens': rgb(lensed, 1.0),
    }
  return renders


def test_wide_only_multisampling_reads_sharp_batches_at_the_means(debug_config):
  """Grid.multisample_wide_only: a batch of sharp cones (kernel 1, A = 0)
  renders as the means-only grid, and a batch with a wide cone (a blur
  kernel's radius scale, or any aperture > 0) as the always multisampled
  one, up to float32 rounding, with the same parameters and key."""
  renders = _variant_renders(
    debug_config,
    {
      'means': ('Grid.num_multisamples = 1',),
      'always': ('Grid.num_multisamples = 6',),
      'wide_only': (
        'Grid.num_multisamples = 6',
        'Grid.multisample_wide_only = True',
      ),
    },
  )
  # The means and the multisamples differ, so the equalities below choose.
  assert (
    np.abs(renders['means']['lens'] - renders['always']['lens']).max() > 1e-3
  )
  # Two differently compiled programs (one with a lax.cond) agree only up
  # to float32 rounding: a few ulps of colours in [0, 1].
  np.testing.assert_allclose(
    renders['wide_only']['sharp'],
    renders['means']['sharp'],
    rtol=0,
    atol=8 * np.finfo(np.float32).eps,
  )
  for batch in ('kernel', 'lens'):
    np.testing.assert_allclose(
      renders['wide_only'][batch], renders['always'][batch], atol=1e-6
    )


def test_means_scale_selects_the_downweighting(debug_config):
  """Grid.means_scale = 'cross_section' reads the means with less
  downweighting than 'rms' (whose scale includes the frustum's length), so
  the fine levels carry more of a sharp render; a bad name is an error."""
  means = 'Grid.num_multisamples = 1'
  renders = _variant_renders(
    debug_config,
    {
      name: (means, f"Grid.means_scale = '{name}'")
      for name in grid.MEANS_SCALES
    },
  )
  assert (
    np.abs(renders['rms']['sharp'] - renders['cross_section']['sharp']).max()
    > 1e-3
  )
  config = debug_config(
    *_SMALL_GRID_BINDINGS, means, "Grid.means_scale = 'diagonal'"
  )
  test = datasets.load_dataset('test', config)
  with pytest.raises(ValueError, match='Grid.means_scale must be one of'):
    train_utils.create_train_state(jax.random.PRNGKey(0), test, config)


def test_broadcast_concat_dense_is_dense_of_the_concatenation():
  """The view layer adds its per-ray half once per ray: the same parameters
  (names, shapes, initial values) and outputs as nn.Dense over
  concat([x, broadcast(y)])."""
  rng = np.random.default_rng(0)
  x = jnp.asarray(rng.normal(size=(7, 5, 24)), jnp.float32)
  y = jnp.asarray(rng.normal(size=(7, 27)), jnp.float32)
  both = jnp.concatenate([x, jnp.broadcast_to(y[:, None], (7, 5, 27))], -1)
  layer = models._BroadcastConcatDense(32)
  dense = nn.Dense(32)
  params = layer.init(jax.random.PRNGKey(3), x, y)
  reference = dense.init(jax.random.PRNGKey(3), both)
  for a, b in zip(
    jax.tree.leaves(params), jax.tree.leaves(reference), strict=True
  ):
    np.testing.assert_array_equal(a, b)
  np.testing.assert_allclose(
    layer.apply(params, x, y),
    dense.apply(params, both),
    rtol=1e-6,
    atol=1e-6,
  )


def test_a_proposal_grid_places_the_fine_samples_and_trains(debug_config):
  """Model.coarse_field = 'proposal_grid': the coarse level has weights but
  no colour, the interlevel loss trains the proposal table (and only the
  interlevel loss does), and the step and renders stay finite."""
  config = debug_config(
    *_GRID_BINDINGS,
    "Model.coarse_field = 'proposal_grid'",
    'ProposalGrid.resolution = 8',
  )
  dataset = datasets.load_dataset('train', config)
  model, state, lr_fn = _grid_state(config, dataset)
  assert 'proposal' in state.params and 'coarse_mlp' not in state.params
  rays = jax.tree.map(lambda x: x.reshape(-1, x.shape[-1])[:16], dataset.rays)
  outs = model.apply({'params': state.params}, None, rays, jnp.ones((1, 1)))
  assert set(outs[0]) == {'weights', 'tdist'} and 'rgb' in outs[-1]
  step = train_utils.create_train_step(model, config, lr_fn)
  data = jax.device_put(batching.make_train_data(dataset, config))
  table = np.asarray(state.params['proposal']['table'])
  rng = jax.random.PRNGKey(1)
  for i in range(3):
    indices = np.random.default_rng(i).integers(
      0, data.rays.origins.shape[0], config.batch_size, np.int32
    )
    state, stats, rng = step(rng, state, data, indices)
    assert int(stats['finite']) == 1
  assert np.abs(np.asarray(state.params['proposal']['table']) - table).max() > 0
  no_interlevel = dataclasses.replace(config, interlevel_loss_mult=0.0)
  grads = jax.grad(
    lambda p: train_utils._batch_loss(
      p,
      model,
      no_interlevel,
      (rays, jnp.zeros((16, 3)), None, None),
      (jax.random.PRNGKey(0), None),
      jnp.ones((1, 1)),
    )[0]
  )(state.params)
  np.testing.assert_array_equal(grads['proposal']['table'], 0.0)


def test_a_proposal_grid_needs_the_grid_field(debug_config):
  config = debug_config("Model.coarse_field = 'proposal_grid'")
  dataset = datasets.load_dataset('test', config)
  with pytest.raises(ValueError, match="needs Model.encoding = 'grid'"):
    train_utils.create_train_state(jax.random.PRNGKey(0), dataset, config)
