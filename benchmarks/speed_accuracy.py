"""Test PSNR at A = 0 over training time: methods x model sizes x seeds.

  python benchmarks/speed_accuracy.py [--configs=nerf,mipnerf,ipe]
    [--sizes=small,as_configured] [--seeds=0] [--stages=500,1500,3000,6000]

Configs are names from common.CONFIGS or NAME=a.gin+b.gin (the default
config plus those overlays), each at every size of SIZES (bindings on the
config's MLP and samples; 'as_configured' changes nothing). Each run
(WORK_DIR/CONFIG_SIZE_sSEED) trains in stages (Config.stop_at_step, so the
schedule is the full run's) and is evaluated on the test split after each
stage; the time axis is the training loop's own wall-clock time
(TRAIN_DIR/timing.json), without process start-up, data loading or
evaluation. Serves the speed/accuracy chart, the price of defocus at A = 0
(benchmarks/price_of_defocus.py reuses the runs) and the model-size sweep
(--name=size_sweep). Writes benchmarks/results/speed_accuracy/NAME.json and
.png.
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

from nerfocus_jax import configs  # noqa: E402

BENCHMARK = 'speed_accuracy'
# Size -> bindings over the config's own MLP and sample counts.
SIZES = {
  'tiny': [
    'MLP.net_depth = 3',
    'MLP.net_width = 32',
    'Model.coarse_net_width = 16',
  ],
  'small': ['MLP.net_depth = 4', 'MLP.net_width = 48'],
  'as_configured': [],
  'wide': ['MLP.net_depth = 4', 'MLP.net_width = 96'],
  'deep': ['MLP.net_depth = 6', 'MLP.net_width = 64'],
  'few_samples': ['Model.num_samples = (24, 24)'],
  'more_samples': ['Model.num_samples = (48, 48)'],
}


def run_one(name, config, size, seed, stages, args):
  """Trains one config at one size and seed in stages (common.train_in_stages).

  Returns:
    The run's name, config, size, seed, parameter count and its curve.
  """
  run = common.seed_run_name(name, size, seed)
  layout = common.scene_layout(args.data_dir)
  curve = common.train_in_stages(
    run,
    config.gin_files(layout),
    list(config.bindings) + SIZES[size] + [f'Config.seed = {seed}'],
    stages,
    args.data_dir,
    args.work_dir,
  )
  return {
    'run': run,
    'config': name,
    'size': size,
    'seed': seed,
    'num_params': curve[-1]['num_params'],
    'curve': curve,
  }


def plot(results, out_dir, name):
  import matplotlib  # noqa: PLC0415

  matplotlib.use('Agg')
  import matplotlib.pyplot as plt  # noqa: PLC0415

  fig, ax = plt.subplots(figsize=(7, 4.5))
  for r in results:
    xs = [p['seconds'] for p in r['curve']]
    ys = [p['psnr'] for p in r['curve']]
    ax.plot(
      xs,
      ys,
      'o-',
      ms=3,
      label=f'{r["config"]} {r["size"]} seed {r["seed"]} '
      f'({r["num_params"]:,} params)',
    )
  ax.set_xlabel('training time (s, 2 CPU cores)')
  ax.set_ylabel('test PSNR at A = 0 (dB)')
  common.save_chart(fig, ax, os.path.join(out_dir, f'{name}.png'))


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument(
    '--configs', default='nerf,mipnerf,ipe', help=common.CONFIGS_HELP
  )
  parser.add_argument(
    '--sizes', default='small,as_configured', help=f'From {", ".join(SIZES)}.'
  )
  parser.add_argument('--seeds', default='0')
  parser.add_argument('--stages', default='500,1500,3000,6000')
  parser.add_argument('--data_dir', default=configs.DEMO_DATA_DIR)
  parser.add_argument('--work_dir', default='/tmp/nerfocus_bench')
  parser.add_argument('--out', default=os.path.join(common.RESULTS, BENCHMARK))
  parser.add_argument('--name', default=BENCHMARK)
  args = parser.parse_args()
  stages = [int(s) for s in args.stages.split(',')]
  sizes = args.sizes.split(',')
  unknown = [size for size in sizes if size not in SIZES]
  if unknown:
    parser.error(f'unknown sizes {unknown}; known: {", ".join(SIZES)}')
  os.makedirs(args.work_dir, exist_ok=True)
  results = []
  for name, config in common.parse_configs(args.configs).items():
    for size in sizes:
      for seed in (int(s) for s in args.seeds.split(',')):
        results.append(run_one(name, config, size, seed, stages, args))
  table = [
    {
      'run': r['run'],
      'config': r['config'],
      'size': r['size'],
      'seed': r['seed'],
      'num_params': r['num_params'],
      'psnr': r['curve'][-1]['psnr'],
      'ssim': r['curve'][-1]['ssim'],
      'seconds': r['curve'][-1]['seconds'],
      'steps': r['curve'][-1]['step'],
    }
    for r in results
  ]
  groups = {}
  for row in table:
    groups.setdefault((row['config'], row['size']), []).append(row['psnr'])
  spread = {
    f'{m}/{s}': {
      'mean': float(np.mean(v)),
      'std': float(np.std(v)),
      'seeds': len(v),
    }
    for (m, s), v in groups.items()
  }
  common.save_report(
    os.path.join(args.out, f'{args.name}.json'),
    {'table': table, 'seed_spread': spread, 'curves': results},
  )
  plot(results, args.out, args.name)
  for row in table:
    print(
      f'{row["run"]:28s} {row["psnr"]:6.2f} dB {row["ssim"]:.4f} '
      f'{row["seconds"]:7.1f} s {row["num_params"]:8d} params'
    )


if __name__ == '__main__':
  main()
