"""Writes BENCHMARKS.md from the JSON results in benchmarks/results/.

  python benchmarks/make_report.py

Every table is generated from the measurements; nothing is typed by hand.
"""

import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402


def _load(name):
  path = os.path.join(common.RESULTS, f'{name}.json')
  if not os.path.isfile(path):
    return None
  with open(path) as f:
    return json.load(f)


def _header(report):
  commands = report.get('commands') or [report['command']]
  label = 'Command' if len(commands) == 1 else 'Commands (in order)'
  return (
    [f'{label}:', '']
    + [f'    {c}' for c in commands]
    + ['', f'Machine: {report["machine"]}', '']
  )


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


def grid_speed_section(report):
  """The grid field's step against its own forward+backward, beside IPE."""
  lines = ['## Grid field speed against the IPE MLP', ''] + _header(report)
  lines += [
    '| config | params | batch | step / field fwd+bwd | train rays/s | '
    'x IPE | render rays/s |',
    '|---|---|---|---|---|---|---|',
  ]
  for r in report['results']:
    lines.append(
      f'| {r["config"]} | {r["num_params"]:,} | {r["batch_size"]} | '
      f'{r["step_over_field"]:.2f}x | {r["train_rays_per_s"]:,.0f} | '
      f'{r["train_rays_over_ipe"]:.2f} | {r["render_rays_per_s"]:,.0f} |'
    )
  return lines + ['']


def grid_speed_interleaved_section(report, name):
  """Train steps of several configs timed in alternating rounds."""
  lines = [f'## Train steps timed side by side ({name})', '']
  lines += _header(report)
  first = report['results'][0]['config']
  lines += [
    f'| config | params | step ms (wall) | CPU s / cores | x {first} (wall) | '
    f'x {first} (CPU) |',
    '|---|---|---|---|---|---|',
  ]
  for r in report['results']:
    lines.append(
      f'| {r["config"]} | {r["num_params"]:,} | {r["step_s"] * 1000:.1f} | '
      f'{r["cpu_step_s"]:.3f} | {r["step_over_first"]:.2f} | '
      f'{r["cpu_step_over_first"]:.2f} |'
    )
  rounds = len(report['results'][0]['step_s_per_round'])
  lines += [
    '',
    f'Medians over {rounds} rounds; a ratio is the median of the per-round '
    'ratios, so load that changes between rounds cancels.',
    '',
  ]
  return lines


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


def _pm(summary, key, digits=2):
  v = summary[key]
  return f'{v["mean"]:.{digits}f} +/- {v["std"]:.{digits}f}'


def _borrowed_steps(report) -> list[str]:
  """Each config that did not train its own calibrated steps.

  As 'CONFIG: the steps of OTHER [x F]' (--steps_as, --steps_frac); runs
  recorded before those flags trained their own.
  """
  out = []
  for config, runs in report['runs'].items():
    sources = {r.get('calibrated_as', config) for r in runs}
    fracs = {r.get('steps_frac', 1.0) for r in runs}
    if sources == {config} and fracs == {1.0}:
      continue
    text = f'{config}: the steps of {", ".join(sorted(sources))}'
    if fracs != {1.0}:
      text += ' x ' + ', '.join(f'{f:g}' for f in sorted(fracs))
    out.append(text)
  return out


