"""Data parallelism: 1 device against 4 forced host devices, in subprocesses.

The forced device count must be set before JAX starts, so each run is its
own process and the rest of the suite keeps one device.
"""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from nerfocus_jax import configs

IMPORTS = textwrap.dedent(
  """
  import dataclasses, json, sys
  import jax, numpy as np
  from nerfocus_jax import batching, configs, datasets, exposure
  from nerfocus_jax import learned_focus, parallel, renderer, train_utils
  """
)

# Run in the multi-device process: training on pixels split over the
# devices (each holding only its images, learned focus distances and colour
# corrections included) against the replicated data with the same pixels as
# global indices.
SHARDED_PART = textwrap.dedent(
  """
  def sharded_against_replicated(config, mesh):
    config = dataclasses.replace(
        config, learn_focus=True, per_image_exposure=True)
    d_count = mesh.devices.size
    full = datasets.load_dataset('train', config)
    part = datasets.load_dataset(
        'train', config, batching.sharded_image_blocks(mesh))
    for ds in (full, part):
      # Every other image photographed through a lens of unknown focus.
      ds.rays.aperture[ds.image_indices % 2 == 0] = 0.2
    model, state0, lr_fn = train_utils.create_train_state(
        jax.random.PRNGKey(0), full, config, full.num_split_images,
        full.num_split_images)
    sharded = batching.make_sharded_train_data(part, config, mesh)
    replicated = parallel.replicate(
        mesh, batching.make_train_data(full, config))
    step_s = train_utils.create_train_step(model, config, lr_fn, mesh)
    step_r = train_utils.create_train_step(model, config, lr_fn)
    host0 = jax.device_get(state0)
    pixels = full.height * full.width
    per = config.batch_size // d_count
    out = {}
    for name in ('sharded', 'replicated'):
      state = parallel.replicate(mesh, host0)
      losses = []
      for i in range(10):
        local = batching.sample_sharded_indices(
            sharded, mesh, 0, i, config.batch_size)
        rng = parallel.replicate(mesh, jax.random.PRNGKey(i))
        if name == 'sharded':
          state, stats, _ = step_s(rng, state, sharded.data, local)
        else:
          # The same pixels as global indices: block d holds images d, d+D..
          loc = np.asarray(local)
          block = np.repeat(np.arange(d_count), per)
          img = block + d_count * (loc // pixels)
          idx = (img * pixels + loc % pixels).astype(np.int32)
          state, stats, _ = step_r(
              rng, state, replicated, parallel.shard_batch(mesh, idx))
        losses.append(float(stats['loss']))
      params = jax.device_get(state.params)
      model_params, focus = learned_focus.split_params(params)
      model_params, corrections = exposure.split_params(model_params)
      flat = np.concatenate([np.ravel(x) for x in
                             jax.tree.leaves(model_params)])
      out[name] = {'losses': losses, 'params': flat[:2000].tolist(),
                   'focus': (np.asarray(focus['raw'])
                             - host0.params['learned_focus']['raw']).tolist(),
                   'exposure': np.ravel(corrections['matrix']).tolist()}
    out['images_loaded'] = part.size
    out['valid'] = sharded.valid.tolist()
    out['block_shards'] = [
        s.data.shape[1] for s in sharded.data.images.addressable_shards]
    return out
  """
)


MAIN = textwrap.dedent(
  """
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
  data = parallel.replicate(mesh, batching.make_train_data(train, config))
  step = train_utils.create_train_step(model, config, lr_fn)
  losses = []
  for i in range(10):
    idx = np.random.default_rng([0, i]).integers(
        0, data.rays.origins.shape[0], config.batch_size, np.int32)
    rng = parallel.replicate(mesh, jax.random.PRNGKey(i))
    state, stats, _ = step(rng, state, data, parallel.shard_batch(mesh, idx))
    losses.append(float(stats['loss']))
  render_fn = renderer.create_render_fn(model, config)
  test = datasets.load_dataset('test', config)
  rays = jax.tree.map(lambda x: x[0], test.rays)
  out = renderer.render_image(render_fn, state.params, rays, 100,
                                 mesh=mesh)
  flat = np.concatenate([np.ravel(x) for x in
                         jax.tree.leaves(jax.device_get(state.params))])
  result = {'devices': mesh.devices.size, 'losses': losses,
            'params': flat[:2000].tolist(),
            'rgb': out['rgb'].ravel().tolist()}
  if mesh.devices.size > 1:
    result['sharded'] = sharded_against_replicated(config, mesh)
  print(json.dumps(result))
  """
)

