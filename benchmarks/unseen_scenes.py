"""Configs on the validation set of unseen scenes, for equal training time.

  python benchmarks/unseen_scenes.py [--configs=default,ipe]
    [--budget_s=900] [--data_root=data/validation]
    [--split=tune|test|all | --scenes=object_1,...]
    [--work_dir=/tmp/nerfocus_unseen] [--name=unseen_scenes]

The scenes are a split of data/validation/splits.json: 'tune' (defaults
are chosen on it, the default), 'test' (reported, never used to choose) or
'all'; the means are reported for each split a run covers.

The yardstick every CPU default is chosen on (README, 'Choosing defaults').
Each config trains on every scene of the validation set
(tools/make_validation_set.py) for the same budget of training time: a short
calibration (two runs of CALIBRATION_STEPS, whose difference cancels
start-up and compilation) measures the config's seconds per step on each
layout, and the run gets budget / that many steps, so its learning-rate
schedule ends with the budget. Time is the train.py processes' CPU time
(user + system) divided by the machine's cores: on an idle machine that is
about the wall-clock time (both cores busy), and unlike wall-clock time it
hardly changes when other work shares the machine, so configs measured at
different times get comparable budgets. Wall-clock loop times
(TRAIN_DIR/timing.json) are reported beside it. A run trains in STAGES of
its steps (Config.stop_at_step, one schedule) and is scored on the test
split after each (the curve); the last stage is also scored on the thin-lens
ground truth (eval.py --defocus).
Reported per scene and as mean +/- std over scenes:

* A = 0 PSNR / SSIM / LPIPS on the all-in-focus test views;
* defocus PSNR / SSIM / LPIPS against the path-traced thin-lens frames,
  and the defocus PSNR within circle-of-confusion bands of the true depth
  (pixels whose circle of confusion A |l - z| / l * fx / z is 0-2, 2-6,
  6-12+ px);
* the sharp-image floor: the TRUE all-in-focus image scored against the
  thin-lens frames (what ignoring defocus costs at best);
* own A = 0: the model's A = 0 render scored against the same frames, so
  the gain that defocus rendering buys is defocus PSNR minus this;
* parameters, steps, training-loop seconds.

Separate calibrations of configs whose steps cost the same differ by their
noise (10-18 % on a shared 2-core machine): --steps_as=CONFIG gives every
config CONFIG's steps instead (e.g. P-training on against off, whose train
steps cost 1.01x wall-clock and 0.97x CPU time in alternating rounds,
benchmarks/grid_speed.py --interleave), so the comparison is at equal
steps and equal time. --steps_frac trains a multiple of those steps (a
no-P-training partner at P-training's share of sharp steps, say, or a
faster config at the steps its measured step-time ratio buys).

Finished runs (and calibrations) in --work_dir are reused; a missing scene
is named and skipped; --reuse_only trains nothing (it rescores and reports
the finished runs, skipping the rest; a run scored before eval.py had LPIPS
is evaluated again for it). Both are tied to the bindings their gin files
parse to (common.gin_fingerprint): a calibration of a changed config is
redone, and a run directory trained from other bindings is an error, not a
silent reuse. Run directories are WORK_DIR/CONFIG_SCENE. Configs are names
from common.CONFIGS or NAME=a.gin+b.gin (the default config, demo.gin /
llff_demo.gin, plus those overlays). Writes
benchmarks/results/unseen_scenes/NAME.json and NAME.png.
"""

import argparse
import os
import resource
import shutil
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402
import scoring  # noqa: E402

from nerfocus_jax import utils  # noqa: E402

