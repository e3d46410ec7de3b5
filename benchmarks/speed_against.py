"""Train-step speed of this checkout against another commit's, in rounds.

  python benchmarks/speed_against.py --baseline=/path/to/old/checkout
    [--baseline_configs=default=gin_configs/fields/grid_means.gin]
    [--configs=default,grid_coarse_mlp] [--rounds=3]

Two checkouts cannot share one process, so this alternates processes: each
round runs `benchmarks/grid_speed.py --interleave` in the baseline checkout
(its own config names or NAME=a.gin+b.gin overlays, as that commit's
grid_speed.py understands them), then in this one, on the same scene. Load
on a shared machine then falls on both sides of a round alike, and the
per-round ratios show how much it moved them. Reported per config of this
checkout: the median over rounds of seconds per step (wall clock and process
CPU time over the cores) and the ratio baseline / this (steps per second
gained). Writes benchmarks/results/speed_against/NAME.json.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

BENCHMARK = 'speed_against'


def _git_head(checkout: str) -> str:
  return subprocess.run(
    ['git', '-C', checkout, 'rev-parse', '--short', 'HEAD'],
    capture_output=True,
    text=True,
    check=True,
  ).stdout.strip()


def _grid_speed(checkout, configs, data_dir, repeats, blocks) -> list[dict]:
  """One `grid_speed.py --interleave` process in `checkout`: its results."""
  with tempfile.TemporaryDirectory() as out:
    command = [
      sys.executable,
      'benchmarks/grid_speed.py',
      f'--interleave={blocks}',
      f'--repeats={repeats}',
      f'--configs={configs}',
      f'--data_dir={data_dir}',
      f'--out={out}',
    ]
    env = {**os.environ, 'JAX_PLATFORMS': 'cpu'}
    subprocess.run(command, cwd=checkout, env=env, check=True)
    names = [n for n in os.listdir(out) if n.endswith('.json')]
    if len(names) != 1:
      raise SystemExit(f'{checkout}: expected one results file, got {names}')
    with open(os.path.join(out, names[0])) as f:
      return json.load(f)['results']


def summarise(rounds: list[dict]) -> list[dict]:
  """Per config of this checkout: medians over rounds and baseline ratios.

  Args:
    rounds: [{'baseline': [result], 'this': [result, ...]}], each result a
      grid_speed.py entry with 'config', 'step_s' and 'cpu_step_s'.

  Returns:
    [{'config', 'step_s', 'cpu_step_s', 'speedup', 'cpu_speedup',
      'speedup_per_round'}]: speedup is the baseline's seconds per step over
    this config's, the median of the per-round ratios.
  """
  out = []
  for i, first in enumerate(rounds[0]['this']):
    mine = [r['this'][i] for r in rounds]
    base = [r['baseline'][0] for r in rounds]
    per_round = [
      b['step_s'] / m['step_s'] for b, m in zip(base, mine, strict=True)
    ]
    per_round_cpu = [
      b['cpu_step_s'] / m['cpu_step_s'] for b, m in zip(base, mine, strict=True)
    ]
    out.append(
      {
        'config': first['config'],
        'num_params': first.get('num_params'),
        'num_samples': first.get('num_samples'),
        'step_s': statistics.median(m['step_s'] for m in mine),
        'cpu_step_s': statistics.median(m['cpu_step_s'] for m in mine),
        'baseline_step_s': statistics.median(b['step_s'] for b in base),
        'baseline_cpu_step_s': statistics.median(b['cpu_step_s'] for b in base),
        'speedup': statistics.median(per_round),
        'cpu_speedup': statistics.median(per_round_cpu),
        'speedup_per_round': per_round,
        'cpu_speedup_per_round': per_round_cpu,
      }
    )
  return out


def main():
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument('--baseline', required=True, help='The old checkout.')
  parser.add_argument(
    '--baseline_configs',
    default='default=gin_configs/fields/grid_means.gin',
    help="One config in the baseline grid_speed.py's own syntax.",
  )
  parser.add_argument('--configs', default='default,grid_coarse_mlp')
  parser.add_argument(
    '--data_dir', default=os.path.join('data', 'validation', 'object_1')
  )
  parser.add_argument('--rounds', type=int, default=3)
  parser.add_argument('--repeats', type=int, default=10)
  parser.add_argument('--blocks', type=int, default=3)
  parser.add_argument('--name', default=BENCHMARK)
  args = parser.parse_args()
  if ',' in args.baseline_configs:
    parser.error('--baseline_configs takes one config')
  if not os.path.isdir(os.path.join(args.baseline, 'benchmarks')):
    parser.error(f'--baseline={args.baseline} is not a nerfocus_jax checkout')
  rounds = []
  for r in range(args.rounds):
    print(f'round {r + 1}/{args.rounds}: baseline', flush=True)
    base = _grid_speed(
      args.baseline,
      args.baseline_configs,
      args.data_dir,
      args.repeats,
      args.blocks,
    )
    print(f'round {r + 1}/{args.rounds}: this checkout', flush=True)
    mine = _grid_speed(
      common.REPO, args.configs, args.data_dir, args.repeats, args.blocks
    )
    rounds.append({'baseline': base, 'this': mine})
  results = summarise(rounds)
  for row in results:
    print(
      f'{row["config"]}: {1e3 * row["step_s"]:.1f} ms per step against the '
      f"baseline's {1e3 * row['baseline_step_s']:.1f}: "
      f'{row["speedup"]:.2f}x wall, {row["cpu_speedup"]:.2f}x CPU'
    )
  path = os.path.join(common.results_dir(BENCHMARK), f'{args.name}.json')
  common.save_report(
    path,
    {
      'baseline': {
        'commit': _git_head(args.baseline),
        'config': args.baseline_configs,
      },
      'commit': _git_head(common.REPO),
      'data_dir': args.data_dir,
      'results': results,
      'rounds': rounds,
    },
  )
  print(f'wrote {path}')


if __name__ == '__main__':
  main()
