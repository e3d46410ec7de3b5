"""One composite cone per pixel against brute-force aperture sampling.

  python benchmarks/aperture_sampling.py [--configs=default,ipe]
    [--ks=1,4,16] [--scenes=object_1,object_2]
    [--work_dir=/tmp/nerfocus_unseen] [--frame_stride=1]
    [--name=aperture_sampling]

NeRFocus renders a pixel's defocus with one cone: its own cone plus the
lens's bicone. The brute-force reference splits the aperture into K
sub-apertures (lens.split_aperture: disks of diameter A / sqrt(K) on a
ring, turned by a random angle per pixel, their second moments matching the
whole disk's) and averages the K sub-cones' colours, at K times the rays.
For each config this renders the thin-lens ground-truth frames of the
validation set's metric scenes with K = 1 (the plain composite cone,
eval.py's render), 4 and 16 from the runs benchmarks/unseen_scenes.py
trained into --work_dir (the same config names: common.CONFIGS or
NAME=a.gin+b.gin, the default config plus those overlays), and reports the
PSNR and SSIM against the path-traced frames, the PSNR per circle-of-
confusion band (scoring.COC_BANDS) and the render seconds, with each
K's seconds over K = 1's from the same run. Forward-facing scenes are
skipped: their rays are in NDC, where lens.split_aperture does not apply
(Config.train_subapertures and render_subapertures reject NDC for the same
reason). K > 1 renders as eval.py and render.py do with
Config.render_subapertures = K (renderer.render_image). K = 16 costs
16 times the render: --frame_stride=N scores every N-th frame only (the
frames cycle through 3 lens settings per view, so take N prime to 3).
Writes benchmarks/results/aperture_sampling/NAME.json.
"""

import argparse
import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import scoring  # noqa: E402

from nerfocus_jax import cli  # noqa: E402
from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import image  # noqa: E402
from nerfocus_jax import models  # noqa: E402
from nerfocus_jax import renderer  # noqa: E402

BENCHMARK = 'aperture_sampling'


def render_frames(render_fn, params, rays, num_sub, chunk, seed):
  """[M, H, W, 3] defocus frames, each pixel the mean of num_sub sub-cones.

  The path eval.py and render.py take with Config.render_subapertures.
  """
  frames = []
  for m in range(rays.origins.shape[0]):
    frame = jax.tree.map(lambda x: x[m], rays)  # noqa: B023
    key = jax.random.fold_in(jax.random.PRNGKey(seed), m)
    out = renderer.render_image(
      render_fn, params, frame, chunk, num_sub=num_sub, rng=key
    )
    frames.append(out['rgb'])
  return np.clip(np.stack(frames), 0.0, 1.0)


