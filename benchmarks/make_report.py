"""Writes BENCHMARKS.md from the JSON results in benchmarks/results/.

  python benchmarks/make_report.py

Every table is generated from the measurements; nothing is typed by hand.
SECTIONS lists the report's sections in order: each names its title, the
results files it renders (a glob under benchmarks/results/, one
<benchmark>/ folder each) and the function that renders one file. Results
recorded under config or run names that have since changed are shown under
today's names by RENAMED, the one table of those renames; the files
themselves stay as measured.
"""

from collections.abc import Callable
import dataclasses
import glob
import json
import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

# Names in results files -> today's names (common.CONFIGS, the scripts' run
# names), by the file's stem; '*' holds the renames that mean the same in
# every file. A name's meaning at the time is in each file's notes.
RENAMED = {
  '*': {
    # P-training off ('nop'), at another config's steps ('eq', --steps_as)
    # or at the default's sharp steps only (--steps_frac=0.7).
    'default_nop': 'default_no_ptraining',
    'default_nop_eq': 'default_no_ptraining_equal_steps',
    'default_nop_sharp': 'default_no_ptraining_sharp_steps',
    'grid_means_nop_eq': 'default_no_ptraining_equal_steps',
    'grid_wide_nop_eq': 'default_no_ptraining_grid_wide_steps',
    'grid_cross': 'grid_cross_section',
    'grid_wide_cross': 'grid_wide_cross_section',
    'grid_ms': 'grid_multisample',
    'grid_ms_nop': 'grid_multisample_no_ptraining',
    'ipe_w128': 'ipe_width128',
    # benchmarks/defocused_training.py's runs.
    'lens_aware_sub4': 'lens_aware_4subapertures',
    'lens_aware_sub4_b64': 'lens_aware_4subapertures_batch64',
    'lens_aware_sub4_b128': 'lens_aware_4subapertures_batch128',
    'lens_aware_b64': 'lens_aware_batch64',
    'lens_aware_b1024': 'lens_aware_batch1024',
    'lens_aware_learned_focus_lr3': 'lens_aware_learned_focus_lr_mult3',
    'lens_aware_learned_focus_lr30': 'lens_aware_learned_focus_lr_mult30',
    'lens_aware_nop': 'lens_aware_no_ptraining',
    'pinhole_nop': 'pinhole_no_ptraining',
    'all_in_focus_b1024': 'all_in_focus_batch1024',
  },
  # grid_means ran with the table-size rule before 2026-12-16, which gives
  # object scenes today's table: here it also has forward scenes.
  'unseen_scenes': {
    'grid_means': 'default_old_table_rule',
    'grid_means_nop': 'default_no_ptraining_old_table_rule',
  },
  'unseen_scenes_900': {
    'grid_means': 'default',
    'grid_means_nop': 'default_no_ptraining',
  },
  'aperture_sampling': {'grid_means': 'default'},
  'step_speed': {'demo': 'ipe'},
  'grid_speed': {
    'grid': 'grid_multisample',
    'grid_k1': 'default',
    'grid_k6_both': 'grid_multisample_both_passes',
  },
  'grid_speed_interleaved': {
    'grid': 'grid_multisample',
    'grid_nop': 'grid_multisample_no_ptraining',
  },
  'grid_speed_interleaved_wide': {'grid': 'grid_multisample'},
  # 'nerfocus' was the IPE MLP with P-training; size 'demo' its own size.
  **{
    stem: {
      'nerfocus': 'ipe',
      'nerfocus_anneal': 'ipe_anneal',
      'demo': 'as_configured',
    }
    for stem in ('speed_accuracy', 'size_sweep', 'price_of_defocus')
  },
  'stability': {
    'pe': 'nerf',
    'ipe': 'mipnerf',
    'nerfocus': 'ipe',
    'nerfocus_from_pe': 'ipe_from_nerf',
  },
}