def unseen_section(report, name):
  """The validation set of unseen scenes: per scene and mean +/- std."""
  lines = [f'## Unseen scenes: the validation set ({name})', '']
  lines += _header(report)
  borrowed = _borrowed_steps(report)
  if borrowed:
    budget = (
      'Every config trained the steps its own calibration gives for '
      f'{report["budget_s"]:.0f} s of training per scene, except '
      f'{"; ".join(borrowed)} ("train s" is the time each used); '
    )
  else:
    budget = (
      f'Every config trained for the same budget of {report["budget_s"]:.0f} '
      's of training time per scene (train.py CPU seconds / cores; steps '
      'from a calibration of its seconds per step, "train s" is what it '
      'used); '
    )
  lines += [budget + 'scenes: ' + ', '.join(report['scenes']) + '.', '']
  if report.get('missing_scenes'):
    lines += ['Missing scenes: ' + ', '.join(report['missing_scenes']), '']
  for note in report.get('notes', []):
    lines += [f'Note: {note}', '']
  lines += [f'![unseen scenes](benchmarks/results/{name}.png)', '']
  lines += [
    '| config | params | A = 0 PSNR | A = 0 SSIM | defocus PSNR | defocus '
    'SSIM | floor | own A = 0 | gain | CoC 0-2 | CoC 2-6 | CoC 6-12 |',
    '|---|---|---|---|---|---|---|---|---|---|---|---|',
  ]
  scene_sets = {tuple(v.get('scenes', ())) for v in report['summary'].values()}

  def label(config, summary):
    # Configs measured on different scenes say which, so no mean is read
    # as another's.
    if len(scene_sets) > 1 and summary.get('scenes'):
      return f'{config} (mean +/- std over {", ".join(summary["scenes"])})'
    return f'{config} (mean +/- std)'

  for config, summary in report['summary'].items():
    lines.append(
      f'| {label(config, summary)} | {summary["num_params"]["mean"]:,.0f} | '
      f'{_pm(summary, "psnr")} | {_pm(summary, "ssim", 3)} | '
      f'{_pm(summary, "defocus_psnr")} | {_pm(summary, "defocus_ssim", 3)} | '
      f'{_pm(summary, "floor_psnr")} | {_pm(summary, "own_a0_psnr")} | '
      f'{_pm(summary, "defocus_gain_db")} | {_pm(summary, "coc_0_2_psnr")} | '
      f'{_pm(summary, "coc_2_6_psnr")} | {_pm(summary, "coc_6_12_psnr")} |'
    )
  with_regions = {
    c: s
    for c, s in report['summary'].items()
    if np.isfinite(s.get('a0_edge_psnr', {}).get('mean', np.nan))
  }
  if with_regions:
    lines += [
      '',
      'Where the A = 0 error is: PSNR over the pixels within 2 px of a true '
      'depth edge (silhouettes and occlusions) and over the other surface '
      'pixels, mean +/- std over scenes (per scene in the JSON).',
      '',
      '| config | A = 0 edges | A = 0 surfaces |',
      '|---|---|---|',
    ]
    for config, summary in with_regions.items():
      lines.append(
        f'| {label(config, summary)} | {_pm(summary, "a0_edge_psnr")} | '
        f'{_pm(summary, "a0_surface_psnr")} |'
      )
  lines += [
    '',
    '| config | scene | steps | train s | A = 0 PSNR | SSIM | defocus PSNR '
    '| SSIM | floor | own A = 0 | CoC 0-2 | CoC 2-6 | CoC 6-12 |',
    '|---|---|---|---|---|---|---|---|---|---|---|---|---|',
  ]
  for config, runs in report['runs'].items():
    for r in runs:
      lines.append(
        f'| {config} | {r["scene"]} | {r["steps"]} | '
        f'{r["train_seconds"]:.0f} | {r["psnr"]:.2f} | {r["ssim"]:.4f} | '
        f'{r["defocus_psnr"]:.2f} | {r["defocus_ssim"]:.4f} | '
        f'{r["floor_psnr"]:.2f} | {r["own_a0_psnr"]:.2f} | '
        f'{r["coc_0_2_psnr"]:.2f} | {r["coc_2_6_psnr"]:.2f} | '
        f'{r["coc_6_12_psnr"]:.2f} |'
      )
  lines += [
    '',
    'floor: the true all-in-focus image scored against the thin-lens '
    "frames; own A = 0: the model's A = 0 render scored against them; "
    'gain: defocus PSNR minus own A = 0; CoC a-b: defocus PSNR over the '
    'pixels whose true circle of confusion is a-b px (6-12 includes '
    'larger). PSNRs in dB.',
    '',
  ]
  return lines


