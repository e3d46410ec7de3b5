"""What a Tri-MipRF encoding would cost per train step, against the hash grid.

  python benchmarks/trimip_cost.py [--scene=data/validation/object_1]
    [--resolutions=128,256,512] [--features=16] [--blocks=4] [--repeats=10]
    [--name=trimip_cost]

Issue 26 asks whether Tri-MipRF (Hu et al., ICCV 2023) should replace the
hash grid: three orthogonal feature planes, each with a mipmap, read at the
level that a sample's footprint selects (a prefilter by construction), 3
planes x 2 levels x 4 texels = 24 reads of F features per sample against
the grid's 8 corners x L levels. On a GPU those reads are texture
fetches. On this CPU every step also pays for what a plane costs as a
parameter: the mipmap rebuilt from the finest plane (so its gradient
reaches it), a dense gradient of the finest plane's size, and Adam over it.

Before building the field, this times that cost. On the scene's real
default train step (common.build_step), alternating in BLOCKS rounds of
--repeats calls, so load falls on all of them alike:

* 'default_step': the default's whole jitted train step;
* 'hash_grid': the default's own grid read at the fine pass's shapes (batch
  x fine samples x multisamples, random points in its box, random scales):
  value_and_grad of a linear loss of grid.encode with respect to the table,
  then an Adam update of the table;
* 'trimip_R' for each --resolutions R: the same for three R x R x F planes
  with mipmaps down to 4 x 4 (2 x 2 means), read trilinearly (bilinear in
  the two nearest levels of log2(2 s R), s the point's standard deviation
  in units of the box side).

Reported: median ms per call, the ratio of each to the default step in the
same round, and parameter counts. A Tri-MipRF field's step would cost
about default_step - hash_grid + trimip_R (its MLPs and sampling as the
default's). The read here is a cost model, not a field: it is not trained.
Writes benchmarks/results/trimip_cost/NAME.json.
"""

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

from nerfocus_jax import grid  # noqa: E402
from nerfocus_jax import models  # noqa: E402

BENCHMARK = 'trimip_cost'
# The coarsest mip level's side.
MIN_MIP_SIDE = 4
# Coordinate pairs of the three planes: xy, xz, yz.
PLANE_AXES = ((0, 1), (0, 2), (1, 2))


