"""Stability where methods fail.

  python benchmarks/stability.py [--train_dir=DIR]
    [--nerf_dir=DIR --mipnerf_dir=DIR] [--config=ipe]

1. Closed forms in float32: relative error of the frustum variances against
   a float64 reference for mip-NeRF's naive formula, mip-NeRF's stable one
   and ours, over distance and interval width (no training needed).
2. Extreme lens values on a trained model (--train_dir, trained from
   --config: a name from common.CONFIGS or NAME=a.gin+b.gin, the default
   config plus those overlays): apertures from 0 to
   100x the scene size and focus distances from the near bound to 1e6; counts
   non-finite pixels, and the single cone's agreement (PSNR) with brute-force
   aperture sampling (8 rays per pixel) on the same model, as the aperture
   grows past the trained kernels.
3. Aliasing (--nerf_dir, --mipnerf_dir): test views rendered at 1/2 and 1/4
   of the training resolution (wider pixel cones) against box-downsampled
   ground truth, for a plain-PE model (config 'nerf') and an IPE one
   ('mipnerf'): PE cannot widen its samples and aliases. Optionally also
   (--ptrained_dir) --config's P-training from scratch and
   (--ptrained_from_nerf_dir) the same started from the NeRF model's
   parameters (Config.init_from): does training from a NeRF start inherit
   its aliasing? Rows are named nerf, mipnerf, CONFIG and CONFIG_from_nerf.
Updates benchmarks/results/stability/stability.json (sections not rerun are
kept) and writes stability_*.png beside it.
"""

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import scoring  # noqa: E402

from nerfocus_jax import cli  # noqa: E402
from nerfocus_jax import cones  # noqa: E402
from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import datasets  # noqa: E402
from nerfocus_jax import image  # noqa: E402
from nerfocus_jax import render  # noqa: E402
from nerfocus_jax import renderer  # noqa: E402
from nerfocus_jax import utils  # noqa: E402

BENCHMARK = 'stability'


def _ref_t_var(t0, t1):
  """Float64 variance of t for a cone (density t^2) on [t0, t1]."""
  t0, t1 = np.float64(t0), np.float64(t1)
  c, h = (t0 + t1) / 2, (t1 - t0) / 2
  u = np.polynomial.legendre.leggauss(8)
  t = c + h * u[0]
  w = u[1] * t**2
  mean = np.sum(w * (t - c)) / np.sum(w)
  return np.sum(w * (t - c) ** 2) / np.sum(w) - mean**2


def closed_form_errors():
  """Relative error of t_var in float32 for the three closed forms."""
  rows = []
  d = jnp.array([0.0, 0.0, -1.0])
  radius = jnp.array([1e-3])
  for t in [1.0, 10.0, 100.0, 1e3, 1e4]:
    for rel_width in [1e-1, 1e-2, 1e-3, 1e-4]:
      t0 = np.float32(t)
      t1 = np.float32(t * (1 + rel_width))
      ref = _ref_t_var(t0, t1)
      a0, a1 = jnp.array([t0]), jnp.array([t1])
      row = {'t': t, 'rel_width': rel_width}
      for name, stable in (('mipnerf_naive', False), ('mipnerf_stable', True)):
        _, cov = render.conical_frustum_to_gaussian(
          d, a0, a1, radius, True, stable
        )
        row[name] = float(abs(cov[0, 2] - ref) / ref)
      pinhole = cones.ConeProfile(
        jnp.zeros(1), radius, jnp.zeros(1), jnp.ones(1)
      )
      _, t_var, _ = cones.composite_frustum_moments(a0, a1, pinhole)
      row['ours'] = float(abs(t_var[0] - ref) / ref)
      rows.append(row)
  return rows


