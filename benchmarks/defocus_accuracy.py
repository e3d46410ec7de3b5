"""Defocus accuracy against path-traced thin-lens ground truth.

  python benchmarks/defocus_accuracy.py --runs=gaussian=DIR[,disk=DIR2] \
    [--config=ipe] [--data_dir=data/demo_blender]

On every frame of the scene's defocus ground truth, scores (PSNR, SSIM) and
times per image:
  ours_diameter_sum  NeRFocus's single composite cone, the paper's lens model
  ours_variance_sum  the same trained model, variance-sum lens model
  all_in_focus       the A = 0 render (no defocus: the floor)
  postprocess        the A = 0 render blurred per pixel by a disk of its
                     circle of confusion from the rendered depth
  aperture_K         K pinhole rays per pixel from points on the aperture
                     disk through the focal plane, averaged (K = 1..64)
for each named run (e.g. P-training with Gaussian against disk kernels),
every run of one --config (a name from common.CONFIGS or NAME=a.gin+b.gin,
the default config plus those overlays). Writes
benchmarks/results/defocus_accuracy/defocus_accuracy.json, a figure grid
(defocus_grid.png) and a chart of defocus PSNR over render time per image
(defocus_speed_accuracy.png) beside it.
"""

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import scoring  # noqa: E402

from nerfocus_jax import blur  # noqa: E402
from nerfocus_jax import cli  # noqa: E402
from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import datasets  # noqa: E402
from nerfocus_jax import image  # noqa: E402
from nerfocus_jax import lens  # noqa: E402
from nerfocus_jax import models  # noqa: E402
from nerfocus_jax import renderer  # noqa: E402

BENCHMARK = 'defocus_accuracy'


def disk_of_diameter(diameter: float, supersample: int = 8) -> np.ndarray:
  """An anti-aliased disk kernel of any diameter (pixels), normalised."""
  if diameter <= 1:
    return np.ones((1, 1))
  half = int(np.ceil(diameter / 2))
  size = 2 * half + 1
  sub = (np.arange(size * supersample) + 0.5) / supersample - size / 2
  inside = sub[:, None] ** 2 + sub[None, :] ** 2 <= (diameter / 2) ** 2
  cover = inside.reshape(size, supersample, size, supersample).mean((1, 3))
  return cover / cover.sum()


def postprocess_defocus(rgb, depth, acc, aperture, focus, focal_px):
  """Blurs an all-in-focus render per pixel by its circle of confusion.

  A layered gather approximation: the image is blurred by disks of every
  integer diameter up to the largest CoC, and each pixel takes its own
  CoC's result (interpolated between neighbouring diameters).
  """
  z = np.where(acc > 0.5, depth, np.nan)
  coc = np.asarray(lens.coc_diameter_pixels(z, aperture, focus, focal_px))
  coc = np.nan_to_num(coc, nan=0.0)
  top = int(np.ceil(coc.max())) + 1
  stack = np.stack(
    [blur.blur_image(rgb, disk_of_diameter(d)) for d in range(top + 1)]
  )
  lo = np.clip(np.floor(coc).astype(int), 0, top - 1)
  frac = (coc - lo)[..., None]
  rows, cols = np.indices(coc.shape)
  return (1 - frac) * stack[lo, rows, cols] + frac * stack[lo + 1, rows, cols]


def score(rgb, target, ssim_fn):
  rgb = np.clip(rgb, 0, 1)
  return (
    float(image.compute_psnr(rgb, target)),
    float(ssim_fn(jnp.asarray(rgb), jnp.asarray(target))),
  )


def evaluate_run(name, config, ks, figure_frames, frame_step=1):
  """All methods on every defocus frame for one trained run."""
  defocus = datasets.load_defocus(config)
  if defocus is None:
    raise SystemExit(f'{config.data_dir} has no defocus ground truth')
  test = datasets.load_dataset('test', config)
  model, params, step = cli.load_trained_model(config, test)
  chunk = config.render_chunk_size
  fns = {
    lm: renderer.create_render_fn(model.clone(lens_model=lm), config)
    for lm in lens.LENS_MODELS
  }
  ssim_fn = jax.jit(image.compute_ssim)

  def render(fn, rays):
    start = time.time()
    out = renderer.render_image(fn, params, rays, chunk)
    return out, time.time() - start

  # Warm up the compiled shapes so no method pays for compilation.
  warm = jax.tree.map(lambda x: x[0], defocus.rays)
  for fn in fns.values():
    render(fn, warm)

  rows, figures = [], []
  for i, fname in enumerate(defocus.names):
    if i % frame_step:
      continue
    rays = jax.tree.map(lambda x, i=i: x[i], defocus.rays)
    target = defocus.images[i]
    aperture = float(defocus.apertures[i])
    focus = float(defocus.focus_dists[i])
    row = {
      'run': name,
      'frame': fname,
      'aperture': float(defocus.apertures_file[i]),
      'focus_distance': float(defocus.focus_dists_file[i]),
    }
    results = {}
    for lm, fn in fns.items():
      out, secs = render(fn, rays)
      results[f'ours_{lm}'] = (out['rgb'], secs)
    pinhole = rays.replace(aperture=np.zeros_like(rays.aperture))
    out0, secs0 = render(fns['diameter_sum'], pinhole)
    results['all_in_focus'] = (out0['rgb'], secs0)
    start = time.time()
    post = postprocess_defocus(
      out0['rgb'], out0['depth'], out0['acc'], aperture, focus, test.focal
    )
    results['postprocess'] = (post, secs0 + time.time() - start)
    c2w = defocus.camtoworlds[i]
    for k in ks:
      total, acc_rgb = 0.0, 0.0
      for bundle in scoring.aperture_sample_rays(rays, c2w, aperture, focus, k):
        out, secs = render(fns['diameter_sum'], bundle)
        total += secs
        acc_rgb = acc_rgb + out['rgb']
      results[f'aperture_{k}'] = (acc_rgb / k, total)
    for method, (rgb, secs) in results.items():
      psnr, ssim = score(rgb, target, ssim_fn)
      row[method] = {'psnr': psnr, 'ssim': ssim, 'seconds': secs}
    rows.append(row)
    if i in figure_frames:
      figures.append((fname, target, results))
    print(json.dumps({k: v for k, v in row.items()}), flush=True)
  return rows, figures, step, models.num_params(params)


