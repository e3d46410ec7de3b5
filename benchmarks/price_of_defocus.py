"""The price of defocus at A = 0: P-training against mip-NeRF, over seeds.

  python benchmarks/price_of_defocus.py [--seeds=0,1,2]
    [--stages=2000,4000,8000] [--methods=mipnerf,nerfocus]
    [--single_seed_methods=nerfocus_anneal]

Trains each method at the demo size for every seed (speed_accuracy.py's
runs: those already in --work_dir are reused; nerfocus_anneal fades the blur
kernels out over the second half, gin_configs/blur/anneal.gin), then
evaluates seed 0 of each method on the thin-lens ground truth (eval.py
--defocus). The price is mip-NeRF's mean test PSNR at A = 0 minus that of
each P-training method, with the standard error of the difference over the
seeds. Writes benchmarks/results/price_of_defocus.json.
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import speed_accuracy  # noqa: E402

from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import utils  # noqa: E402


def _save(rows, args):
  """Writes the results so far; returns the prices.

  Called after every method, so a run cut short keeps its finished methods.
  """
  prices = {}
  base = rows.get('mipnerf')
  if base is not None:
    for method, row in rows.items():
      if method == 'mipnerf':
        continue
      # A single-seed method is assumed to have mip-NeRF's seed spread.
      std = row['psnr_std'] if len(row['seeds']) > 1 else base['psnr_std']
      stderr = np.sqrt(
        base['psnr_std'] ** 2 / len(base['seeds']) + std**2 / len(row['seeds'])
      )
      prices[method] = {
        'price_db': base['psnr_mean'] - row['psnr_mean'],
        'stderr_db': float(stderr),
        'defocus_gain_db': row['defocus_psnr_seed0']
        - base['defocus_psnr_seed0'],
      }
  os.makedirs(args.out, exist_ok=True)
  utils.save_json(
    os.path.join(args.out, 'price_of_defocus.json'),
    {
      'command': ' '.join(['python'] + sys.argv),
      'machine': common.machine(),
      'methods': rows,
      'prices': prices,
    },
  )
  return prices


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--methods', default='mipnerf,nerfocus')
  parser.add_argument('--seeds', default='0,1,2')
  parser.add_argument(
    '--single_seed_methods',
    default='nerfocus_anneal',
    help='Methods trained with seed 0 only (their price uses the spread of '
    'mipnerf over --seeds).',
  )
  parser.add_argument('--stages', default='2000,4000,8000')
  parser.add_argument('--base_gin', default='gin_configs/demo_ipe.gin')
  parser.add_argument('--data_dir', default=configs.DEMO_DATA_DIR)
  parser.add_argument('--work_dir', default='/tmp/nerfocus_bench')
  parser.add_argument('--out', default=common.RESULTS)
  args = parser.parse_args()
  stages = [int(s) for s in args.stages.split(',')]
  seeds = [int(s) for s in args.seeds.split(',')]
  methods = {m: seeds for m in args.methods.split(',')}
  for method in filter(None, args.single_seed_methods.split(',')):
    methods[method] = [0]
  os.makedirs(args.work_dir, exist_ok=True)
  rows = {}
  for method, method_seeds in methods.items():
    runs = [
      speed_accuracy.run_one(method, 'demo', seed, stages, args)
      for seed in method_seeds
    ]
    psnrs = [r['curve'][-1]['psnr'] for r in runs]
    gin_files = [args.base_gin] + speed_accuracy.METHODS[method]
    train_dir = os.path.join(args.work_dir, runs[0]['run'])
    metrics = common.finished_eval(
      train_dir, runs[0]['curve'][-1]['step']
    ) or common.run_eval(gin_files, [], args.data_dir, train_dir, defocus=True)
    rows[method] = {
      'seeds': method_seeds,
      'psnr': psnrs,
      'psnr_mean': float(np.mean(psnrs)),
      'psnr_std': float(np.std(psnrs, ddof=1)) if len(psnrs) > 1 else 0.0,
      'ssim_mean': float(np.mean([r['curve'][-1]['ssim'] for r in runs])),
      'defocus_psnr_seed0': metrics['defocus']['psnr'],
      'defocus_ssim_seed0': metrics['defocus']['ssim'],
      'steps': runs[0]['curve'][-1]['step'],
      'num_params': runs[0]['num_params'],
      'seconds_mean': float(np.mean([r['curve'][-1]['seconds'] for r in runs])),
    }
    print(method, rows[method], flush=True)
    _save(rows, args)
  prices = _save(rows, args)
  for method, price in prices.items():
    print(
      f'{method}: price at A = 0 {price["price_db"]:+.2f} dB '
      f'(+/- {price["stderr_db"]:.2f}), defocus gain '
      f'{price["defocus_gain_db"]:+.2f} dB'
    )


if __name__ == '__main__':
  main()