def aperture_sampling_section(report):
  """One composite cone against K averaged sub-aperture cones."""
  lines = ['## One cone against brute-force aperture sampling', '']
  lines += _header(report)
  lines += [
    'Each pixel of the thin-lens ground-truth frames rendered as the mean '
    'of K sub-aperture cones (lens.split_aperture), K = 1 being the plain '
    'composite cone, from the validation runs of benchmarks/unseen_scenes.py; '
    'PSNR / SSIM against the path-traced frames, PSNR per circle-of-'
    "confusion band, render seconds over K = 1's in the same run.",
    '',
    '| config | scene | params | frames | K | PSNR | SSIM | CoC 0-2 | '
    'CoC 2-6 | CoC 6-12 | render s | s / K = 1 |',
    '|---|---|---|---|---|---|---|---|---|---|---|---|',
  ]
  for config, runs in report['runs'].items():
    for r in runs:
      for k, row in r['k'].items():
        lines.append(
          f'| {config} | {r["scene"]} | {r["num_params"]:,} | '
          f'{len(r["frames"])} | {k} | {row["psnr"]:.2f} | '
          f'{row["ssim"]:.4f} | {row["coc_0_2_psnr"]:.2f} | '
          f'{row["coc_2_6_psnr"]:.2f} | {row["coc_6_12_psnr"]:.2f} | '
          f'{row["seconds"]:.0f} | {row["seconds_over_first"]:.1f}x |'
        )
  return lines + ['']


def size_sweep_section(report):
  lines = ['## Model no more than the scene needs: size sweep', '']
  lines += _header(report)
  lines += ['![size sweep](benchmarks/results/size_sweep.png)', '']
  table = sorted(report['table'], key=lambda r: r['num_params'])
  best = max(r['psnr'] for r in table)
  within = [r for r in table if r['psnr'] >= best - 0.5]
  smallest = min(within, key=lambda r: (r['num_params'], r['seconds']))
  # The same comparison at equal training time: each curve read (linearly
  # in time) at the total time of the quickest run.
  curves = {c['run']: c['curve'] for c in report['curves']}
  budget = min(r['seconds'] for r in table)
  at_budget = {
    run: float(
      np.interp(
        budget, [p['seconds'] for p in curve], [p['psnr'] for p in curve]
      )
    )
    for run, curve in curves.items()
  }
  lines += [
    '| run | params | steps | train time (s) | test PSNR (dB) | SSIM | '
    f'below best (dB) | PSNR after {budget:.0f} s |',
    '|---|---|---|---|---|---|---|---|',
  ]
  for r in table:
    lines.append(
      f'| {r["run"]} | {r["num_params"]:,} | {r["steps"]} | '
      f'{r["seconds"]:.0f} | {r["psnr"]:.2f} | {r["ssim"]:.4f} | '
      f'{best - r["psnr"]:.2f} | {at_budget[r["run"]]:.2f} |'
    )
  best_at_budget = max(at_budget, key=at_budget.get)
  # The same rule at equal time: ties in size go to the quicker run.
  within_at_budget = [
    r for r in table if at_budget[r['run']] >= at_budget[best_at_budget] - 0.5
  ]
  smallest_at_budget = min(
    within_at_budget, key=lambda r: (r['num_params'], r['seconds'])
  )
  lines += [
    '',
    f'At equal steps the best is {best:.2f} dB and the smallest model within '
    f'0.5 dB of it is **{smallest["run"]}** ({smallest["num_params"]:,} '
    f'params, {smallest["psnr"]:.2f} dB). At equal training time '
    f'({budget:.0f} s) the best is **{best_at_budget}** '
    f'({at_budget[best_at_budget]:.2f} dB) and the smallest within 0.5 dB of '
    f'it is **{smallest_at_budget["run"]}** '
    f'({smallest_at_budget["num_params"]:,} params, '
    f'{at_budget[smallest_at_budget["run"]]:.2f} dB).',
  ]
  return lines + ['']


