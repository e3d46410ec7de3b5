"""Checkpoints with orbax: atomic saves, verified resume, compatibility."""

import json
import os
import sys
from typing import Any
from typing import Optional

import gin
import jax
import orbax.checkpoint as ocp

from nerfocus_jax import utils

CHECKPOINT_SUBDIR = 'checkpoints'
SIGNATURE_FILE = 'model_signature.json'
# Unreadable checkpoints are moved to CHECKPOINT_SUBDIR/corrupt-STEP, a name
# that orbax does not take for a step (steps are bare integers).
CORRUPT_PREFIX = 'corrupt-'
# The signature entry counting the learned focus distances (learn_focus).
FOCUS_IMAGES_KEY = 'learned_focus_images'
# The signature entry counting the colour corrections (per_image_exposure).
EXPOSURE_IMAGES_KEY = 'exposure_images'

# The gin-bound settings that change the parameter tree or the meaning of
# the parameters; a checkpoint trained with other values cannot be resumed.
_SIGNATURE_KEYS = (
  'MLP.net_depth',
  'MLP.net_width',
  'MLP.net_depth_viewdirs',
  'MLP.net_width_viewdirs',
  'MLP.skip_layer',
  'Model.num_samples',
  'Model.encoding',
  'Model.min_deg_point',
  'Model.max_deg_point',
  'Model.deg_view',
  'Model.coarse_net_depth',
  'Model.coarse_net_width',
  'Model.coarse_field',
  'Model.contraction',
  'Model.foreground_center',
  'Model.foreground_radius',
  'ProposalGrid.resolution',
  'Grid.num_levels',
  'Grid.log2_table_size',
  'Grid.num_features',
  'Grid.min_resolution',
  'Grid.max_resolution',
)


class CheckpointError(ValueError):
  """A checkpoint cannot be used; the message says why."""


def model_signature(
  model: Any, num_focus_images: int = 0, num_exposure_images: int = 0
) -> dict[str, str]:
  """The values of the settings in _SIGNATURE_KEYS for this model.

  Args:
    model: the models.Model (its MLP's values come from gin).
    num_focus_images: how many learned focus distances the parameters hold
      (Config.learn_focus); recorded as FOCUS_IMAGES_KEY when > 0.
    num_exposure_images: how many colour corrections the parameters hold
      (Config.per_image_exposure); recorded as EXPOSURE_IMAGES_KEY when > 0.

  Returns:
    A dict from setting name to its value, as strings.
  """
  mlp_values = {}
  for key in _SIGNATURE_KEYS:
    scope, name = key.split('.')
    if scope == 'Model':
      mlp_values[key] = repr(getattr(model, name))
    else:
      try:
        mlp_values[key] = repr(gin.query_parameter(key))
      except ValueError:
        mlp_values[key] = 'default'
  if num_focus_images > 0:
    mlp_values[FOCUS_IMAGES_KEY] = repr(int(num_focus_images))
  if num_exposure_images > 0:
    mlp_values[EXPOSURE_IMAGES_KEY] = repr(int(num_exposure_images))
  return mlp_values


def _saved_count(train_dir: str, key: str, holds: str, setting: str) -> int:
  """A per-image count from train_dir's signature (holds: what it counts).

  Raises:
    CheckpointError: the run's signature does not record it.
  """
  path = os.path.join(train_dir, SIGNATURE_FILE)
  saved = utils.load_json(path) if os.path.isfile(path) else {}
  if key not in saved:
    raise CheckpointError(
      f'{train_dir} holds no {holds}, but {setting} is set (use the '
      "run's own config)"
    )
  return int(saved[key])


def saved_num_focus_images(train_dir: str) -> int:
  """How many learned focus distances train_dir's checkpoints hold.

  Raises:
    CheckpointError: the run's signature does not record them.
  """
  return _saved_count(
    train_dir,
    FOCUS_IMAGES_KEY,
    'learned focus distances',
    'Config.learn_focus',
  )


def saved_num_exposure_images(train_dir: str) -> int:
  """How many colour corrections train_dir's checkpoints hold.

  Raises:
    CheckpointError: the run's signature does not record them.
  """
  return _saved_count(
    train_dir,
    EXPOSURE_IMAGES_KEY,
    'per-image colour corrections',
    'Config.per_image_exposure',
  )


def check_compatible(
  train_dir: str, signature: dict[str, str], write: bool = True
):
  """Raises CheckpointError if train_dir was trained with another model.

  Writes the signature on the first run.

  Args:
    train_dir: the run directory.
    signature: from model_signature.
    write: whether to record the signature when none is there yet (False
      for all but process 0 of a multi-process run).
  """
  path = os.path.join(train_dir, SIGNATURE_FILE)
  if os.path.isfile(path):
    saved = utils.load_json(path)
    for key, value in signature.items():
      if key in saved and saved[key] != value:
        raise CheckpointError(
          f'{train_dir} holds a checkpoint from an incompatible config: '
          f'{key} is {saved[key]} there but {value} now (use another '
          '--train_dir or the same setting)'
        )
    # Runs before the colour corrections recorded no such entry: only a run
    # without them can match a signature that lacks it.
    if saved.get(EXPOSURE_IMAGES_KEY) != signature.get(EXPOSURE_IMAGES_KEY):
      there = 'with' if EXPOSURE_IMAGES_KEY in saved else 'without'
      raise CheckpointError(
        f'{train_dir} holds a checkpoint trained {there} per-image colour '
        'corrections (Config.per_image_exposure); use another --train_dir '
        'or the same setting'
      )
  elif write:
    utils.save_json(path, signature)


