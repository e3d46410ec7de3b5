"""Evaluates a trained model: PSNR and SSIM at A = 0, and against defocus GT.

  python eval.py --gin_configs=... --data_dir=DIR --train_dir=DIR [--defocus]

With --gin_bindings='Config.render_subapertures = 4' each defocus frame's
pixel is the mean of 4 sub-aperture cones (brute-force aperture sampling,
4x the render time; metric scenes only); the A = 0 test split always uses
one cone.

Writes TRAIN_DIR/eval/metrics.json and the renders as PNG under
TRAIN_DIR/eval/step_N/.
"""

import os
import sys
import time

from absl import app
from absl import flags
import imageio.v3 as iio
import jax
import numpy as np
import tqdm

from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import image
from nerfocus_jax import models
from nerfocus_jax import parallel
from nerfocus_jax import renderer
from nerfocus_jax import utils
from nerfocus_jax import vis

configs.define_common_flags()
cli.define_distributed_flags()
flags.DEFINE_bool(
  'defocus', False, 'Also render and score the defocus ground truth.'
)
FLAGS = flags.FLAGS

# Compiled once for the test split and the defocus frames alike.
_SSIM_FN = jax.jit(image.compute_ssim)


def score_images(
  render_fn,
  params,
  rays,
  targets,
  names,
  config,
  out_dir,
  desc,
  mesh,
  num_sub=1,
):
  """Renders every image of rays [M, H, W] and scores it against targets.

  num_sub > 1 renders each pixel as the mean of that many sub-aperture
  cones (renderer.render_image).

  Returns:
    A list of per-image dicts (name, psnr, ssim, seconds).
  """
  os.makedirs(out_dir, exist_ok=True)
  results = []
  for i in tqdm.trange(len(names), desc=desc, file=sys.stderr):
    start = time.time()
    out = renderer.render_image(
      render_fn,
      params,
      jax.tree.map(lambda x, i=i: x[i], rays),
      config.render_chunk_size,
      mesh=mesh,
      num_sub=num_sub,
    )
    seconds = time.time() - start
    rgb = np.clip(out['rgb'], 0, 1)
    psnr = float(image.compute_psnr(rgb, targets[i]))
    ssim = float(_SSIM_FN(rgb, targets[i]))
    results.append(
      {'name': names[i], 'psnr': psnr, 'ssim': ssim, 'seconds': seconds}
    )
    if jax.process_index() != 0:
      continue  # Every process renders every image; process 0 writes.
    stem = os.path.splitext(names[i])[0]
    iio.imwrite(os.path.join(out_dir, f'{stem}.png'), image.to8b(rgb))
    depth_vis = vis.colorize_depth(
      np.where(out['acc'] > 0.5, out['depth'], np.nan)
    )
    iio.imwrite(
      os.path.join(out_dir, f'{stem}_depth.png'), image.to8b(depth_vis)
    )
  return results


def summarise(per_image):
  """Mean PSNR and SSIM over per-image results."""
  return {
    'psnr': float(np.mean([r['psnr'] for r in per_image])),
    'ssim': float(np.mean([r['ssim'] for r in per_image])),
    'per_image': per_image,
  }


def print_table(title, per_image, extra_keys=()):
  """Prints per-image metrics and the mean as a plain-text table."""
  keys = ('psnr', 'ssim') + tuple(extra_keys)
  width = max([len(r['name']) for r in per_image] + [8])
  header = f'{"image":<{width}}  ' + '  '.join(f'{k:>10}' for k in keys)
  print(f'\n{title}\n{header}\n{"-" * len(header)}')
  for r in per_image:
    cells = '  '.join(f'{r[k]:>10.4f}' for k in keys)
    print(f'{r["name"]:<{width}}  {cells}')
  mean = '  '.join(f'{np.mean([r[k] for r in per_image]):>10.4f}' for k in keys)
  print(f'{"mean":<{width}}  {mean}')


@cli.exit_on_user_error('eval.py')
def main(argv):
  """Renders the test split (and the defocus GT) and writes metrics.json."""
  del argv
  config = cli.setup_config(FLAGS)
  test = datasets.load_dataset('test', config)
  defocus = datasets.load_defocus(config) if FLAGS.defocus else None
  if FLAGS.defocus and defocus is None:
    raise datasets.DataError(
      f'{config.data_dir}: --defocus given but the scene has no defocus '
      'ground truth (transforms_test_defocus.json or defocus.json)'
    )
  mesh = parallel.make_mesh()
  model, params, step = cli.load_trained_model(config, test, mesh)
  render_fn = renderer.create_render_fn(model, config)
  eval_dir = os.path.join(config.train_dir, 'eval')

  count = test.size
  if config.test_max_images > 0:
    count = min(count, config.test_max_images)
  rays = jax.tree.map(lambda x: x[:count], test.rays)
  per_image = score_images(
    render_fn,
    params,
    rays,
    test.images[:count],
    test.names[:count],
    config,
    os.path.join(eval_dir, f'step_{step}'),
    'test (A = 0)',
    mesh,
  )
  metrics = {'step': step, 'num_params': models.num_params(params)}
  metrics.update(summarise(per_image))
  metrics['seconds_per_image'] = float(
    np.mean([r['seconds'] for r in per_image])
  )
  print_table(f'test split at A = 0, step {step}', per_image)

  if defocus is not None:
    num_sub = config.render_subapertures
    desc = 'defocus' if num_sub == 1 else f'defocus ({num_sub} sub-apertures)'
    per_frame = score_images(
      render_fn,
      params,
      defocus.rays,
      defocus.images,
      defocus.names,
      config,
      os.path.join(eval_dir, f'step_{step}_defocus'),
      desc,
      mesh,
      num_sub,
    )
    for r, aperture, focus in zip(
      per_frame, defocus.apertures_file, defocus.focus_dists_file, strict=True
    ):
      r['aperture'] = float(aperture)
      r['focus_distance'] = float(focus)
    metrics['defocus'] = summarise(per_frame)
    metrics['defocus']['subapertures'] = num_sub
    print_table(
      'defocus ground truth', per_frame, ('aperture', 'focus_distance')
    )

  path = os.path.join(eval_dir, 'metrics.json')
  if jax.process_index() == 0:
    utils.save_json(path, metrics)
    print(f'\nwrote {path}')


if __name__ == '__main__':
  app.run(main)