BENCHMARK = 'unseen_scenes'
# The scenes the defaults were first chosen on, the 'tune' split of a
# validation set without a splits.json.
FIRST_SCENES = ('object_1', 'object_2', 'forward_3', 'forward_4')
SPLIT_NAMES = ('tune', 'test')
SPLITS_FILE = 'splits.json'
# Their difference (800 steps, ~20 s) must dwarf the noise in start-up and
# compilation time on a shared machine; (100, 400) let it halve or double.
CALIBRATION_STEPS = (200, 1000)
STAGES = (0.25, 0.5, 1.0)
METRICS = (
  'psnr',
  'ssim',
  'lpips',
  'defocus_psnr',
  'defocus_ssim',
  'defocus_lpips',
  'floor_psnr',
  'own_a0_psnr',
  'defocus_gain_db',
  'coc_0_2_psnr',
  'coc_2_6_psnr',
  'coc_6_12_psnr',
  'a0_edge_psnr',
  'a0_surface_psnr',
  'num_params',
  'steps',
  'train_seconds',
)
# The file in a run directory that records the config it was trained from.
RUN_CONFIG = 'unseen_config.json'


def timed_train(gin_files, bindings, data_dir, train_dir, log) -> float:
  """Runs (or resumes) train.py; returns its CPU seconds / cores."""
  before = resource.getrusage(resource.RUSAGE_CHILDREN)
  common.train(gin_files, bindings, data_dir, train_dir, log=log, resume=True)
  after = resource.getrusage(resource.RUSAGE_CHILDREN)
  cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
  return cpu / os.cpu_count()


def calibrate(gin_files, data_dir, work_dir, tag, bindings=()) -> float:
  """Seconds per training step of a config on a scene's layout (cached).

  The cache holds {tag: {'seconds_per_step', 'gin_fingerprint'}}; an entry
  of other bindings is measured again. A bare number (caches written before
  fingerprints) is taken as it is.
  """
  path = os.path.join(work_dir, 'calibration.json')
  cache = utils.load_json(path) if os.path.isfile(path) else {}
  fingerprint = common.gin_fingerprint(gin_files, bindings)
  entry = cache.get(tag)
  if isinstance(entry, float):
    return entry
  if entry is not None:
    if entry['gin_fingerprint'] == fingerprint:
      return entry['seconds_per_step']
    print(
      f'  {tag}: its gin bindings changed since calibration; measuring again'
    )
  seconds = []
  for steps in CALIBRATION_STEPS:
    train_dir = os.path.join(work_dir, 'calibration', f'{tag}_{steps}')
    if os.path.isdir(train_dir):
      shutil.rmtree(train_dir)
    seconds.append(
      timed_train(
        gin_files,
        list(bindings)
        + [f'Config.max_steps = {steps}', 'Config.eval_every = 0'],
        data_dir,
        train_dir,
        os.path.join(work_dir, 'calibration.log'),
      )
    )
  per_step = (seconds[1] - seconds[0]) / (
    CALIBRATION_STEPS[1] - CALIBRATION_STEPS[0]
  )
  # Compilation noise can make the difference tiny or negative.
  per_step = max(per_step, seconds[1] / CALIBRATION_STEPS[1] / 4)
  print(f'  {tag}: {per_step * 1000:.1f} ms per step (CPU s / cores)')
  cache[tag] = {'seconds_per_step': per_step, 'gin_fingerprint': fingerprint}
  utils.save_json(path, cache)
  return per_step


def check_run_config(
  train_dir: str, name: str, gin_files: list[str], bindings=()
) -> str:
  """The config's fingerprint, written to (or checked against) train_dir.

  Exits with a message if train_dir was trained from other bindings, so a
  config name that now means something else never reuses an old run. A
  directory from before fingerprints is taken as it is.
  """
  fingerprint = common.gin_fingerprint(gin_files, bindings)
  path = os.path.join(train_dir, RUN_CONFIG)
  if os.path.isfile(path):
    recorded = utils.load_json(path)
    if recorded['gin_fingerprint'] != fingerprint:
      trained_from = recorded['gin_configs'] + recorded.get('gin_bindings', [])
      raise SystemExit(
        f'config {name}: {train_dir} was trained from {trained_from} '
        f'(fingerprint {recorded["gin_fingerprint"]} in {path}), not from '
        f'{gin_files + list(bindings)} (fingerprint {fingerprint}); remove '
        'it or use another --work_dir. (Fingerprints hash the parsed gin '
        'bindings; run directories from before 2026-12-18 record a hash of '
        "their files' text instead.)"
      )
  elif not os.path.isdir(train_dir):
    os.makedirs(train_dir)
    record = {'gin_configs': gin_files, 'gin_fingerprint': fingerprint}
    if bindings:
      record['gin_bindings'] = list(bindings)
    utils.save_json(path, record)
  return fingerprint


