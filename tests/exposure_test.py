"""Per-image colour corrections (Config.per_image_exposure, exposure.py)."""

import json
import os
import shutil
import sys

import imageio.v3 as iio
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import scene_fixtures

from nerfocus_jax import batching
from nerfocus_jax import checkpoints
from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import exposure
from nerfocus_jax import renderer
from nerfocus_jax import train_utils
from nerfocus_jax import utils

sys.path.insert(0, os.path.join(configs.REPO_DIR, 'tools'))

import vary_exposure  # noqa: E402

DEBUG_GIN = os.path.join(configs.REPO_DIR, 'gin_configs', 'debug.gin')
ON = 'Config.per_image_exposure = True'


def _random_params(key, num_images, scale=0.2):
  k1, k2 = jax.random.split(key)
  return {
    'matrix': scale * jax.random.normal(k1, (num_images, 3, 3)),
    'bias': scale * jax.random.normal(k2, (num_images, 3)),
  }


def test_identity_init_gives_the_colour_exactly():
  rgb = jax.random.uniform(jax.random.PRNGKey(0), (50, 3))
  ids = jnp.arange(50, dtype=jnp.int32) % 4
  params = jax.tree.map(jnp.asarray, exposure.init_params(4))
  np.testing.assert_array_equal(exposure.apply_to_rgb(rgb, ids, params), rgb)
  np.testing.assert_array_equal(
    jax.jit(exposure.apply_to_rgb)(rgb, ids, params), rgb
  )


def test_corrections_are_centred_and_affine():
  params = _random_params(jax.random.PRNGKey(1), 5)
  matrices, bias = exposure.corrections(params)
  np.testing.assert_allclose(matrices.mean(0), np.eye(3), atol=1e-6)
  np.testing.assert_allclose(bias.mean(0), 0.0, atol=1e-6)
  rgb = jax.random.uniform(jax.random.PRNGKey(2), (7, 3))
  ids = jnp.array([0, 1, 2, 3, 4, 4, 0], jnp.int32)
  want = np.einsum('bij,bj->bi', matrices[ids], rgb) + bias[ids]
  got = exposure.apply_to_rgb(rgb, ids, params)
  np.testing.assert_allclose(got, want, atol=1e-6)


def test_known_affine_distortion_is_recovered():
  """Fitting the corrections alone maps true colours onto distorted ones."""
  num = 3
  truth = _random_params(jax.random.PRNGKey(3), num, scale=0.15)
  true_m, true_b = exposure.corrections(truth)
  rgb = jax.random.uniform(jax.random.PRNGKey(4), (600, 3))
  ids = jnp.arange(600, dtype=jnp.int32) % num
  target = exposure.apply_to_rgb(rgb, ids, truth)
  params = jax.tree.map(jnp.asarray, exposure.init_params(num))
  tx = optax.adam(1e-2)

  @jax.jit
  def update(p, opt):
    loss_fn = lambda q: jnp.mean(  # noqa: E731
      (exposure.apply_to_rgb(rgb, ids, q) - target) ** 2
    )
    grad = jax.grad(loss_fn)(p)
    delta, opt = tx.update(grad, opt)
    return optax.apply_updates(p, delta), opt

  opt = tx.init(params)
  for _ in range(1500):
    params, opt = update(params, opt)
  got_m, got_b = exposure.corrections(params)
  np.testing.assert_allclose(got_m, true_m, atol=2e-3)
  np.testing.assert_allclose(got_b, true_b, atol=2e-3)


def _state(config, num_exposure=0):
  dataset = datasets.load_dataset('train', config)
  return train_utils.create_train_state(
    jax.random.PRNGKey(0), dataset, config, 0, num_exposure
  ), dataset


