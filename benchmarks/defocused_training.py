"""Training from defocused photos: lens-aware against pinhole training.

  python benchmarks/defocused_training.py [--steps=16000]

Three runs of the same config (default: gin_configs/demo.gin) and seed:

* ``lens_aware``: the defocused training photos (every view through its own
  recorded thin lens, data/demo_blender_defocused), each ray cast as the
  composite cone of its image's lens;
* ``lens_aware_sub4``: the same, each training pixel rendered as 4
  sub-aperture rays whose colours are averaged (Config.train_subapertures,
  lens.split_aperture): 4x the rays and the time per step;
  ``lens_aware_sub4_b64`` does it at a quarter of the pixels per step (64),
  the rays per step of the other runs, and ``lens_aware_b64`` is its
  control (64 pixels, one cone each); ``lens_aware_b1024`` spends
  lens_aware_sub4's rays per step on 4x the pixels instead;
* ``pinhole``: the same photos trained as pinholes
  (Config.use_image_lens = False), so the blur is baked into the scene;
* ``all_in_focus``: the all-in-focus photos of the same scene
  (data/demo_blender), the ceiling.

Each is evaluated on the same all-in-focus test views at A = 0 and on the
thin-lens ground truth (eval.py --defocus); the two scenes share their
val/test splits. Writes benchmarks/results/defocused_training.json and .png
(test view 0 at A = 0 for the three runs, beside the ground truth).
"""

import argparse
import os
import re
import sys

import imageio.v3 as iio
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import utils  # noqa: E402

DEFOCUSED_DIR = os.path.join(configs.REPO_DIR, 'data', 'demo_blender_defocused')
RUNS = {
  'lens_aware': (DEFOCUSED_DIR, []),
  'lens_aware_sub4': (DEFOCUSED_DIR, ['Config.train_subapertures = 4']),
  'lens_aware_sub4_b64': (
    DEFOCUSED_DIR,
    ['Config.train_subapertures = 4', 'Config.batch_size = 64'],
  ),
  'lens_aware_b64': (DEFOCUSED_DIR, ['Config.batch_size = 64']),
  'lens_aware_b1024': (DEFOCUSED_DIR, ['Config.batch_size = 1024']),
  'pinhole': (DEFOCUSED_DIR, ['Config.use_image_lens = False']),
  'all_in_focus': (configs.DEMO_DATA_DIR, []),
}


