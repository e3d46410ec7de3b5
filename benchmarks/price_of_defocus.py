"""The price of defocus at A = 0: P-training against mip-NeRF, over seeds.

  python benchmarks/price_of_defocus.py [--seeds=0,1,2]
    [--stages=2000,4000,8000] [--configs=mipnerf,ipe]
    [--single_seed_configs=ipe_anneal]

Trains each config as configured for every seed (the runs of
benchmarks/speed_accuracy.py --sizes=as_configured: those already in
--work_dir are reused; ipe_anneal fades the blur kernels out over the
second half, gin_configs/blur/anneal.gin), then evaluates seed 0 of each on
the thin-lens ground truth (eval.py --defocus). The price is mip-NeRF's
(config 'mipnerf') mean test PSNR at A = 0 minus that of
each P-training config, with the standard error of the difference over the
seeds. Configs are names from common.CONFIGS or NAME=a.gin+b.gin (the
default config plus those overlays). Writes
benchmarks/results/price_of_defocus/price_of_defocus.json.
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

from nerfocus_jax import configs  # noqa: E402

BENCHMARK = 'price_of_defocus'
# The baseline every price is measured against: mip-NeRF, no P-training.
BASELINE = 'mipnerf'


def _save(rows, args):
  """Writes the results so far; returns the prices.

  Called after every config, so a run cut short keeps its finished ones.
  """
  prices = {}
  base = rows.get(BASELINE)
  if base is not None:
    for name, row in rows.items():
      if name == BASELINE:
        continue
      # A single-seed config is assumed to have mip-NeRF's seed spread.
      std = row['psnr_std'] if len(row['seeds']) > 1 else base['psnr_std']
      stderr = np.sqrt(
        base['psnr_std'] ** 2 / len(base['seeds']) + std**2 / len(row['seeds'])
      )
      prices[name] = {
        'price_db': base['psnr_mean'] - row['psnr_mean'],
        'stderr_db': float(stderr),
        'defocus_gain_db': row['defocus_psnr_seed0']
        - base['defocus_psnr_seed0'],
      }
  common.save_report(
    os.path.join(args.out, f'{BENCHMARK}.json'),
    {'methods': rows, 'prices': prices},
  )
  return prices


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument(
    '--configs', default=f'{BASELINE},ipe', help=common.CONFIGS_HELP
  )
  parser.add_argument('--seeds', default='0,1,2')
  parser.add_argument(
    '--single_seed_configs',
    default='ipe_anneal',
    help=f'Configs trained with seed 0 only (their price uses the spread of '
    f'{BASELINE} over --seeds); the form of --configs.',
  )
  parser.add_argument('--stages', default='2000,4000,8000')
  parser.add_argument('--data_dir', default=configs.DEMO_DATA_DIR)
  parser.add_argument('--work_dir', default='/tmp/nerfocus_bench')
  parser.add_argument('--out', default=os.path.join(common.RESULTS, BENCHMARK))
  args = parser.parse_args()
  stages = [int(s) for s in args.stages.split(',')]
  seeds = [int(s) for s in args.seeds.split(',')]
  runs_of = {
    name: (config, seeds)
    for name, config in common.parse_configs(args.configs).items()
  }
  for name, config in common.parse_configs(args.single_seed_configs).items():
    runs_of[name] = (config, [0])
  layout = common.scene_layout(args.data_dir)
  os.makedirs(args.work_dir, exist_ok=True)
  rows = {}
  for name, (config, config_seeds) in runs_of.items():
    gin_files = config.gin_files(layout)
    runs = []
    for seed in config_seeds:
      run = common.seed_run_name(name, 'as_configured', seed)
      bindings = list(config.bindings) + [f'Config.seed = {seed}']
      curve = common.train_in_stages(
        run, gin_files, bindings, stages, args.data_dir, args.work_dir
      )
      runs.append((run, curve[-1]))
    psnrs = [last['psnr'] for _, last in runs]
    train_dir = os.path.join(args.work_dir, runs[0][0])
    step = runs[0][1]['step']
    metrics = common.finished_eval(train_dir, step) or common.run_eval(
      gin_files,
      list(config.bindings) + [f'Config.max_steps = {stages[-1]}'],
      args.data_dir,
      train_dir,
      defocus=True,
    )
    rows[name] = {
      'seeds': config_seeds,
      'psnr': psnrs,
      'psnr_mean': float(np.mean(psnrs)),
      'psnr_std': float(np.std(psnrs, ddof=1)) if len(psnrs) > 1 else 0.0,
      'ssim_mean': float(np.mean([last['ssim'] for _, last in runs])),
      'defocus_psnr_seed0': metrics['defocus']['psnr'],
      'defocus_ssim_seed0': metrics['defocus']['ssim'],
      'defocus_lpips_seed0': metrics['defocus'].get('lpips'),
      'steps': step,
      'num_params': runs[0][1]['num_params'],
      'seconds_mean': float(np.mean([last['seconds'] for _, last in runs])),
    }
    print(name, rows[name], flush=True)
    _save(rows, args)
  prices = _save(rows, args)
  for name, price in prices.items():
    print(
      f'{name}: price at A = 0 {price["price_db"]:+.2f} dB '
      f'(+/- {price["stderr_db"]:.2f}), defocus gain '
      f'{price["defocus_gain_db"]:+.2f} dB'
    )


if __name__ == '__main__':
  main()
