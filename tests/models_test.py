"""Tests for models.py: shapes, A = 0 equivalence, extreme lens values."""

import dataclasses
import functools
import json
import os
import types

from flax import linen as nn
import gin
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scene_fixtures

from nerfocus_jax import batching
from nerfocus_jax import checkpoints
from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import contraction
from nerfocus_jax import datasets
from nerfocus_jax import grid
from nerfocus_jax import grid_sizing
from nerfocus_jax import models
from nerfocus_jax import stepfun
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
  apply = jax.jit(model.apply)
  out = apply({'params': params}, None, tiled, jnp.ones((1, 1)))[-1]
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

  grads = jax.jit(jax.grad(loss))(params)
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
    apply = jax.jit(model.apply)

    def rgb(r, scale, apply=apply, params=params):
      out = apply(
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


def test_downweighting_selects_the_levels_weights(debug_config):
  """Grid.downweighting = 'gaussian' reads a sharp cone much as 'erf' does
  and a wide one (a lens) differently, since it drops the fine levels that
  erf still reads a tenth of; a bad name is an error."""
  means = 'Grid.num_multisamples = 1'
  renders = _variant_renders(
    debug_config,
    {
      name: (means, f"Grid.downweighting = '{name}'")
      for name in grid.DOWNWEIGHTINGS
    },
    aperture=1.0,
  )
  diff = {
    batch: np.abs(renders['erf'][batch] - renders['gaussian'][batch]).max()
    for batch in ('sharp', 'lens')
  }
  assert diff['lens'] > 1e-3
  assert diff['lens'] > diff['sharp']
  config = debug_config(
    *_SMALL_GRID_BINDINGS, means, "Grid.downweighting = 'box'"
  )
  test = datasets.load_dataset('test', config)
  with pytest.raises(ValueError, match='Grid.downweighting must be one of'):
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


def _mlp_reference(params, x, view_enc, skip_layer):
  """mip-NeRF's MLP in float64 numpy, every layer applied as written (the
  bottleneck too): [n_rays, n, F], [n_rays, V] -> rgb, density."""
  p = jax.tree.map(lambda a: np.asarray(a, np.float64), params)
  x, view_enc = np.asarray(x, np.float64), np.asarray(view_enc, np.float64)

  def dense(name, v):
    return v @ p[name]['kernel'] + p[name]['bias']

  inputs, depth = x, 0
  while f'trunk_{depth}' in p:
    x = np.maximum(dense(f'trunk_{depth}', x), 0)
    if skip_layer > 0 and depth % skip_layer == 0 and depth > 0:
      x = np.concatenate([x, inputs], -1)
    depth += 1
  density = np.logaddexp(0, dense('density', x)[..., 0] - 1)
  x = dense('bottleneck', x)
  view = np.broadcast_to(view_enc[:, None], x.shape[:-1] + view_enc.shape[-1:])
  x = np.concatenate([x, view], -1)
  i = 0
  while f'view_{i}' in p:
    x = np.maximum(dense(f'view_{i}', x), 0)
    i += 1
  rgb = 1 / (1 + np.exp(-dense('rgb', x))) * 1.002 - 0.001
  return rgb, density


@pytest.mark.parametrize(
  'depth, skip_layer, view_depth', [(2, 0, 1), (5, 4, 2), (2, 0, 0)]
)
def test_mlp_with_the_bottleneck_folded_is_mip_nerf_s_mlp(
  depth, skip_layer, view_depth
):
  """The linear bottleneck is folded into the view layer's product (one
  per-sample product instead of two), yet the parameters keep nn.Dense's
  names and shapes, and rgb, density and their gradients match mip-NeRF's
  layers applied one by one (float64 numpy)."""
  rng = np.random.default_rng(1)
  x = jnp.asarray(rng.normal(size=(6, 9, 24)), jnp.float32)
  view_enc = jnp.asarray(rng.normal(size=(6, 27)), jnp.float32)
  mlp = models.MLP(
    net_depth=depth,
    net_width=48,
    net_depth_viewdirs=view_depth,
    net_width_viewdirs=32,
    skip_layer=skip_layer,
  )
  params = mlp.init(jax.random.PRNGKey(0), x, view_enc)['params']
  trunk_out = 48 + (24 if skip_layer and depth - 1 >= skip_layer else 0)
  assert params['bottleneck']['kernel'].shape == (trunk_out, 48)
  assert params['bottleneck']['bias'].shape == (48,)
  first = 'view_0' if view_depth else 'rgb'
  assert params[first]['kernel'].shape[0] == 48 + 27
  # Nonzero biases, so the folded bias term is exercised.
  params = jax.tree.map(
    lambda a: a + 0.1 * jnp.asarray(rng.normal(size=a.shape), a.dtype),
    params,
  )
  rgb, density = mlp.apply({'params': params}, x, view_enc)
  ref_rgb, ref_density = _mlp_reference(params, x, view_enc, skip_layer)
  np.testing.assert_allclose(rgb, ref_rgb, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(density, ref_density, rtol=1e-5, atol=1e-5)

  weights = rng.normal(size=(6, 9, 3))

  def loss(p):
    rgb, density = mlp.apply({'params': p}, x, view_enc)
    return jnp.sum(rgb * weights) + jnp.sum(jnp.sin(density))

  grads = jax.jit(jax.grad(loss))(params)
  eps = 1e-6  # float64 differences; small enough not to cross a ReLU kink
  for name in ('bottleneck', first):
    for leaf in ('kernel', 'bias'):
      g = np.asarray(grads[name][leaf]).ravel()
      for index in rng.choice(g.size, min(4, g.size), replace=False):

        def shifted(delta, name=name, leaf=leaf, index=index):
          q = jax.tree.map(lambda a: np.asarray(a, np.float64), params)
          q[name][leaf].ravel()[index] += delta
          r, d = _mlp_reference(q, x, view_enc, skip_layer)
          return np.sum(r * weights) + np.sum(np.sin(d))

        numeric = (shifted(eps) - shifted(-eps)) / (2 * eps)
        np.testing.assert_allclose(g[index], numeric, rtol=2e-3, atol=2e-4)


def test_the_distortion_loss_adds_to_the_batch_loss_and_trains(debug_config):
  """Config.distortion_loss_mult > 0 adds that times the fine level's
  distortion loss (stepfun.lossfun_distortion) to the batch loss, and the
  train step stays finite."""
  config = debug_config(
    *_GRID_BINDINGS,
    "Model.coarse_field = 'proposal_grid'",
    'ProposalGrid.resolution = 8',
    'Config.distortion_loss_mult = 0.5',
  )
  dataset = datasets.load_dataset('train', config)
  model, state, lr_fn = _grid_state(config, dataset)
  rays = jax.tree.map(lambda x: x.reshape(-1, x.shape[-1])[:16], dataset.rays)
  key, radius_scale = jax.random.PRNGKey(0), jnp.ones((1, 1))
  batch = (rays, jnp.zeros((16, 3)), None, None)

  def loss(c):
    return jax.jit(
      lambda p: train_utils._batch_loss(
        p, model, c, batch, (key, None), radius_scale
      )[0]
    )(state.params)

  without = dataclasses.replace(config, distortion_loss_mult=0.0)
  fine = jax.jit(
    lambda p: model.apply({'params': p}, key, rays, radius_scale)[-1]
  )(state.params)
  s = stepfun.normalized_distance(
    fine['tdist'], rays.near, rays.far, model.lindisp
  )
  expected = 0.5 * stepfun.lossfun_distortion(s, fine['weights'])
  assert float(expected) > 0
  np.testing.assert_allclose(
    loss(config) - loss(without), expected, rtol=1e-3, atol=1e-6
  )
  step = train_utils.create_train_step(model, config, lr_fn)
  data = jax.device_put(batching.make_train_data(dataset, config))
  indices = np.arange(config.batch_size, dtype=np.int32)
  _, stats, _ = step(jax.random.PRNGKey(1), state, data, indices)
  assert int(stats['finite']) == 1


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
  grads = jax.jit(
    jax.grad(
      lambda p: train_utils._batch_loss(
        p,
        model,
        no_interlevel,
        (rays, jnp.zeros((16, 3)), None, None),
        (jax.random.PRNGKey(0), None),
        jnp.ones((1, 1)),
      )[0]
    )
  )(state.params)
  np.testing.assert_array_equal(grads['proposal']['table'], 0.0)


def test_a_proposal_grid_needs_the_grid_field(debug_config):
  config = debug_config("Model.coarse_field = 'proposal_grid'")
  dataset = datasets.load_dataset('test', config)
  with pytest.raises(ValueError, match="needs Model.encoding = 'grid'"):
    train_utils.create_train_state(jax.random.PRNGKey(0), dataset, config)


def _softplus(x):
  return np.logaddexp(0.0, x)


def _proposal_table(res, background, blobs):
  """A proposal table of raw values: background, and {(x, y, z) vertex:
  raw value} (dense_indices' order)."""
  table = np.full(((res + 1) ** 3, 1), background, np.float32)
  for (i, j, k), value in blobs.items():
    table[i + (res + 1) * (j + (res + 1) * k), 0] = value
  return jnp.asarray(table)


def _disk_density_range(table, res, bias, centres, radius, num=33):
  """float64 max and min over the disk of radius (world units) normal to z
  about each centre [N, 3] of the box [-1, 1]^3's trilinear density."""
  raw = np.asarray(table, np.float64).reshape((res + 1,) * 3)  # [z, y, x]
  rho = np.linspace(0.0, radius, num)[:, None]
  theta = np.linspace(0.0, 2 * np.pi, 72, endpoint=False)[None]
  offsets = np.stack(
    [rho * np.cos(theta), rho * np.sin(theta), 0 * rho * theta], -1
  ).reshape(-1, 3)
  x = (centres[:, None] + offsets + 1.0) / 2.0  # [N, K, 3] unit box
  inside = np.all((x >= 0) & (x <= 1), axis=-1)
  pos = np.clip(x, 0, 1) * res
  base = np.clip(np.floor(pos), 0, res - 1).astype(int)
  frac = pos - base
  value = np.zeros(x.shape[:-1])
  for corner in np.ndindex(2, 2, 2):
    w = np.prod(np.where(corner, frac, 1 - frac), axis=-1)
    i, j, k = (base + corner).transpose(2, 0, 1)
    value += w * raw[k, j, i]
  density = _softplus(value + bias) * inside
  return density.max(axis=-1), density.min(axis=-1)


def test_proposal_bounds_the_density_over_a_wide_cone_s_cross_section():
  """ProposalGrid with one dense vertex (a blob) 10 cells beside a ray:
  for cones under a cell wide it reads the axis as cone_levels = 0 does;
  every wider cone's upper bound is >= the max and its lower bound <= the
  min of the float64 brute-force density over its cross-section's disk;
  a cone as wide as the blob's distance plus a cell reads the blob's full
  density at its depth (the axis read, cone_levels 0, reads empty space
  there); a cone whose level reaches short of the blob reads empty
  space."""
  res, bias = 32, -1.0
  cell = 2.0 / res
  blob = 6.0
  table = _proposal_table(res, -8.0, {(16, 16, 16): blob})
  d = 10 * cell
  z = np.linspace(-0.9, 0.9, 61)
  points = np.stack([np.full_like(z, d), 0 * z, z], -1)
  empty = _softplus(-8.0 + bias)

  # One compiled read per cone_levels: quicker than dispatching each op.
  reads = {
    levels: jax.jit(
      functools.partial(
        models.ProposalGrid(resolution=res, cone_levels=levels).apply,
        {'params': {'table': table}},
        jnp.asarray(points, jnp.float32),
        box_center=jnp.zeros(3),
        box_half_size=1.0,
      )
    )
    for levels in (0, 4)
  }

  def read(radius, cone_levels):
    out = reads[cone_levels](jnp.full(z.shape, radius, jnp.float32))
    return tuple(np.asarray(v, np.float64) for v in out)

  axis, _ = read(0.0, 0)
  np.testing.assert_allclose(axis, empty, rtol=1e-5)
  for cells in (0.0, 0.5, 0.99):
    for v in read(cells * cell, 4):
      np.testing.assert_array_equal(v, read(cells * cell, 0)[0])
  for cells in (1.0, 2.0, 3.0):
    # Level 1: it reads nothing farther than (cover + 2) 2 cells, plus the
    # blob's own cell, from the axis.
    assert (grid.MAX_PYRAMID_COVER + 2) * 2 + 1 < 10
    high, low = read(cells * cell, 4)
    np.testing.assert_allclose(high, empty, rtol=1e-5)
  for cells in (1.0, 3.0, 7.0, 9.0, 10.0, 11.0, 13.0):
    high, low = read(cells * cell, 4)
    ref_max, ref_min = _disk_density_range(
      table, res, bias, points, cells * cell
    )
    assert np.all(high >= ref_max * (1 - 1e-5))
    assert np.all(low <= ref_min * (1 + 1e-5) + 1e-12)
  at_blob = np.argmin(np.abs(z))
  high, _ = read(11 * cell, 4)
  assert high[at_blob] >= _softplus(blob + bias) * (1 - 1e-5)
  axis_wide, _ = read(11 * cell, 0)
  np.testing.assert_allclose(axis_wide[at_blob], empty, rtol=1e-5)


def _blob_model(debug_config, cone_levels):
  """A proposal-grid Model on the box [-1, 1]^3 (32^3 proposal), with
  64 + 32 samples, and its variables."""
  config = debug_config(
    "Model.encoding = 'grid'",
    "Model.coarse_field = 'proposal_grid'",
    'Model.num_samples = (64, 32)',
    'Grid.scene_sized = False',
    'Grid.box_half_size = 1.0',
    'Grid.num_levels = 2',
    'Grid.min_resolution = 4',
    'Grid.max_resolution = 8',
    'Grid.log2_table_size = 10',
    'MLP.net_depth = 1',
    'ProposalGrid.resolution = 32',
    f'ProposalGrid.cone_levels = {cone_levels}',
  )
  return models.construct_model(jax.random.PRNGKey(0), _lens_rays(0.0), config)


def _lens_rays(aperture, d=0.3, n=1):
  """n rays along +z at x = d from z = -3 (t is depth; the box's centre at
  t = 3), near 1, far 5, focused at 1.5 with this aperture."""

  def column(*v):
    return jnp.tile(jnp.asarray([v], jnp.float32), (n, 1))

  return utils.Rays(
    origins=column(d, 0.0, -3.0),
    directions=column(0.0, 0.0, 1.0),
    viewdirs=column(0.0, 0.0, 1.0),
    radii=column(1e-3),
    near=column(1.0),
    far=column(5.0),
    aperture=column(aperture),
    focus_dist=column(1.5),
    ndc_near=column(0.0),
    ndc_focal=column(0.0),
  )


def test_a_wide_cone_s_fine_samples_reach_a_blob_beside_its_axis(
  debug_config,
):
  """Never skips a frustum a wide cone still reads: an opaque blob at
  t = 3, 0.3 (4.8 proposal cells) beside a ray whose axis meets another
  opaque blob at t = 3.75. The pinhole ray's fine samples go to the second
  blob and leave the first one's interval [3 - 2 cells, 3 + 2 cells]
  without a fine interval; through a lens whose composite cone has a
  radius of 0.4 at t = 3, some fine intervals lie in it. The axis-only
  read (cone_levels 0) skips it for the wide cone too."""
  blobs = {(16, 16, 16): 30.0, (21, 16, 28): 30.0}
  cell = 2.0 / 32
  t_blob = 3.0

  def intervals_at_blob(cone_levels, aperture):
    model, variables = _blob_model(debug_config, cone_levels)
    params = dict(variables['params'])
    params['proposal'] = {'table': _proposal_table(32, -10.0, blobs)}
    # Jitted: one compile is quicker than dispatching the ops one by one.
    outs = jax.jit(model.apply)(
      {'params': params}, None, _lens_rays(aperture), jnp.ones((1, 1))
    )
    t = np.asarray(outs[-1]['tdist'][0])
    return np.sum((t[:-1] >= t_blob - 2 * cell) & (t[1:] <= t_blob + 2 * cell))

  # The composite radius at t = 3: 0.8 * 1.5 / 3 = 0.4 > 0.3 + a cell.
  assert intervals_at_blob(4, 0.8) >= 1
  assert intervals_at_blob(4, 0.0) == 0
  assert intervals_at_blob(0, 0.8) == 0


def test_proposal_loss_gradients_are_finite_for_wide_cones(debug_config):
  """The interlevel loss's gradient with respect to the proposal table is
  finite and non-zero through the pyramids, for wide cones on a random
  table and on a constant one (every window tied), both nearly empty so
  the field's weights exceed the proposal's."""
  model, variables = _blob_model(debug_config, 4)
  rays = _lens_rays(0.8, n=8)
  rays = rays.replace(
    origins=rays.origins.at[:, 0].set(jnp.linspace(-0.6, 0.6, 8))
  )
  params = dict(variables['params'])

  def loss(table):
    outs = model.apply(
      {'params': {**params, 'proposal': {'table': table}}},
      jax.random.PRNGKey(1),
      rays,
      jnp.ones((1, 1)),
    )
    fine = outs[-1]
    return stepfun.lossfun_outer(
      fine['tdist'], fine['weights'], outs[0]['tdist'], outs[0]['weights']
    )

  rng = np.random.default_rng(0)
  shape = params['proposal']['table'].shape
  value_and_grad = jax.jit(jax.value_and_grad(loss))
  for table in (
    jnp.full(shape, -6.0),
    jnp.asarray(rng.normal(size=shape) - 6, jnp.float32),
  ):
    value, g = value_and_grad(table)
    assert float(value) > 0 and np.all(np.isfinite(g))
    assert np.abs(np.asarray(g)).max() > 0


_PROPOSAL_BINDINGS = (
  *_GRID_BINDINGS,
  "Model.coarse_field = 'proposal_grid'",
  'ProposalGrid.resolution = 8',
)


@pytest.mark.parametrize(
  'bindings', [(), _PROPOSAL_BINDINGS], ids=['ipe', 'grid_proposal']
)
def test_contraction_default_renders_unchanged(debug_config, bindings):
  """Model.contraction absent and bound to its default 'none' give the same
  parameters and bit-for-bit the same renders."""
  renders = []
  for extra in ((), ("Model.contraction = 'none'",)):
    config = debug_config(*bindings, *extra)
    dataset = datasets.load_dataset('test', config)
    model, state, _ = _grid_state(config, dataset)
    assert model.contraction == 'none'
    rays = jax.tree.map(lambda x: x.reshape(-1, x.shape[-1])[:32], dataset.rays)
    outs = model.apply(
      {'params': state.params}, jax.random.PRNGKey(3), rays, jnp.ones((1, 1))
    )
    renders.append((state.params, outs))
  for a, b in zip(*map(jax.tree.leaves, renders), strict=True):
    np.testing.assert_array_equal(a, b)


def test_contraction_changes_the_reads_and_stays_finite(model_and_rays):
  """The debug scene's samples lie outside the unit ball, so contracting
  them changes the render; renders and gradients stay finite."""
  model, params, rays = model_and_rays
  plain = model.apply({'params': params}, None, rays, jnp.ones((1, 1)))[-1]
  contracted = model.clone(contraction='mipnerf360')
  out = contracted.apply({'params': params}, None, rays, jnp.ones((1, 1)))[-1]
  assert np.abs(np.asarray(out['rgb'] - plain['rgb'])).max() > 1e-4

  def loss(p):
    outs = contracted.apply({'params': p}, jax.random.PRNGKey(0), rays, 1.0)
    return jnp.mean(outs[-1]['rgb'] ** 2)

  grads = jax.jit(jax.grad(loss))(params)
  assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))
  with pytest.raises(ValueError, match='Model.contraction must be one of'):
    model.clone(contraction='zipnerf').apply({'params': params}, None, rays, 1)