def extreme_lens(config, apertures, focus_dists, k=8):
  """Non-finite counts and single cone vs aperture sampling."""
  test = datasets.load_dataset('test', config)
  model, params, _ = cli.load_trained_model(config, test)
  render_fn = renderer.create_render_fn(model, config)
  c2w = test.camtoworlds[0]
  chunk = config.render_chunk_size
  rows = []
  for focus in focus_dists:
    for aperture in apertures:
      rays = test.pose_rays(c2w, aperture=aperture, focus_dist=focus)
      out = renderer.render_image(render_fn, params, rays, chunk)
      bad = sum(int(np.sum(~np.isfinite(out[key]))) for key in out)
      row = {
        'aperture': aperture,
        'focus_distance': focus,
        'nonfinite_values': bad,
      }
      if focus < 1e3 and aperture > 0:
        acc = 0.0
        for bundle in scoring.aperture_sample_rays(
          rays, c2w, aperture, focus, k
        ):
          acc = (
            acc + renderer.render_image(render_fn, params, bundle, chunk)['rgb']
          )
        row['psnr_vs_aperture_sampling'] = float(
          image.compute_psnr(np.clip(out['rgb'], 0, 1), np.clip(acc / k, 0, 1))
        )
      rows.append(row)
      print(row, flush=True)
  return rows


def box_downsample(img, factor):
  h, w = img.shape[0] // factor, img.shape[1] // factor
  return (
    img[: h * factor, : w * factor]
    .reshape(h, factor, w, factor, -1)
    .mean((1, 3))
  )


def run_steps(config, step):
  """'N' steps, or 'M + N' for a run started from another (init_from)."""
  if not config.init_from:
    return str(step)
  source = utils.load_json(
    os.path.join(config.init_from, 'eval', 'metrics.json')
  )
  return f'{source["step"]} + {step}'


def aliasing(config, train_dir, factors=(1, 2, 4)):
  """PSNR of renders at lower resolutions against downsampled GT.

  Returns:
    {factor: PSNR} and the run's training steps (run_steps).
  """
  config = configs.Config(**{**config.__dict__, 'train_dir': train_dir})
  test = datasets.load_dataset('test', config)
  model, params, step = cli.load_trained_model(config, test)
  render_fn = renderer.create_render_fn(model, config)
  out = {}
  for factor in factors:
    psnrs = []
    for i in range(min(4, test.size)):
      if factor == 1:
        sub = jax.tree.map(lambda x, i=i: x[i], test.rays)
      else:
        sub = _block_rays(test, i, factor)
      rendered = renderer.render_image(
        render_fn, params, sub, config.render_chunk_size
      )['rgb']
      gt = box_downsample(test.images[i], factor)
      psnrs.append(float(image.compute_psnr(np.clip(rendered, 0, 1), gt)))
    out[str(factor)] = float(np.mean(psnrs))
  return out, run_steps(config, step)


def _block_rays(test, index, factor):
  """Rays through the centres of factor x factor pixel blocks, cones x f."""
  offset = (factor - 1) / 2
  h, w = test.height // factor, test.width // factor
  x, y = np.meshgrid(np.arange(w), np.arange(h), indexing='xy')
  # Pixel coordinates of block centres (pixel-centre convention + 0.5).
  px = x * factor + offset
  py = y * factor + offset
  c2w = test.camtoworlds[index]
  dirs = (
    np.stack(
      [
        (px + 0.5 - test.width / 2) / test.focal,
        -(py + 0.5 - test.height / 2) / test.focal,
        -np.ones_like(px, dtype=np.float64),
      ],
      -1,
    )
    @ c2w[:3, :3].T
  )
  base = jax.tree.map(lambda v: v[index, :h, :w], test.rays)
  return base.replace(
    origins=np.broadcast_to(c2w[:3, 3], dirs.shape).astype(np.float32),
    directions=dirs.astype(np.float32),
    viewdirs=(dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)).astype(
      np.float32
    ),
    radii=(base.radii * factor).astype(np.float32),
  )