class Names:
  """Today's name of each name in one results file, and which were renamed."""

  def __init__(self, stem: str):
    self.renamed = {**RENAMED['*'], **RENAMED.get(stem, {})}
    self.used = {}

  def __call__(self, name: str) -> str:
    """Today's name of name (itself if unchanged)."""
    new = self.renamed.get(name, name)
    if new != name:
      self.used[name] = new
    return new

  def text(self, text: str) -> str:
    """Prose (a note) with the names in it renamed.

    A name inside a path, a gin file name or a command's --flag=value is
    left as recorded.
    """
    if not self.renamed:
      return text
    alternatives = '|'.join(
      map(re.escape, sorted(self.renamed, key=len, reverse=True))
    )
    pattern = re.compile(
      rf"(?<![\w/=,.+-])({alternatives})(?![\w=]|\.gin)('(?=\s))?"
    )

    def rename(match):
      old, quote = match.group(1), match.group(2)
      new = self(old)
      opened = text[match.start() - 1 : match.start()] == "'"
      if quote and not opened and old.endswith('s') and not new.endswith('s'):
        return new + "'s"  # The possessive: grid_means' -> default's.
      return new + (quote or '')

    return pattern.sub(rename, text)

  def legend(self) -> list[str]:
    """A line naming the renames this file's section used."""
    if not self.used:
      return []
    pairs = ', '.join(
      f'{old} -> {new}' for old, new in sorted(self.used.items())
    )
    return [
      f'Renamed since these results were recorded: {pairs} (the commands '
      'are as they ran).',
      '',
    ]


@dataclasses.dataclass(frozen=True)
class Result:
  """One results file as a section sees it."""

  stem: str  # The file's name without .json.
  folder: str  # Its folder, relative to the repository.
  names: Names

  def figure(self, name: str) -> str:
    """The repository path of a figure beside the results file."""
    return f'{self.folder}/{name}'


def _load(path):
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


def _notes(report, result):
  lines = []
  for note in report.get('notes', []):
    lines += [f'Note: {result.names.text(note)}', '']
  return lines


def _lpips(value, digits=4):
  """An LPIPS value, or '-' where it was not scored (older results)."""
  if value is None or not np.isfinite(value):
    return '-'
  return f'{value:.{digits}f}'


def step_speed_section(report, result):
  lines = [
    '| config | params | batch | samples | step / MLP fwd+bwd | train rays/s '
    '| render rays/s |',
    '|---|---|---|---|---|---|---|',
  ]
  for r in report['results']:
    lines.append(
      f'| {result.names(r["config"])} | {r["num_params"]:,} | '
      f'{r["batch_size"]} | {"+".join(str(n) for n in r["num_samples"])} | '
      f'{r["step_over_mlp"]:.2f}x | {r["train_rays_per_s"]:,.0f} | '
      f'{r["render_rays_per_s"]:,.0f} |'
    )
  return lines + ['']


def step_profile_section(report, result):
  """Where the train step's time goes, by part, per config."""
  lines = []
  for r in report['results']:
    lines += [
      f'{result.names(r["config"])} on `{r["data_dir"]}` '
      f'({r["num_params"]:,} params, batch {r["batch_size"]}, samples '
      f'{"+".join(str(n) for n in r["num_samples"])}, {r["devices"]} '
      f'device(s)): {r["step_s"] * 1e3:.1f} ms per step.',
      '',
      '| part | forward ms | backward ms | share |',
      '|---|---|---|---|',
    ]
    for part, p in r['parts'].items():
      lines.append(
        f'| {part} | {p["forward_s"] * 1e3:.1f} | '
        f'{p["backward_s"] * 1e3:.1f} | {p["share"]:.0%} |'
      )
    lines.append('')
  return lines


def grid_sizing_section(report, result):
  """The sizing rule's finest resolution and table at several image sizes."""
  del result
  lines = [
    '| scene | image | cells per pixel (rule) | finest resolution | cells '
    'per finest pixel | table |',
    '|---|---|---|---|---|---|',
  ]
  for r in report['rows']:
    rule = r['cells_per_pixel'] or 'one per mean spacing'
    lines.append(
      f'| {r["layout"]} | {r["width"]} x {r["height"]} | {rule} | '
      f'{r["max_resolution"]} | {r["cells_per_finest_pixel"]:.2f} | '
      f'2^{r["log2_table_size"]} |'
    )
  return lines + ['']


def grid_speed_section(report, result):
  """The grid field's step against its own forward+backward, beside IPE."""
  lines = [
    '| config | params | batch | step / field fwd+bwd | train rays/s | '
    'x IPE | render rays/s |',
    '|---|---|---|---|---|---|---|',
  ]
  for r in report['results']:
    lines.append(
      f'| {result.names(r["config"])} | {r["num_params"]:,} | '
      f'{r["batch_size"]} | {r["step_over_field"]:.2f}x | '
      f'{r["train_rays_per_s"]:,.0f} | {r["train_rays_over_ipe"]:.2f} | '
      f'{r["render_rays_per_s"]:,.0f} |'
    )
  return lines + ['']


