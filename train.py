"""Trains NeRFocus with P-training on a scene.

  python train.py --gin_configs=gin_configs/demo.gin --data_dir=DIR \
    --train_dir=DIR [--gin_bindings='Config.max_steps = 2000']

With no flags it trains gin_configs/demo.gin on the bundled demo scene.
"""

import os
import signal
import sys
import time

from absl import app
from absl import flags
import gin
import jax
import numpy as np
import tensorboardX
import tqdm

from nerfocus_jax import checkpoints
from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import image
from nerfocus_jax import learned_focus
from nerfocus_jax import models
from nerfocus_jax import parallel
from nerfocus_jax import train_utils
from nerfocus_jax import utils

configs.define_common_flags()
cli.define_distributed_flags()
FLAGS = flags.FLAGS


class NonFiniteError(ValueError):
  """Too many consecutive steps had a non-finite loss or gradient."""


def _ignore(*_args, **_kwargs):
  """Accepts anything and does nothing."""


class _NullWriter:
  """Stands in for the TensorBoard writer on processes other than 0."""

  def __getattr__(self, name):
    del name
    return _ignore


class _StopRequest:
  """Records SIGINT/SIGTERM so the loop can checkpoint and exit cleanly."""

  def __init__(self):
    self.signal_name = None

  def __call__(self, signum, frame):  # noqa: ARG002
    self.signal_name = signal.Signals(signum).name


def _eval_image(render_fn, params, test_dataset, config, mesh):
  """Renders the first test image at A = 0 and kernel 1."""
  rays = jax.tree.map(lambda x: x[0], test_dataset.rays)
  out = train_utils.render_image(
    render_fn, params, rays, config.render_chunk_size, mesh=mesh
  )
  psnr = float(image.compute_psnr(out['rgb'], test_dataset.images[0]))
  return out, psnr


def _record_timing(train_dir, from_step, to_step, seconds):
  """Appends this run's training-loop time to TRAIN_DIR/timing.json."""
  path = os.path.join(train_dir, 'timing.json')
  runs = utils.load_json(path) if os.path.isfile(path) else []
  runs.append({'from_step': from_step, 'to_step': to_step, 'seconds': seconds})
  utils.save_json(path, runs)


def _write_learned_focus(params, dataset, config):
  """Writes TRAIN_DIR/learned_focus.json and prints the comparison.

  It covers the training images this process loaded (all of them, unless a
  multi-process run shards them).
  """
  _, focus_params = learned_focus.split_params(params)
  result = learned_focus.report(
    jax.device_get(focus_params),
    config.focus_lr_mult,
    list(dataset.names),
    np.asarray(dataset.image_indices),
    dataset.lens_apertures,
    dataset.lens_focus_dists,
    dataset.focal,
    dataset.near,
    dataset.far,
  )
  path = os.path.join(config.train_dir, learned_focus.REPORT_FILE)
  utils.save_json(path, result)
  summary = f'learned focus distances in {path}'
  if result['num_compared']:
    summary += (
      f'; against the {result["num_compared"]} recorded ones: mean relative '
      f'error {result["mean_rel_error"]:.3f} (start '
      f'{result["initial_mean_rel_error"]:.3f}), blur left on the true focal '
      f'plane {result["mean_coc_error_px"]:.2f} px (start '
      f'{result["initial_mean_coc_error_px"]:.2f} px)'
    )
  print(summary, file=sys.stderr)


def _use_sharded_data(config) -> bool:
  """Whether the training pixels are split over the devices."""
  if config.train_data_sharding == 'auto':
    return jax.process_count() > 1
  return config.train_data_sharding == 'sharded'


