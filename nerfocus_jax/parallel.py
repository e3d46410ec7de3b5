"""Data parallelism with jax.sharding: a 'data' mesh over every device.

The train step and the renderer stay plain jitted functions: their inputs
carry shardings (rays and indices split over the 'data' axis, parameters,
optimiser state and training images replicated) and XLA partitions the
computation, inserting the gradient all-reduce itself. This replaces
mip-NeRF's pmap, replicate and manual host padding.
"""

from typing import Any
from typing import Optional

import jax
from jax.sharding import Mesh
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec
import numpy as np

DATA_AXIS = 'data'


def make_mesh(devices: Optional[list] = None) -> Mesh:
  """A one-axis mesh named 'data' over the given (default: all) devices."""
  devices = jax.devices() if devices is None else devices
  return Mesh(np.asarray(devices), (DATA_AXIS,))


def replicated(mesh: Mesh) -> NamedSharding:
  """The sharding that keeps a full copy on every device."""
  return NamedSharding(mesh, PartitionSpec())


def batch_sharded(mesh: Mesh) -> NamedSharding:
  """The sharding that splits the leading (batch) axis over 'data'."""
  return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def check_batch_size(batch_size: int, mesh: Mesh, name: str):
  """Raises ValueError unless batch_size divides evenly over the mesh."""
  count = mesh.devices.size
  if batch_size % count:
    raise ValueError(
      f'{name} = {batch_size} is not divisible by the {count} devices; '
      f'use a multiple of {count}'
    )


def replicate(mesh: Mesh, tree: Any) -> Any:
  """Places every leaf of tree on every device of the mesh."""
  return jax.device_put(tree, replicated(mesh))


def shard_batch(mesh: Mesh, tree: Any) -> Any:
  """Splits every leaf's leading axis over the mesh (global host arrays).

  In a multi-process run every process passes the same global array and
  keeps the slice its devices own.
  """
  sharding = batch_sharded(mesh)
  if jax.process_count() == 1:
    return jax.device_put(tree, sharding)

  def put(x):
    x = np.asarray(x)
    per_process = x.shape[0] // jax.process_count()
    start = jax.process_index() * per_process
    local = x[start : start + per_process]
    return jax.make_array_from_process_local_data(sharding, local, x.shape)

  return jax.tree.map(put, tree)


def round_up_chunk(chunk_size: int, mesh: Mesh) -> int:
  """The smallest multiple of the device count that is >= chunk_size."""
  count = mesh.devices.size
  return -(-chunk_size // count) * count