def manager(
  train_dir: str, max_to_keep: int = 2, create: bool = True
) -> ocp.CheckpointManager:
  """An orbax CheckpointManager in train_dir/checkpoints.

  Orbax writes each checkpoint to a temporary folder and renames it when
  complete, so a crash never leaves a partial step; damage after the fact
  is caught by restore_latest.

  Args:
    train_dir: the run directory.
    max_to_keep: how many checkpoints to keep.
    create: whether to create the folder (False for readers: eval, render).

  Returns:
    The manager (close it when done).
  """
  directory = os.path.abspath(os.path.join(train_dir, CHECKPOINT_SUBDIR))
  options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
  # The handler is named so that metadata(step) reads a step's tree before
  # anything is restored.
  return ocp.CheckpointManager(
    directory, options=options, item_handlers=ocp.StandardCheckpointHandler()
  )


def save(mgr: ocp.CheckpointManager, step: int, state: Any):
  """Saves state at step and waits until it is on disk."""
  mgr.save(step, args=ocp.args.StandardSave(state), force=True)
  mgr.wait_until_finished()


class _UnreadableError(Exception):
  """A checkpoint's files cannot be read completely."""


def _layout(tree: Any) -> dict[str, tuple[int, ...]]:
  """Leaf path (as orbax stores it) to shape."""
  leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
  return {
    jax.tree_util.keystr(path): tuple(getattr(leaf, 'shape', ()))
    for path, leaf in leaves
  }


def _first_difference(saved: dict, wanted: dict) -> Optional[str]:
  """How two _layout()s differ (the first difference), or None."""
  for key in sorted(saved.keys() | wanted.keys()):
    if key not in saved:
      return f'{key} is missing there'
    if key not in wanted:
      return f'{key} is there but not in this model'
    if saved[key] != wanted[key]:
      return f'{key} has shape {saved[key]} there but {wanted[key]} now'
  return None


def _bad_json_file(step_dir: str) -> Optional[str]:
  """The first JSON file of a checkpoint that does not parse, if any.

  Orbax's JSON errors do not say which file they were reading.
  """
  for root, dirs, names in sorted(os.walk(step_dir)):
    dirs[:] = [d for d in dirs if d != 'd']  # TensorStore data, not JSON.
    for name in sorted(names):
      if name.endswith('.ocdbt') or name.endswith('.txt'):
        continue
      path = os.path.join(root, name)
      try:
        utils.load_json(path)
      except (ValueError, UnicodeDecodeError):
        return os.path.relpath(path, step_dir)
  return None


def _short_reason(error: Exception, step_dir: str) -> str:
  """One short line from an orbax/TensorStore error, naming the file.

  The innermost cause (raise ... from) is the one that names the file and
  what is wrong with it; orbax wraps it in a message holding the whole
  TensorStore spec.

  Args:
    error: what orbax raised.
    step_dir: the checkpoint's folder; paths in the line are relative to it.

  Returns:
    The line.
  """
  while error.__cause__ is not None:
    error = error.__cause__
  text = ' '.join(str(error).split()) or type(error).__name__
  text = text.replace(step_dir + os.sep, '')
  if isinstance(error, (json.JSONDecodeError, UnicodeDecodeError)):
    text = f'{_bad_json_file(step_dir) or "a JSON file"}: {text}'
  return text if len(text) <= 240 else text[:237] + '...'


class _DropRestoreLeftovers:
  """An unraisablehook that drops the echoes of failed restores.

  When one array of a checkpoint cannot be read, orbax gives up on the
  others but their reads still finish in other threads, each printing a
  traceback as an 'unraisable' exception (about 100 lines in all); the one
  line restore_latest prints says it all. Anything else goes on to the
  previous hook.
  """

  def __init__(self, previous):
    self.previous = previous

  def __call__(self, unraisable):
    text = str(unraisable.exc_value)
    closed_loop = isinstance(unraisable.exc_value, RuntimeError) and (
      text == 'Event loop is closed'
    )
    if not (closed_loop or text.startswith('Encountered error while reading')):
      self.previous(unraisable)


def _drop_restore_leftovers():
  """Installs _DropRestoreLeftovers (once) for the rest of the process."""
  if not isinstance(sys.unraisablehook, _DropRestoreLeftovers):
    sys.unraisablehook = _DropRestoreLeftovers(sys.unraisablehook)