def reusable(result: dict, args) -> bool:
  """Whether a finished run's result stands for this invocation's run.

  It must be of the same budget; to be trained on (not with --reuse_only,
  which reports what is there), of the same --steps_frac too.
  """
  if result.get('budget_s') != args.budget_s:
    return False
  return args.reuse_only or result.get('steps_frac', 1.0) == args.steps_frac


def rescore(result, gin_files, bindings, data_dir, train_dir) -> bool:
  """Adds to a finished run's result the scores it was written without.

  The depth-region scores, and LPIPS (from eval.py run again where the
  run's metrics predate it and its checkpoint is still there). Returns
  whether result changed.
  """
  changed = False
  if 'a0_edge_psnr' not in result:
    test, _ = scoring.load_scene(gin_files, data_dir, bindings=bindings)
    result.update(
      scoring.region_scores(train_dir, result['steps'], test, data_dir)
    )
    changed = True
  if 'lpips' not in result and common.has_checkpoint(train_dir):
    metrics = common.finished_eval(train_dir, result['steps'])
    if metrics is None:
      metrics = common.run_eval(
        gin_files,
        list(bindings)
        + [f'Config.max_steps = {result["steps"]}', 'Config.eval_every = 0'],
        data_dir,
        train_dir,
        defocus=True,
      )
    result.update(common.lpips_scores(metrics))
    changed = True
  return changed