def test_grid_reads_contracted_space_in_foreground_units():
  """A foreground ball (c, R) reads the grid at contract((x - c) / R) with
  standard deviations / R: the same features as the unit ball's reads of
  the Gaussians moved and scaled by hand."""
  module = models.Grid(
    scene_sized=False,
    box_half_size=2.0,
    max_resolution=32,
    log2_table_size=10,
    num_multisamples=1,
    init_range=0.5,
  )
  rng = np.random.default_rng(0)
  means = jnp.asarray(rng.normal(size=(4, 6, 3)) * 8, jnp.float32)
  covs = jnp.asarray(rng.uniform(0.01, 0.5, (4, 6, 3)), jnp.float32)
  center, radius = (1.0, -2.0, 0.5), 3.0
  args = (None, None, None, None)
  variables = module.init(jax.random.PRNGKey(0), *args, (means, covs))
  moved = contraction.to_foreground_units(means, center, radius)
  ball = module.apply(
    variables, *args, (means, covs), False, None, 'mipnerf360',
    (center, radius),
  )  # fmt: skip
  unit = module.apply(
    variables, *args, (moved, covs / radius**2), False, None, 'mipnerf360'
  )
  np.testing.assert_allclose(ball[0], unit[0], rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(ball[1], unit[1])
  # And the ball changes the reads (a different radius is another space).
  other = module.apply(
    variables, *args, (means, covs), False, None, 'mipnerf360', (center, 1.0)
  )
  assert np.abs(np.asarray(other[0] - ball[0])).max() > 1e-3


def test_foreground_radius_must_be_positive(model_and_rays):
  model, params, rays = model_and_rays
  bad = model.clone(contraction='mipnerf360', foreground_radius=0.0)
  with pytest.raises(ValueError, match='Model.foreground_radius > 0'):
    bad.apply({'params': params}, None, rays, 1)
  # None (the cameras' ball) is bound by the scene-sized grid's sizing; a
  # model without one cannot contract.
  unsized = model.clone(contraction='mipnerf360', foreground_radius=None)
  with pytest.raises(ValueError, match='scene-sized grid'):
    unsized.apply({'params': params}, None, rays, 1)
  # Uncontracted, the ball is unused.
  plain = model.clone(foreground_radius=None)
  out = plain.apply({'params': params}, None, rays, 1)
  assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(out))