def grid_speed_interleaved_section(report, result):
  """Train steps of several configs timed in alternating rounds."""
  first = result.names(report['results'][0]['config'])
  lines = [
    f'| config | params | step ms (wall) | CPU s / cores | x {first} (wall) | '
    f'x {first} (CPU) |',
    '|---|---|---|---|---|---|',
  ]
  for r in report['results']:
    lines.append(
      f'| {result.names(r["config"])} | {r["num_params"]:,} | '
      f'{r["step_s"] * 1000:.1f} | {r["cpu_step_s"]:.3f} | '
      f'{r["step_over_first"]:.2f} | {r["cpu_step_over_first"]:.2f} |'
    )
  rounds = len(report['results'][0]['step_s_per_round'])
  lines += [
    '',
    f'Medians over {rounds} rounds; a ratio is the median of the per-round '
    'ratios, so load that changes between rounds cancels.',
    '',
  ]
  return lines


def trimip_cost_section(report, result):
  """What a tri-plane mipmap read costs against the hash grid's, per step."""
  del result
  shapes = report['shapes']
  lines = [
    f'Scene `{report["scene"]}`; {shapes["batch"]} rays x '
    f'{shapes["fine_samples"]} fine samples x {shapes["multisamples"]} '
    f'multisamples; planes of {report["features"]} features; medians over '
    f'{report["rounds"]} rounds of {report["repeats"]} calls.',
    '',
    '| what | params | ms | x the default step | estimated step with it (ms) |',
    '|---|---|---|---|---|',
  ]
  estimate = report['trimip_step_ms_estimate']
  for name, row in report['timings'].items():
    est = f'{estimate[name]:.1f}' if name in estimate else '-'
    lines.append(
      f'| {name} | {row["params"]:,} | {row["ms"]:.1f} | '
      f'{row["over_default_step"]:.2f} | {est} |'
    )
  lines += [
    '',
    'hash_grid and trimip_R: value_and_grad of the encoding alone plus an '
    "Adam update of its parameters; the estimate is the default's step "
    'with its grid read swapped for the tri-plane one.',
    '',
  ]
  return lines


def speed_against_section(report, result):
  """This checkout's train steps against an older commit's, in rounds."""
  base = report['baseline']
  lines = [
    f'Baseline: commit {base["commit"]}, config `{base["config"]}`; this: '
    f'commit {report["commit"]}, on `{report["data_dir"]}`.',
    '',
    '| config | params | samples | step ms (wall) | baseline ms | speed-up '
    '(wall) | speed-up (CPU) | per round (wall) |',
    '|---|---|---|---|---|---|---|---|',
  ]
  for r in report['results']:
    rounds = ', '.join(f'{x:.2f}' for x in r['speedup_per_round'])
    samples = '+'.join(str(n) for n in r['num_samples'] or ())
    lines.append(
      f'| {result.names(r["config"])} | {r["num_params"]:,} | {samples} | '
      f'{r["step_s"] * 1e3:.1f} | {r["baseline_step_s"] * 1e3:.1f} | '
      f'{r["speedup"]:.2f}x | {r["cpu_speedup"]:.2f}x | {rounds} |'
    )
  lines += [
    '',
    'A round runs the baseline checkout, then this one; a speed-up is the '
    'median of the per-round ratios.',
    '',
  ]
  return lines


def _run_name(row, names):
  """A staged run's name (common.seed_run_name), its parts renamed."""
  config = row.get('config', row.get('method'))
  return common.seed_run_name(names(config), names(row['size']), row['seed'])


def _config_size(key, names):
  config, size = key.split('/')
  return f'{names(config)}/{names(size)}'


def speed_accuracy_section(report, result):
  lines = [f'![speed and accuracy]({result.figure(result.stem)}.png)', '']
  lines += [
    '| run | params | steps | train time (s) | test PSNR (dB) | SSIM |',
    '|---|---|---|---|---|---|',
  ]
  for r in report['table']:
    lines.append(
      f'| {_run_name(r, result.names)} | {r["num_params"]:,} | {r["steps"]} | '
      f'{r["seconds"]:.0f} | {r["psnr"]:.2f} | {r["ssim"]:.4f} |'
    )
  lines += [
    '',
    '| config/size | mean PSNR | std over seeds | seeds |',
    '|---|---|---|---|',
  ]
  for key, v in report['seed_spread'].items():
    lines.append(
      f'| {_config_size(key, result.names)} | {v["mean"]:.2f} | '
      f'{v["std"]:.2f} | {v["seeds"]} |'
    )
  return lines + ['']


def _pm(summary, key, digits=2):
  v = summary.get(key)
  if v is None or not np.isfinite(v['mean']):
    return '-'  # Not in older results (LPIPS, say).
  return f'{v["mean"]:.{digits}f} +/- {v["std"]:.{digits}f}'