def run_one(name, config, scene, args, configs=None) -> dict | None:
  """Trains, evaluates and scores one config on one scene.

  Args:
    name: the config's name (its run directory is WORK_DIR/NAME_SCENE).
    config: its common.BenchConfig.
    scene: the scene's directory name under --data_root.
    args: the parsed flags.
    configs: the configs of --configs by name, where --steps_as looks
      first (then common.CONFIGS).
  """
  data_dir = os.path.join(args.data_root, scene)
  layout = common.scene_layout(data_dir)
  gin_files = config.gin_files(layout)
  # An unbounded scene trains and scores within its own near and far.
  config = config.plus(bindings=common.scene_bindings(data_dir))
  train_dir = os.path.join(args.work_dir, f'{name}_{scene}')
  result_path = os.path.join(train_dir, 'unseen_result.json')
  if args.reuse_only and not os.path.isfile(result_path):
    print(f'  no finished run in {train_dir}: skipped (--reuse_only)')
    return None
  fingerprint = check_run_config(train_dir, name, gin_files, config.bindings)
  if os.path.isfile(result_path):
    result = utils.load_json(result_path)
    if reusable(result, args):
      if rescore(result, gin_files, config.bindings, data_dir, train_dir):
        utils.save_json(result_path, result)
      return result
  if args.reuse_only:
    print(f'  {train_dir} is of another budget: skipped (--reuse_only)')
    return None
  # --steps_as: the step count of another config, whose step costs the same.
  cal_name, cal_config = name, config
  if args.steps_as:
    cal_name = args.steps_as
    cal_config = {**common.CONFIGS, **(configs or {})}[cal_name]
  per_step = calibrate(
    cal_config.gin_files(layout),
    data_dir,
    args.work_dir,
    f'{cal_name}_{layout}',
    cal_config.bindings,
  )
  steps = int(args.budget_s * args.steps_frac / per_step) // 100 * 100
  steps = max(100, steps)
  bindings = list(config.bindings) + [
    f'Config.max_steps = {steps}',
    'Config.eval_every = 0',
  ]
  curve_path = os.path.join(train_dir, 'curve.json')
  curve = utils.load_json(curve_path) if os.path.isfile(curve_path) else []
  done = {p['step'] for p in curve}
  for frac in STAGES:
    stage = max(1, int(round(frac * steps)))
    if stage in done:
      continue
    cpu_seconds = timed_train(
      gin_files,
      bindings + [f'Config.stop_at_step = {stage}'],
      data_dir,
      train_dir,
      train_dir + '.log',
    )
    spent = curve[-1]['train_seconds'] if curve else 0.0
    last = frac == STAGES[-1]
    metrics = common.run_eval(
      gin_files, bindings, data_dir, train_dir, defocus=last
    )
    curve.append(
      {
        'step': stage,
        'train_seconds': spent + cpu_seconds,
        'wall_loop_seconds': common.loop_seconds(train_dir),
        'psnr': metrics['psnr'],
        'ssim': metrics['ssim'],
      }
    )
    utils.save_json(curve_path, curve)
  metrics = common.finished_eval(train_dir, steps)
  if metrics is None:
    metrics = common.run_eval(
      gin_files, bindings, data_dir, train_dir, defocus=True
    )
  test, defocus = scoring.load_scene(
    gin_files, data_dir, bindings=config.bindings
  )
  result = {
    'config': name,
    'scene': scene,
    'layout': layout,
    'gin_configs': gin_files,
    'gin_bindings': list(config.bindings),
    'gin_fingerprint': fingerprint,
    'budget_s': args.budget_s,
    'seconds_per_step_calibrated': per_step,
    'calibrated_as': cal_name,
    'steps_frac': args.steps_frac,
    'steps': steps,
    'train_seconds': curve[-1]['train_seconds'],
    'wall_loop_seconds': common.loop_seconds(train_dir),
    'num_params': metrics['num_params'],
    'psnr': metrics['psnr'],
    'ssim': metrics['ssim'],
    'defocus_psnr': metrics['defocus']['psnr'],
    'defocus_ssim': metrics['defocus']['ssim'],
    **common.lpips_scores(metrics),
    'curve': curve,
  }
  result.update(scoring.score_run(train_dir, steps, test, defocus, data_dir))
  result.update(scoring.region_scores(train_dir, steps, test, data_dir))
  result['defocus_gain_db'] = result['defocus_psnr'] - result['own_a0_psnr']
  utils.save_json(result_path, result)
  return result


def load_splits(data_root: str) -> dict[str, list[str]]:
  """{'tune': [...], 'test': [...]} of the validation set's scenes.

  Where splits.json names defective scenes ('defects': scenes no radiance
  field can match), 'tune_sound' and 'test_sound' are the splits without
  them, for means that the defect does not move.
  """
  path = os.path.join(data_root, SPLITS_FILE)
  if not os.path.isfile(path):
    return {'tune': list(FIRST_SCENES), 'test': []}
  splits = utils.load_json(path)
  out = {name: list(splits[name]) for name in SPLIT_NAMES}
  defects = splits.get('defects', {})
  if defects:
    for name in SPLIT_NAMES:
      out[f'{name}_sound'] = [s for s in splits[name] if s not in defects]
  return out


def split_summaries(runs: list[dict], splits: dict[str, list[str]]) -> dict:
  """summarise() over each split's scenes among the runs (where any ran)."""
  out = {}
  for name, scenes in splits.items():
    chosen = [r for r in runs if r['scene'] in scenes]
    if chosen:
      out[name] = summarise(chosen)
  return out