def test_contraction_needs_the_contracted_grid_box(debug_config):
  config = debug_config(
    *_GRID_BINDINGS,
    "Model.contraction = 'mipnerf360'",
    'Grid.scene_sized = False',
    'Grid.box_half_size = 1.5',
  )
  dataset = datasets.load_dataset('test', config)
  with pytest.raises(ValueError, match='Grid.box_half_size 2.0'):
    train_utils.create_train_state(jax.random.PRNGKey(0), dataset, config)


DEBUG_GIN = os.path.join(configs.REPO_DIR, 'gin_configs', 'debug.gin')
UNBOUNDED_GIN = os.path.join(configs.REPO_DIR, 'gin_configs', 'unbounded.gin')


@pytest.mark.parametrize(
  'bindings',
  [
    (*_GRID_BINDINGS, 'ProposalGrid.resolution = 8'),
    # IPE has no scene-sized grid to find the cameras' ball: bind one.
    (
      "Model.coarse_field = 'mlp'",
      "Model.encoding = 'ipe'",
      'Model.foreground_radius = 1.0',
    ),
  ],
  ids=['grid_proposal', 'ipe'],
)
def test_unbounded_gin_trains_a_step_to_a_far_bound(
  tiny_scene, tmp_path, bindings
):
  """debug.gin + unbounded.gin (contraction, disparity sampling, the proposal
  grid, far 1e3, black background) on the Blender-layout debug scene: one
  train step with a finite loss and finite gradients."""
  configs.parse_gin(
    [DEBUG_GIN, UNBOUNDED_GIN],
    [*bindings, 'Model.num_samples = (8, 8)'],
    data_dir=tiny_scene,
    train_dir=str(tmp_path / 'run'),
  )
  config = configs.load_config()
  assert config.far == 1e3 and not config.white_bkgd
  dataset = datasets.load_dataset('train', config)
  np.testing.assert_array_equal(dataset.rays.far, 1e3)
  model, state, lr_fn = _grid_state(config, dataset)
  assert model.contraction == 'mipnerf360' and model.lindisp
  if model.encoding == 'grid':
    assert 'proposal' in state.params
    assert gin.query_parameter('Grid.box_half_size') == 2.0
    # The foreground ball is the training cameras', found, bound and
    # recorded by the sizing.
    centre, radius = grid_sizing.foreground_from_cameras(
      dataset.camtoworlds, config.near
    )
    np.testing.assert_allclose(model.foreground_center, centre)
    assert model.foreground_radius == pytest.approx(radius)
    recorded = utils.load_json(
      os.path.join(config.train_dir, cli.GRID_SIZING_FILE)
    )
    assert recorded['foreground_radius'] == pytest.approx(radius)
  rays = jax.tree.map(lambda x: x.reshape(-1, x.shape[-1])[:16], dataset.rays)
  grads = jax.grad(
    lambda p: train_utils._batch_loss(
      p,
      model,
      config,
      (rays, jnp.full((16, 3), 0.5), None, None),
      (jax.random.PRNGKey(0), None),
      jnp.ones((1, 1)),
    )[0]
  )(state.params)
  assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))
  step = train_utils.create_train_step(model, config, lr_fn)
  data = jax.device_put(batching.make_train_data(dataset, config))
  indices = np.random.default_rng(0).integers(
    0, data.rays.origins.shape[0], config.batch_size, np.int32
  )
  # The step donates the state: keep a host copy.
  before = [np.asarray(x) for x in jax.tree.leaves(state.params)]
  state, stats, _ = step(jax.random.PRNGKey(1), state, data, indices)
  assert int(stats['finite']) == 1 and np.isfinite(float(stats['loss']))
  assert int(state.step) == 1
  moved = [
    np.abs(a - np.asarray(b)).max()
    for a, b in zip(before, jax.tree.leaves(state.params), strict=True)
  ]
  assert max(moved) > 0