def _borrowed_steps(report, names=lambda name: name) -> list[str]:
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
    others = ', '.join(sorted(names(s) for s in sources))
    text = f'{names(config)}: the steps of {others}'
    if fracs != {1.0}:
      text += ' x ' + ', '.join(f'{f:g}' for f in sorted(fracs))
    out.append(text)
  return out


def _summary_row(label: str, summary: dict) -> str:
  """One config's row of mean +/- std over scenes (the summary columns)."""
  return (
    f'| {label} | {summary["num_params"]["mean"]:,.0f} | '
    f'{_pm(summary, "psnr")} | {_pm(summary, "ssim", 3)} | '
    f'{_pm(summary, "lpips", 4)} | {_pm(summary, "defocus_psnr")} | '
    f'{_pm(summary, "defocus_ssim", 3)} | '
    f'{_pm(summary, "defocus_lpips", 4)} | {_pm(summary, "floor_psnr")} | '
    f'{_pm(summary, "own_a0_psnr")} | {_pm(summary, "defocus_gain_db")} | '
    f'{_pm(summary, "coc_0_2_psnr")} | {_pm(summary, "coc_2_6_psnr")} | '
    f'{_pm(summary, "coc_6_12_psnr")} |'
  )


def _split_tables(report: dict, names) -> list[str]:
  """The means over each split of the validation set ('tune', 'test')."""
  splits = report.get('split_summary', {})
  lines = []
  for split in ('tune', 'tune_sound', 'test', 'test_sound'):
    rows = {c: by[split] for c, by in splits.items() if split in by}
    if not rows:
      continue
    scenes = sorted({s for summary in rows.values() for s in summary['scenes']})
    which = f'the **{split}** scenes'
    if split.endswith('_sound'):
      which = (
        f'the **{split[: -len("_sound")]}** scenes without the defective '
        'ones (splits.json `defects`)'
      )
    lines += [
      '',
      f'Mean +/- std over {which} ({", ".join(scenes)}):',
      '',
      '| config | params | A = 0 PSNR | A = 0 SSIM | A = 0 LPIPS | defocus '
      'PSNR | defocus SSIM | defocus LPIPS | floor | own A = 0 | gain | '
      'CoC 0-2 | CoC 2-6 | CoC 6-12 |',
      '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    lines += [_summary_row(names(c), summary) for c, summary in rows.items()]
  return lines


def unseen_section(report, result):
  """The validation set of unseen scenes: per scene and mean +/- std."""
  names = result.names
  borrowed = _borrowed_steps(report, names)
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
  lines = [budget + 'scenes: ' + ', '.join(report['scenes']) + '.', '']
  if report.get('missing_scenes'):
    lines += ['Missing scenes: ' + ', '.join(report['missing_scenes']), '']
  lines += _notes(report, result)
  lines += [f'![unseen scenes]({result.figure(result.stem)}.png)', '']
  lines += [
    '| config | params | A = 0 PSNR | A = 0 SSIM | A = 0 LPIPS | defocus '
    'PSNR | defocus SSIM | defocus LPIPS | floor | own A = 0 | gain | '
    'CoC 0-2 | CoC 2-6 | CoC 6-12 |',
    '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|',
  ]
  scene_sets = {tuple(v.get('scenes', ())) for v in report['summary'].values()}

  def label(config, summary):
    # Configs measured on different scenes say which, so no mean is read
    # as another's.
    if len(scene_sets) > 1 and summary.get('scenes'):
      return (
        f'{names(config)} (mean +/- std over {", ".join(summary["scenes"])})'
      )
    return f'{names(config)} (mean +/- std)'

  for config, summary in report['summary'].items():
    lines.append(_summary_row(label(config, summary), summary))
  lines += _split_tables(report, names)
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
    '| config | scene | steps | train s | A = 0 PSNR | SSIM | LPIPS | '
    'defocus PSNR | SSIM | LPIPS | floor | own A = 0 | CoC 0-2 | CoC 2-6 | '
    'CoC 6-12 |',
    '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|',
  ]
  for config, runs in report['runs'].items():
    for r in runs:
      lines.append(
        f'| {names(config)} | {r["scene"]} | {r["steps"]} | '
        f'{r["train_seconds"]:.0f} | {r["psnr"]:.2f} | {r["ssim"]:.4f} | '
        f'{_lpips(r.get("lpips"))} | {r["defocus_psnr"]:.2f} | '
        f'{r["defocus_ssim"]:.4f} | {_lpips(r.get("defocus_lpips"))} | '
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
    'larger). PSNRs in dB. ' + LPIPS_NOTE,
    '',
  ]
  return lines


LPIPS_NOTE = (
  "LPIPS: eval.py's (v0.1, AlexNet), lower is better; '-': not scored "
  '(results from before eval.py scored it).'
)


