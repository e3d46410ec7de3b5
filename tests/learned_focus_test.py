"""Per-image focus distances learned with the scene (Config.learn_focus).

The sharded train step's focus updates are tested in parallel_test.py.
"""

import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import scene_fixtures

from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import learned_focus
from nerfocus_jax import train_utils
from nerfocus_jax import utils

DEBUG_GIN = os.path.join(configs.REPO_DIR, 'gin_configs', 'debug.gin')
# Image 1 has a known lens, image 2 a lens of unknown focus, the rest none.
LENSES = {
  1: {'aperture': 0.3, 'focus_distance': 3.5},
  2: {'aperture': 0.2},
}


def _scene(tiny_scene, tmp_path):
  scene = str(tmp_path / 'scene')
  shutil.copytree(tiny_scene, scene)
  path = os.path.join(scene, 'transforms_train.json')
  with open(path) as f:
    meta = json.load(f)
  for i, lens in LENSES.items():
    meta['frames'][i]['lens'] = lens
  with open(path, 'w') as f:
    json.dump(meta, f)
  return scene


def _config(scene, tmp_path, *bindings):
  configs.parse_gin([DEBUG_GIN], list(bindings), scene, str(tmp_path / 'run'))
  return configs.load_config()


def test_start_is_mid_range_in_disparity():
  start = learned_focus.initial_focus_distance(2.0, 6.0)
  np.testing.assert_allclose(1 / start, 0.5 * (1 / 2.0 + 1 / 6.0), rtol=1e-12)
  for mult in (1.0, 10.0):
    params = learned_focus.init_params(3, 2.0, 6.0, mult)
    got = learned_focus.focus_distances(params, mult)
    np.testing.assert_allclose(got, [3.0] * 3, rtol=1e-6)
  with pytest.raises(ValueError, match='near < far'):
    learned_focus.initial_focus_distance(0.0, 6.0)


def test_rays_take_their_images_focus():
  rays = utils.Rays(*([jnp.ones((4, 1))] * 3 + [jnp.ones((4, 1))] * 7))
  params = {'raw': -jnp.log(jnp.array([2.0, 3.0, 5.0])) / 10.0}
  out = learned_focus.apply_to_rays(rays, jnp.array([2, 0, 0, 1]), params, 10.0)
  np.testing.assert_allclose(out.focus_dist[:, 0], [5.0, 2.0, 2.0, 3.0], 1e-5)
  model, focus = learned_focus.split_params(
    learned_focus.join_params({'mlp': 1}, params)
  )
  assert model == {'mlp': 1} and focus is params
  assert learned_focus.split_params({'mlp': 1}) == ({'mlp': 1}, None)


def test_report_against_the_bicone_geometry():
  truth = np.array([3.0, 4.0, np.nan, 5.0])
  learned = np.array([3.3, 4.0, 3.0, 6.0])
  apertures = np.array([0.1, 0.2, 0.1, 0.0])
  params = {'raw': -np.log(learned) / 10.0}
  focal = 100.0
  rep = learned_focus.report(
    params, 10.0, list('abcd'), np.arange(4), apertures, truth, focal, 2, 6
  )
  # Compared: images 0 and 1 (2 has no recorded focus, 3 no aperture).
  assert rep['num_compared'] == 2
  assert rep['images'][2]['recorded_focus_distance'] is None
  assert rep['images'][3]['recorded_focus_distance'] is None
  np.testing.assert_allclose(rep['mean_rel_error'], 0.05, rtol=1e-5)
  # The bicone's diameter A |l - z| / l on the true focal plane z, in pixels
  # of a camera of focal length `focal` at depth z.
  coc = [0.1 * abs(3.3 - 3.0) / 3.3 * focal / 3.0, 0.0]
  np.testing.assert_allclose(rep['mean_coc_error_px'], np.mean(coc), 1e-5)
  coc0 = [0.1 * 0.0, 0.2 * abs(3.0 - 4.0) / 3.0 * focal / 4.0]
  np.testing.assert_allclose(rep['initial_mean_coc_error_px'], np.mean(coc0))


def test_unknown_focus_needs_learn_focus(tiny_scene, tmp_path):
  scene = _scene(tiny_scene, tmp_path)
  with pytest.raises(datasets.DataError, match='Config.learn_focus') as err:
    datasets.load_dataset('train', _config(scene, tmp_path))
  assert 'frame 2' in str(err.value)
  config = _config(scene, tmp_path, 'Config.learn_focus = True')
  train = datasets.load_dataset('train', config)
  assert np.isnan(train.lens_focus_dists[2])
  assert np.all(np.isfinite(train.rays.focus_dist))


def test_focus_is_recovered_in_a_fixed_scene(tiny_scene, tmp_path):
  """With the scene fixed, descending on the focus finds the true one.

  Targets are the (random) model's render of image 1 through its lens at
  l = 3.5; the focus starts mid-range (l = 3) and only it is optimised.
  """
  scene = _scene(tiny_scene, tmp_path)
  config = _config(scene, tmp_path, 'Config.learn_focus = True')
  train = datasets.load_dataset('train', config)
  model, state, _ = train_utils.create_train_state(
    jax.random.PRNGKey(1), train, config, 1
  )
  model_params, focus = learned_focus.split_params(state.params)
  rays = jax.tree.map(
    lambda x: jnp.asarray(x[1].reshape(-1, x.shape[-1])), train.rays
  )
  ids = jnp.zeros(rays.origins.shape[0], jnp.int32)

  def render(focus_params):
    r = learned_focus.apply_to_rays(
      rays, ids, focus_params, config.focus_lr_mult
    )
    return model.apply({'params': model_params}, None, r, 1.0)[-1]['rgb']

  truth = {'raw': -jnp.log(jnp.array([3.5])) / config.focus_lr_mult}
  target = jax.jit(render)(truth)
  tx = optax.adam(5e-3)

  @jax.jit
  def update(f, opt):
    grad = jax.grad(lambda p: jnp.mean((render(p) - target) ** 2))(f)
    delta, opt = tx.update(grad, opt)
    return optax.apply_updates(f, delta), opt, grad

  opt = tx.init(focus)
  for _ in range(30):
    focus, opt, grad = update(focus, opt)
    assert np.all(np.isfinite(grad['raw']))
  got = float(learned_focus.focus_distances(focus, config.focus_lr_mult)[0])
  assert abs(got - 3.5) < 0.1, got


def test_train_and_eval_with_learned_focus(tiny_scene, tmp_path):
  scene = _scene(tiny_scene, tmp_path)
  train_dir = str(tmp_path / 'run')
  proc = scene_fixtures.run_cli(
    'train.py',
    f'--gin_configs={DEBUG_GIN}',
    f'--data_dir={scene}',
    f'--train_dir={train_dir}',
    '--gin_bindings=Config.max_steps = 5',
    '--gin_bindings=Config.learn_focus = True',
  )
  assert proc.returncode == 0, proc.stderr
  assert 'learning the focus distances of 12 training images' in proc.stderr
  assert 'against the 1 recorded ones' in proc.stderr
  rep = utils.load_json(os.path.join(train_dir, learned_focus.REPORT_FILE))
  assert rep['num_compared'] == 1
  assert len(rep['images']) == 12
  assert rep['images'][1]['recorded_focus_distance'] == 3.5
  # eval.py and render.py restore the run through load_trained_model.
  config = _config(scene, tmp_path, 'Config.learn_focus = True')
  test = datasets.load_dataset('test', config)
  _, params, step = cli.load_trained_model(config, test)
  assert step == 5
  assert learned_focus.FOCUS_KEY not in params