SCRIPT = IMPORTS + SHARDED_PART + MAIN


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


def test_four_devices_match_one_and_sharded_data_matches(tiny_scene):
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
  out = b['sharded']
  # Each device holds only its 3 of the 12 images' pixels.
  assert out['block_shards'] == [3 * 256] * 4
  assert out['valid'] == [3 * 256] * 4
  sharded, replicated = out['sharded'], out['replicated']
  np.testing.assert_allclose(sharded['losses'], replicated['losses'], 1e-5)
  np.testing.assert_allclose(
    sharded['params'], replicated['params'], rtol=1e-4, atol=1e-6
  )
  # The lens images' focus distances moved, the same way; the pinholes' not.
  moved = np.abs(np.asarray(sharded['focus'])) > 0
  np.testing.assert_array_equal(moved, np.arange(12) % 2 == 0)
  np.testing.assert_allclose(
    sharded['focus'], replicated['focus'], rtol=1e-3, atol=1e-7
  )
  # Every image's colour correction moved (from zero), the same way.
  assert np.all(np.abs(sharded['exposure']) > 0)
  np.testing.assert_allclose(
    sharded['exposure'], replicated['exposure'], rtol=1e-3, atol=1e-7
  )


@pytest.mark.parametrize('batch', [66])
def test_indivisible_batch_is_a_clear_error(tiny_scene, batch):
  proc = _run(tiny_scene, 4, batch)
  assert proc.returncode != 0
  assert 'not divisible by the 4 devices' in proc.stderr


def _free_port():
  import socket  # noqa: PLC0415

  with socket.socket() as s:
    s.bind(('localhost', 0))
    return s.getsockname()[1]


def _train_cmd(scene, train_dir, *extra):
  debug = os.path.join(configs.REPO_DIR, 'gin_configs', 'debug.gin')
  return [
    sys.executable,
    os.path.join(configs.REPO_DIR, 'train.py'),
    f'--gin_configs={debug}',
    f'--data_dir={scene}',
    f'--train_dir={train_dir}',
    '--gin_bindings=Config.max_steps = 6',
    *extra,
  ]


def _params(scene, train_dir):
  from nerfocus_jax import cli  # noqa: PLC0415
  from nerfocus_jax import datasets  # noqa: PLC0415

  debug = os.path.join(configs.REPO_DIR, 'gin_configs', 'debug.gin')
  configs.parse_gin([debug], [], data_dir=scene, train_dir=train_dir)
  config = configs.load_config()
  test = datasets.load_dataset('test', config)
  _, params, step = cli.load_trained_model(config, test)
  leaves = [np.ravel(np.asarray(x)) for x in jax.tree.leaves(params)]
  return step, np.concatenate(leaves)


def test_two_processes_train_like_one_with_the_same_devices(
  tiny_scene, tmp_path
):
  """Real multi-process training (jax.distributed over localhost, 2 x 2 CPU
  devices, each process reading 6 of the 12 images) matches one process
  with 4 devices and the same sharded data."""
  env = dict(os.environ, JAX_PLATFORMS='cpu')
  env['XLA_FLAGS'] = '--xla_force_host_platform_device_count=2'
  port = _free_port()
  multi = str(tmp_path / 'multi')
  procs = [
    subprocess.Popen(
      _train_cmd(
        tiny_scene,
        multi,
        f'--coordinator_address=localhost:{port}',
        '--num_processes=2',
        f'--process_id={i}',
      ),
      stdout=subprocess.PIPE,
      stderr=subprocess.STDOUT,
      text=True,
      env=env,
    )
    for i in range(2)
  ]
  logs = [p.communicate(timeout=600)[0] for p in procs]
  for p, log in zip(procs, logs, strict=True):
    assert p.returncode == 0, log
  assert all('holds 6 of 12 images' in log for log in logs)
  env['XLA_FLAGS'] = '--xla_force_host_platform_device_count=4'
  single = str(tmp_path / 'single')
  proc = subprocess.run(
    _train_cmd(
      tiny_scene,
      single,
      "--gin_bindings=Config.train_data_sharding = 'sharded'",
    ),
    capture_output=True,
    text=True,
    env=env,
    timeout=600,
  )
  assert proc.returncode == 0, proc.stderr
  # One checkpoint directory, written once, by the multi-process run.
  assert sorted(os.listdir(os.path.join(multi, 'checkpoints'))) == ['6']
  step_a, a = _params(tiny_scene, multi)
  step_b, b = _params(tiny_scene, single)
  assert step_a == step_b == 6
  np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
