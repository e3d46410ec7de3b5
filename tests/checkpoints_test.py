"""Tests for checkpoints.py that need no training run."""

import pytest

from nerfocus_jax import checkpoints


def test_restore_params_without_a_checkpoint_names_the_directory(tmp_path):
  missing = str(tmp_path / 'none')
  with pytest.raises(checkpoints.CheckpointError, match='no checkpoint to '):
    checkpoints.restore_params(missing, None)
  (tmp_path / 'empty' / checkpoints.CHECKPOINT_SUBDIR).mkdir(parents=True)
  with pytest.raises(checkpoints.CheckpointError, match='empty: no checkpoint'):
    checkpoints.restore_params(str(tmp_path / 'empty'), None)