def plot(report, out_dir):
  import matplotlib  # noqa: PLC0415

  matplotlib.use('Agg')
  import matplotlib.pyplot as plt  # noqa: PLC0415

  rows = report['closed_form']
  fig, ax = plt.subplots(figsize=(6, 4))
  for rel in sorted({r['rel_width'] for r in rows}):
    sel = [r for r in rows if r['rel_width'] == rel]
    ts = [r['t'] for r in sel]
    for name, style in (('mipnerf_naive', 'o--'), ('ours', 's-')):
      ax.plot(
        ts,
        [max(r[name], 1e-9) for r in sel],
        style,
        label=f'{name}, width {rel:g} t',
      )
  ax.set_xscale('log')
  ax.set_yscale('log')
  ax.set_xlabel('distance t')
  ax.set_ylabel('relative error of Var[t] (float32)')
  common.save_chart(fig, ax, os.path.join(out_dir, 'stability_closed_form.png'))
  if report.get('extreme_lens'):
    fig, ax = plt.subplots(figsize=(6, 4))
    rows = [
      r for r in report['extreme_lens'] if 'psnr_vs_aperture_sampling' in r
    ]
    for focus in sorted({r['focus_distance'] for r in rows}):
      sel = [r for r in rows if r['focus_distance'] == focus]
      ax.plot(
        [r['aperture'] for r in sel],
        [r['psnr_vs_aperture_sampling'] for r in sel],
        'o-',
        label=f'focus {focus:g}',
      )
    ax.set_xscale('log')
    ax.set_xlabel('aperture diameter (scene units)')
    ax.set_ylabel('single cone vs 8-ray aperture sampling (dB)')
    path = os.path.join(out_dir, 'stability_aperture.png')
    common.save_chart(fig, ax, path, fontsize=7)


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument(
    '--config',
    default='ipe',
    help="--train_dir's and --ptrained_dir's config: a name from "
    'common.CONFIGS or NAME=a.gin+b.gin, the default config plus those '
    'overlays.',
  )
  parser.add_argument('--data_dir', default=configs.DEMO_DATA_DIR)
  parser.add_argument('--train_dir', default=None)
  # The old names of the run flags (before the config registry) still work.
  parser.add_argument('--nerf_dir', '--pe_dir', default=None)
  parser.add_argument('--mipnerf_dir', '--ipe_dir', default=None)
  parser.add_argument('--ptrained_dir', '--nerfocus_dir', default=None)
  parser.add_argument(
    '--ptrained_from_nerf_dir', '--pe_start_dir', default=None
  )
  parser.add_argument('--out', default=os.path.join(common.RESULTS, BENCHMARK))
  args = parser.parse_args()
  config_name, bench_config = common.parse_config(args.config)
  layout = common.scene_layout(args.data_dir)
  path = os.path.join(args.out, f'{BENCHMARK}.json')
  report = utils.load_json(path) if os.path.isfile(path) else {}
  commands = report.get('commands', [])
  if 'command' in report:
    commands.append(report.pop('command'))
  command = common.command_line()
  report.update(
    commands=[c for c in commands if c != command] + [command],
    machine=common.machine(),
    closed_form=closed_form_errors(),
  )

  def parse(bench, train_dir):
    configs.parse_gin(
      bench.gin_files(layout), list(bench.bindings), args.data_dir, train_dir
    )
    return configs.load_config()

  if args.train_dir:
    config = parse(bench_config, args.train_dir)
    report['extreme_lens'] = extreme_lens(
      config,
      apertures=[0.0, 0.1, 0.3, 1.0, 4.0, 40.0, 400.0],
      focus_dists=[config.near, 4.0, config.far, 1e6],
    )
  # (name, run directory, config) of the models scored for aliasing.
  aliasing_runs = []
  if args.nerf_dir and args.mipnerf_dir:
    report['aliasing'], report['aliasing_steps'] = {}, {}
    aliasing_runs += [
      ('mipnerf', args.mipnerf_dir, common.CONFIGS['mipnerf']),
      ('nerf', args.nerf_dir, common.CONFIGS['nerf']),
    ]
  aliasing_runs += [
    (name, train_dir, bench_config)
    for name, train_dir in [
      (config_name, args.ptrained_dir),
      (f'{config_name}_from_nerf', args.ptrained_from_nerf_dir),
    ]
    if train_dir
  ]
  for name, train_dir, bench in aliasing_runs:
    psnrs, steps = aliasing(parse(bench, train_dir), train_dir)
    report.setdefault('aliasing', {})[name] = psnrs
    report.setdefault('aliasing_steps', {})[name] = steps
  os.makedirs(args.out, exist_ok=True)
  utils.save_json(path, report)
  plot(report, args.out)
  for row in report['closed_form']:
    print(row)


if __name__ == '__main__':
  main()
