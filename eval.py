"""Evaluates a trained model: PSNR, SSIM, LPIPS at A = 0 and on defocus GT.

  python eval.py --gin_configs=... --data_dir=DIR --train_dir=DIR [--defocus]
    [--lpips_net=alex|vgg] [--nolpips] [--colour_fit]

With --gin_bindings='Config.render_subapertures = 4' each defocus frame's
pixel is the mean of 4 sub-aperture cones (brute-force aperture sampling,
4x the render time; metric scenes only); the A = 0 test split always uses
one cone.

With --units_per_metre (scene units per metre; default: the recorded
capture frame's, where its scale is known) each defocus frame's lens
is also reported in photographic units: its focus distance in metres and
the f-number of a thin lens of --focal_length_mm (default: the photos'
EXIF, else the field of view at --sensor_width_mm) that blurs as much
(nerfocus_jax/lens_units.py; for Blender's renders that is s / (s - f)
times Blender's f-stop).

LPIPS is the reference v0.1 metric (nerfocus_jax/lpips.py), AlexNet unless
--lpips_net=vgg; --nolpips skips it, and images smaller than the net accepts
(31 pixels a side for AlexNet, 16 for VGG) are scored without it.

Renders are never colour-corrected: a run trained with
Config.per_image_exposure is scored on its field as it is. --colour_fit
adds each image's scores after a 3x3 + bias colour map fitted by least
squares on that image itself (psnr_colour_fit, ssim_colour_fit): what is
left once a global colour cast is taken out.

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
from nerfocus_jax import lpips
from nerfocus_jax import models
from nerfocus_jax import parallel
from nerfocus_jax import renderer
from nerfocus_jax import utils
from nerfocus_jax import vis

configs.define_common_flags()
cli.define_distributed_flags()
cli.define_lens_unit_flags()
flags.DEFINE_bool(
  'defocus', False, 'Also render and score the defocus ground truth.'
)
flags.DEFINE_bool(
  'lpips', True, 'Score LPIPS beside PSNR and SSIM (--nolpips skips it).'
)
flags.DEFINE_bool(
  'colour_fit',
  False,
  'Also score each render after a 3x3 + bias colour map fitted on its own '
  'target (psnr_colour_fit, ssim_colour_fit): without the colour cast that '
  'per-photo exposures leave; the plain scores stay uncorrected.',
)
flags.DEFINE_enum(
  'lpips_net', 'alex', lpips.NETS, 'LPIPS backbone: AlexNet (the usual) or VGG.'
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
  lpips_fn=None,
  colour_fit=False,
):
  """Renders every image of rays [M, H, W] and scores it against targets.

  num_sub > 1 renders each pixel as the mean of that many sub-aperture
  cones (renderer.render_image).

  lpips_fn(rgb, target) -> LPIPS, when given, adds 'lpips' and the seconds
  it took ('lpips_seconds') to each image's dict. colour_fit adds
  'psnr_colour_fit' and 'ssim_colour_fit': the scores after
  image.fit_colour_affine.

  Returns:
    A list of per-image dicts (name, psnr, ssim, [lpips,] seconds).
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
    result = {'name': names[i], 'psnr': psnr, 'ssim': ssim}
    if colour_fit:
      fitted = image.fit_colour_affine(rgb, targets[i])
      result['psnr_colour_fit'] = float(image.compute_psnr(fitted, targets[i]))
      result['ssim_colour_fit'] = float(_SSIM_FN(fitted, targets[i]))
    if lpips_fn is not None:
      start = time.time()
      result['lpips'] = float(lpips_fn(rgb, targets[i]))
      result['lpips_seconds'] = time.time() - start
    result['seconds'] = seconds
    results.append(result)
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


def _metric_keys(per_image):
  """psnr, ssim, and lpips and the colour-fitted scores where scored."""
  optional = ('lpips', 'psnr_colour_fit', 'ssim_colour_fit')
  return ('psnr', 'ssim') + tuple(k for k in optional if k in per_image[0])


def summarise(per_image):
  """Mean PSNR, SSIM (and LPIPS, if scored) over per-image results."""
  summary = {
    k: float(np.mean([r[k] for r in per_image]))
    for k in _metric_keys(per_image)
  }
  summary['per_image'] = per_image
  return summary


def print_table(title, per_image, extra_keys=()):
  """Prints per-image metrics and the mean as a plain-text table."""
  keys = _metric_keys(per_image) + tuple(extra_keys)
  width = max([len(r['name']) for r in per_image] + [8])
  header = f'{"image":<{width}}  ' + '  '.join(f'{k:>10}' for k in keys)
  print(f'\n{title}\n{header}\n{"-" * len(header)}')

  def value(r, k):
    return np.inf if r[k] is None else r[k]  # a pinhole's f-number

  for r in per_image:
    cells = '  '.join(f'{value(r, k):>10.4f}' for k in keys)
    print(f'{r["name"]:<{width}}  {cells}')
  mean = '  '.join(
    f'{np.mean([value(r, k) for r in per_image]):>10.4f}' for k in keys
  )
  print(f'{"mean":<{width}}  {mean}')