def aperture_sampling_section(report, result):
  """One composite cone against K averaged sub-aperture cones."""
  lines = [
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
          f'| {result.names(config)} | {r["scene"]} | {r["num_params"]:,} | '
          f'{len(r["frames"])} | {k} | {row["psnr"]:.2f} | '
          f'{row["ssim"]:.4f} | {row["coc_0_2_psnr"]:.2f} | '
          f'{row["coc_2_6_psnr"]:.2f} | {row["coc_6_12_psnr"]:.2f} | '
          f'{row["seconds"]:.0f} | {row["seconds_over_first"]:.1f}x |'
        )
  return lines + ['']


def size_sweep_section(report, result):
  names = result.names
  lines = [f'![size sweep]({result.figure(result.stem)}.png)', '']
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
  shown = {r['run']: _run_name(r, names) for r in table}
  lines += [
    '| run | params | steps | train time (s) | test PSNR (dB) | SSIM | '
    f'below best (dB) | PSNR after {budget:.0f} s |',
    '|---|---|---|---|---|---|---|---|',
  ]
  for r in table:
    lines.append(
      f'| {shown[r["run"]]} | {r["num_params"]:,} | {r["steps"]} | '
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
    f'0.5 dB of it is **{shown[smallest["run"]]}** '
    f'({smallest["num_params"]:,} params, {smallest["psnr"]:.2f} dB). At '
    f'equal training time ({budget:.0f} s) the best is '
    f'**{shown[best_at_budget]}** ({at_budget[best_at_budget]:.2f} dB) and '
    'the smallest within 0.5 dB of it is '
    f'**{shown[smallest_at_budget["run"]]}** '
    f'({smallest_at_budget["num_params"]:,} params, '
    f'{at_budget[smallest_at_budget["run"]]:.2f} dB).',
  ]
  return lines + ['']


def price_section(report, result):
  lines = [
    '| config | params | steps | seeds | test PSNR at A = 0 (mean) | std | '
    'SSIM (mean) | defocus PSNR, seed 0 | train time (s, mean) |',
    '|---|---|---|---|---|---|---|---|---|',
  ]
  for name, r in report['methods'].items():
    seeds = ','.join(str(x) for x in r['seeds'])
    lines.append(
      f'| {result.names(name)} | {r["num_params"]:,} | {r["steps"]} | '
      f'{seeds} | {r["psnr_mean"]:.2f} | {r["psnr_std"]:.2f} | '
      f'{r["ssim_mean"]:.4f} | {r["defocus_psnr_seed0"]:.2f} | '
      f'{r["seconds_mean"]:.0f} |'
    )
  lines += [
    '',
    '| config | price at A = 0 (dB, mip-NeRF minus it) | standard error | '
    'defocus gain over mip-NeRF (dB) |',
    '|---|---|---|---|',
  ]
  for name, r in report['prices'].items():
    lines.append(
      f'| {result.names(name)} | {r["price_db"]:+.2f} | '
      f'{r["stderr_db"]:.2f} | {r["defocus_gain_db"]:+.2f} |'
    )
  return lines + ['']


def defocused_training_title(report, stem):
  scene = report['scene']
  eval_from = scene.get('eval_from', 'data/demo_blender')
  title = 'Training from defocused photos'
  if stem != 'defocused_training':
    of = '' if eval_from == 'data/demo_blender' else f'{eval_from}, '
    title += f' ({of}{scene["max_train_coc_px"]:g} px variant)'
    if of and not stem.endswith('_coc20'):
      # Several reports of one scene: name the file.
      title = title[:-1] + f'; {stem})'
  return title


def _gap_name(key, names):
  """'A_minus_B_db' with A and B renamed."""
  first, second = key[: -len('_db')].split('_minus_')
  return f'{names(first)}_minus_{names(second)}_db'


def _config_line(report):
  """Which config the runs start from, as the report recorded it."""
  if 'config' in report:
    files = ' + '.join(report['gin_configs'] + report.get('gin_bindings', []))
    return f'{report["config"]}, {files}'
  return report.get('base_gin', 'gin_configs/demo_ipe.gin')


