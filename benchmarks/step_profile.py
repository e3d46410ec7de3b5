"""Where a train step's time goes: the XLA profile of the jitted step, by part.

  python benchmarks/step_profile.py [--configs=default]
    [--data_dir=data/validation/object_1] [--steps=10]

Builds each config's jitted P-training step on a scene (the scene-sized
grid, the config's batch), traces --steps steps with jax.profiler and sums
the time of every XLA operation the trace records (loops are containers;
their bodies' operations are counted, not the loops). Each operation is
assigned a part from the source path XLA records for it (the compiled
program's op_name metadata: Flax module and method names, JAX named
scopes): the grid's gathers, its table gradient (the scatter-add of the
gathers' transpose), the rest of the grid (corners, weights,
downweighting), the MLPs, a proposal grid and its interlevel loss, the
frustum Gaussians, sampling and resampling, compositing, and the rest
(the optimiser, the colour loss, the finite checks, the kernel draw).
Forward and backward are told apart. Runs in one process, on the host's
JAX devices (one CPU device unless XLA_FLAGS says otherwise); operation
times are summed over threads, so a part's share, not its sum, is what to
compare with the step's wall time. Writes
benchmarks/results/step_profile/step_profile.json.
"""

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time

import jax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

from nerfocus_jax import models  # noqa: E402

BENCHMARK = 'step_profile'
# XLA ops that contain others; their own events would count their bodies.
CONTAINERS = ('while', 'conditional', 'call')
PARTS = (
  'grid: gathers',
  'grid: table gradient (scatter-add)',
  'grid: corners, weights, downweighting',
  'MLPs',
  'proposal grid and interlevel loss',
  'frustum Gaussians',
  'sampling and resampling',
  'compositing',
  'optimiser, colour loss, finite checks, kernel draw',
)


def op_sources(hlo_text: str) -> dict[str, str]:
  """HLO instruction name -> the op_name metadata XLA recorded for it.

  Instructions XLA made itself carry none (a per-level dot inside a scan
  body, say); they take the source of the first instruction that uses
  them.
  """
  assign = re.compile(r'^\s*(?:ROOT )?%?([\w.\-]+) = (.*)$')
  source = re.compile(r'op_name="([^"]+)"')
  sources, pending, lines = {}, [], []
  for line in hlo_text.splitlines():
    match = assign.match(line)
    if not match:
      continue
    name, rest = match.groups()
    lines.append((name, rest))
    found = source.search(rest)
    if found:
      sources[name] = found.group(1)
    else:
      pending.append(name)
  users = collections.defaultdict(list)
  for name, rest in lines:
    for operand in re.findall(r'%([\w.\-]+)', rest):
      users[operand].append(name)
  for name in pending:
    for user in users.get(name, []):
      if user in sources:
        sources[name] = sources[user]
        break
  return sources


def part_of(op: str, source: str) -> str:
  """The part of the step an XLA op belongs to (one of PARTS)."""
  path = source.split('/')
  if 'grid' in path:
    if 'scatter' in op:
      return PARTS[1]
    if 'gather' in op:
      return PARTS[0]
    return PARTS[2]
  if 'mlp' in path or 'coarse_mlp' in path:
    return PARTS[3]
  if {'proposal', 'Model._proposal_weights', 'interlevel_loss'} & set(path):
    return PARTS[4]
  if 'Model._encode' in path:
    return PARTS[5]
  if 'Model._sample' in path:
    return PARTS[6]
  if 'composite' in path:
    return PARTS[7]
  return PARTS[8]


def is_backward(source: str) -> bool:
  """Whether an op is in the gradient (JAX's transpose of the forward)."""
  return 'transpose(' in source


def trace_op_times(run, steps: int) -> dict[str, float]:
  """Seconds per step of every traced XLA op (containers left out)."""
  with tempfile.TemporaryDirectory() as tmp:
    with jax.profiler.trace(tmp, create_perfetto_trace=True):
      for _ in range(steps):
        run()
    (path,) = glob.glob(
      os.path.join(tmp, '**', '*.trace.json.gz'), recursive=True
    )
    with gzip.open(path) as f:
      events = json.load(f)['traceEvents']
  totals = collections.Counter()
  for event in events:
    op = event.get('args', {}).get('hlo_op')
    if event.get('ph') != 'X' or not op or op.startswith(CONTAINERS):
      continue
    totals[op] += event.get('dur', 0) * 1e-6 / steps
  return dict(totals)


def measure(name, config, data_dir, steps):
  """The profile of one config's train step on the scene."""
  gin_files = config.gin_files(common.scene_layout(data_dir))
  runner = common.build_step(gin_files, list(config.bindings), data_dir)
  holder = runner.holder
  lowered = runner.train_step.lower(
    holder['rng'], holder['state'], runner.data, runner.indices(0)
  )
  sources = op_sources(lowered.compile().as_text())
  for _ in range(2):
    runner.run()
  start = time.perf_counter()
  for _ in range(steps):
    runner.run()
  step_s = (time.perf_counter() - start) / steps
  op_times = trace_op_times(runner.run, steps)
  parts = {part: {'forward_s': 0.0, 'backward_s': 0.0} for part in PARTS}
  for op, seconds in op_times.items():
    source = sources.get(op, '')
    key = 'backward_s' if is_backward(source) else 'forward_s'
    parts[part_of(op, source)][key] += seconds
  total = sum(p['forward_s'] + p['backward_s'] for p in parts.values())
  for p in parts.values():
    p['share'] = (p['forward_s'] + p['backward_s']) / max(total, 1e-12)
  top = sorted(op_times.items(), key=lambda kv: -kv[1])[:15]
  return {
    'config': name,
    'gin_files': gin_files,
    'bindings': list(config.bindings),
    'data_dir': os.path.relpath(data_dir, common.REPO),
    'devices': jax.device_count(),
    'batch_size': runner.config.batch_size,
    'num_samples': list(runner.model.num_samples),
    'num_params': models.num_params(holder['state'].params),
    'grid_sizing': runner.sizing,
    'step_s': step_s,
    'op_s_per_step': total,
    'parts': parts,
    'top_ops': [
      {
        'op': op,
        'seconds': s,
        'part': part_of(op, sources.get(op, '')),
        'source': sources.get(op, ''),
      }
      for op, s in top
    ],
  }


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--configs', default='default', help=common.CONFIGS_HELP)
  parser.add_argument(
    '--data_dir',
    default=os.path.join(common.REPO, 'data', 'validation', 'object_1'),
  )
  parser.add_argument('--steps', type=int, default=10)
  parser.add_argument('--name', default=BENCHMARK)
  args = parser.parse_args()
  results = []
  for name, config in common.parse_configs(args.configs).items():
    result = measure(name, config, os.path.abspath(args.data_dir), args.steps)
    results.append(result)
    shares = ', '.join(
      f'{part} {p["share"]:.0%}' for part, p in result['parts'].items()
    )
    print(f'{name}: {result["step_s"] * 1e3:.1f} ms per step; {shares}')
  common.save_report(
    os.path.join(common.results_dir(BENCHMARK), f'{args.name}.json'),
    {'results': results},
    in_process=True,
  )


if __name__ == '__main__':
  main()
