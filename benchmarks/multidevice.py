"""Train rays/s of the jitted step on 1, 2 and 4 devices.

  python benchmarks/multidevice.py [--devices=1,2,4] [--config=ipe]

Each device count runs in its own process (on a CPU-only machine the
devices are forced host devices, XLA_FLAGS=--xla_force_host_platform_
device_count=N, which share the same cores: any change is partitioning
overhead or parallelism one CPU device leaves unused, not more hardware).
--config is a name from common.CONFIGS or NAME=a.gin+b.gin (the default
config plus those overlays), its object-scene files on synthetic rays.
Writes benchmarks/results/multidevice/multidevice.json.
"""

import argparse
import json
import os
import subprocess
import sys
import textwrap

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

BENCHMARK = 'multidevice'
SCRIPT = textwrap.dedent(
  """
  import json, sys, time
  import jax, numpy as np
  sys.path.insert(0, sys.argv[3])
  import common
  from nerfocus_jax import batching, configs, parallel, train_utils
  bindings = json.loads(sys.argv[4])
  bindings.append(f'Config.batch_size = {sys.argv[2]}')
  configs.parse_gin(json.loads(sys.argv[1]), bindings)
  config = configs.load_config()
  mesh = parallel.make_mesh()
  rng = np.random.default_rng(0)
  pool = 65536
  rays = common.synthetic_rays(pool, rng)
  model, state, lr_fn = train_utils.create_train_state(
      jax.random.PRNGKey(0), common.RaysOnly(rays), config)
  k = len(config.blur_kernel_sizes)
  data = batching.TrainData(
      rays=rays, images=rng.uniform(size=(k, pool, 3)).astype(np.float32),
      radius_scales=np.linspace(1, 3, k).astype(np.float32),
      kernel_logits=np.zeros(k, np.float32))
  data = parallel.replicate(mesh, data)
  state = parallel.replicate(mesh, state)
  step = train_utils.create_train_step(model, config, lr_fn)
  times = []
  for i in range(25):
    idx = parallel.shard_batch(mesh, rng.integers(
        0, pool, config.batch_size, np.int32))
    key = parallel.replicate(mesh, jax.random.PRNGKey(i))
    start = time.perf_counter()
    state, stats, _ = step(key, state, data, idx)
    jax.block_until_ready(stats['loss'])
    times.append(time.perf_counter() - start)
  t = float(np.median(times[5:]))
  print(json.dumps({'devices': mesh.devices.size, 'step_s': t,
                    'rays_per_s': config.batch_size / t,
                    'platform': jax.devices()[0].platform}))
  """
)


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--devices', default='1,2,4')
  parser.add_argument(
    '--config',
    default='ipe',
    help='One config: a name from common.CONFIGS or NAME=a.gin+b.gin, the '
    'default config plus those overlays.',
  )
  parser.add_argument('--batch_size', type=int, default=1024)
  parser.add_argument('--out', default=os.path.join(common.RESULTS, BENCHMARK))
  args = parser.parse_args()
  _, config = common.parse_config(args.config)
  rows = []
  for count in (int(c) for c in args.devices.split(',')):
    env = dict(os.environ)
    if env.get('JAX_PLATFORMS', 'cpu') == 'cpu':
      env['XLA_FLAGS'] = f'--xla_force_host_platform_device_count={count}'
    proc = subprocess.run(
      [
        sys.executable,
        '-c',
        SCRIPT,
        json.dumps(config.gin_files('blender')),
        str(args.batch_size),
        os.path.dirname(os.path.abspath(__file__)),
        json.dumps(list(config.bindings)),
      ],
      capture_output=True,
      text=True,
      env=env,
      check=True,
      cwd=common.REPO,
    )
    rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    print(rows[-1], flush=True)
  common.save_report(
    os.path.join(args.out, f'{BENCHMARK}.json'),
    {'batch_size': args.batch_size, 'results': rows},
  )


if __name__ == '__main__':
  main()
