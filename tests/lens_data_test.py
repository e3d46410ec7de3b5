"""Per-image lens settings of defocused training photos (both layouts)."""

import json
import os
import shutil

import jax
import numpy as np
import pytest

from nerfocus_jax import batching
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import train_utils


def _with_train_lenses(tiny_scene, tmp_path, lenses):
  scene = str(tmp_path / 'scene')
  shutil.copytree(tiny_scene, scene)
  path = os.path.join(scene, 'transforms_train.json')
  meta = json.load(open(path))
  for i, lens in lenses.items():
    meta['frames'][i]['lens'] = lens
  json.dump(meta, open(path, 'w'))
  return scene


def _config(scene, tmp_path):
  debug = os.path.join(configs.REPO_DIR, 'gin_configs', 'debug.gin')
  configs.parse_gin([debug], [], scene, str(tmp_path / 'run'))
  return configs.load_config()


def test_blender_frames_carry_their_lens(tiny_scene, tmp_path):
  scene = _with_train_lenses(
    tiny_scene, tmp_path, {1: {'aperture': 0.2, 'focus_distance': 3.5}}
  )
  train = datasets.load_dataset('train', _config(scene, tmp_path))
  np.testing.assert_allclose(train.rays.aperture[1], 0.2)
  np.testing.assert_allclose(train.rays.focus_dist[1], 3.5)
  np.testing.assert_allclose(train.rays.aperture[0], 0.0)
  # One jitted step trains on pinhole and lens rays alike.
  config = _config(scene, tmp_path)
  model, state, lr_fn = train_utils.create_train_state(
    jax.random.PRNGKey(0), train, config
  )
  step = train_utils.create_train_step(model, config, lr_fn)
  data = jax.device_put(batching.make_train_data(train, config))
  indices = np.arange(16 * 16, 16 * 16 + config.batch_size, dtype=np.int32)
  state, stats, _ = step(jax.random.PRNGKey(0), state, data, indices)
  assert np.isfinite(float(stats['loss']))


def test_use_image_lens_false_trains_them_as_pinholes(tiny_scene, tmp_path):
  scene = _with_train_lenses(
    tiny_scene, tmp_path, {1: {'aperture': 0.2, 'focus_distance': 3.5}}
  )
  debug = os.path.join(configs.REPO_DIR, 'gin_configs', 'debug.gin')
  configs.parse_gin(
    [debug], ['Config.use_image_lens = False'], scene, str(tmp_path / 'run')
  )
  train = datasets.load_dataset('train', configs.load_config())
  assert train.lens_apertures is None
  np.testing.assert_array_equal(train.rays.aperture, 0.0)


@pytest.mark.parametrize(
  'lens, message',
  [
    ({'aperture': -0.1, 'focus_distance': 3.0}, 'aperture must be finite'),
    ({'aperture': 0.1}, 'missing "focus_distance"'),
    ({'aperture': 0.1, 'focus_distance': 0.0}, 'focus_distance must be'),
    ('big', 'must be an object'),
  ],
)
def test_bad_lens_is_named(tiny_scene, tmp_path, lens, message):
  scene = _with_train_lenses(tiny_scene, tmp_path, {2: lens})
  with pytest.raises(datasets.DataError, match=message) as info:
    datasets.load_dataset('train', _config(scene, tmp_path))
  assert 'transforms_train.json' in str(info.value)
  assert 'frame 2' in str(info.value)