def summarise(results: list[dict]) -> dict:
  """Mean and std over scenes of every metric, for one config.

  A metric a run lacks (LPIPS before eval.py scored it, say) is left out of
  its mean.
  """
  out = {}
  for key in METRICS:
    values = [r.get(key) for r in results]
    values = np.array([np.nan if v is None else v for v in values], np.float64)
    known = values[~np.isnan(values)]
    out[key] = {
      'mean': float(known.mean()) if known.size else np.nan,
      'std': float(known.std()) if known.size else np.nan,
    }
  out['scenes'] = [r['scene'] for r in results]
  return out


def plot(report, path):
  """Test PSNR at A = 0 over training time: mean over scenes with a band."""
  import matplotlib  # noqa: PLC0415

  matplotlib.use('Agg')
  import matplotlib.pyplot as plt  # noqa: PLC0415

  fig, ax = plt.subplots(figsize=(6, 4))
  for name, runs in report['runs'].items():
    if not runs:
      continue
    curves = [r['curve'] for r in runs]
    n = min(len(c) for c in curves)
    t = np.mean([[p['train_seconds'] for p in c[:n]] for c in curves], 0)
    p = np.array([[q['psnr'] for q in c[:n]] for c in curves])
    params = sorted({r['num_params'] for r in runs})
    size = f'{params[0]:,}' + (f'-{params[-1]:,}' if len(params) > 1 else '')
    line = ax.plot(
      t, p.mean(0), 'o-', label=f'{name} ({size} params, mean of {len(runs)})'
    )
    ax.fill_between(
      t,
      p.mean(0) - p.std(0),
      p.mean(0) + p.std(0),
      alpha=0.2,
      color=line[0].get_color(),
    )
    for c in p:
      ax.plot(t, c, ':', color=line[0].get_color(), alpha=0.5)
  ax.set_xlabel('training time (train.py CPU s / cores)')
  ax.set_ylabel('test PSNR at A = 0 (dB)')
  ax.set_title('Validation set of unseen scenes (dotted: each scene)')
  common.save_chart(fig, ax, path, dpi=110, fontsize=7, loc='lower right')


def keep_earlier(report: dict, path: str) -> None:
  """Carries over an earlier report's history and the configs not redone.

  At the same budget, report['commands'] lists every command, in order,
  and report['notes'] keeps the earlier notes (renamed configs, say), also
  when this run lists every earlier config again or covers other scenes
  (it reuses runs those commands trained). Configs this run does not list
  are carried over only when the scenes are the same too, so the report
  compares like with like.
  """
  if not os.path.isfile(path):
    return
  earlier = utils.load_json(path)
  if earlier.get('budget_s') != report['budget_s']:
    return
  commands = earlier.get('commands') or [earlier['command']]
  same_scenes = earlier.get('scenes') == report['scenes']
  for name, runs in earlier.get('runs', {}).items():
    if name in report['configs'] or not runs or not same_scenes:
      continue
    report['runs'][name] = runs
    report['summary'][name] = earlier['summary'][name]
    report['configs'][name] = earlier['configs'][name]
  # The history stays even when every config is listed again: reused runs
  # were trained by the earlier commands, and the notes explain them.
  report['commands'] = commands + [report['command']]
  if earlier.get('notes'):
    report['notes'] = earlier['notes']