def price_section(report):
  lines = ['## The price of defocus at A = 0', ''] + _header(report)
  lines += [
    '| method | params | steps | seeds | test PSNR at A = 0 (mean) | std | '
    'SSIM (mean) | defocus PSNR, seed 0 | train time (s, mean) |',
    '|---|---|---|---|---|---|---|---|---|',
  ]
  for name, r in report['methods'].items():
    seeds = ','.join(str(x) for x in r['seeds'])
    lines.append(
      f'| {name} | {r["num_params"]:,} | {r["steps"]} | {seeds} | '
      f'{r["psnr_mean"]:.2f} | {r["psnr_std"]:.2f} | {r["ssim_mean"]:.4f} | '
      f'{r["defocus_psnr_seed0"]:.2f} | {r["seconds_mean"]:.0f} |'
    )
  lines += [
    '',
    '| method | price at A = 0 (dB, mip-NeRF minus it) | standard error | '
    'defocus gain over mip-NeRF (dB) |',
    '|---|---|---|---|',
  ]
  for name, r in report['prices'].items():
    lines.append(
      f'| {name} | {r["price_db"]:+.2f} | {r["stderr_db"]:.2f} | '
      f'{r["defocus_gain_db"]:+.2f} |'
    )
  return lines + ['']


def defocused_training_section(report, stem):
  scene = report['scene']
  eval_from = scene.get('eval_from', 'data/demo_blender')
  title = '## Training from defocused photos'
  if stem != 'defocused_training':
    of = '' if eval_from == 'data/demo_blender' else f'{eval_from}, '
    title += f' ({of}{scene["max_train_coc_px"]:g} px variant)'
    if of and not stem.endswith('_coc20'):
      # Several reports of one scene: name the file.
      title = title[:-1] + f'; {stem})'
  lines = [title, ''] + _header(report)
  for note in report.get('notes', []):
    lines += [f'Note: {note}', '']
  data_dir = scene.get('data_dir', 'data/demo_blender_defocused')
  if not data_dir.startswith('data/'):
    command = scene.get('make_command') or (
      'python tools/make_scene.py --layout blender --train_lens random '
      f'--max_train_coc_px {scene["max_train_coc_px"]:g} '
      f'--eval_from data/demo_blender --out_dir {data_dir}'
    )
    lines += [
      f'The photos ({data_dir}) are not shipped; make them with '
      f'`{command}` (Blender venv, see README).',
      '',
    ]
  lines.append(
    f'Config: {report.get("base_gin", "gin_configs/demo_ipe.gin")} '
    '(the run names add the settings below).'
  )
  lines.append('')
  lines += [
    f'{scene["train_views"]} training views, each through its own thin lens '
    f'(apertures {scene["aperture_range"][0]:.3f} to '
    f'{scene["aperture_range"][1]:.3f}, largest circle of confusion per view '
    f'up to {scene["max_train_coc_px"]:g} px); the same all-in-focus test '
    'views and defocus ground truth for every run. Train time is each '
    "run's own wall clock on the CPU devices shown; some runs shared the "
    'machine with other jobs, so read times as rough costs only.',
    '',
    f'![defocused training](benchmarks/results/{stem}.png)',
    '',
    '| run | training photos | settings | params | steps | devices | '
    'train time (s) | test PSNR at A = 0 | SSIM | defocus PSNR | '
    'defocus SSIM |',
    '|---|---|---|---|---|---|---|---|---|---|---|',
  ]
  for r in report['results']:
    settings = '; '.join(r.get('settings', [])) or '-'
    lines.append(
      f'| {r["run"]} | {r["data_dir"]} | {settings} | {r["num_params"]:,} | '
      f'{r["steps"]} | {r.get("devices") or "-"} | {r["seconds"]:.0f} | '
      f'{r["psnr"]:.2f} | '
      f'{r["ssim"]:.4f} | {r["defocus_psnr"]:.2f} | '
      f'{r["defocus_ssim"]:.4f} |'
    )
  lines.append('')
  for key, value in report['gaps'].items():
    lines.append(f'- {key}: {value:+.2f} dB')
  learned = [r for r in report['results'] if r.get('learned_focus')]
  if learned:
    lines += [
      '',
      'Learned focus distances (Config.learn_focus) against the recorded '
      'ones; the blur error is the circle of confusion the learned focus '
      "leaves on the image's true focal plane, f A |1/l - 1/l_true| pixels:",
      '',
      '| run | images | start l | mean rel. error (start) | median rel. '
      'error | mean blur error px (start) |',
      '|---|---|---|---|---|---|',
    ]
    for r in learned:
      f = r['learned_focus']
      lines.append(
        f'| {r["run"]} | {f["num_compared"]} | '
        f'{f["initial_focus_distance"]:.3f} | {f["mean_rel_error"]:.3f} '
        f'({f["initial_mean_rel_error"]:.3f}) | {f["median_rel_error"]:.3f} '
        f'| {f["mean_coc_error_px"]:.2f} ({f["initial_mean_coc_error_px"]:.2f})'
        ' |'
      )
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
      'box-downsampled ground truth (4 test views). pe: NeRF, ipe: mip-NeRF, '
      'nerfocus: P-training from scratch, nerfocus_from_pe: P-training '
      "started from the pe run's parameters (Config.init_from; steps M + N: "
      'M of the pe run, then N).',
      '',
      '| model | steps | '
      + ' | '.join(f'1/{f}' for f in report['aliasing']['ipe'])
      + ' |',
      '|---|---|' + '---|' * len(report['aliasing']['ipe']),
    ]
    steps = report.get('aliasing_steps', {})
    for name, values in report['aliasing'].items():
      lines.append(
        f'| {name} | {steps.get(name, "-")} | '
        + ' | '.join(f'{v:.2f}' for v in values.values())
        + ' |'
      )
  return lines + ['']


