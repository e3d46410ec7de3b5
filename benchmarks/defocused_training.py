"""Training from defocused photos: lens-aware against pinhole training.

  python benchmarks/defocused_training.py [--steps=16000] [--config=ipe]

Runs of one config (--config, default 'ipe': gin_configs/demo_ipe.gin) and
seed:

* ``lens_aware``: the defocused training photos (every view through its own
  recorded thin lens, data/demo_blender_defocused), each ray cast as the
  composite cone of its image's lens;
* ``lens_aware_4subapertures``: the same, each training pixel rendered as 4
  sub-aperture rays whose colours are averaged (Config.train_subapertures,
  lens.split_aperture): 4x the rays and the time per step;
  ``lens_aware_4subapertures_batch64`` does it at a quarter of the pixels
  per step (64), the rays per step of the IPE config's other runs
  (``lens_aware_4subapertures_batch128``: the same for the default config's
  512 rays), and ``lens_aware_batch64`` is its control (64 pixels, one cone
  each); ``lens_aware_batch1024`` spends lens_aware_4subapertures' rays per
  step on 4x the pixels instead;
* ``pinhole``: the same photos trained as pinholes
  (Config.use_image_lens = False), so the blur is baked into the scene;
* ``lens_aware_no_ptraining`` / ``pinhole_no_ptraining``: the two without
  P-training (the sharp kernel alone). The photos' own lenses already give
  the field wide frustums of many sizes, but on object_1's 20 px variant
  lens-aware training gained only +0.22 dB over pinhole training without
  P-training, against +2.38 dB with it;
* ``all_in_focus``: the all-in-focus photos of the same scene
  (data/demo_blender), the ceiling (``all_in_focus_batch1024``: at 1024
  pixels per step, lens_aware_batch1024's ceiling);
* ``lens_aware_learned_focus``: lens-aware training with every training
  image's focus distance unknown, learned with the scene
  (Config.learn_focus); the report adds how close the learned focus
  distances come to the recorded ones (TRAIN_DIR/learned_focus.json);
  ``_lr_mult3`` and ``_lr_mult30`` change the focus learning-rate
  multiplier (Config.focus_lr_mult, default 10).

--data_dir picks another defocused scene, made by tools/make_scene.py
--train_lens random --eval_from DIR (a variant of the demo, or of a
validation scene: it shares DIR's test views, and all_in_focus trains on
DIR); --config picks the config (a name from common.CONFIGS, e.g. 'default'
for the grid field, or NAME=a.gin+b.gin: the default config plus those
overlays); --name names its results.

Each is evaluated on the same all-in-focus test views at A = 0 and on the
thin-lens ground truth (eval.py --defocus; PSNR, SSIM and LPIPS); the two
scenes share their val/test splits. Writes
benchmarks/results/defocused_training/NAME.json and .png (test view 0 at
A = 0 for each run, beside the ground truth).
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
from nerfocus_jax import learned_focus  # noqa: E402
from nerfocus_jax import utils  # noqa: E402

BENCHMARK = 'defocused_training'
DEFOCUSED_DIR = os.path.join(configs.REPO_DIR, 'data', 'demo_blender_defocused')
NO_PTRAINING = [
  'Config.blur_kernel_sizes = (1,)',
  'Config.blur_kernel_probs = (1.0,)',
]
SUBAPERTURES_4 = ['Config.train_subapertures = 4']
PINHOLE = ['Config.use_image_lens = False']
LEARNED_FOCUS = ['Config.learn_focus = True']
# Run name -> (trains on the defocused photos, extra gin bindings).
RUNS = {
  'lens_aware': (True, []),
  'lens_aware_4subapertures': (True, SUBAPERTURES_4),
  'lens_aware_4subapertures_batch64': (
    True,
    SUBAPERTURES_4 + ['Config.batch_size = 64'],
  ),
  'lens_aware_batch64': (True, ['Config.batch_size = 64']),
  # The default config's 512 rays per step (gin_configs/demo.gin) as 128
  # pixels' 4 sub-aperture rays.
  'lens_aware_4subapertures_batch128': (
    True,
    SUBAPERTURES_4 + ['Config.batch_size = 128'],
  ),
  'lens_aware_batch1024': (True, ['Config.batch_size = 1024']),
  'lens_aware_learned_focus': (True, LEARNED_FOCUS),
  'lens_aware_learned_focus_lr_mult3': (
    True,
    LEARNED_FOCUS + ['Config.focus_lr_mult = 3.0'],
  ),
  'lens_aware_learned_focus_lr_mult30': (
    True,
    LEARNED_FOCUS + ['Config.focus_lr_mult = 30.0'],
  ),
  'pinhole': (True, PINHOLE),
  'lens_aware_no_ptraining': (True, NO_PTRAINING),
  'pinhole_no_ptraining': (True, PINHOLE + NO_PTRAINING),
  'all_in_focus': (False, []),
  'all_in_focus_batch1024': (False, ['Config.batch_size = 1024']),
}


def all_in_focus_dir(data_dir):
  """The all-in-focus render of a defocused scene (its 'eval_from').

  make_scene.py --eval_from records it in scene_info.json, absolute or
  relative to the repository; scenes without it are the demo's variants.
  """
  info = utils.load_json(os.path.join(data_dir, 'scene_info.json'))
  source = info.get('eval_from')
  if source is None:
    return configs.DEMO_DATA_DIR
  return os.path.normpath(os.path.join(configs.REPO_DIR, source))


def make_command(data_dir, source, info, train_views):
  """The make_scene.py command that renders the defocused scene again.

  source: its all-in-focus render (all_in_focus_dir), whose val/test
  counts the command repeats.
  """
  counts = []
  for split in ('val', 'test'):
    meta = utils.load_json(os.path.join(source, f'transforms_{split}.json'))
    counts.append(f'--num_{split}={len(meta["frames"])}')
  return ' '.join(
    [
      'python tools/make_scene.py --layout=blender',
      f'--scene_seed={info.get("scene_seed", 0)}',
      f'--seed={info["seed"]}',
      f'--samples={info["samples"]}',
      f'--defocus_samples={info["defocus_samples"]}',
      f'--num_train={train_views}',
      *counts,
      '--train_lens=random',
      f'--max_train_coc_px={info["max_train_coc_px"]:g}',
      f'--eval_from={_display_path(source)}',
      f'--out_dir={_display_path(data_dir)}',
    ]
  )


def plot(results, work_dir, out_path, data_dir, source):
  """Test view 0 at A = 0: ground truth and each run, side by side."""
  import matplotlib  # noqa: PLC0415

  matplotlib.use('Agg')
  import matplotlib.pyplot as plt  # noqa: PLC0415

  gt = iio.imread(os.path.join(data_dir, 'train', 'r_0.png'))
  panels = [('a defocused training photo', gt)]
  for r in results:
    path = os.path.join(
      work_dir, r['run'], 'eval', f'step_{r["steps"]}', 'r_0.png'
    )
    if os.path.isfile(path):
      label = f'{r["run"]} (test mean {r["psnr"]:.2f} dB)'
      panels.append((label, iio.imread(path)))
  truth = os.path.join(source, 'test', 'r_0.png')
  panels.append(('all-in-focus ground truth', iio.imread(truth)))
  fig, axes = plt.subplots(1, len(panels), figsize=(2.4 * len(panels), 2.8))
  for ax, (title, img) in zip(axes, panels, strict=True):
    ax.imshow(img)
    ax.set_title(title, fontsize=7)
    ax.axis('off')
  fig.tight_layout()
  fig.savefig(out_path, dpi=120)
  plt.close(fig)


def _display_path(path):
  """The path relative to the repository when inside it."""
  rel = os.path.relpath(path, configs.REPO_DIR)
  return path if rel.startswith('..') else rel


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--steps', type=int, default=16000)
  parser.add_argument('--seed', type=int, default=0)
  parser.add_argument(
    '--runs', default=','.join(RUNS), help=f'From {", ".join(RUNS)}.'
  )
  parser.add_argument(
    '--config',
    default='ipe',
    help='The config every run starts from: a name from common.CONFIGS or '
    'NAME=a.gin+b.gin, the default config plus those overlays.',
  )
  parser.add_argument('--work_dir', default='/tmp/nerfocus_defocused')
  parser.add_argument(
    '--data_dir', default=DEFOCUSED_DIR, help='The defocused photos.'
  )
  parser.add_argument('--name', default=BENCHMARK)
  parser.add_argument('--out', default=os.path.join(common.RESULTS, BENCHMARK))
  parser.add_argument(
    '--plot_only',
    action='store_true',
    help='Redraw the figure from the results JSON and --work_dir renders.',
  )
  args = parser.parse_args()
  data_dir = os.path.abspath(args.data_dir)
  # The all-in-focus source: all_in_focus trains on it, the plot shows it.
  source = all_in_focus_dir(data_dir)
  json_path = os.path.join(args.out, args.name + '.json')
  png_path = os.path.join(args.out, args.name + '.png')
  if args.plot_only:
    report = utils.load_json(json_path)
    plot(report['results'], args.work_dir, png_path, data_dir, source)
    return
  runs = args.runs.split(',')
  unknown = [name for name in runs if name not in RUNS]
  if unknown:
    parser.error(f'unknown runs {unknown}; known: {", ".join(RUNS)}')
  config_name, config = common.parse_config(args.config)
  base_gins = config.gin_files(common.scene_layout(data_dir))
  os.makedirs(args.work_dir, exist_ok=True)
  results = []
  for name in runs:
    defocused, extra = RUNS[name]
    run_data = data_dir if defocused else source
    train_dir = os.path.join(args.work_dir, name)
    bindings = (
      list(config.bindings)
      + extra
      + [
        f'Config.seed = {args.seed}',
        f'Config.max_steps = {args.steps}',
        'Config.eval_every = 0',
      ]
    )
    # A run evaluated (with the defocus ground truth) at the final step is
    # finished: reuse it. Both scenes share the test split and its defocus
    # ground truth.
    metrics = common.finished_eval(train_dir, args.steps)
    if metrics is None:
      common.train(
        base_gins,
        bindings,
        run_data,
        train_dir,
        log=os.path.join(args.work_dir, name + '.log'),
        resume=True,
      )
      metrics = common.run_eval(
        base_gins, bindings, data_dir, train_dir, defocus=True
      )
    timing = utils.load_json(os.path.join(train_dir, 'timing.json'))
    with open(os.path.join(args.work_dir, name + '.log')) as f:
      devices = re.findall(r'rays on (\d+) device', f.read())
    # A learned-focus run's summary (its report without the per-image list).
    focus_path = os.path.join(train_dir, learned_focus.REPORT_FILE)
    focus = None
    if os.path.isfile(focus_path):
      focus = utils.load_json(focus_path)
      del focus['images']
    results.append(
      {
        'run': name,
        'data_dir': _display_path(run_data),
        'settings': extra,
        'psnr': metrics['psnr'],
        'ssim': metrics['ssim'],
        'defocus_psnr': metrics['defocus']['psnr'],
        'defocus_ssim': metrics['defocus']['ssim'],
        **common.lpips_scores(metrics),
        'steps': metrics['step'],
        'num_params': metrics['num_params'],
        'seconds': sum(t['seconds'] for t in timing),
        'devices': int(devices[-1]) if devices else None,
        'learned_focus': focus,
      }
    )
    print(results[-1], flush=True)
  by_run = {r['run']: r for r in results}
  gaps = {}
  for name in (n for n in by_run if n.startswith('lens_aware')):
    # Runs without P-training are compared with the pinhole run without it.
    pinhole = (
      'pinhole_no_ptraining' if name.endswith('_no_ptraining') else 'pinhole'
    )
    if pinhole in by_run:
      gaps[f'{name}_minus_{pinhole}_db'] = (
        by_run[name]['psnr'] - by_run[pinhole]['psnr']
      )
    if 'all_in_focus' in by_run:
      gaps[f'all_in_focus_minus_{name}_db'] = (
        by_run['all_in_focus']['psnr'] - by_run[name]['psnr']
      )
  if {'lens_aware_batch1024', 'all_in_focus_batch1024'} <= by_run.keys():
    # The ceiling at equal settings (1024 pixels per step).
    gaps['all_in_focus_batch1024_minus_lens_aware_batch1024_db'] = (
      by_run['all_in_focus_batch1024']['psnr']
      - by_run['lens_aware_batch1024']['psnr']
    )
  gaps = dict(sorted(gaps.items()))
  info = utils.load_json(os.path.join(data_dir, 'scene_info.json'))
  meta = utils.load_json(os.path.join(data_dir, 'transforms_train.json'))
  apertures = np.array([f['lens']['aperture'] for f in meta['frames']])
  common.save_report(
    json_path,
    {
      'scene': {
        'data_dir': _display_path(data_dir),
        'max_train_coc_px': info.get('max_train_coc_px'),
        'train_views': len(meta['frames']),
        'aperture_range': [float(apertures.min()), float(apertures.max())],
        'eval_from': _display_path(source),
        'make_command': make_command(
          data_dir, source, info, len(meta['frames'])
        ),
      },
      'config': config_name,
      'gin_configs': base_gins,
      'gin_bindings': list(config.bindings),
      'results': results,
      'gaps': gaps,
    },
  )
  plot(results, args.work_dir, png_path, data_dir, source)
  for r in results:
    print(
      f'{r["run"]:34s} A=0 {r["psnr"]:6.2f} dB  defocus '
      f'{r["defocus_psnr"]:6.2f} dB  {r["num_params"]} params'
    )
  print(gaps)


if __name__ == '__main__':
  main()