def test_off_by_default_leaves_params_and_signature(debug_config):
  config = debug_config()
  assert not config.per_image_exposure
  (model, state, _), dataset = _state(config)
  assert exposure.EXPOSURE_KEY not in state.params
  assert checkpoints.EXPOSURE_IMAGES_KEY not in checkpoints.model_signature(
    model
  )
  assert batching.make_train_data(dataset, config).image_ids is None
  on = debug_config(ON)
  (model_on, state_on, _), _ = _state(on, dataset.num_split_images)
  rest, corrections = exposure.split_params(state_on.params)
  # The model's own parameters are the same tree with the same values.
  jax.tree.map(np.testing.assert_array_equal, rest, state.params)
  assert corrections['matrix'].shape == (12, 3, 3)
  assert corrections['bias'].shape == (12, 3)
  signature = checkpoints.model_signature(model_on, 0, 12)
  assert signature[checkpoints.EXPOSURE_IMAGES_KEY] == '12'


def test_identity_step_equals_the_uncorrected_step(debug_config):
  """At the identity the first step's loss and model update are the same."""
  results = []
  for bindings in ((), (ON,)):
    config = debug_config(*bindings)
    num = 12 if bindings else 0
    (model, state, lr_fn), dataset = _state(config, num)
    step = train_utils.create_train_step(model, config, lr_fn)
    data = jax.device_put(batching.make_train_data(dataset, config))
    indices = batching.sample_indices(0, 1, data.rays.origins.shape[0], 64)
    state, stats, _ = step(jax.random.PRNGKey(5), state, data, indices)
    results.append((exposure.split_params(state.params), stats))
  (off, _), off_stats = results[0]
  (on, corrections), on_stats = results[1]
  assert float(on_stats['loss']) == float(off_stats['loss'])
  jax.tree.map(
    lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7),
    on,
    off,
  )
  # The corrections did train.
  assert float(jnp.abs(corrections['matrix']).max()) > 0


def test_render_fn_never_applies_the_correction(debug_config):
  config = debug_config(ON)
  (model, state, _), _ = _state(config, 12)
  rest, _ = exposure.split_params(state.params)
  skewed = exposure.join_params(
    rest, _random_params(jax.random.PRNGKey(6), 12, scale=0.5)
  )
  test = datasets.load_dataset('test', config)
  rays = jax.tree.map(lambda x: x[0], test.rays)
  render_fn = renderer.create_render_fn(model, config)
  got = renderer.render_image(render_fn, skewed, rays, 256)
  want = renderer.render_image(render_fn, rest, rays, 256)
  np.testing.assert_array_equal(got['rgb'], want['rgb'])


def test_resume_across_the_setting_is_refused(tmp_path):
  train_dir = str(tmp_path)
  checkpoints.check_compatible(train_dir, {'a': '1'})
  with pytest.raises(checkpoints.CheckpointError, match='per_image_exposure'):
    checkpoints.check_compatible(
      train_dir, {'a': '1', checkpoints.EXPOSURE_IMAGES_KEY: '3'}
    )
  with pytest.raises(checkpoints.CheckpointError, match='no per-image'):
    checkpoints.saved_num_exposure_images(train_dir)


