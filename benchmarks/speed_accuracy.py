"""Test PSNR at A = 0 over training time: methods x model sizes x seeds.

  python benchmarks/speed_accuracy.py [--methods=nerf,mipnerf,nerfocus]
    [--sizes=small,demo] [--seeds=0] [--stages=500,1500,3000,6000]

Each run trains in stages (Config.stop_at_step, so the schedule is the full
run's) and is evaluated on the test split after each stage; the time axis is
the training loop's own wall-clock time (TRAIN_DIR/timing.json), without
process start-up, data loading or evaluation. Serves the speed/accuracy
chart, the price of defocus at A = 0 (nerfocus against mipnerf) and the
model-size sweep. Writes benchmarks/results/speed_accuracy.json and .png.
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import utils  # noqa: E402

METHODS = {
  'nerf': ['gin_configs/baselines/nerf.gin'],
  'mipnerf': ['gin_configs/baselines/mipnerf.gin'],
  'nerfocus': [],
  'nerfocus_anneal': ['gin_configs/blur/anneal.gin'],
}
SIZES = {
  'tiny': [
    'MLP.net_depth = 3',
    'MLP.net_width = 32',
    'Model.coarse_net_width = 16',
  ],
  'small': ['MLP.net_depth = 4', 'MLP.net_width = 48'],
  'demo': [],
  'wide': ['MLP.net_depth = 4', 'MLP.net_width = 96'],
  'deep': ['MLP.net_depth = 6', 'MLP.net_width = 64'],
  'few_samples': ['Model.num_samples = (24, 24)'],
  'more_samples': ['Model.num_samples = (48, 48)'],
}


def run_one(method, size, seed, stages, args):
  """Trains one configuration in stages; returns its PSNR-over-time curve."""
  name = f'{method}_{size}_s{seed}'
  train_dir = os.path.join(args.work_dir, name)
  gin_files = [args.base_gin] + METHODS[method]
  bindings = SIZES[size] + [
    f'Config.seed = {seed}',
    f'Config.max_steps = {stages[-1]}',
    'Config.eval_every = 0',
  ]
  # Each stage's evaluation is kept in TRAIN_DIR/curve.json: once a run has
  # moved past a stage, its checkpoint is gone and cannot be re-evaluated.
  curve_path = os.path.join(train_dir, 'curve.json')
  done = {}
  if os.path.isfile(curve_path):
    done = {p['stop_at_step']: p for p in utils.load_json(curve_path)}
  curve = []
  for stage in stages:
    if stage in done:
      curve.append(done[stage])
      continue
    if _trained_to(train_dir, stage + 1):
      raise RuntimeError(
        f'{train_dir} is trained past step {stage} but has no evaluation '
        'of it; use another --work_dir or add the stage to the first run'
      )
    stage_bindings = bindings + [f'Config.stop_at_step = {stage}']
    if not _trained_to(train_dir, stage):
      common.train(
        gin_files,
        stage_bindings,
        args.data_dir,
        train_dir,
        log=os.path.join(args.work_dir, name + '.log'),
        resume=True,
      )
    metrics = common.run_eval(gin_files, bindings, args.data_dir, train_dir)
    timing = utils.load_json(os.path.join(train_dir, 'timing.json'))
    seconds = sum(t['seconds'] for t in timing if t['to_step'] <= stage)
    curve.append(
      {
        'stop_at_step': stage,
        'step': metrics['step'],
        'seconds': seconds,
        'psnr': metrics['psnr'],
        'ssim': metrics['ssim'],
        'num_params': metrics['num_params'],
      }
    )
    done[stage] = curve[-1]
    utils.save_json(curve_path, [done[k] for k in sorted(done)])
    print(json.dumps({'run': name, **curve[-1]}), flush=True)
  return {
    'run': name,
    'method': method,
    'size': size,
    'seed': seed,
    'num_params': curve[-1]['num_params'],
    'curve': curve,
  }


def _trained_to(train_dir, step):
  path = os.path.join(train_dir, 'timing.json')
  if not os.path.isfile(path):
    return False
  return max(t['to_step'] for t in utils.load_json(path)) >= step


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
      label=f'{r["method"]} {r["size"]} seed {r["seed"]} '
      f'({r["num_params"]:,} params)',
    )
  ax.set_xlabel('training time (s, 2 CPU cores)')
  ax.set_ylabel('test PSNR at A = 0 (dB)')
  ax.grid(alpha=0.3)
  ax.legend(fontsize=6)
  fig.tight_layout()
  fig.savefig(os.path.join(out_dir, f'{name}.png'), dpi=120)


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--methods', default='nerf,mipnerf,nerfocus')
  parser.add_argument('--sizes', default='small,demo')
  parser.add_argument('--seeds', default='0')
  parser.add_argument('--stages', default='500,1500,3000,6000')
  parser.add_argument('--base_gin', default='gin_configs/demo_ipe.gin')
  parser.add_argument('--data_dir', default=configs.DEMO_DATA_DIR)
  parser.add_argument('--work_dir', default='/tmp/nerfocus_bench')
  parser.add_argument('--out', default=common.RESULTS)
  parser.add_argument('--name', default='speed_accuracy')
  args = parser.parse_args()
  stages = [int(s) for s in args.stages.split(',')]
  os.makedirs(args.work_dir, exist_ok=True)
  results = []
  for method in args.methods.split(','):
    for size in args.sizes.split(','):
      for seed in (int(s) for s in args.seeds.split(',')):
        results.append(run_one(method, size, seed, stages, args))
  table = [
    {
      'run': r['run'],
      'method': r['method'],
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
    groups.setdefault((row['method'], row['size']), []).append(row['psnr'])
  spread = {
    f'{m}/{s}': {
      'mean': float(np.mean(v)),
      'std': float(np.std(v)),
      'seeds': len(v),
    }
    for (m, s), v in groups.items()
  }
  os.makedirs(args.out, exist_ok=True)
  utils.save_json(
    os.path.join(args.out, f'{args.name}.json'),
    {
      'command': ' '.join(['python'] + sys.argv),
      'machine': common.machine(),
      'table': table,
      'seed_spread': spread,
      'curves': results,
    },
  )
  plot(results, args.out, args.name)
  for row in table:
    print(
      f'{row["run"]:28s} {row["psnr"]:6.2f} dB {row["ssim"]:.4f} '
      f'{row["seconds"]:7.1f} s {row["num_params"]:8d} params'
    )


if __name__ == '__main__':
  main()