BACKDROP_GIN = os.path.join(configs.REPO_DIR, 'gin_configs', 'backdrop.gin')


def test_a_learned_background_is_composited_and_trained(tiny_scene, tmp_path):
  """backdrop.gin: the rays' remaining transmittance shows one trained RGB
  colour (the images' border colour at first); the render is the
  black-background render plus (1 - acc) times it, and a step towards white
  targets raises it."""
  configs.parse_gin(
    [DEBUG_GIN, BACKDROP_GIN],
    ['Model.num_samples = (8, 8)'],
    data_dir=tiny_scene,
    train_dir=str(tmp_path / 'run'),
  )
  config = configs.load_config()
  assert not config.white_bkgd
  dataset = datasets.load_dataset('train', config)
  model, state, lr_fn = train_utils.create_train_state(
    jax.random.PRNGKey(0), dataset, config
  )
  assert model.background == 'learned'
  start = models.border_background_logit(dataset.images)
  np.testing.assert_array_equal(state.params['background'], start)
  rays = jax.tree.map(lambda x: x.reshape(-1, x.shape[-1])[:16], dataset.rays)
  learned = model.apply({'params': state.params}, None, rays, jnp.ones((1, 1)))
  black_model = model.clone(background='declared', white_bkgd=False)
  black_params = {k: v for k, v in state.params.items() if k != 'background'}
  black = black_model.apply(
    {'params': black_params}, None, rays, jnp.ones((1, 1))
  )
  for a, b in zip(learned, black, strict=True):
    expected = b['rgb'] + jax.nn.sigmoid(start) * (1 - b['acc'][..., None])
    np.testing.assert_allclose(a['rgb'], expected, atol=1e-6)
    assert np.all(1 - np.asarray(b['acc']) > 1e-3)  # The test sees it.
  step = train_utils.create_train_step(model, config, lr_fn)
  data = batching.make_train_data(dataset, config)
  data = jax.device_put(data.replace(images=jnp.ones_like(data.images)))
  indices = np.arange(config.batch_size, dtype=np.int32)
  state, stats, _ = step(jax.random.PRNGKey(1), state, data, indices)
  assert int(stats['finite']) == 1
  assert np.all(np.asarray(state.params['background']) > start)


