"""Shared plumbing of the command-line tools: setup and one-line errors."""

from collections.abc import Callable
import functools
import os
import sys

from absl import flags
from absl import logging
import jax

from nerfocus_jax import checkpoints
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import learned_focus
from nerfocus_jax import parallel
from nerfocus_jax import train_utils

# Errors a user can cause and fix: they print one line, not a traceback.
USER_ERRORS = (
  configs.ConfigError,
  datasets.DataError,
  checkpoints.CheckpointError,
  FileNotFoundError,
  ValueError,
)


def exit_on_user_error(prog: str) -> Callable:
  """Decorates an absl main: user errors exit 2 with one line on stderr."""

  def decorator(main: Callable) -> Callable:
    @functools.wraps(main)
    def wrapped(argv):
      try:
        return main(argv)
      except USER_ERRORS as e:
        message = ' '.join(str(e).split()) or type(e).__name__
        print(f'{prog}: error: {message}', file=sys.stderr)
        sys.exit(2)

    return wrapped

  return decorator


def define_distributed_flags():
  """Flags for multi-host training (jax.distributed.initialize)."""
  flags.DEFINE_string(
    'coordinator_address', None, 'host:port of process 0 (multi-host only).'
  )
  flags.DEFINE_integer('num_processes', None, 'Number of processes (hosts).')
  flags.DEFINE_integer('process_id', None, 'This process, 0..N-1.')


def maybe_initialize_distributed(flag_values):
  """Calls jax.distributed.initialize when --coordinator_address is set."""
  if flag_values.coordinator_address is None:
    return
  if flag_values.num_processes is None or flag_values.process_id is None:
    raise configs.ConfigError(
      '--coordinator_address needs --num_processes and --process_id'
    )
  jax.distributed.initialize(
    coordinator_address=flag_values.coordinator_address,
    num_processes=flag_values.num_processes,
    process_id=flag_values.process_id,
  )


def setup_config(flag_values) -> configs.Config:
  """Common start of the drivers: quiet logs, multi-host init, the Config.

  Parses --gin_configs/--gin_bindings/--data_dir/--train_dir after
  initialising jax.distributed when --coordinator_address is given.

  Args:
    flag_values: absl FLAGS (with the distributed flags defined).

  Returns:
    The Config.
  """
  logging.set_verbosity(logging.WARNING)
  configs.parse_gin(
    flag_values.gin_configs,
    flag_values.gin_bindings,
    flag_values.data_dir,
    flag_values.train_dir,
  )
  config = configs.load_config()
  set_cpu_devices(config)
  maybe_initialize_distributed(flag_values)
  return config


def cpu_device_count(config: configs.Config) -> int:
  """How many JAX devices a CPU host is split into (see Config.cpu_devices)."""
  if config.cpu_devices > 0:
    return config.cpu_devices
  if (os.cpu_count() or 1) >= 2 and config.batch_size % 2 == 0:
    return 2
  return 1


def set_cpu_devices(config: configs.Config):
  """Splits the CPU into cpu_device_count(config) devices.

  Must run before JAX starts its backends; GPU and TPU devices are
  unaffected (the mesh uses the default backend's devices).
  """
  if 'xla_force_host_platform_device_count' in os.environ.get('XLA_FLAGS', ''):
    return
  jax.config.update('jax_num_cpu_devices', cpu_device_count(config))


def load_trained_model(config: configs.Config, dataset, mesh=None) -> tuple:
  """Builds the model and restores the latest checkpoint's parameters.

  Args:
    config: the run configuration (train_dir, seed).
    dataset: any Dataset of the scene (traces the shapes).
    mesh: if given, the parameters are restored replicated over it.

  Returns:
    (model, params, step); params are the model's own (learned focus
    distances, if any, are left out).

  Raises:
    CheckpointError: train_dir holds no checkpoint, or an incompatible one.
  """
  num_focus = 0
  if config.learn_focus:
    num_focus = checkpoints.saved_num_focus_images(config.train_dir)
  train_utils.configure_grid(config, dataset)
  model, state, _ = train_utils.create_train_state(
    jax.random.PRNGKey(config.seed), dataset, config, num_focus
  )
  checkpoints.check_compatible(
    config.train_dir, checkpoints.model_signature(model, num_focus)
  )
  if mesh is not None:
    state = parallel.replicate(mesh, state)
  mgr = checkpoints.manager(config.train_dir, config.keep_checkpoints)
  state, step = checkpoints.restore_latest(mgr, state)
  mgr.close()
  if step is None:
    raise checkpoints.CheckpointError(
      f'{config.train_dir}: no checkpoint found; run train.py with '
      '--train_dir first'
    )
  params, _ = learned_focus.split_params(state.params)
  return model, params, int(step)