@cli.exit_on_user_error('train.py')
def main(argv):
  """Loads the scene, builds the model and trains it, resuming if possible."""
  del argv
  config = cli.setup_config(FLAGS)
  mesh = parallel.make_mesh()
  parallel.check_batch_size(config.batch_size, mesh, 'Config.batch_size')
  is_main = jax.process_index() == 0
  os.makedirs(config.train_dir, exist_ok=True)
  # One writer per train dir, held until this process ends; in a
  # multi-process run process 0 holds it for all (it is the one that logs).
  lock = cli.lock_train_dir(config.train_dir) if is_main else None
  sharded = _use_sharded_data(config)
  image_shard = train_utils.sharded_image_blocks(mesh) if sharded else None
  dataset = datasets.load_dataset('train', config, image_shard)
  test_dataset = datasets.load_dataset('test', config)
  print(f'train: {datasets.describe(dataset)}', file=sys.stderr)
  if sharded:
    print(
      f'training pixels sharded: this process holds {dataset.size} of '
      f'{dataset.num_split_images} images',
      file=sys.stderr,
    )

  base_rng = jax.random.PRNGKey(config.seed)
  init_rng, base_rng = jax.random.split(base_rng)
  num_focus = dataset.num_split_images if config.learn_focus else 0
  train_utils.configure_grid(config, dataset, write=True)
  model, state, lr_fn = train_utils.create_train_state(
    init_rng, dataset, config, num_focus
  )
  # Process 0 alone writes the run's records; the others check against
  # them when they exist.
  checkpoints.check_compatible(
    config.train_dir,
    checkpoints.model_signature(model, num_focus),
    write=is_main,
  )
  # The operative config, after every configurable has been built.
  configs.load_config(save_dir=config.train_dir if is_main else None)
  num_params = models.num_params(learned_focus.split_params(state.params)[0])

  # Parameters and optimiser state live on every device.
  state = parallel.replicate(mesh, state)
  mgr = checkpoints.manager(config.train_dir, config.keep_checkpoints)
  # Unreadable checkpoints are moved aside (by the lock holder only).
  state, restored_step = checkpoints.restore_latest(
    mgr, state, move_aside=is_main
  )
  start_step = 0 if restored_step is None else int(state.step)
  if restored_step is not None:
    print(f'resuming from step {start_step}', file=sys.stderr)
  elif config.init_from:
    params, from_step = checkpoints.restore_params(config.init_from, state)
    state = state.replace(params=params)
    print(
      f'initialised parameters from {config.init_from} (step {from_step})',
      file=sys.stderr,
    )

  train_step = train_utils.create_train_step(
    model, config, lr_fn, mesh if sharded else None
  )
  render_fn = train_utils.create_render_fn(model, config)
  if sharded:
    sharded_data = train_utils.make_sharded_train_data(dataset, config, mesh)
    data = sharded_data.data
  else:
    data = parallel.replicate(
      mesh, train_utils.make_train_data(dataset, config)
    )

  writer = (
    tensorboardX.SummaryWriter(config.train_dir) if is_main else _NullWriter()
  )
  writer.add_text('gin_config', gin.config_str().replace('\n', '  \n'))

  stop = _StopRequest()
  signal.signal(signal.SIGINT, stop)
  signal.signal(signal.SIGTERM, stop)

  bar = tqdm.tqdm(
    total=config.max_steps,
    initial=start_step,
    desc='train',
    dynamic_ncols=True,
    disable=not is_main,
    mininterval=1.0 if sys.stderr.isatty() else 30.0,
  )
  print(
    f'model: {num_params} parameters; {config.max_steps} steps of '
    f'{config.batch_size} rays on {mesh.devices.size} device(s)',
    file=sys.stderr,
  )
  if num_focus:
    print(
      f'learning the focus distances of {num_focus} training images',
      file=sys.stderr,
    )
  nonfinite_run = 0
  pending_finite = None
  last_time, last_step = time.time(), start_step
  step = start_step
  loop_start = time.time()
  last_step_to_run = config.max_steps
  if config.stop_at_step > 0:
    last_step_to_run = min(config.stop_at_step, config.max_steps)
  for step in range(start_step + 1, last_step_to_run + 1):
    # Per-step draws depend on (seed, step) only, so a resumed run repeats
    # exactly what an uninterrupted one would have done.
    if sharded:
      indices = train_utils.sample_sharded_indices(
        sharded_data, mesh, config.seed, step, config.batch_size
      )
    else:
      host_rng = np.random.default_rng([config.seed, step])
      num_pixels = data.rays.origins.shape[0]
      indices = host_rng.integers(0, num_pixels, config.batch_size, np.int32)
      # Every process draws the same global batch and keeps its own slice.
      indices = parallel.shard_batch(mesh, indices)
    step_rng = parallel.replicate(mesh, jax.random.fold_in(base_rng, step))
    state, stats, _ = train_step(step_rng, state, data, indices)

    is_last = step == last_step_to_run
    if step % config.print_every == 0 or is_last or stop.signal_name:
      stats = jax.device_get(stats)
      now = time.time()
      rays_per_sec = (step - last_step) * config.batch_size / (now - last_time)
      last_time, last_step = now, step
      bar.set_postfix(
        loss=f'{stats["loss"]:.4f}',
        psnr=f'{stats["psnr"]:.2f}',
        rays_s=f'{rays_per_sec:.0f}',
        refresh=False,
      )
      for name in ('loss', 'psnr', 'lr', 'kernel'):
        writer.add_scalar(f'train/{name}', float(stats[name]), step)
      writer.add_scalar('train/rays_per_sec', rays_per_sec, step)
    # Check the previous step's finiteness, which is ready by now, so the
    # host never waits on the step it has just dispatched.
    if pending_finite is not None and not int(pending_finite[1]):
      nonfinite_run += 1
      writer.add_scalar('train/nonfinite_steps', nonfinite_run, step)
      if nonfinite_run >= config.max_nonfinite_steps:
        bar.close()
        raise NonFiniteError(
          f'{nonfinite_run} consecutive non-finite steps, the last at step '
          f'{pending_finite[0]}; stopping (see Config.max_nonfinite_steps)'
        )
    elif pending_finite is not None:
      nonfinite_run = 0
    pending_finite = (step, stats['finite'])
    bar.update(1)

    if config.eval_every > 0 and step % config.eval_every == 0 or is_last:
      out, psnr = _eval_image(
        render_fn, state.params, test_dataset, config, mesh
      )
      writer.add_image('eval/rgb', out['rgb'].clip(0, 1), step, None, 'HWC')
      writer.add_scalar('eval/psnr_test0', psnr, step)
    if step % config.checkpoint_every == 0 or is_last or stop.signal_name:
      checkpoints.save(mgr, step, state)
    if stop.signal_name:
      bar.close()
      print(
        f'{stop.signal_name}: saved checkpoint at step {step} in '
        f'{os.path.join(config.train_dir, checkpoints.CHECKPOINT_SUBDIR)}',
        file=sys.stderr,
      )
      mgr.close()
      writer.close()
      sys.exit(130 if stop.signal_name == 'SIGINT' else 143)
  bar.close()
  if is_main:
    _record_timing(config.train_dir, start_step, step, time.time() - loop_start)
  if is_main and num_focus:
    _write_learned_focus(state.params, dataset, config)
  if step == start_step and start_step >= last_step_to_run:
    print(f'already trained to step {start_step}', file=sys.stderr)
  mgr.close()
  writer.close()
  if lock is not None:
    lock.close()
  print(
    f'done: step {step}, checkpoints in {config.train_dir}', file=sys.stderr
  )


if __name__ == '__main__':
  app.run(main)
