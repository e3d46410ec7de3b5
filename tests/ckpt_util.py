"""Reads a run's checkpoint in a test process, whatever devices saved it."""

import jax
import orbax.checkpoint as ocp


def restore_on_one_device(path):
  """Restores the checkpoint at path onto this process's first device.

  A checkpoint remembers the devices that wrote it (train.py splits a CPU
  into 2); restoring without a target only works on those same devices.

  Args:
    path: a checkpoint item directory (.../checkpoints/STEP/default).

  Returns:
    The restored pytree of arrays.
  """
  checkpointer = ocp.StandardCheckpointer()
  meta = checkpointer.metadata(path).item_metadata
  device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
  target = jax.tree.map(
    lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=device), meta
  )
  return checkpointer.restore(path, target)