def measure(name, bench_config, scene, ks, args) -> dict | None:
  """Renders one trained run's defocus frames for every K and scores them."""
  data_dir = os.path.join(args.data_root, scene)
  layout = common.scene_layout(data_dir)
  train_dir = os.path.join(args.work_dir, f'{name}_{scene}')
  if not common.has_checkpoint(train_dir):
    print(
      f'{train_dir}: no trained run; train it with '
      f'benchmarks/unseen_scenes.py --configs={name} --work_dir='
      f'{args.work_dir} first. Skipped.',
      file=sys.stderr,
    )
    return None
  test, defocus = scoring.load_scene(
    bench_config.gin_files(layout), data_dir, train_dir, bench_config.bindings
  )
  config = configs.load_config()
  if config.use_ndc:
    print(f'{scene}: NDC rays; aperture splitting needs metric rays. Skipped.')
    return None
  model, params, step = cli.load_trained_model(config, test)
  render_fn = renderer.create_render_fn(model, config)
  coc = scoring.coc_maps(test, defocus, data_dir)
  keep = np.arange(0, len(defocus.names), args.frame_stride)
  coc = coc[keep]
  truths = defocus.images[keep]
  rays = jax.tree.map(lambda x: x[keep], defocus.rays)
  out = {
    'config': name,
    'scene': scene,
    'step': step,
    'num_params': models.num_params(params),
    'frames': [defocus.names[i] for i in keep],
    'k': {},
  }
  for k in ks:
    # Compile outside the timing: one chunk of the first frame.
    render_frames(
      render_fn,
      params,
      jax.tree.map(lambda x: x[:1, :1], rays),
      k,
      config.render_chunk_size,
      args.seed,
    )
    start = time.perf_counter()
    frames = render_frames(
      render_fn,
      params,
      rays,
      k,
      config.render_chunk_size,
      args.seed,
    )
    seconds = time.perf_counter() - start
    psnr = [
      float(image.compute_psnr(f, t))
      for f, t in zip(frames, truths, strict=True)
    ]
    ssim = [
      float(image.compute_ssim(f, t))
      for f, t in zip(frames, truths, strict=True)
    ]
    row = {
      'rays': int(np.prod(rays.origins.shape[:-1])) * k,
      'seconds': seconds,
      'psnr': float(np.mean(psnr)),
      'ssim': float(np.mean(ssim)),
    }
    row.update(scoring.coc_band_scores(frames, truths, coc))
    out['k'][str(k)] = row
    print(
      f'  {name} {scene} K={k}: {row["psnr"]:.2f} dB (bands '
      f'{row["coc_0_2_psnr"]:.2f} / {row["coc_2_6_psnr"]:.2f} / '
      f'{row["coc_6_12_psnr"]:.2f}), {seconds:.1f} s',
      flush=True,
    )
  base = out['k'][str(ks[0])]['seconds']
  for row in out['k'].values():
    row['seconds_over_first'] = row['seconds'] / base
  return out


def summarise(results, ks) -> dict:
  """Mean over scenes per K of every score."""
  keys = (
    'psnr',
    'ssim',
    'coc_0_2_psnr',
    'coc_2_6_psnr',
    'coc_6_12_psnr',
    'seconds_over_first',
  )
  return {
    str(k): {
      key: float(np.nanmean([r['k'][str(k)][key] for r in results]))
      for key in keys
    }
    for k in ks
  }


def main():
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument(
    '--configs', default='default,ipe', help=common.CONFIGS_HELP
  )
  parser.add_argument('--ks', default='1,4,16')
  parser.add_argument('--scenes', default='object_1,object_2')
  parser.add_argument(
    '--data_root', default=os.path.join(common.REPO, 'data', 'validation')
  )
  parser.add_argument('--work_dir', default='/tmp/nerfocus_unseen')
  parser.add_argument('--seed', type=int, default=0)
  parser.add_argument('--frame_stride', type=int, default=1)
  parser.add_argument(
    '--name',
    default=BENCHMARK,
    help=f'The results file: benchmarks/results/{BENCHMARK}/NAME.json.',
  )
  args = parser.parse_args()
  os.chdir(common.REPO)
  ks = [int(k) for k in args.ks.split(',')]
  if any(k < 1 for k in ks):
    raise SystemExit(f'--ks must be >= 1, got {args.ks}')
  if args.frame_stride < 1:
    raise SystemExit(f'--frame_stride must be >= 1, got {args.frame_stride}')
  config_files = common.parse_configs(args.configs)
  report = {
    'ks': ks,
    'configs': {name: c.to_json() for name, c in config_files.items()},
    'runs': {},
    'summary': {},
  }
  for name, bench_config in config_files.items():
    runs = []
    for scene in filter(None, args.scenes.split(',')):
      print(f'{name} on {scene} ...', flush=True)
      result = measure(name, bench_config, scene, ks, args)
      if result is not None:
        runs.append(result)
    report['runs'][name] = runs
    if runs:
      report['summary'][name] = summarise(runs, ks)
  path = os.path.join(common.RESULTS, BENCHMARK, f'{args.name}.json')
  common.save_report(path, report, in_process=True)
  print(f'wrote {path}')


if __name__ == '__main__':
  main()