def test_train_writes_corrections_and_eval_drops_them(tiny_scene, tmp_path):
  train_dir = str(tmp_path / 'run')
  proc = scene_fixtures.run_cli(
    'train.py',
    f'--gin_configs={DEBUG_GIN}',
    f'--data_dir={tiny_scene}',
    f'--train_dir={train_dir}',
    '--gin_bindings=Config.max_steps = 5',
    f'--gin_bindings={ON}',
  )
  assert proc.returncode == 0, proc.stderr
  assert 'colour corrections of 12 training images (144' in proc.stderr
  rep = utils.load_json(os.path.join(train_dir, exposure.REPORT_FILE))
  assert len(rep['images']) == 12
  configs.parse_gin([DEBUG_GIN], [ON], tiny_scene, train_dir)
  config = configs.load_config()
  test = datasets.load_dataset('test', config)
  _, params, step = cli.load_trained_model(config, test)
  assert step == 5
  assert exposure.EXPOSURE_KEY not in params
  # The same run without the setting is refused, by name.
  configs.parse_gin([DEBUG_GIN], [], tiny_scene, train_dir)
  with pytest.raises(checkpoints.CheckpointError, match='per_image_exposure'):
    cli.load_trained_model(configs.load_config(), test)
  # eval.py scores the uncorrected field, and after a colour fit if asked.
  proc = scene_fixtures.run_cli(
    'eval.py',
    f'--gin_configs={DEBUG_GIN}',
    f'--data_dir={tiny_scene}',
    f'--train_dir={train_dir}',
    f'--gin_bindings={ON}',
    '--nolpips',
    '--colour_fit',
  )
  assert proc.returncode == 0, proc.stderr
  metrics = utils.load_json(os.path.join(train_dir, 'eval', 'metrics.json'))
  assert metrics['psnr_colour_fit'] >= metrics['psnr'] - 1e-3
  assert 'ssim_colour_fit' in metrics['per_image'][0]


def test_apply_gains_keeps_alpha_and_unit_gain():
  img = np.random.default_rng(0).integers(0, 256, (4, 5, 4), np.uint8)
  np.testing.assert_array_equal(vary_exposure.apply_gains(img, np.ones(3)), img)
  brighter = vary_exposure.apply_gains(img, np.array([2.0, 1.0, 0.5]))
  np.testing.assert_array_equal(brighter[..., 3], img[..., 3])
  assert np.all(brighter[..., 0] >= img[..., 0])
  assert np.all(brighter[..., 2] <= img[..., 2])


def _files(folder):
  out = {}
  for root, _, names in os.walk(folder):
    for name in names:
      path = os.path.join(root, name)
      with open(path, 'rb') as f:
        out[os.path.relpath(path, folder)] = f.read()
  return out


def test_vary_blender_scene_changes_train_images_only(tiny_scene, tmp_path):
  out = str(tmp_path / 'varied')
  record = vary_exposure.vary_scene(tiny_scene, out, seed=1)
  before, after = _files(tiny_scene), _files(out)
  changed = {p for p in before if before[p] != after[p]}
  with open(os.path.join(tiny_scene, 'transforms_train.json')) as f:
    frames = json.load(f)['frames']
  train = {os.path.normpath(fr['file_path']) + '.png' for fr in frames}
  assert changed == train
  assert set(after) - set(before) == {vary_exposure.RECORD_FILE}
  assert {r['path'] for r in record['images']} == train
  for r in record['images']:
    assert -0.7 <= r['stops'] <= 0.7
    assert all(0.85 <= g <= 1.15 for g in r['white_balance'])


def test_vary_llff_scene_keeps_held_out_photos(tmp_path):
  src = str(tmp_path / 'llff')
  rng = np.random.default_rng(0)
  for folder in ('images', 'images_2', 'images_defocus'):
    os.makedirs(os.path.join(src, folder))
    for i in range(10):
      img = rng.integers(30, 200, (4, 4, 3), np.uint8)
      iio.imwrite(os.path.join(src, folder, f'im{i:02d}.png'), img)
  np.save(os.path.join(src, 'poses_bounds.npy'), np.zeros((10, 17)))
  out = str(tmp_path / 'varied')
  record = vary_exposure.vary_scene(src, out, llffhold=8)
  before, after = _files(src), _files(out)
  changed = {p for p in before if before[p] != after[p]}
  train = {f'im{i:02d}.png' for i in range(10) if i % 8}
  want = {os.path.join(d, n) for d in ('images', 'images_2') for n in train}
  assert changed == want
  # Both copies of a photo got the same draw.
  gains = {}
  for r in record['images']:
    gains.setdefault(os.path.basename(r['path']), []).append(r['gains'])
  assert all(len(g) == 2 and g[0] == g[1] for g in gains.values())
  with pytest.raises(FileExistsError):
    vary_exposure.vary_scene(src, out)
  shutil.rmtree(out)