def summarise(rows):
  """Mean PSNR, SSIM and seconds per (run, method)."""
  table = {}
  for row in rows:
    for method, value in row.items():
      if not isinstance(value, dict):
        continue
      entry = table.setdefault(f'{row["run"]}/{method}', [])
      entry.append(value)
  return {
    key: {
      'psnr': float(np.mean([v['psnr'] for v in values])),
      'ssim': float(np.mean([v['ssim'] for v in values])),
      'seconds': float(np.mean([v['seconds'] for v in values])),
      'frames': len(values),
    }
    for key, values in table.items()
  }


def plot(summary, figures, out_dir, ks):
  """The figure grid and the defocus-accuracy-over-time chart."""
  import matplotlib  # noqa: PLC0415

  matplotlib.use('Agg')
  import matplotlib.pyplot as plt  # noqa: PLC0415

  runs = sorted({key.split('/')[0] for key in summary})
  fig, ax = plt.subplots(figsize=(6, 4))
  for run in runs:
    xs = [summary[f'{run}/aperture_{k}']['seconds'] for k in ks]
    ys = [summary[f'{run}/aperture_{k}']['psnr'] for k in ks]
    ax.plot(xs, ys, 'o-', label=f'{run}: aperture sampling K={ks}')
    for method, marker in (
      ('ours_diameter_sum', '*'),
      ('ours_variance_sum', 'P'),
      ('postprocess', 's'),
      ('all_in_focus', 'x'),
    ):
      v = summary[f'{run}/{method}']
      ax.plot(v['seconds'], v['psnr'], marker, ms=10, label=f'{run}: {method}')
  ax.set_xscale('log')
  ax.set_xlabel('render time per image (s)')
  ax.set_ylabel('defocus PSNR (dB)')
  common.save_chart(
    fig, ax, os.path.join(out_dir, 'defocus_speed_accuracy.png')
  )

  methods = [
    'ours_diameter_sum',
    'ours_variance_sum',
    'postprocess',
    f'aperture_{ks[-1]}',
    'all_in_focus',
  ]
  fig, axes = plt.subplots(
    len(figures),
    len(methods) + 2,
    figsize=(2 * (len(methods) + 2), 2 * len(figures)),
    squeeze=False,
  )
  for r, (fname, target, results) in enumerate(figures):
    axes[r, 0].imshow(target)
    axes[r, 0].set_title(f'GT {fname}', fontsize=6)
    for c, method in enumerate(methods):
      axes[r, c + 1].imshow(np.clip(results[method][0], 0, 1))
      axes[r, c + 1].set_title(method, fontsize=6)
    err = np.abs(results['ours_diameter_sum'][0] - target).mean(-1)
    axes[r, -1].imshow(err, cmap='inferno', vmin=0, vmax=0.3)
    axes[r, -1].set_title('|ours - GT|', fontsize=6)
  for a in axes.ravel():
    a.axis('off')
  fig.tight_layout()
  fig.savefig(os.path.join(out_dir, 'defocus_grid.png'), dpi=100)


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--runs', required=True, help='name=train_dir,...')
  parser.add_argument(
    '--config',
    default='ipe',
    help="The runs' config: a name from common.CONFIGS or NAME=a.gin+b.gin, "
    'the default config plus those overlays.',
  )
  parser.add_argument('--data_dir', default=configs.DEMO_DATA_DIR)
  parser.add_argument('--ks', default='1,4,16,64')
  parser.add_argument('--figure_frames', default='0,1,2')
  parser.add_argument(
    '--frame_step', type=int, default=1, help='score every n-th frame'
  )
  parser.add_argument('--out', default=os.path.join(common.RESULTS, BENCHMARK))
  args = parser.parse_args()
  _, bench_config = common.parse_config(args.config)
  gin_files = bench_config.gin_files(common.scene_layout(args.data_dir))
  ks = [int(k) for k in args.ks.split(',')]
  frames = {int(i) for i in args.figure_frames.split(',')}
  rows, figures, runs_info = [], [], {}
  for item in args.runs.split(','):
    name, train_dir = item.split('=')
    configs.parse_gin(
      gin_files, list(bench_config.bindings), args.data_dir, train_dir
    )
    config = configs.load_config()
    run_rows, run_figs, step, num_params = evaluate_run(
      name, config, ks, frames, args.frame_step
    )
    rows += run_rows
    figures += run_figs if not figures else []
    runs_info[name] = {
      'train_dir': train_dir,
      'step': step,
      'num_params': num_params,
    }
  summary = summarise(rows)
  os.makedirs(args.out, exist_ok=True)
  common.save_report(
    os.path.join(args.out, f'{BENCHMARK}.json'),
    {'runs': runs_info, 'summary': summary, 'frames': rows},
    in_process=True,
  )
  plot(summary, figures, args.out, ks)
  for key, v in sorted(summary.items()):
    print(
      f'{key:40s} {v["psnr"]:7.2f} dB  {v["ssim"]:.4f}  {v["seconds"]:.2f} s'
    )


if __name__ == '__main__':
  main()