def test_an_unknown_background_raises(model_and_rays):
  model, params, rays = model_and_rays
  with pytest.raises(ValueError, match='Model.background must be one of'):
    model.clone(background='grey').init(
      jax.random.PRNGKey(0), None, rays, jnp.ones((1, 1))
    )


def test_border_background_logit_is_the_border_s_median_colour():
  """The border's colour wins over an object in the middle and a few odd
  border pixels; a pure white or black border gives a finite logit within
  2e-3 of it (a colour 2 % off white made the field paint a white haze
  before the backdrop: docs/experiments.md, 'Where the 2.2 dB
  went')."""
  images = np.full((3, 12, 16, 3), [0.2, 0.6, 0.9], np.float32)
  images[:, 3:9, 4:12] = [1.0, 0.0, 0.0]  # The object.
  images[:, 0, :2] = 0.0  # A few dark pixels on the border.
  logit = models.border_background_logit(images)
  np.testing.assert_allclose(
    1 / (1 + np.exp(-logit)), [0.2, 0.6, 0.9], atol=1e-6
  )
  for value in (0.0, 1.0):
    logit = models.border_background_logit(np.full((1, 4, 4, 3), value))
    assert np.all(np.isfinite(logit)) and logit.dtype == np.float32
    np.testing.assert_allclose(1 / (1 + np.exp(-logit)), value, atol=2e-3)