def main():
  lines = [
    '# Benchmarks',
    '',
    'Generated by `python benchmarks/make_report.py` from the JSON files in',
    '`benchmarks/results/`; each section names the command and machine that',
    'produced it. "N cpu device(s)" in a machine line is the number of',
    'host devices the CPU was split into (train.py now splits a 2+-core CPU',
    'into 2 by default, Config.cpu_devices); to rerun a section with the same',
    'count, prefix its command with',
    '`XLA_FLAGS=--xla_force_host_platform_device_count=N`.',
    '',
  ]
  for name in sorted(os.listdir(common.RESULTS)):
    if name.startswith('unseen_scenes') and name.endswith('.json'):
      stem = name[: -len('.json')]
      lines += unseen_section(_load(stem), stem)
  report = _load('step_speed')
  if report:
    lines += step_speed_section(report)
  report = _load('grid_speed')
  if report:
    lines += grid_speed_section(report)
  for name in sorted(os.listdir(common.RESULTS)):
    if name.startswith('grid_speed_interleaved') and name.endswith('.json'):
      stem = name[: -len('.json')]
      lines += grid_speed_interleaved_section(_load(stem), stem)
  for name in sorted(os.listdir(common.RESULTS)):
    if name.startswith('speed_accuracy') and name.endswith('.json'):
      stem = name[: -len('.json')]
      lines += speed_accuracy_section(_load(stem), stem)
  report = _load('size_sweep')
  if report:
    lines += size_sweep_section(report)
  report = _load('price_of_defocus')
  if report:
    lines += price_section(report)
  for name in sorted(os.listdir(common.RESULTS)):
    if name.startswith('defocused_training') and name.endswith('.json'):
      stem = name[: -len('.json')]
      lines += defocused_training_section(_load(stem), stem)
  report = _load('defocus_accuracy')
  if report:
    lines += defocus_section(report)
  report = _load('aperture_sampling')
  if report:
    lines += aperture_sampling_section(report)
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
