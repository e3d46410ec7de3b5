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
import jax.numpy as jnp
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


def local_blocks(mesh: Mesh) -> list[int]:
  """Positions (along 'data') of the mesh devices this process owns."""
  return [
    d
    for d, device in enumerate(mesh.devices.reshape(-1))
    if device.process_index == jax.process_index()
  ]


def assemble_blocks(
  mesh: Mesh, blocks: dict[int, np.ndarray], axis: int = 0
) -> jax.Array:
  """A global array split over 'data' along axis, from this process's blocks.

  Args:
    mesh: the 'data' mesh.
    blocks: position d -> the block device d holds, for every d of
      local_blocks(mesh); all blocks have one shape.
    axis: the axis the blocks are stacked along.

  Returns:
    The global array: its block d along axis lives on device d only.
  """
  devices = mesh.devices.reshape(-1)
  first = np.asarray(next(iter(blocks.values())))
  shape = list(first.shape)
  shape[axis] *= devices.size
  spec = [None] * first.ndim
  spec[axis] = DATA_AXIS
  sharding = NamedSharding(mesh, PartitionSpec(*spec))
  arrays = [jax.device_put(np.asarray(blocks[d]), devices[d]) for d in blocks]
  return jax.make_array_from_single_device_arrays(
    tuple(shape), sharding, arrays
  )


def gather_blocks(mesh: Mesh, blocks: Any, indices: jax.Array, axis: int = 0):
  """Each device gathers from its own block with its own local indices.

  Args:
    mesh: the 'data' mesh.
    blocks: a pytree of arrays split over 'data' along axis.
    indices: [B] int32 split over 'data'; device d's entries index into its
      block (0 <= i < block length).
    axis: the blocked axis of every leaf.

  Returns:
    The pytree with axis replaced by B, split over 'data'. No data moves
    between devices.
  """
  spec = [None] * (axis + 1)
  spec[axis] = DATA_AXIS
  block_spec = PartitionSpec(*spec)

  def local(tree, idx):
    return jax.tree.map(lambda x: jnp.take(x, idx, axis=axis), tree)

  return jax.shard_map(
    local,
    mesh=mesh,
    in_specs=(block_spec, PartitionSpec(DATA_AXIS)),
    out_specs=block_spec,
  )(blocks, indices)
