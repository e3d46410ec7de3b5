"""Train-step cost against the bare MLP's forward+backward at the same shapes.

  python benchmarks/step_speed.py [--configs=ipe,paper] [--out=DIR]

For each config (names from common.CONFIGS or NAME=a.gin+b.gin, the default
config plus those overlays; object-scene files, on synthetic rays): train
rays/s, render rays/s, and the ratio of the full jitted P-training step
(sampling, encoding, compositing, loss, Adam) over the MLP alone
(value_and_grad of the same MLPs on inputs of the same shapes), timed in the
same run. 'paper' (blender.gin) trains at --paper_batch rays. Rows of other
configs from earlier runs are kept. Writes
benchmarks/results/step_speed/step_speed.json.
"""

import argparse
import json
import os
import platform
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

from nerfocus_jax import batching  # noqa: E402
from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import models  # noqa: E402
from nerfocus_jax import renderer  # noqa: E402
from nerfocus_jax import train_utils  # noqa: E402

BENCHMARK = 'step_speed'


def measure(name, gin_files, repeats, batch_size=None, bindings=()):
  """Times the train step, the bare MLPs and rendering for one config."""
  bindings = list(bindings)
  if batch_size is not None:
    bindings.append(f'Config.batch_size = {batch_size}')
  configs.parse_gin(gin_files, bindings)
  config = configs.load_config()
  batch = config.batch_size
  rng = np.random.default_rng(0)
  pool = 65536
  rays = common.synthetic_rays(pool, rng)
  model, state, lr_fn = train_utils.create_train_state(
    jax.random.PRNGKey(0), common.RaysOnly(rays), config
  )
  kernels = len(config.blur_kernel_sizes)
  probs = np.asarray(config.blur_kernel_probs)
  data = jax.device_put(
    batching.TrainData(
      rays=rays,
      images=rng.uniform(size=(kernels, pool, 3)).astype(np.float32),
      radius_scales=np.linspace(1, 5, kernels).astype(np.float32),
      kernel_logits=np.log(np.maximum(probs, 1e-30)).astype(np.float32),
    )
  )
  train_step = jax.jit(
    train_utils.create_train_step(
      model,
      config.__class__(**{**config.__dict__, 'disable_jit': True}),
      lr_fn,
    )
  )
  indices = rng.integers(0, pool, batch, np.int32)
  holder = {'state': state, 'rng': jax.random.PRNGKey(1)}

  def run_step():
    holder['state'], stats, holder['rng'] = train_step(
      holder['rng'], holder['state'], data, indices
    )
    jax.block_until_ready(stats['loss'])

  step_time = common.time_fn(run_step, repeats)

  # The bare MLPs: the same modules, inputs of the encoded shapes.
  feat = 2 * 3 * (model.max_deg_point - model.min_deg_point)
  view_feat = 3 + 2 * 3 * model.deg_view if model.deg_view > 0 else 0
  mlps = []
  for level, n in enumerate(model.num_samples):
    coarse = level < len(model.num_samples) - 1 and model.coarse_net_depth > 0
    mlp = (
      models.MLP(
        net_depth=model.coarse_net_depth, net_width=model.coarse_net_width
      )
      if coarse
      else models.MLP()
    )
    x = jnp.asarray(rng.normal(size=(batch, n, feat)), jnp.float32)
    v = (
      jnp.asarray(rng.normal(size=(batch, view_feat)), jnp.float32)
      if view_feat
      else None
    )
    params = mlp.init(jax.random.PRNGKey(level), x, v)
    mlps.append((mlp, params, x, v))

  def mlp_loss(all_params):
    total = 0.0
    for (mlp, _, x, v), p in zip(mlps, all_params, strict=True):
      rgb, density = mlp.apply(p, x, v)
      total = total + jnp.mean(rgb**2) + jnp.mean(density)
    return total

  mlp_grad = jax.jit(jax.value_and_grad(mlp_loss))
  all_params = [m[1] for m in mlps]

  def run_mlp():
    jax.block_until_ready(mlp_grad(all_params))

  mlp_time = common.time_fn(run_mlp, repeats)

  render_fn = renderer.create_render_fn(model, config)
  chunk = config.render_chunk_size
  render_rays = jax.tree.map(lambda x: x[:chunk], rays)

  def run_render():
    jax.block_until_ready(render_fn(holder['state'].params, render_rays))

  render_time = common.time_fn(run_render, max(3, repeats // 3))
  return {
    'config': name,
    'gin_files': gin_files,
    'batch_size': batch,
    'num_samples': list(model.num_samples),
    'num_params': models.num_params(holder['state'].params),
    'train_step_s': step_time,
    'mlp_fwd_bwd_s': mlp_time,
    'step_over_mlp': step_time / mlp_time,
    'train_rays_per_s': batch / step_time,
    'render_rays_per_s': chunk / render_time,
  }


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument(
    '--configs', default='ipe,paper', help=common.CONFIGS_HELP
  )
  parser.add_argument('--repeats', type=int, default=20)
  parser.add_argument('--paper_batch', type=int, default=1024)
  parser.add_argument('--out', default=os.path.join(common.RESULTS, BENCHMARK))
  args = parser.parse_args()
  results = []
  for name, config in common.parse_configs(args.configs).items():
    batch = args.paper_batch if name == 'paper' else None
    repeats = args.repeats if name != 'paper' else max(3, args.repeats // 4)
    result = measure(
      name, config.gin_files('blender'), repeats, batch, config.bindings
    )
    result['command'] = common.command_line()
    results.append(result)
    print(json.dumps(result), flush=True)
  os.makedirs(args.out, exist_ok=True)
  # Keep the other configs' rows from earlier runs (each row is one run).
  path = os.path.join(args.out, f'{BENCHMARK}.json')
  if os.path.isfile(path):
    with open(path) as f:
      old = json.load(f)['results']
    names = {r['config'] for r in results}
    results = [r for r in old if r['config'] not in names] + results
  report = {
    'command': '; '.join(dict.fromkeys(r['command'] for r in results)),
    'machine': f'{platform.machine()}, {os.cpu_count()} cores, '
    f'{jax.devices()[0].platform}',
    'jax': jax.__version__,
    'results': results,
  }
  with open(path, 'w') as f:
    json.dump(report, f, indent=2)


if __name__ == '__main__':
  main()
