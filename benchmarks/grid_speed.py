"""Grid field speed: train step over the field's own forward+backward.

  python benchmarks/grid_speed.py [--configs=ipe,default,grid_multisample]
    [--repeats=N]

For each config, on the demo scene's real training rays (one in-process
CPU device): the jitted P-training step's time; the field alone at the
same shapes (value_and_grad of the encoding and the MLPs on the step's
sample shapes: for the grid, the table read at the multisample points with
their downweights, then the head; for the IPE MLP, the MLPs on encoded
inputs as benchmarks/step_speed.py does); their ratio; train and render
rays/s; parameter counts. Configs are names from common.CONFIGS or
NAME=a.gin+b.gin (the default config plus those overlays), on the scene's
layout. Writes benchmarks/results/grid_speed/grid_speed.json.

  python benchmarks/grid_speed.py --interleave=BLOCKS --configs=A,B [...]

times only the train steps, alternating: each config's step is built and
compiled in turn, then timed in BLOCKS rounds of --repeats steps each, the
configs in turn within a round, so load on a shared machine falls on all
of them alike. Reported per config: the median over rounds of seconds per
step (wall clock, and process CPU time over the cores) and of its ratio to
the first config in the same round. That is the test of whether two
configs' steps cost the same (unseen_scenes.py --steps_as). Writes
benchmarks/results/grid_speed/NAME.json (--name, default
grid_speed_interleaved).

The formulations of the grid read measured with it are in
docs/experiments.md, 'Grid read formulation'.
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

from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import grid  # noqa: E402
from nerfocus_jax import models  # noqa: E402
from nerfocus_jax import renderer  # noqa: E402

BENCHMARK = 'grid_speed'


def parse_configs(text, layout):
  """--configs -> {name: (gin files of the scene's layout, bindings)}."""
  return {
    name: (config.gin_files(layout), list(config.bindings))
    for name, config in common.parse_configs(text).items()
  }


def _field_inputs(model, batch, rng):
  """Per level: the field's inputs at the train step's shapes."""
  inputs = []
  for level, n in enumerate(model.num_samples):
    if model.encoding == 'grid':
      module = models.Grid()
      k = module.num_multisamples
      coarse = level < len(model.num_samples) - 1
      if coarse and module.coarse_multisamples is not None:
        k = module.coarse_multisamples
      half = module.box_half_size
      pts = rng.uniform(-half, half, (batch, n, k, 3))
      scales = rng.uniform(0, 0.01 * half, (batch, n, k))
      inputs.append(
        (jnp.asarray(pts, jnp.float32), jnp.asarray(scales, jnp.float32))
      )
    else:
      feat = 2 * 3 * (model.max_deg_point - model.min_deg_point)
      x = rng.normal(size=(batch, n, feat))
      inputs.append((jnp.asarray(x, jnp.float32), None))
  return inputs


def field_fwd_bwd(model, params, batch, rng):
  """value_and_grad of the field alone (encoding + MLPs), and its args."""
  view_feat = 3 + 2 * 3 * model.deg_view if model.deg_view > 0 else 0
  v = jnp.asarray(rng.normal(size=(batch, view_feat)), jnp.float32)
  v = v if view_feat else None
  inputs = _field_inputs(model, batch, rng)
  mlps = []
  for level in range(len(model.num_samples)):
    coarse = level < len(model.num_samples) - 1 and model.coarse_net_depth > 0
    if coarse:
      mlps.append(
        (
          models.MLP(
            net_depth=model.coarse_net_depth,
            net_width=model.coarse_net_width,
          ),
          'coarse_mlp',
        )
      )
    else:
      mlps.append((models.MLP(), 'mlp'))
  grid_module = models.Grid() if model.encoding == 'grid' else None
  layout = None
  if grid_module is not None:
    layout = grid.make_layout(
      grid_module.num_levels,
      grid_module.log2_table_size,
      grid_module.num_features,
      grid_module.min_resolution,
      grid_module.max_resolution,
    )

  def loss(p, inputs, v):
    total = 0.0
    for (mlp, name), (x, scales) in zip(mlps, inputs, strict=True):
      if grid_module is not None:
        x, inside = grid.encode(
          p['grid']['table'],
          x,
          scales,
          layout,
          jnp.asarray(grid_module.box_center, jnp.float32),
          grid_module.box_half_size,
        )
      rgb, density = mlp.apply({'params': p[name]}, x, v)
      if grid_module is not None:
        density = density * inside
      total = total + jnp.mean(rgb**2) + jnp.mean(density)
    return total

  # Inputs are arguments, not constants XLA could fold into the program.
  fn = jax.jit(jax.value_and_grad(loss))
  return lambda: jax.block_until_ready(fn(params, inputs, v))


def build_step(gin_files, bindings, data_dir):
  """common.build_step as (run_step, holder, model, config, data, sizing)."""
  step = common.build_step(gin_files, bindings, data_dir)
  return step.run, step.holder, step.model, step.config, step.data, step.sizing


def measure(name, gin_files, bindings, repeats, data_dir, render_chunk):
  """Times the train step, the field alone and rendering for one config."""
  run_step, holder, model, config, data, sizing = build_step(
    gin_files, bindings, data_dir
  )
  batch = config.batch_size
  rng = np.random.default_rng(0)
  step_time = common.time_fn(run_step, repeats)
  field_time = common.time_fn(
    field_fwd_bwd(model, holder['state'].params, batch, rng), repeats
  )
  render_fn = renderer.create_render_fn(model, config)
  chunk = render_chunk
  render_rays = jax.tree.map(lambda x: x[:chunk], data.rays)

  def run_render():
    jax.block_until_ready(render_fn(holder['state'].params, render_rays))

  render_time = common.time_fn(run_render, max(3, repeats // 3))
  params = holder['state'].params
  result = {
    'config': name,
    'gin_files': gin_files,
    'bindings': bindings,
    'batch_size': batch,
    'num_samples': list(model.num_samples),
    'num_params': models.num_params(params),
    'grid_params': models.num_params(params.get('grid', {})),
    'train_step_s': step_time,
    'field_fwd_bwd_s': field_time,
    'step_over_field': step_time / field_time,
    'train_rays_per_s': batch / step_time,
    'render_chunk': chunk,
    'render_rays_per_s': chunk / render_time,
  }
  if sizing is not None:
    result['grid_sizing'] = sizing
  return result


def interleaved(config_files, repeats, blocks, data_dir):
  """Train-step seconds of several configs, timed in alternating rounds."""
  steps = {}
  for name, (gin_files, bindings) in config_files.items():
    run_step, holder, model, config, _, _ = build_step(
      gin_files, bindings, data_dir
    )
    run_step()
    steps[name] = (run_step, holder, model, config, gin_files, bindings)
  wall, cpu = common.time_rounds(
    {name: step[0] for name, step in steps.items()}, repeats, blocks
  )
  first = next(iter(steps))
  results = []
  for name, (_, holder, model, config, gin_files, bindings) in steps.items():
    results.append(
      {
        'config': name,
        'gin_files': gin_files,
        'bindings': bindings,
        'batch_size': config.batch_size,
        'num_samples': list(model.num_samples),
        'num_params': models.num_params(holder['state'].params),
        'step_s_per_round': wall[name],
        'cpu_step_s_per_round': cpu[name],
        'step_s': float(np.median(wall[name])),
        'cpu_step_s': float(np.median(cpu[name])),
        'step_over_first': float(np.median(np.divide(wall[name], wall[first]))),
        'cpu_step_over_first': float(
          np.median(np.divide(cpu[name], cpu[first]))
        ),
      }
    )
  return results


def write_report(results, path):
  """The results with the command and the machine, as JSON at path."""
  report = {
    'command': common.command_line(),
    'machine': f'{platform.machine()}, {os.cpu_count()} cores, '
    f'{len(jax.devices())} {jax.devices()[0].platform} device(s) in process '
    '(shared with other jobs: compare ratios within this run)',
    'jax': jax.__version__,
    'results': results,
  }
  with open(path, 'w') as f:
    json.dump(report, f, indent=2)


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument(
    '--configs',
    default='ipe,grid_multisample,default,grid_multisample_both_passes',
    help=common.CONFIGS_HELP,
  )
  parser.add_argument('--repeats', type=int, default=10)
  parser.add_argument('--data_dir', default=configs.DEMO_DATA_DIR)
  parser.add_argument('--render_chunk', type=int, default=1024)
  parser.add_argument('--out', default=os.path.join(common.RESULTS, BENCHMARK))
  parser.add_argument(
    '--interleave',
    type=int,
    default=0,
    help='Time only the train steps, in this many alternating rounds.',
  )
  parser.add_argument(
    '--name',
    default=None,
    help='The results file, --out/NAME.json (default: grid_speed, or '
    'grid_speed_interleaved with --interleave).',
  )
  args = parser.parse_args()
  config_files = parse_configs(args.configs, common.scene_layout(args.data_dir))
  os.makedirs(args.out, exist_ok=True)
  if args.interleave:
    results = interleaved(
      config_files, args.repeats, args.interleave, args.data_dir
    )
    for r in results:
      print(json.dumps({k: v for k, v in r.items() if 'round' not in k}))
    name = args.name or 'grid_speed_interleaved'
    write_report(results, os.path.join(args.out, f'{name}.json'))
    return
  results = []
  for name, (gin_files, bindings) in config_files.items():
    result = measure(
      name, gin_files, bindings, args.repeats, args.data_dir, args.render_chunk
    )
    results.append(result)
    print(json.dumps(result), flush=True)
  by_name = {r['config']: r for r in results}
  if 'ipe' in by_name:
    for r in results:
      r['train_rays_over_ipe'] = (
        r['train_rays_per_s'] / by_name['ipe']['train_rays_per_s']
      )
  write_report(
    results, os.path.join(args.out, f'{args.name or BENCHMARK}.json')
  )


if __name__ == '__main__':
  main()
