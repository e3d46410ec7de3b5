"""Trains NeRFocus with P-training on a scene.

  python train.py --gin_configs=gin_configs/demo.gin --data_dir=DIR \
    --train_dir=DIR [--gin_bindings='Config.max_steps = 2000']

With no flags it trains gin_configs/demo.gin on the bundled demo scene.
"""

import dataclasses
import os
import signal
import sys
import time
from typing import Any
from typing import Optional

from absl import app
from absl import flags
import gin
import jax
import numpy as np
import tensorboardX
import tqdm

from nerfocus_jax import batching
from nerfocus_jax import checkpoints
from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import exposure
from nerfocus_jax import image
from nerfocus_jax import learned_focus
from nerfocus_jax import models
from nerfocus_jax import parallel
from nerfocus_jax import renderer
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
  out = renderer.render_image(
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


def _write_exposure(params, dataset, config):
  """Writes the learned colour corrections to TRAIN_DIR/exposure.json."""
  _, corrections = exposure.split_params(params)
  result = exposure.report(
    jax.device_get(corrections),
    list(dataset.names),
    np.asarray(dataset.image_indices),
  )
  path = os.path.join(config.train_dir, exposure.REPORT_FILE)
  utils.save_json(path, result)
  print(f'learned colour corrections in {path}', file=sys.stderr)


def _use_sharded_data(config) -> bool:
  """Whether the training pixels are split over the devices."""
  if config.train_data_sharding == 'auto':
    return jax.process_count() > 1
  return config.train_data_sharding == 'sharded'


def _load_splits(config, mesh):
  """The training split (this process's share, if sharded) and the test split.

  Returns:
    (train dataset, test dataset, whether the training pixels are sharded).
  """
  sharded = _use_sharded_data(config)
  image_shard = batching.sharded_image_blocks(mesh) if sharded else None
  dataset = datasets.load_dataset('train', config, image_shard)
  test_dataset = datasets.load_dataset('test', config)
  print(f'train: {datasets.describe(dataset)}', file=sys.stderr)
  if sharded:
    print(
      f'training pixels sharded: this process holds {dataset.size} of '
      f'{dataset.num_split_images} images',
      file=sys.stderr,
    )
  return dataset, test_dataset, sharded


def _build_model(config, dataset, init_rng, is_main):
  """Sizes the grid, builds the model and records the run's config.

  Returns:
    (model, TrainState at step 0, learning-rate schedule, number of learned
    focus distances, number of model parameters). The colour corrections
    (Config.per_image_exposure) are not model parameters: they are printed
    apart.
  """
  num_focus = dataset.num_split_images if config.learn_focus else 0
  num_exposure = dataset.num_split_images if config.per_image_exposure else 0
  cli.configure_grid(config, dataset, write=True)
  model, state, lr_fn = train_utils.create_train_state(
    init_rng, dataset, config, num_focus, num_exposure
  )
  # Process 0 alone writes the run's records; the others check against
  # them when they exist.
  checkpoints.check_compatible(
    config.train_dir,
    checkpoints.model_signature(model, num_focus, num_exposure),
    write=is_main,
  )
  # The operative config, after every configurable has been built.
  configs.load_config(save_dir=config.train_dir if is_main else None)
  model_params, _ = learned_focus.split_params(state.params)
  num_params = models.num_params(exposure.split_params(model_params)[0])
  if num_exposure:
    print(
      f'per-image colour corrections of {num_exposure} training images '
      f'({num_exposure * exposure.PARAMS_PER_IMAGE} parameters)',
      file=sys.stderr,
    )
  return model, state, lr_fn, num_focus, num_params


def _background_colour(params) -> str:
  """A learned background's RGB colour, as '(r, g, b)'."""
  rgb = np.asarray(jax.nn.sigmoid(params[models.BACKGROUND_KEY]))
  return '(' + ', '.join(f'{c:.3f}' for c in rgb) + ')'


def _restore_or_init(config, mgr, state, is_main):
  """Resumes from the newest readable checkpoint, or Config.init_from.

  Returns:
    (state, the step training starts after).
  """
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
  return state, start_step


def _train_data(config, dataset, mesh, sharded):
  """The device-resident TrainData, and the ShardedTrainData if sharded."""
  if sharded:
    sharded_data = batching.make_sharded_train_data(dataset, config, mesh)
    return sharded_data.data, sharded_data
  data = parallel.replicate(mesh, batching.make_train_data(dataset, config))
  return data, None


def _batch_indices(config, mesh, data, sharded_data, step):
  """This step's pixel indices, from (seed, step) only.

  So a resumed run repeats exactly what an uninterrupted one would have done.
  """
  if sharded_data is not None:
    return batching.sample_sharded_indices(
      sharded_data, mesh, config.seed, step, config.batch_size
    )
  indices = batching.sample_indices(
    config.seed, step, data.rays.origins.shape[0], config.batch_size
  )
  # Every process draws the same global batch and keeps its own slice.
  return parallel.shard_batch(mesh, indices)


class _FiniteWatch:
  """Counts consecutive non-finite steps, one step behind the device.

  The previous step's flag is ready by the time the next one is dispatched,
  so the host never waits on the step it has just dispatched.
  """

  def __init__(self, config, writer):
    self.limit = config.max_nonfinite_steps
    self.writer = writer
    self.run = 0
    self.pending = None

  def update(self, step, finite, bar):
    """Checks the previous step's flag and queues this step's."""
    if self.pending is not None and not int(self.pending[1]):
      self.run += 1
      self.writer.add_scalar('train/nonfinite_steps', self.run, step)
      if self.run >= self.limit:
        bar.close()
        raise NonFiniteError(
          f'{self.run} consecutive non-finite steps, the last at step '
          f'{self.pending[0]}; stopping (see Config.max_nonfinite_steps)'
        )
    elif self.pending is not None:
      self.run = 0
    self.pending = (step, finite)


class _Progress:
  """The progress bar and the TensorBoard scalars of the training loop."""

  def __init__(self, config, start_step, is_main, writer):
    self.batch_size = config.batch_size
    self.writer = writer
    self.bar = tqdm.tqdm(
      total=config.max_steps,
      initial=start_step,
      desc='train',
      dynamic_ncols=True,
      disable=not is_main,
      mininterval=1.0 if sys.stderr.isatty() else 30.0,
    )
    self.last_time, self.last_step = time.time(), start_step

  def log(self, step, stats):
    """Shows and records a step's stats (fetched from the device)."""
    stats = jax.device_get(stats)
    now = time.time()
    rays_per_sec = (
      (step - self.last_step) * self.batch_size / (now - self.last_time)
    )
    self.last_time, self.last_step = now, step
    self.bar.set_postfix(
      loss=f'{stats["loss"]:.4f}',
      psnr=f'{stats["psnr"]:.2f}',
      rays_s=f'{rays_per_sec:.0f}',
      refresh=False,
    )
    for name in ('loss', 'psnr', 'lr', 'kernel'):
      self.writer.add_scalar(f'train/{name}', float(stats[name]), step)
    self.writer.add_scalar('train/rays_per_sec', rays_per_sec, step)
    return stats


def _exit_on_signal(stop, step, config, mgr, writer):
  """After SIGINT/SIGTERM: the checkpoint is saved; close and exit."""
  print(
    f'{stop.signal_name}: saved checkpoint at step {step} in '
    f'{os.path.join(config.train_dir, checkpoints.CHECKPOINT_SUBDIR)}',
    file=sys.stderr,
  )
  mgr.close()
  writer.close()
  sys.exit(130 if stop.signal_name == 'SIGINT' else 143)


@dataclasses.dataclass
class _Loop:
  """Everything the training loop reads; state is updated by it."""

  config: configs.Config
  mesh: Any
  is_main: bool
  state: Any
  data: batching.TrainData
  sharded_data: Optional[batching.ShardedTrainData]
  base_rng: jax.Array
  train_step: Any
  render_fn: Any
  test: Any
  mgr: Any
  writer: Any
  stop: _StopRequest


def _train_loop(run: _Loop, start_step: int, last_step: int) -> int:
  """Steps from start_step + 1 to last_step; returns the last step run."""
  config, stop = run.config, run.stop
  progress = _Progress(config, start_step, run.is_main, run.writer)
  watch = _FiniteWatch(config, run.writer)
  state = run.state
  step = start_step
  for step in range(start_step + 1, last_step + 1):
    indices = _batch_indices(config, run.mesh, run.data, run.sharded_data, step)
    step_rng = parallel.replicate(
      run.mesh, jax.random.fold_in(run.base_rng, step)
    )
    state, stats, _ = run.train_step(step_rng, state, run.data, indices)
    is_last = step == last_step
    if step % config.print_every == 0 or is_last or stop.signal_name:
      stats = progress.log(step, stats)
    watch.update(step, stats['finite'], progress.bar)
    progress.bar.update(1)
    if config.eval_every > 0 and step % config.eval_every == 0 or is_last:
      out, psnr = _eval_image(
        run.render_fn, state.params, run.test, config, run.mesh
      )
      run.writer.add_image('eval/rgb', out['rgb'].clip(0, 1), step, None, 'HWC')
      run.writer.add_scalar('eval/psnr_test0', psnr, step)
    if step % config.checkpoint_every == 0 or is_last or stop.signal_name:
      checkpoints.save(run.mgr, step, state)
    if stop.signal_name:
      progress.bar.close()
      _exit_on_signal(stop, step, config, run.mgr, run.writer)
  progress.bar.close()
  run.state = state
  return step


@cli.exit_on_user_error('train.py')
def main(argv):
  """Loads the scene, builds the model and trains it, resuming if possible."""
  del argv
  config = cli.setup_config(FLAGS)
  mesh = parallel.make_mesh()
  parallel.check_batch_size(config.batch_size, mesh, 'Config.batch_size')
  if configs.splits_batch(config):
    parallel.check_batch_size(config.blurred_rays, mesh, 'Config.blurred_rays')
  is_main = jax.process_index() == 0
  os.makedirs(config.train_dir, exist_ok=True)
  # One writer per train dir, held until this process ends; in a
  # multi-process run process 0 holds it for all (it is the one that logs).
  lock = cli.lock_train_dir(config.train_dir) if is_main else None
  dataset, test_dataset, sharded = _load_splits(config, mesh)
  # Before anything else is written: the frame the run is trained in.
  cli.report_capture_frame(config, dataset, write=is_main)
  base_rng = jax.random.PRNGKey(config.seed)
  init_rng, base_rng = jax.random.split(base_rng)
  model, state, lr_fn, num_focus, num_params = _build_model(
    config, dataset, init_rng, is_main
  )
  # Parameters and optimiser state live on every device.
  state = parallel.replicate(mesh, state)
  mgr = checkpoints.manager(config.train_dir, config.keep_checkpoints)
  state, start_step = _restore_or_init(config, mgr, state, is_main)
  if model.background == 'learned':
    # A resumed or initialised run's colour is its checkpoint's.
    where = "started at the photos' border colour"
    if start_step:
      where = f'at step {start_step}'
    elif config.init_from:
      where = f'from {config.init_from}'
    print(
      f'learned background (Model.background), {where}: '
      f'{_background_colour(state.params)}',
      file=sys.stderr,
    )
  train_step = train_utils.create_train_step(
    model, config, lr_fn, mesh if sharded else None
  )
  data, sharded_data = _train_data(config, dataset, mesh, sharded)
  writer = (
    tensorboardX.SummaryWriter(config.train_dir) if is_main else _NullWriter()
  )
  writer.add_text('gin_config', gin.config_str().replace('\n', '  \n'))
  stop = _StopRequest()
  signal.signal(signal.SIGINT, stop)
  signal.signal(signal.SIGTERM, stop)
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
  last_step = config.max_steps
  if config.stop_at_step > 0:
    last_step = min(config.stop_at_step, config.max_steps)
  run = _Loop(
    config=config,
    mesh=mesh,
    is_main=is_main,
    state=state,
    data=data,
    sharded_data=sharded_data,
    base_rng=base_rng,
    train_step=train_step,
    render_fn=renderer.create_render_fn(model, config),
    test=test_dataset,
    mgr=mgr,
    writer=writer,
    stop=stop,
  )
  loop_start = time.time()
  step = _train_loop(run, start_step, last_step)
  if is_main:
    _record_timing(config.train_dir, start_step, step, time.time() - loop_start)
  if is_main and num_focus:
    _write_learned_focus(run.state.params, dataset, config)
  if is_main and config.per_image_exposure:
    _write_exposure(run.state.params, dataset, config)
  if is_main and model.background == 'learned':
    print(
      f'learned background: {_background_colour(run.state.params)}',
      file=sys.stderr,
    )
  if step == start_step and start_step >= last_step:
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