def _restore_step(mgr: ocp.CheckpointManager, step: int, abstract: Any) -> Any:
  """Restores one step after checking that it matches abstract.

  Raises:
    CheckpointError: the step holds another model's tree (not damage).
    _UnreadableError: the step's files cannot be read completely.
  """
  # Orbax and TensorStore raise many exception types on damaged files
  # (JSON, OUT_OF_RANGE, DATA_LOSS, NOT_FOUND, plain Exception); what is
  # not a mismatch with the template, checked first, is damage.
  step_dir = os.path.join(os.fspath(mgr.directory), str(step))
  # Before the first read: the echoes may come before restore raises.
  _drop_restore_leftovers()
  try:
    saved = mgr.metadata(step).item_metadata
  except Exception as e:
    raise _UnreadableError(_short_reason(e, step_dir)) from e
  if saved is None:
    raise _UnreadableError('no readable tree metadata')
  difference = _first_difference(
    _layout(saved), _layout(ocp.tree.serialize_tree(abstract))
  )
  if difference:
    raise CheckpointError(
      f'{mgr.directory}: checkpoint {step} does not match this model '
      f'({difference})'
    )
  try:
    return mgr.restore(step, args=ocp.args.StandardRestore(abstract))
  except Exception as e:
    raise _UnreadableError(_short_reason(e, step_dir)) from e


def _move_aside(directory: str, step: int) -> str:
  """Renames directory/STEP to directory/corrupt-STEP[-k]; returns it."""
  target = os.path.join(directory, f'{CORRUPT_PREFIX}{step}')
  k = 1
  while os.path.exists(target):
    k += 1
    target = os.path.join(directory, f'{CORRUPT_PREFIX}{step}-{k}')
  os.rename(os.path.join(directory, str(step)), target)
  return target


def corrupt_checkpoints(train_dir: str) -> list[str]:
  """The names of train_dir's moved-aside checkpoints (corrupt-STEP)."""
  directory = os.path.join(train_dir, CHECKPOINT_SUBDIR)
  if not os.path.isdir(directory):
    return []
  return sorted(
    n for n in os.listdir(directory) if n.startswith(CORRUPT_PREFIX)
  )


def restore_latest(
  mgr: ocp.CheckpointManager, state: Any, move_aside: bool = False
) -> tuple[Any, Optional[int]]:
  """Restores the newest readable checkpoint into the structure of state.

  A checkpoint whose files cannot be read completely (truncated, missing)
  is reported in one line on stderr and skipped; with move_aside (the
  run's one writer, train.py) it is also renamed to corrupt-STEP, never
  deleted, so that orbax no longer sees it.

  Args:
    mgr: the manager.
    state: a template with the target structure (e.g. a fresh TrainState).
    move_aside: rename unreadable checkpoints (only the lock holder may).

  Returns:
    The restored state and its step, or (state, None) if there is none.

  Raises:
    CheckpointError: a checkpoint does not match the template, or there
      are checkpoints but none is readable.
  """
  directory = os.fspath(mgr.directory)
  abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, state)
  restored, found, unreadable = state, None, []
  for step in sorted(mgr.all_steps(), reverse=True):
    try:
      restored, found = _restore_step(mgr, step, abstract), step
      break
    except _UnreadableError as e:
      unreadable.append(step)
      where = os.path.join(directory, str(step))
      action = 'skipped'
      if move_aside:
        action = f'moved to {_move_aside(directory, step)}'
      if jax.process_index() == 0:
        print(
          f'checkpoint {step} in {where} cannot be read ({e}); {action}',
          file=sys.stderr,
        )
  if unreadable:
    if jax.process_count() > 1:
      # Every process sees the move before orbax lists the steps again.
      ocp.multihost.sync_global_processes('nerfocus_move_aside')
    mgr.reload()
  corrupt = corrupt_checkpoints(os.path.dirname(directory))
  if found is None and (unreadable or corrupt):
    # Never start afresh silently beside a run's damaged checkpoints.
    details = []
    if unreadable and not move_aside:
      details.append(f'cannot read step {", ".join(map(str, unreadable))}')
    if corrupt:
      details.append(f'moved aside: {", ".join(corrupt)}')
    if move_aside:
      details.append('move them out of the way to train from scratch')
    raise CheckpointError(
      f'{directory}: no readable checkpoint ({"; ".join(details)})'
    )
  return restored, found


def restore_params(train_dir: str, state: Any) -> tuple[Any, int]:
  """The parameters of train_dir's latest checkpoint, to start a new run.

  Args:
    train_dir: a run directory with checkpoints.
    state: a template TrainState of this run (same model, same optimiser
      chain); only its parameters are replaced by the caller.

  Returns:
    The checkpoint's parameters (with state.params' structure) and its step.

  Raises:
    CheckpointError: there is no checkpoint, or it does not match.
  """
  if not os.path.isdir(os.path.join(train_dir, CHECKPOINT_SUBDIR)):
    raise CheckpointError(f'{train_dir}: no checkpoint to initialise from')
  mgr = manager(train_dir, create=False)
  try:
    restored, step = restore_latest(mgr, state)
  finally:
    mgr.close()
  if step is None:
    raise CheckpointError(f'{train_dir}: no checkpoint to initialise from')
  return restored.params, step