def defocused_training_section(report, result):
  names = result.names
  scene = report['scene']
  lines = _notes(report, result)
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
    f'Config: {_config_line(report)} (the run names add the settings below).'
  )
  lines.append('')
  lines += [
    f'{scene["train_views"]} training views, each through its own thin lens '
    f'(apertures {scene["aperture_range"][0]:.3f} to '
    f'{scene["aperture_range"][1]:.3f}, largest circle of confusion per view '
    f'up to {scene["max_train_coc_px"]:g} px); the same all-in-focus test '
    'views and defocus ground truth for every run. Train time is each '
    "run's own wall clock on the CPU devices shown; some runs shared the "
    'machine with other jobs, so read times as rough costs only. ' + LPIPS_NOTE,
    '',
    f'![defocused training]({result.figure(result.stem)}.png)',
    '',
    '| run | training photos | settings | params | steps | devices | '
    'train time (s) | test PSNR at A = 0 | SSIM | LPIPS | defocus PSNR | '
    'defocus SSIM | defocus LPIPS |',
    '|---|---|---|---|---|---|---|---|---|---|---|---|---|',
  ]
  for r in report['results']:
    settings = '; '.join(r.get('settings', [])) or '-'
    lines.append(
      f'| {names(r["run"])} | {r["data_dir"]} | {settings} | '
      f'{r["num_params"]:,} | {r["steps"]} | {r.get("devices") or "-"} | '
      f'{r["seconds"]:.0f} | {r["psnr"]:.2f} | {r["ssim"]:.4f} | '
      f'{_lpips(r.get("lpips"))} | {r["defocus_psnr"]:.2f} | '
      f'{r["defocus_ssim"]:.4f} | {_lpips(r.get("defocus_lpips"))} |'
    )
  lines.append('')
  for key, value in report['gaps'].items():
    shown = _gap_name(key, names) if '_minus_' in key else key
    lines.append(f'- {shown}: {value:+.2f} dB')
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
        f'| {names(r["run"])} | {f["num_compared"]} | '
        f'{f["initial_focus_distance"]:.3f} | {f["mean_rel_error"]:.3f} '
        f'({f["initial_mean_rel_error"]:.3f}) | {f["median_rel_error"]:.3f} '
        f'| {f["mean_coc_error_px"]:.2f} ({f["initial_mean_coc_error_px"]:.2f})'
        ' |'
      )
  return lines + ['']