def main():
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument(
    '--configs', default='default,ipe', help=common.CONFIGS_HELP
  )
  parser.add_argument(
    '--split',
    default='tune',
    choices=(*SPLIT_NAMES, 'all'),
    help="Scenes of data_root's splits.json: tune (choose on it), test "
    '(report it) or all.',
  )
  parser.add_argument(
    '--scenes', default=None, help='Comma-separated scenes (not --split).'
  )
  parser.add_argument(
    '--data_root', default=os.path.join(common.REPO, 'data', 'validation')
  )
  parser.add_argument('--budget_s', type=float, default=900.0)
  parser.add_argument('--work_dir', default='/tmp/nerfocus_unseen')
  parser.add_argument(
    '--name',
    default=BENCHMARK,
    help=f'The results file: benchmarks/results/{BENCHMARK}/NAME.json.',
  )
  parser.add_argument(
    '--reuse_only',
    action='store_true',
    help='Report the finished runs in --work_dir and train nothing: a '
    'config or scene without one is skipped.',
  )
  parser.add_argument(
    '--steps_as',
    default=None,
    help=(
      "Give every config this config's calibrated steps (a name in "
      '--configs or common.CONFIGS): for configs whose step costs the same '
      '(P-training on or off, another kernel schedule), so separate '
      'calibrations add only their noise.'
    ),
  )
  parser.add_argument(
    '--steps_frac',
    type=float,
    default=1.0,
    help=(
      'Train this multiple of the calibrated steps: with --steps_as, a '
      "no-P-training partner given only P-training's sharp steps (0.7 for "
      "demo.gin's kernel probabilities) splits P-training's price at A = 0 "
      'into the sharp steps it gives up and the rest; above 1, a faster '
      "config gets the steps that the other's time buys it, by a step-time "
      'ratio measured side by side (benchmarks/speed_against.py).'
    ),
  )
  args = parser.parse_args()
  if not args.steps_frac > 0:
    parser.error(f'--steps_frac must be > 0, got {args.steps_frac}')
  os.chdir(common.REPO)  # gin includes are relative to the repository.
  config_files = common.parse_configs(args.configs)
  if args.steps_as and args.steps_as not in {**common.CONFIGS, **config_files}:
    parser.error(
      f'--steps_as={args.steps_as} is neither in --configs nor one of '
      f'{", ".join(common.CONFIGS)}'
    )
  splits = load_splits(args.data_root)
  if args.scenes is not None:
    wanted = list(filter(None, args.scenes.split(',')))
  elif args.split == 'all':
    wanted = splits['tune'] + splits['test']
  else:
    wanted = splits[args.split]
  scenes, missing = [], []
  for scene in wanted:
    ok = os.path.isfile(os.path.join(args.data_root, scene, 'scene_info.json'))
    (scenes if ok else missing).append(scene)
  for scene in missing:
    print(
      f'{os.path.join(args.data_root, scene)}: scene missing (no '
      'scene_info.json); going on without it. Make it with '
      'tools/make_validation_set.py',
      file=sys.stderr,
    )
  if not scenes:
    raise SystemExit(f'{args.data_root}: no validation scene found')
  os.makedirs(args.work_dir, exist_ok=True)
  report = {
    'command': common.command_line(),
    'machine': common.machine(),
    'budget_s': args.budget_s,
    'scenes': scenes,
    'missing_scenes': missing,
    'splits': splits,
    # A copy: keep_earlier adds carried-over configs here, not to the runs.
    'configs': {name: c.to_json() for name, c in config_files.items()},
    'runs': {},
    'summary': {},
  }
  out_dir = common.results_dir(BENCHMARK)
  out_path = os.path.join(out_dir, f'{args.name}.json')
  keep_earlier(report, out_path)
  for name, config in config_files.items():
    runs = []
    for scene in scenes:
      print(f'{name} on {scene} ...', flush=True)
      result = run_one(name, config, scene, args, config_files)
      if result is None:
        continue
      runs.append(result)
      print(
        f'  {scene}: A = 0 {result["psnr"]:.2f} dB, defocus '
        f'{result["defocus_psnr"]:.2f} dB ({result["steps"]} steps, '
        f'{result["train_seconds"]:.0f} s)',
        flush=True,
      )
    if not runs:
      continue
    report['runs'][name] = runs
    report['summary'][name] = summarise(runs)
  report['split_summary'] = {
    name: split_summaries(runs, splits) for name, runs in report['runs'].items()
  }
  utils.save_json(out_path, report)
  plot(report, os.path.join(out_dir, f'{args.name}.png'))
  print(f'wrote {os.path.relpath(out_path, common.REPO)} and .png')


if __name__ == '__main__':
  main()
