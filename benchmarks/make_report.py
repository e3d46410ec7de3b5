"""Writes BENCHMARKS.md from the JSON results in benchmarks/results/.

  python benchmarks/make_report.py

Every table is generated from the measurements; nothing is typed by hand.
"""

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402


def _load(name):
  path = os.path.join(common.RESULTS, f'{name}.json')
  if not os.path.isfile(path):
    return None
  with open(path) as f:
    return json.load(f)


def _header(report):
  return [
    f'Command: `{report["command"]}`  ',
    f'Machine: {report["machine"]}',
    '',
  ]


def step_speed_section(report):
  lines = ['## Train step against the bare MLP', ''] + _header(report)
  lines += [
    '| config | params | batch | samples | step / MLP fwd+bwd | train rays/s '
    '| render rays/s |',
    '|---|---|---|---|---|---|---|',
  ]
  for r in report['results']:
    lines.append(
      f'| {r["config"]} | {r["num_params"]:,} | {r["batch_size"]} | '
      f'{"+".join(str(n) for n in r["num_samples"])} | '
      f'{r["step_over_mlp"]:.2f}x | {r["train_rays_per_s"]:,.0f} | '
      f'{r["render_rays_per_s"]:,.0f} |'
    )
  return lines + ['']


def speed_accuracy_section(report, name):
  lines = [f'## Speed against accuracy ({name})', ''] + _header(report)
  lines += [f'![speed and accuracy](benchmarks/results/{name}.png)', '']
  lines += [
    '| run | params | steps | train time (s) | test PSNR (dB) | SSIM |',
    '|---|---|---|---|---|---|',
  ]
  for r in report['table']:
    lines.append(
      f'| {r["run"]} | {r["num_params"]:,} | {r["steps"]} | '
      f'{r["seconds"]:.0f} | {r["psnr"]:.2f} | {r["ssim"]:.4f} |'
    )
  lines += [
    '',
    '| method/size | mean PSNR | std over seeds | seeds |',
    '|---|---|---|---|',
  ]
  for key, v in report['seed_spread'].items():
    lines.append(f'| {key} | {v["mean"]:.2f} | {v["std"]:.2f} | {v["seeds"]} |')
  return lines + ['']


def defocus_section(report):
  lines = ['## Defocus accuracy against path-traced ground truth', '']
  lines += _header(report)
  lines += [
    '![grid](benchmarks/results/defocus_grid.png)',
    '',
    '![speed](benchmarks/results/defocus_speed_accuracy.png)',
    '',
  ]
  runs = ', '.join(
    f'{k}: step {v["step"]}, {v["num_params"]:,} params'
    for k, v in report['runs'].items()
  )
  lines += [f'Runs: {runs}', '']
  lines += [
    '| run/method | defocus PSNR (dB) | SSIM | s per image | frames |',
    '|---|---|---|---|---|',
  ]
  for key, v in sorted(report['summary'].items()):
    lines.append(
      f'| {key} | {v["psnr"]:.2f} | {v["ssim"]:.4f} | {v["seconds"]:.2f} | '
      f'{v["frames"]} |'
    )
  return lines + ['']


def multidevice_section(report):
  lines = ['## Data parallelism: train rays/s against device count', '']
  lines += _header(report)
  lines += [
    f'Batch {report["batch_size"]}. On a CPU-only machine the devices are '
    'forced host devices sharing the same cores: a change here is the '
    'partitioning overhead, or (if faster) parallelism that one XLA CPU '
    'device leaves unused, not more hardware.',
    '',
    '| devices | platform | step (s) | train rays/s |',
    '|---|---|---|---|',
  ]
  for r in report['results']:
    lines.append(
      f'| {r["devices"]} | {r["platform"]} | {r["step_s"]:.4f} | '
      f'{r["rays_per_s"]:,.0f} |'
    )
  return lines + ['']


def stability_section(report):
  lines = ['## Stability where methods fail', ''] + _header(report)
  lines += [
    '![closed forms](benchmarks/results/stability_closed_form.png)',
    '',
    'Relative error of Var[t] in float32 against float64:',
    '',
    '| t | width / t | mip-NeRF naive | mip-NeRF stable | ours |',
    '|---|---|---|---|---|',
  ]
  for r in report['closed_form']:
    lines.append(
      f'| {r["t"]:g} | {r["rel_width"]:g} | {r["mipnerf_naive"]:.2e} | '
      f'{r["mipnerf_stable"]:.2e} | {r["ours"]:.2e} |'
    )
  if report.get('extreme_lens'):
    bad = sum(r['nonfinite_values'] for r in report['extreme_lens'])
    lines += [
      '',
      f'Extreme lens values: {len(report["extreme_lens"])} '
      f'renders, {bad} non-finite values in total.',
      '',
      '![aperture](benchmarks/results/stability_aperture.png)',
      '',
      '| aperture | focus | non-finite | single cone vs 8-ray '
      'aperture sampling (dB) |',
      '|---|---|---|---|',
    ]
    for r in report['extreme_lens']:
      psnr = r.get('psnr_vs_aperture_sampling')
      psnr = f'{psnr:.2f}' if psnr is not None else '-'
      lines.append(
        f'| {r["aperture"]:g} | {r["focus_distance"]:g} | '
        f'{r["nonfinite_values"]} | {psnr} |'
      )
  if report.get('aliasing'):
    lines += [
      '',
      'Aliasing: test PSNR at 1/f resolution against '
      'box-downsampled ground truth.',
      '',
      '| encoding | '
      + ' | '.join(f'1/{f}' for f in report['aliasing']['ipe'])
      + ' |',
      '|---|' + '---|' * len(report['aliasing']['ipe']),
    ]
    for name, values in report['aliasing'].items():
      lines.append(
        f'| {name} | ' + ' | '.join(f'{v:.2f}' for v in values.values()) + ' |'
      )
  return lines + ['']


def main():
  lines = [
    '# Benchmarks',
    '',
    'Generated by `python benchmarks/make_report.py` from the JSON files in',
    '`benchmarks/results/`; each section names the command and machine that',
    'produced it.',
    '',
  ]
  report = _load('step_speed')
  if report:
    lines += step_speed_section(report)
  for name in sorted(os.listdir(common.RESULTS)):
    if name.startswith('speed_accuracy') and name.endswith('.json'):
      stem = name[: -len('.json')]
      lines += speed_accuracy_section(_load(stem), stem)
  report = _load('defocus_accuracy')
  if report:
    lines += defocus_section(report)
  report = _load('stability')
  if report:
    lines += stability_section(report)
  report = _load('multidevice')
  if report:
    lines += multidevice_section(report)
  path = os.path.join(common.REPO, 'BENCHMARKS.md')
  with open(path, 'w') as f:
    f.write('\n'.join(lines))
  print(f'wrote {path}')


if __name__ == '__main__':
  main()
