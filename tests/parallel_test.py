"""Data parallelism: 1 device against 4 forced host devices, in subprocesses.

The forced device count must be set before JAX starts, so each run is its
own process and the rest of the suite keeps one device.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from nerfocus_jax import configs

SCRIPT = textwrap.dedent(
  """
  import json, sys
  import jax, numpy as np
  from nerfocus_jax import configs, datasets, parallel, train_utils
  scene, batch = sys.argv[1], int(sys.argv[2])
  configs.parse_gin([sys.argv[3]], [f'Config.batch_size = {batch}'],
                    data_dir=scene, train_dir='/tmp/unused')
  config = configs.load_config()
  mesh = parallel.make_mesh()
  parallel.check_batch_size(config.batch_size, mesh, 'Config.batch_size')
  train = datasets.load_dataset('train', config)
  model, state, lr_fn = train_utils.create_train_state(
      jax.random.PRNGKey(0), train, config)
  state = parallel.replicate(mesh, state)
  data = parallel.replicate(mesh, train_utils.make_train_data(train, config))
  step = train_utils.create_train_step(model, config, lr_fn)
  losses = []
  for i in range(10):
    idx = np.random.default_rng([0, i]).integers(
        0, data.rays.origins.shape[0], config.batch_size, np.int32)
    rng = parallel.replicate(mesh, jax.random.PRNGKey(i))
    state, stats, _ = step(rng, state, data, parallel.shard_batch(mesh, idx))
    losses.append(float(stats['loss']))
  render_fn = train_utils.create_render_fn(model, config)
  test = datasets.load_dataset('test', config)
  rays = jax.tree.map(lambda x: x[0], test.rays)
  out = train_utils.render_image(render_fn, state.params, rays, 100,
                                 mesh=mesh)
  flat = np.concatenate([np.ravel(x) for x in
                         jax.tree.leaves(jax.device_get(state.params))])
  print(json.dumps({'devices': mesh.devices.size, 'losses': losses,
                    'params': flat[:2000].tolist(),
                    'rgb': out['rgb'].ravel().tolist()}))
  """
)


def _run(scene, devices, batch=64):
  env = dict(os.environ, JAX_PLATFORMS='cpu')
  env['XLA_FLAGS'] = f'--xla_force_host_platform_device_count={devices}'
  debug = os.path.join(configs.REPO_DIR, 'gin_configs', 'debug.gin')
  proc = subprocess.run(
    [sys.executable, '-c', SCRIPT, scene, str(batch), debug],
    capture_output=True,
    text=True,
    env=env,
    timeout=600,
  )
  return proc


def test_four_devices_match_one(tiny_scene):
  one = _run(tiny_scene, 1)
  four = _run(tiny_scene, 4)
  assert one.returncode == 0, one.stderr
  assert four.returncode == 0, four.stderr
  a = json.loads(one.stdout.strip().splitlines()[-1])
  b = json.loads(four.stdout.strip().splitlines()[-1])
  assert (a['devices'], b['devices']) == (1, 4)
  np.testing.assert_allclose(a['losses'], b['losses'], rtol=1e-4, atol=1e-6)
  np.testing.assert_allclose(a['params'], b['params'], rtol=1e-3, atol=1e-5)
  np.testing.assert_allclose(a['rgb'], b['rgb'], atol=1e-4)


@pytest.mark.parametrize('batch', [66])
def test_indivisible_batch_is_a_clear_error(tiny_scene, batch):
  proc = _run(tiny_scene, 4, batch)
  assert proc.returncode != 0
  assert 'not divisible by the 4 devices' in proc.stderr