def plot(results, work_dir, out_dir):
  """Test view 0 at A = 0: ground truth and each run, side by side."""
  import matplotlib  # noqa: PLC0415

  matplotlib.use('Agg')
  import matplotlib.pyplot as plt  # noqa: PLC0415

  gt = iio.imread(os.path.join(DEFOCUSED_DIR, 'train', 'r_0.png'))
  panels = [('a defocused training photo', gt)]
  for r in results:
    path = os.path.join(
      work_dir, r['run'], 'eval', f'step_{r["steps"]}', 'r_0.png'
    )
    if os.path.isfile(path):
      label = f'{r["run"]} (test mean {r["psnr"]:.2f} dB)'
      panels.append((label, iio.imread(path)))
  truth = os.path.join(configs.DEMO_DATA_DIR, 'test', 'r_0.png')
  panels.append(('all-in-focus ground truth', iio.imread(truth)))
  fig, axes = plt.subplots(1, len(panels), figsize=(2.4 * len(panels), 2.8))
  for ax, (title, img) in zip(axes, panels, strict=True):
    ax.imshow(img)
    ax.set_title(title, fontsize=7)
    ax.axis('off')
  fig.tight_layout()
  fig.savefig(os.path.join(out_dir, 'defocused_training.png'), dpi=120)


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--steps', type=int, default=16000)
  parser.add_argument('--seed', type=int, default=0)
  parser.add_argument('--runs', default=','.join(RUNS))
  parser.add_argument('--base_gin', default='gin_configs/demo.gin')
  parser.add_argument('--work_dir', default='/tmp/nerfocus_defocused')
  parser.add_argument('--out', default=common.RESULTS)
  parser.add_argument(
    '--plot_only',
    action='store_true',
    help='Redraw the figure from the results JSON and --work_dir renders.',
  )
  args = parser.parse_args()
  if args.plot_only:
    report = utils.load_json(os.path.join(args.out, 'defocused_training.json'))
    plot(report['results'], args.work_dir, args.out)
    return
  os.makedirs(args.work_dir, exist_ok=True)
  results = []
  for name in args.runs.split(','):
    data_dir, extra = RUNS[name]
    train_dir = os.path.join(args.work_dir, name)
    bindings = extra + [
      f'Config.seed = {args.seed}',
      f'Config.max_steps = {args.steps}',
      'Config.eval_every = 0',
    ]
    # A run evaluated (with the defocus ground truth) at the final step is
    # finished: reuse it. Both scenes share the test split and its defocus
    # ground truth.
    metrics = common.finished_eval(train_dir, args.steps)
    if metrics is None:
      common.train(
        [args.base_gin],
        bindings,
        data_dir,
        train_dir,
        log=os.path.join(args.work_dir, name + '.log'),
        resume=True,
      )
      metrics = common.run_eval(
        [args.base_gin], bindings, DEFOCUSED_DIR, train_dir, defocus=True
      )
    timing = utils.load_json(os.path.join(train_dir, 'timing.json'))
    with open(os.path.join(args.work_dir, name + '.log')) as f:
      devices = re.findall(r'rays on (\d+) device', f.read())
    results.append(
      {
        'run': name,
        'data_dir': os.path.relpath(data_dir, configs.REPO_DIR),
        'settings': extra,
        'psnr': metrics['psnr'],
        'ssim': metrics['ssim'],
        'defocus_psnr': metrics['defocus']['psnr'],
        'defocus_ssim': metrics['defocus']['ssim'],
        'steps': metrics['step'],
        'num_params': metrics['num_params'],
        'seconds': sum(t['seconds'] for t in timing),
        'devices': int(devices[-1]) if devices else None,
      }
    )
    print(results[-1], flush=True)
  by_run = {r['run']: r for r in results}
  gaps = {}
  for name in by_run.keys() - {'pinhole', 'all_in_focus'}:
    if 'pinhole' in by_run:
      gaps[f'{name}_minus_pinhole_db'] = (
        by_run[name]['psnr'] - by_run['pinhole']['psnr']
      )
    if 'all_in_focus' in by_run:
      gaps[f'all_in_focus_minus_{name}_db'] = (
        by_run['all_in_focus']['psnr'] - by_run[name]['psnr']
      )
  gaps = dict(sorted(gaps.items()))
  info = utils.load_json(os.path.join(DEFOCUSED_DIR, 'scene_info.json'))
  meta = utils.load_json(os.path.join(DEFOCUSED_DIR, 'transforms_train.json'))
  apertures = np.array([f['lens']['aperture'] for f in meta['frames']])
  os.makedirs(args.out, exist_ok=True)
  utils.save_json(
    os.path.join(args.out, 'defocused_training.json'),
    {
      'command': ' '.join(['python'] + sys.argv),
      'machine': common.machine(),
      'scene': {
        'max_train_coc_px': info.get('max_train_coc_px'),
        'train_views': len(meta['frames']),
        'aperture_range': [float(apertures.min()), float(apertures.max())],
      },
      'results': results,
      'gaps': gaps,
    },
  )
  plot(results, args.work_dir, args.out)
  for r in results:
    print(
      f'{r["run"]:14s} A=0 {r["psnr"]:6.2f} dB  defocus '
      f'{r["defocus_psnr"]:6.2f} dB  {r["num_params"]} params'
    )
  print(gaps)


if __name__ == '__main__':
  main()
