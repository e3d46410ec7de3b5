"""Checkpoints with orbax: atomic saves, resume, and a compatibility check."""

import os
from typing import Any
from typing import Optional

import gin
import jax
import orbax.checkpoint as ocp

from nerfocus_jax import utils

CHECKPOINT_SUBDIR = 'checkpoints'
SIGNATURE_FILE = 'model_signature.json'
# The signature entry counting the learned focus distances (learn_focus).
FOCUS_IMAGES_KEY = 'learned_focus_images'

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
  'Grid.num_levels',
  'Grid.log2_table_size',
  'Grid.num_features',
  'Grid.min_resolution',
  'Grid.max_resolution',
)


class CheckpointError(ValueError):
  """A checkpoint cannot be used; the message says why."""


def model_signature(model: Any, num_focus_images: int = 0) -> dict[str, str]:
  """The values of the settings in _SIGNATURE_KEYS for this model.

  Args:
    model: the models.Model (its MLP's values come from gin).
    num_focus_images: how many learned focus distances the parameters hold
      (Config.learn_focus); recorded as FOCUS_IMAGES_KEY when > 0.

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
  return mlp_values


def saved_num_focus_images(train_dir: str) -> int:
  """How many learned focus distances train_dir's checkpoints hold.

  Raises:
    CheckpointError: the run's signature does not record them.
  """
  path = os.path.join(train_dir, SIGNATURE_FILE)
  saved = utils.load_json(path) if os.path.isfile(path) else {}
  if FOCUS_IMAGES_KEY not in saved:
    raise CheckpointError(
      f'{train_dir} holds no learned focus distances, but '
      "Config.learn_focus is set (use the run's own config)"
    )
  return int(saved[FOCUS_IMAGES_KEY])


def check_compatible(train_dir: str, signature: dict[str, str]):
  """Raises CheckpointError if train_dir was trained with another model.

  Writes the signature on the first run.

  Args:
    train_dir: the run directory.
    signature: from model_signature.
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
  else:
    utils.save_json(path, signature)


def manager(train_dir: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
  """An orbax CheckpointManager in train_dir/checkpoints.

  Orbax writes each checkpoint to a temporary folder and renames it when
  complete, so the latest complete checkpoint is always loadable.

  Args:
    train_dir: the run directory.
    max_to_keep: how many checkpoints to keep.

  Returns:
    The manager (close it when done).
  """
  directory = os.path.abspath(os.path.join(train_dir, CHECKPOINT_SUBDIR))
  options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
  return ocp.CheckpointManager(directory, options=options)


def save(mgr: ocp.CheckpointManager, step: int, state: Any):
  """Saves state at step and waits until it is on disk."""
  mgr.save(step, args=ocp.args.StandardSave(state), force=True)
  mgr.wait_until_finished()


def restore_latest(
  mgr: ocp.CheckpointManager, state: Any
) -> tuple[Any, Optional[int]]:
  """Restores the latest checkpoint into the structure of state.

  Args:
    mgr: the manager.
    state: a template with the target structure (e.g. a fresh TrainState).

  Returns:
    The restored state and its step, or (state, None) if there is none.

  Raises:
    CheckpointError: the checkpoint does not match the template.
  """
  step = mgr.latest_step()
  if step is None:
    return state, None
  abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, state)
  try:
    restored = mgr.restore(step, args=ocp.args.StandardRestore(abstract))
  except (ValueError, KeyError, TypeError) as e:
    first = str(e).strip().splitlines()[0] if str(e).strip() else repr(e)
    raise CheckpointError(
      f'{mgr.directory}: checkpoint {step} does not match this model ({first})'
    ) from e
  return restored, step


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
  mgr = manager(train_dir)
  try:
    restored, step = restore_latest(mgr, state)
  finally:
    mgr.close()
  if step is None:
    raise CheckpointError(f'{train_dir}: no checkpoint to initialise from')
  return restored.params, step