def add_photographic_lens(per_frame, photo):
  """Adds each frame's focus in metres and thin-lens f-number, in place.

  Args:
    per_frame: per-frame dicts with 'aperture' and 'focus_distance' (scene
      units).
    photo: a lens_units.PhotoLens with a scale.
  """
  apertures = np.array([r['aperture'] for r in per_frame])
  focus = np.array([r['focus_distance'] for r in per_frame])
  fstops = photo.fstop(apertures, focus)
  for r, fstop, metres in zip(
    per_frame, fstops, photo.units_to_metres(focus), strict=True
  ):
    # JSON has no inf: a pinhole's f-number is null.
    r['fstop'] = float(fstop) if np.isfinite(fstop) else None
    r['focus_distance_m'] = float(metres)


def make_lpips_fn(image_hw):
  """The LPIPS scorer eval.py's flags ask for, or None and why not.

  Args:
    image_hw: (height, width) of the test images, pixels.

  Returns:
    (fn, note): fn(rgb, target) -> LPIPS for [H, W, 3] images in [0, 1] (one
    compiled program, params as an argument so the weights are not baked
    into it), or None with a note saying why LPIPS is skipped.
  """
  if not FLAGS.lpips:
    return None, '--nolpips'
  net = FLAGS.lpips_net
  if min(image_hw) < lpips.min_image_size(net):
    note = (
      f'images {image_hw[0]} x {image_hw[1]} are smaller than LPIPS ({net}) '
      f'accepts ({lpips.min_image_size(net)} pixels a side)'
    )
    print(f'note: {note}; scoring PSNR and SSIM only', file=sys.stderr)
    return None, note
  lpips_params = lpips.load_params(net)
  fn = jax.jit(lpips.compute_lpips, static_argnames='net')
  return (lambda rgb, target: fn(lpips_params, rgb, target, net=net)), None


def score_defocus(
  render_fn, params, defocus, config, eval_dir, step, mesh, lpips_fn, photo
) -> dict:
  """Renders and scores every defocus ground-truth frame through its lens.

  Prints the frames' table and returns metrics.json's 'defocus' entry: the
  summary, each frame with its lens (in scene units, and photographic ones
  where the scene's scale is known), and the sub-aperture count.
  """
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
    lpips_fn=lpips_fn,
    colour_fit=FLAGS.colour_fit,
  )
  for r, aperture, focus in zip(
    per_frame, defocus.apertures_file, defocus.focus_dists_file, strict=True
  ):
    r['aperture'] = float(aperture)
    r['focus_distance'] = float(focus)
  lens_keys = ('aperture', 'focus_distance')
  if photo.has_scale:
    add_photographic_lens(per_frame, photo)
    lens_keys += ('fstop', 'focus_distance_m')
  out = summarise(per_frame)
  out['subapertures'] = num_sub
  if photo.has_scale:
    out['focal_length_mm'] = photo.focal_length_mm
    out['units_per_metre'] = photo.units_per_metre
  print_table('defocus ground truth', per_frame, lens_keys)
  return out


@cli.exit_on_user_error('eval.py')
def main(argv):
  """Renders the test split (and the defocus GT) and writes metrics.json."""
  del argv
  config = cli.setup_config(FLAGS)
  test = datasets.load_dataset('test', config)
  cli.report_capture_frame(config, test)
  defocus = datasets.load_defocus(config) if FLAGS.defocus else None
  if FLAGS.defocus and defocus is None:
    raise datasets.DataError(
      f'{config.data_dir}: --defocus given but the scene has no defocus '
      'ground truth (transforms_test_defocus.json or defocus.json)'
    )
  photo = cli.photo_lens(FLAGS, test)
  mesh = parallel.make_mesh()
  model, params, step = cli.load_trained_model(config, test, mesh)
  render_fn = renderer.create_render_fn(model, config)
  eval_dir = os.path.join(config.train_dir, 'eval')
  lpips_fn, lpips_note = make_lpips_fn(test.images.shape[-3:-1])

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
    lpips_fn=lpips_fn,
    colour_fit=FLAGS.colour_fit,
  )
  metrics = {'step': step, 'num_params': models.num_params(params)}
  metrics.update(summarise(per_image))
  metrics['seconds_per_image'] = float(
    np.mean([r['seconds'] for r in per_image])
  )
  # Which LPIPS: the net, or None with the reason it was not scored.
  metrics['lpips_net'] = FLAGS.lpips_net if lpips_fn is not None else None
  if lpips_fn is not None:
    metrics['lpips_version'] = lpips.VERSION
    metrics['lpips_seconds_per_image'] = float(
      np.mean([r['lpips_seconds'] for r in per_image])
    )
  else:
    metrics['lpips_skipped'] = lpips_note
  print_table(f'test split at A = 0, step {step}', per_image)

  if defocus is not None:
    metrics['defocus'] = score_defocus(
      render_fn, params, defocus, config, eval_dir, step, mesh, lpips_fn, photo
    )

  path = os.path.join(eval_dir, 'metrics.json')
  if jax.process_index() == 0:
    utils.save_json(path, metrics)
    print(f'\nwrote {path}')


if __name__ == '__main__':
  app.run(main)