def mip_sides(resolution: int) -> tuple[int, ...]:
  """Sides of a mipmap from resolution (a power of 2) down to MIN_MIP_SIDE."""
  if resolution < MIN_MIP_SIDE or resolution & (resolution - 1):
    raise ValueError(f'resolution must be a power of 2 >= 4, got {resolution}')
  sides = [resolution]
  while sides[-1] > MIN_MIP_SIDE:
    sides.append(sides[-1] // 2)
  return tuple(sides)


def mipmap(planes: jax.Array) -> jax.Array:
  """[3, R, R, F] planes -> [3, N, F]: every level's texels, finest first.

  Level k + 1 is the 2 x 2 mean of level k, so a gradient at any level
  reaches the finest plane, the only parameter.
  """
  levels = [planes]
  for _ in mip_sides(planes.shape[1])[1:]:
    p = levels[-1]
    n, side, _, f = p.shape
    levels.append(p.reshape(n, side // 2, 2, side // 2, 2, f).mean((2, 4)))
  return jnp.concatenate(
    [lv.reshape(lv.shape[0], -1, lv.shape[-1]) for lv in levels], 1
  )


def _level_corners(uv, level, sides, offsets):
  """Flat indices [..., 4] and weights [..., 4] of a bilinear read.

  Args:
    uv: [..., 2] points in [0, 1]^2.
    level: [...] int mip levels.
    sides: each level's side.
    offsets: each level's first texel in the flat mipmap.
  """
  side = jnp.asarray(sides)[level]
  pos = uv * side[..., None] - 0.5
  lo = jnp.floor(pos)
  frac = pos - lo
  lo = lo.astype(jnp.int32)
  index, weight = [], []
  for dx in (0, 1):
    for dy in (0, 1):
      ix = jnp.clip(lo[..., 0] + dx, 0, side - 1)
      iy = jnp.clip(lo[..., 1] + dy, 0, side - 1)
      wx = frac[..., 0] if dx else 1 - frac[..., 0]
      wy = frac[..., 1] if dy else 1 - frac[..., 1]
      index.append(jnp.asarray(offsets)[level] + iy * side + ix)
      weight.append(wx * wy)
  return jnp.stack(index, -1), jnp.stack(weight, -1)


def trimip_encode(planes, x_unit, s_unit):
  """[..., 3F] trilinear mipmap features of points in the unit box.

  All 3 planes x 2 levels x 4 texels are one gather from the planes'
  mipmaps stacked, then one weighted sum per plane.

  Args:
    planes: [3, R, R, F] the finest planes.
    x_unit: [..., 3] points in [0, 1]^3.
    s_unit: [...] standard deviations in units of the box side.
  """
  sides = mip_sides(planes.shape[1])
  offsets = np.cumsum((0,) + tuple(s * s for s in sides[:-1]))
  flat = mipmap(planes)
  per_plane = flat.shape[1]
  lam = jnp.log2(jnp.maximum(2 * s_unit * sides[0], 1.0))
  lam = jnp.clip(lam, 0, len(sides) - 1)
  k0 = jnp.floor(lam).astype(jnp.int32)
  k1 = jnp.minimum(k0 + 1, len(sides) - 1)
  t = (lam - k0)[..., None]
  index, weight = [], []
  for p, axes in enumerate(PLANE_AXES):
    uv = x_unit[..., axes]
    i0, w0 = _level_corners(uv, k0, sides, offsets)
    i1, w1 = _level_corners(uv, k1, sides, offsets)
    index.append(p * per_plane + jnp.concatenate([i0, i1], -1))
    weight.append(jnp.concatenate([(1 - t) * w0, t * w1], -1))
  index, weight = jnp.stack(index, -2), jnp.stack(weight, -2)  # [..., 3, 8]
  rows = flat.reshape(-1, flat.shape[-1])[index]  # [..., 3, 8, F]
  feats = jnp.einsum('...pc,...pcf->...pf', weight, rows)
  return feats.reshape(feats.shape[:-2] + (-1,))


def _adam_step(loss_fn):
  """A jitted (params, opt_state, *args) -> (params, opt_state) Adam step."""
  opt = optax.adam(1e-2)

  @jax.jit
  def step(params, opt_state, *args):
    grads = jax.grad(loss_fn)(params, *args)
    updates, opt_state = opt.update(grads, opt_state)
    return optax.apply_updates(params, updates), opt_state

  return opt, step


def _timed(step, params, *args):
  """A blocking no-argument call of an Adam step that keeps its state."""
  opt, fn = step
  holder = {'params': params, 'opt': opt.init(params)}

  def run():
    holder['params'], holder['opt'] = fn(holder['params'], holder['opt'], *args)
    jax.block_until_ready(holder['params'])

  return run


def parse_args(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--scene', default='data/validation/object_1')
  parser.add_argument(
    '--resolutions',
    default='128,256,512',
    type=lambda s: [int(r) for r in s.split(',')],
  )
  parser.add_argument('--features', type=int, default=16)
  parser.add_argument('--blocks', type=int, default=4)
  parser.add_argument('--repeats', type=int, default=10)
  parser.add_argument('--name', default=BENCHMARK)
  args = parser.parse_args(argv)
  for r in args.resolutions:
    try:
      mip_sides(r)
    except ValueError as e:
      parser.error(f'--resolutions: {e}')
  return args


def main(argv=None):
  """Runs the benchmark (module docstring)."""
  args = parse_args(argv)
  data_dir = os.path.join(common.REPO, args.scene)
  layout_name = common.scene_layout(data_dir)
  config = common.CONFIGS['default']
  runner = common.build_step(
    config.gin_files(layout_name), config.bindings, data_dir
  )
  # The grid as the default sized it for this scene (its gin is parsed).
  module = models.Grid()
  layout = grid.make_layout(
    module.num_levels,
    module.log2_table_size,
    module.num_features,
    module.min_resolution,
    module.max_resolution,
  )
  table = runner.holder['state'].params['grid']['table']
  batch = runner.config.batch_size
  fine = runner.model.num_samples[-1]
  count = module.num_multisamples
  half = module.box_half_size
  rng = np.random.default_rng(0)
  shape = (batch, fine, count)
  points = jnp.asarray(rng.uniform(-half, half, shape + (3,)), jnp.float32)
  scales = jnp.asarray(rng.uniform(0, 0.01 * half, shape), jnp.float32)
  centre = jnp.asarray(module.box_center, jnp.float32)

  def hash_loss(tab, pts, sc, w):
    feats, inside = grid.encode(tab, pts, sc, layout, centre, half)
    return jnp.sum(feats * w) + jnp.sum(inside)

  w_hash = jnp.asarray(
    rng.normal(size=(batch, fine, layout.num_features * len(layout.sizes))),
    jnp.float32,
  )
  calls = {
    'default_step': runner.run,
    'hash_grid': _timed(_adam_step(hash_loss), table, points, scales, w_hash),
  }
  x_unit = (points - (centre - half)) / (2 * half)
  s_unit = scales / (2 * half)

  def tri_loss(planes, x, s, w):
    return jnp.sum(jnp.mean(trimip_encode(planes, x, s), -2) * w)

  w_tri = jnp.asarray(
    rng.normal(size=(batch, fine, 3 * args.features)), jnp.float32
  )
  tri_params = {}
  for r in args.resolutions:
    planes = jnp.asarray(
      rng.uniform(-1e-4, 1e-4, (3, r, r, args.features)), jnp.float32
    )
    tri_params[f'trimip_{r}'] = int(planes.size)
    calls[f'trimip_{r}'] = _timed(
      _adam_step(tri_loss), planes, x_unit, s_unit, w_tri
    )
  for fn in calls.values():
    fn()
    fn()
  times, _ = common.time_rounds(calls, args.repeats, args.blocks)
  base = np.asarray(times['default_step'])
  rows = {
    name: {
      'ms_per_round': [1000 * t for t in ts],
      'ms': 1000 * float(np.median(ts)),
      'over_default_step': float(np.median(np.asarray(ts) / base)),
    }
    for name, ts in times.items()
  }
  rows['default_step']['params'] = models.num_params(
    runner.holder['state'].params
  )
  rows['hash_grid']['params'] = int(table.size)
  for name, n in tri_params.items():
    rows[name]['params'] = n
  estimate = {
    name: rows['default_step']['ms']
    - rows['hash_grid']['ms']
    + rows[name]['ms']
    for name in tri_params
  }
  report = {
    'scene': args.scene,
    'shapes': {'batch': batch, 'fine_samples': fine, 'multisamples': count},
    'grid': {
      'resolutions': list(layout.resolutions),
      'table_rows': layout.num_entries,
    },
    'features': args.features,
    'rounds': args.blocks,
    'repeats': args.repeats,
    'timings': rows,
    'trimip_step_ms_estimate': estimate,
  }
  for name, row in rows.items():
    print(
      f'{name}: {row["ms"]:.1f} ms ({row["over_default_step"]:.2f}x the '
      f'default step), {row.get("params")} params'
    )
  out = os.path.join(common.results_dir(BENCHMARK), f'{args.name}.json')
  common.save_report(out, report)


if __name__ == '__main__':
  main()
