"""Shared plumbing of the command-line tools: setup, one-line errors, lock."""

from collections.abc import Callable
import fcntl
import functools
import os
import socket
import sys
from typing import IO
from typing import Optional

from absl import flags
from absl import logging
import jax

from nerfocus_jax import checkpoints
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import learned_focus
from nerfocus_jax import parallel
from nerfocus_jax import train_utils

# The file in a train dir that train.py holds locked while it runs.
LOCK_FILE = 'train.lock'


class TrainDirBusyError(RuntimeError):
  """Another train.py holds the train dir's lock."""


# Errors a user can cause and fix: they print one line, not a traceback.
USER_ERRORS = (
  configs.ConfigError,
  datasets.DataError,
  checkpoints.CheckpointError,
  TrainDirBusyError,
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


def lock_train_dir(train_dir: str) -> Optional[IO[str]]:
  """Makes this process train_dir's only writer, for as long as it lives.

  An exclusive flock on train_dir/LOCK_FILE: the OS drops it when the
  process ends, however it ends (SIGKILL included), so no stale lock is
  ever left behind. The holder writes its process id and host into the
  file so that a second train.py can name it.

  Args:
    train_dir: the run directory (it must exist).

  Returns:
    The open lock file (keep it open; closing it releases the lock), or
    None where the file system does not support locks (a warning says so).

  Raises:
    TrainDirBusyError: another process holds the lock.
  """
  path = os.path.join(train_dir, LOCK_FILE)
  # 'a+' neither truncates nor fails on an existing file: the holder's pid
  # stays readable until this process owns the lock.
  lock = open(path, 'a+')
  try:
    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
  except BlockingIOError:
    lock.seek(0)
    holder = lock.read().split() or ['unknown']
    lock.close()
    where = f' on {holder[1]}' if len(holder) > 1 else ''
    raise TrainDirBusyError(
      f'{train_dir} is in use by another train.py (process {holder[0]}'
      f'{where}); wait for it to end or use another --train_dir'
    ) from None
  except OSError as e:
    lock.close()
    print(
      f'warning: cannot lock {path} ({e.strerror or e}); nothing stops a '
      'second train.py on this directory',
      file=sys.stderr,
    )
    return None
  lock.seek(0)
  lock.truncate()
  lock.write(f'{os.getpid()} {socket.gethostname()}\n')
  lock.flush()
  return lock


def load_trained_model(config: configs.Config, dataset, mesh=None) -> tuple:
  """Builds the model and restores the newest readable checkpoint.

  Args:
    config: the run configuration (train_dir, seed).
    dataset: any Dataset of the scene (traces the shapes).
    mesh: if given, the parameters are restored replicated over it.

  Returns:
    (model, params, step); params are the model's own (learned focus
    distances, if any, are left out).

  Raises:
    CheckpointError: train_dir holds no readable checkpoint, or an
      incompatible one.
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
  # A reader: it may run beside train.py, so it never creates, deletes or
  # moves anything in the checkpoint folder.
  mgr = checkpoints.manager(config.train_dir, create=False)
  try:
    state, step = checkpoints.restore_latest(mgr, state)
  finally:
    mgr.close()
  if step is None:
    raise checkpoints.CheckpointError(
      f'{config.train_dir}: no checkpoint found; run train.py with '
      '--train_dir first'
    )
  if jax.process_index() == 0:
    print(f'using checkpoint {step} of {config.train_dir}', file=sys.stderr)
  params, _ = learned_focus.split_params(state.params)
  return model, params, int(step)