def defocus_section(report, result):
  lines = [
    f'![grid]({result.figure("defocus_grid.png")})',
    '',
    f'![speed]({result.figure("defocus_speed_accuracy.png")})',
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


def multidevice_section(report, _result):
  lines = [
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


def stability_section(report, result):
  names = result.names
  lines = [
    f'![closed forms]({result.figure("stability_closed_form.png")})',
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
      f'![aperture]({result.figure("stability_aperture.png")})',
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
    factors = next(iter(report['aliasing'].values()))
    lines += [
      '',
      'Aliasing: test PSNR at 1/f resolution against box-downsampled ground '
      'truth (4 test views). nerf: NeRF (positional encoding), mipnerf: '
      'mip-NeRF (the IPE MLP without P-training), ipe (or the config '
      'stability.py --config named): P-training from scratch, ipe_from_nerf: '
      "the same started from the nerf run's parameters (Config.init_from; "
      'steps M + N: M of the nerf run, then N).',
      '',
      '| model | steps | ' + ' | '.join(f'1/{f}' for f in factors) + ' |',
      '|---|---|' + '---|' * len(factors),
    ]
    steps = report.get('aliasing_steps', {})
    for name, values in report['aliasing'].items():
      lines.append(
        f'| {names(name)} | {steps.get(name, "-")} | '
        + ' | '.join(f'{v:.2f}' for v in values.values())
        + ' |'
      )
  return lines + ['']


def exposure_section(report, result):
  """Training on photos of varying exposure, with and without corrections."""
  lines = _notes(report, result) + [
    '| run | scene | params (+ corrections) | A = 0 PSNR | SSIM | LPIPS | '
    'colour-fitted PSNR | thin-lens PSNR | SSIM | LPIPS | colour-fitted '
    'PSNR |',
    '|---|---|---|---|---|---|---|---|---|---|---|',
  ]
  for r in report['results']:
    a0, lens = r['a0'], r['defocus']
    lines.append(
      f'| {r["name"]} | `{r["data_dir"]}` | {r["num_params_model"]:,} '
      f'(+ {r["num_params_corrections"]}) | {a0["psnr"]:.2f} | '
      f'{a0["ssim"]:.4f} | {_lpips(a0.get("lpips"))} | '
      f'{a0["psnr_colour_fit"]:.2f} | {lens["psnr"]:.2f} | '
      f'{lens["ssim"]:.4f} | {_lpips(lens.get("lpips"))} | '
      f'{lens["psnr_colour_fit"]:.2f} |'
    )
  return lines + ['']


def recovered_poses_section(report, result):
  """Training on structure-from-motion poses against the true ones."""
  sfm, err, focal = report['sfm'], report['pose_errors'], report['focal_px']
  lines = _notes(report, result) + [
    f'Scene `{report["scene"]}`, {report["steps"]} steps per run. '
    f'Structure from motion: {sfm["registered"]} of {sfm["total"]} photos '
    f'registered, {sfm["num_points"]:,} points, '
    f'{sfm["reprojection_error_px"]:.2f} px mean reprojection error; after '
    f'the alignment, rotation {err["rotation_deg_max"]:.2f} deg max '
    f'({err["rotation_deg_mean"]:.2f} mean), centres '
    f'{err["centre_percent_max"]:.1f} % of the scene radius max '
    f'({err["centre_percent_mean"]:.1f} mean); focal {focal["recovered"]:.1f}'
    f' px recovered against {focal["true"]:.1f} true.',
    '',
    '| run | configs | A = 0 PSNR | SSIM | LPIPS | train CPU s |',
    '|---|---|---|---|---|---|',
  ]
  for name, r in report['runs'].items():
    configs = ', '.join(f'`{c}`' for c in r['gin_configs'])
    lines.append(
      f'| {name} | {configs} | {r["psnr"]:.2f} | {r["ssim"]:.4f} | '
      f'{_lpips(r.get("lpips"))} | {r["train_cpu_seconds"]:.0f} |'
    )
  return lines + ['']


def published_poses_section(report, result):
  """Structure from motion on real photos against their published poses."""
  sfm, pub = report['sfm'], report['intrinsics']['published']
  rec = report['intrinsics']['recovered']
  lines = _notes(report, result) + [
    f'Photos `{report["photos"]}` ({sfm["total"]}; the published file names '
    f'{sfm["published_frames"]}): {sfm["registered"]} registered, '
    f'{sfm["num_points"]:,} points, {sfm["reprojection_error_px"]:.2f} px '
    f'mean reprojection error, {sfm["camera_model"]} camera. Focal '
    f'{rec["fl_x"]:.1f} / {rec["fl_y"]:.1f} px recovered against '
    f'{pub.get("fl_x", float("nan")):.1f} / {pub.get("fl_y", float("nan")):.1f}'
    ' published.',
    '',
    '| comparison | photos | rotation max (deg) | rotation mean (deg) | '
    'centre max (% of spread) | centre mean (%) |',
    '|---|---|---|---|---|---|',
  ]
  rows = [('after the Umeyama alignment', report['pose_differences'])]
  if 'pose_differences_same_principal_point' in report:
    rows.append(
      (
        "and each camera turned by the principal points' difference "
        f'({report["principal_point_turn_deg"]:.2f} deg)',
        report['pose_differences_same_principal_point'],
      )
    )
  for what, d in rows:
    lines.append(
      f'| {what} | {d["photos"]} | {d["rotation_deg_max"]:.3f} | '
      f'{d["rotation_deg_mean"]:.3f} | {d["centre_percent_max"]:.2f} | '
      f'{d["centre_percent_mean"]:.2f} |'
    )
  return lines + ['']


def viewer_latency_section(report, result):
  """The viewer's preview and full-image times per config."""
  lines = _notes(report, result) + [
    f'Scene `{report["data_dir"]}`; medians over the focus changes.',
    '',
    '| config | params | preview after a change (s) | preview px | '
    'full image (s) | full image px | peak RSS (MiB) |',
    '|---|---|---|---|---|---|---|',
  ]
  for name, r in report['results'].items():
    lines.append(
      f'| {result.names(name)} | {r["num_params"]:,} | '
      f'{r["preview_after_change_s"]:.3f} | {r["preview_height_px"]} | '
      f'{r["full_image_s"]:.2f} | {r["full_image_height_px"]} | '
      f'{r["peak_rss_mib"]:.0f} |'
    )
  return lines + ['']


@dataclasses.dataclass(frozen=True)
class Section:
  """A kind of section of the report.

  Attributes:
    title: the heading; '{stem}' is filled with the results file's name, or
      a function (report, stem) -> heading.
    files: a glob under benchmarks/results/: one section per file, in name
      order.
    render: (report, Result) -> the lines under the command and machine.
  """

  title: str | Callable[[dict, str], str]
  files: str
  render: Callable[[dict, Result], list[str]]


SECTIONS = (
  Section(
    'Unseen scenes: the validation set ({stem})',
    'unseen_scenes/unseen_scenes*.json',
    unseen_section,
  ),
  Section(
    'Train step against the bare MLP',
    'step_speed/step_speed.json',
    step_speed_section,
  ),
  Section(
    'Where the train step spends its time ({stem})',
    'step_profile/step_profile*.json',
    step_profile_section,
  ),
  Section(
    'The grid sizing rule on images of several sizes',
    'grid_sizing/grid_sizing.json',
    grid_sizing_section,
  ),
  Section(
    'Grid field speed against the IPE MLP',
    'grid_speed/grid_speed.json',
    grid_speed_section,
  ),
  Section(
    'Train steps timed side by side ({stem})',
    'grid_speed/grid_speed_interleaved*.json',
    grid_speed_interleaved_section,
  ),
  Section(
    'Train steps timed side by side: the proposal grid ({stem})',
    'grid_speed/grid_speed_proposal*.json',
    grid_speed_interleaved_section,
  ),
  Section(
    'What a Tri-MipRF encoding would cost ({stem})',
    'trimip_cost/trimip_cost*.json',
    trimip_cost_section,
  ),
  Section(
    'Train steps against an older commit ({stem})',
    'speed_against/speed_against*.json',
    speed_against_section,
  ),
  Section(
    'Speed against accuracy ({stem})',
    'speed_accuracy/speed_accuracy*.json',
    speed_accuracy_section,
  ),
  Section(
    'Model no more than the scene needs: size sweep',
    'speed_accuracy/size_sweep.json',
    size_sweep_section,
  ),
  Section(
    'The price of defocus at A = 0',
    'price_of_defocus/price_of_defocus.json',
    price_section,
  ),
  Section(
    defocused_training_title,
    'defocused_training/defocused_training*.json',
    defocused_training_section,
  ),
  Section(
    'Defocus accuracy against path-traced ground truth',
    'defocus_accuracy/defocus_accuracy.json',
    defocus_section,
  ),
  Section(
    'One cone against brute-force aperture sampling',
    'aperture_sampling/aperture_sampling.json',
    aperture_sampling_section,
  ),
  Section(
    'Stability where methods fail',
    'stability/stability.json',
    stability_section,
  ),
  Section(
    'Per-photo exposure: photos of varying exposure and white balance',
    'exposure/exposure.json',
    exposure_section,
  ),
  Section(
    'Train steps timed side by side: per-photo exposure ({stem})',
    'exposure/step_time*.json',
    grid_speed_interleaved_section,
  ),
  Section(
    'Training on recovered poses ({stem})',
    'recovered_poses/recovered_poses*.json',
    recovered_poses_section,
  ),
  Section(
    'Poses from process_photos against published or true ones ({stem})',
    'published_poses/*.json',
    published_poses_section,
  ),
  Section(
    'Viewer latency: side by side ({stem})',
    'viewer_latency/viewer_latency_*.json',
    viewer_latency_section,
  ),
  Section(
    'Data parallelism: train rays/s against device count',
    'multidevice/multidevice.json',
    multidevice_section,
  ),
)


def render(section: Section, report: dict, path: str) -> list[str]:
  """One section's lines for the results file at path."""
  stem = os.path.splitext(os.path.basename(path))[0]
  folder = os.path.relpath(os.path.dirname(path), common.REPO)
  result = Result(stem, folder.replace(os.sep, '/'), Names(stem))
  if callable(section.title):
    title = section.title(report, stem)
  else:
    title = section.title.format(stem=stem)
  body = section.render(report, result)
  header = [f'## {title}', ''] + _header(report)
  return header + result.names.legend() + body


INTRO = [
  '# Benchmarks',
  '',
  'Generated by `python benchmarks/make_report.py` from the JSON files in',
  '`benchmarks/results/<benchmark>/`; each section names the command and',
  'machine that produced it. "N cpu device(s)" in a machine line is the',
  'number of host devices the CPU was split into (train.py now splits a',
  '2+-core CPU into 2 by default, Config.cpu_devices); to rerun a section',
  'with the same count, prefix its command with',
  '`XLA_FLAGS=--xla_force_host_platform_device_count=N`.',
  '',
  'Config names are those of `benchmarks/common.py` (CONFIGS). Results',
  "recorded under earlier names are shown under today's, and each such",
  'section lists its renames; its commands are as they ran. In commands',
  'from before the registry (2026-12-18), NAME=a.gin+b.gin overlaid',
  'demo_ipe.gin / llff_demo_ipe.gin (today: demo.gin / llff_demo.gin), and',
  'gin paths are those of the time (fields/grid.gin multisampled then).',
  '',
]


def main():
  lines = list(INTRO)
  for section in SECTIONS:
    for path in sorted(glob.glob(os.path.join(common.RESULTS, section.files))):
      lines += render(section, _load(path), path)
  path = os.path.join(common.REPO, 'BENCHMARKS.md')
  with open(path, 'w') as f:
    f.write('\n'.join(lines))
  print(f'wrote {path}')


if __name__ == '__main__':
  main()