def test_train_reports_the_learned_background_and_eval_restores_it(
  tiny_scene, tmp_path
):
  """train.py with backdrop.gin prints the starting and the trained colour
  (resumed, the checkpoint's colour, not the border's); the trained model
  loads with its background."""
  train_dir = str(tmp_path / 'run')

  def train(max_steps):
    proc = scene_fixtures.run_cli(
      'train.py',
      f'--gin_configs={DEBUG_GIN}',
      f'--gin_configs={BACKDROP_GIN}',
      f'--data_dir={tiny_scene}',
      f'--train_dir={train_dir}',
      f'--gin_bindings=Config.max_steps = {max_steps}',
    )
    assert proc.returncode == 0, proc.stderr
    return proc

  proc = train(3)
  assert "started at the photos' border colour: (" in proc.stderr
  final = [
    line for line in proc.stderr.splitlines() if 'learned background: (' in line
  ]
  assert len(final) == 1
  configs.parse_gin([DEBUG_GIN, BACKDROP_GIN], [], tiny_scene, train_dir)
  config = configs.load_config()
  test = datasets.load_dataset('test', config)
  model, params, step = cli.load_trained_model(config, test)
  assert step == 3 and model.background == 'learned'
  rgb = 1 / (1 + np.exp(-np.asarray(params['background'])))
  colour = '(' + ', '.join(f'{c:.3f}' for c in rgb) + ')'
  assert final[0].endswith(colour)
  # Resumed, the run starts from its checkpoint's colour and says so.
  proc = train(4)
  assert 'border colour' not in proc.stderr
  assert f'learned background (Model.background), at step 3: {colour}' in (
    proc.stderr
  )
