"""Tests for checkpoints.py that need no training run."""

import os
import threading

import jax.numpy as jnp
import numpy as np
import pytest

from nerfocus_jax import checkpoints
from nerfocus_jax import utils


def test_restore_params_without_a_checkpoint_names_the_directory(tmp_path):
  missing = str(tmp_path / 'none')
  with pytest.raises(checkpoints.CheckpointError, match='no checkpoint to '):
    checkpoints.restore_params(missing, None)
  (tmp_path / 'empty' / checkpoints.CHECKPOINT_SUBDIR).mkdir(parents=True)
  with pytest.raises(checkpoints.CheckpointError, match='empty: no checkpoint'):
    checkpoints.restore_params(str(tmp_path / 'empty'), None)


def _save_steps(directory, steps=(1, 2)):
  """Saves a small pytree at each step (its values are the step) in orbax."""
  mgr = checkpoints.manager(str(directory))
  for step in steps:
    checkpoints.save(mgr, step, _tree(step))
  mgr.close()
  return os.path.join(str(directory), checkpoints.CHECKPOINT_SUBDIR)


def _tree(value, width=8):
  return {
    'params': {'w': jnp.full((width, 3), float(value)), 'b': jnp.zeros(3)},
    'step': jnp.asarray(value, jnp.int32),
  }


def _files(path):
  return sorted(
    os.path.relpath(os.path.join(root, name), path)
    for root, _, names in os.walk(path)
    for name in names
  )


def _largest_data_file(step_dir):
  data = [f for f in _files(step_dir) if '/d/' in f]
  return max(data, key=lambda f: os.path.getsize(os.path.join(step_dir, f)))


def _truncate(step_dir, name):
  os.truncate(os.path.join(step_dir, name), 100)


@pytest.mark.parametrize(
  'damaged', ['default/_METADATA', 'default/manifest.ocdbt', 'data']
)
def test_unreadable_newest_is_moved_aside_and_the_previous_restored(
  tmp_path, capsys, damaged
):
  ckpt_dir = _save_steps(tmp_path)
  step_dir = os.path.join(ckpt_dir, '2')
  if damaged == 'data':
    damaged = _largest_data_file(step_dir)
  files = _files(step_dir)
  _truncate(step_dir, damaged)
  mgr = checkpoints.manager(str(tmp_path))
  restored, step = checkpoints.restore_latest(mgr, _tree(0), move_aside=True)
  assert step == 1
  np.testing.assert_array_equal(restored['params']['w'], 1.0)
  # Moved aside whole, never deleted, and no longer a step for orbax.
  assert sorted(os.listdir(ckpt_dir)) == ['1', 'corrupt-2']
  assert _files(os.path.join(ckpt_dir, 'corrupt-2')) == files
  assert mgr.all_steps() == [1]
  lines = capsys.readouterr().err.strip().splitlines()
  assert len(lines) == 1, lines
  assert lines[0].startswith(f'checkpoint 2 in {step_dir} cannot be read (')
  assert lines[0].endswith(f'moved to {ckpt_dir}/corrupt-2')
  assert os.path.basename(damaged) in lines[0]
  # Training goes on: step 2 again, then 3 (max_to_keep 2 drops 1 only).
  checkpoints.save(mgr, 2, _tree(2))
  checkpoints.save(mgr, 3, _tree(3))
  mgr.close()
  assert sorted(os.listdir(ckpt_dir)) == ['2', '3', 'corrupt-2']


def test_a_reader_skips_an_unreadable_checkpoint_and_moves_nothing(
  tmp_path, capsys
):
  ckpt_dir = _save_steps(tmp_path)
  _truncate(os.path.join(ckpt_dir, '2'), 'default/manifest.ocdbt')
  mgr = checkpoints.manager(str(tmp_path), create=False)
  _, step = checkpoints.restore_latest(mgr, _tree(0))
  mgr.close()
  assert step == 1
  assert sorted(os.listdir(ckpt_dir)) == ['1', '2']
  assert capsys.readouterr().err.strip().endswith('; skipped')


def test_no_readable_checkpoint_is_one_error_naming_the_directory(tmp_path):
  ckpt_dir = _save_steps(tmp_path)
  for step in ('1', '2'):
    _truncate(os.path.join(ckpt_dir, step), 'default/manifest.ocdbt')
  mgr = checkpoints.manager(str(tmp_path), create=False)
  with pytest.raises(
    checkpoints.CheckpointError,
    match=f'{ckpt_dir}: no readable checkpoint \\(cannot read step 2, 1\\)',
  ):
    checkpoints.restore_latest(mgr, _tree(0))
  mgr.close()
  mgr = checkpoints.manager(str(tmp_path))
  with pytest.raises(checkpoints.CheckpointError, match='corrupt-1, corrupt-2'):
    checkpoints.restore_latest(mgr, _tree(0), move_aside=True)
  mgr.close()
  # Once all are moved aside, the next start does not silently start afresh.
  mgr = checkpoints.manager(str(tmp_path))
  with pytest.raises(checkpoints.CheckpointError, match='moved aside'):
    checkpoints.restore_latest(mgr, _tree(0), move_aside=True)
  mgr.close()


def test_another_model_is_a_mismatch_not_damage(tmp_path):
  ckpt_dir = _save_steps(tmp_path)
  mgr = checkpoints.manager(str(tmp_path))
  with pytest.raises(
    checkpoints.CheckpointError,
    match=r"checkpoint 2 does not match this model \(\['params'\]\['w'\] "
    r'has shape \(8, 3\) there but \(9, 3\) now\)',
  ):
    checkpoints.restore_latest(mgr, _tree(0, width=9), move_aside=True)
  mgr.close()
  assert sorted(os.listdir(ckpt_dir)) == ['1', '2']


def test_racing_json_writers_never_rename_each_others_file(tmp_path):
  """Two processes of one run once both wrote model_signature.json through
  one shared .tmp name, and the slower rename failed (ENOENT). Writers now
  each rename their own temporary file: many racing threads all succeed,
  the file holds one complete write, and no temporary file is left."""
  path = str(tmp_path / 'record.json')
  errors = []

  def write(i):
    try:
      for _ in range(50):
        utils.save_json(path, {'writer': i, 'pad': 'x' * 4096})
    except OSError as e:
      errors.append(e)

  threads = [threading.Thread(target=write, args=(i,)) for i in range(4)]
  for t in threads:
    t.start()
  for t in threads:
    t.join()
  assert not errors
  assert utils.load_json(path)['writer'] in range(4)
  assert os.listdir(tmp_path) == ['record.json']
  # Readable as any file the user writes (the umask's permissions).
  umask = os.umask(0)
  os.umask(umask)
  assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask


def test_only_a_writer_records_the_signature(tmp_path):
  """check_compatible(write=False) (every process but 0) leaves a fresh
  directory as it found it, and still catches a mismatch once process 0
  has written."""
  signature = {'encoding': 'grid'}
  checkpoints.check_compatible(str(tmp_path), signature, write=False)
  assert not os.listdir(tmp_path)
  checkpoints.check_compatible(str(tmp_path), signature)
  assert os.listdir(tmp_path) == [checkpoints.SIGNATURE_FILE]
  with pytest.raises(checkpoints.CheckpointError, match='encoding'):
    checkpoints.check_compatible(
      str(tmp_path), {'encoding': 'ipe'}, write=False
    )
