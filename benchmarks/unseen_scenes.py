"""Configs on the validation set of unseen scenes, for equal training time.

  python benchmarks/unseen_scenes.py [--configs=default,mipnerf]
    [--budget_s=900] [--data_root=data/validation] [--scenes=object_1,...]
    [--work_dir=/tmp/nerfocus_unseen] [--name=unseen_scenes]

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

* A = 0 PSNR / SSIM on the all-in-focus test views;
* defocus PSNR / SSIM against the path-traced thin-lens frames, and the
  defocus PSNR within circle-of-confusion bands of the true depth (pixels
  whose circle of confusion A |l - z| / l * fx / z is 0-2, 2-6, 6-12+ px);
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
steps and equal time. --steps_frac trains a fraction of those steps (a
no-P-training partner at P-training's share of sharp steps, say).

Finished runs (and calibrations) in --work_dir are reused; a missing scene
is named and skipped; --reuse_only trains nothing (it rescores and reports
the finished runs, skipping the rest). Both are tied to their gin files' text
(gin_fingerprint): a calibration of a changed config is redone, and a run
directory trained from other gin files is an error, not a silent reuse.
Configs are names from CONFIGS or NAME=a.gin+b.gin (overlays on
demo_ipe.gin / llff_demo_ipe.gin; 'default' is today's demo.gin /
llff_demo.gin). Writes benchmarks/results/NAME.json and NAME.png.
"""

import argparse
import hashlib
import os
import re
import resource
import shutil
import sys

import imageio.v3 as iio
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import datasets  # noqa: E402
from nerfocus_jax import image  # noqa: E402
from nerfocus_jax import lens  # noqa: E402
from nerfocus_jax import models  # noqa: E402, F401 (gin configurables)
from nerfocus_jax import train_utils  # noqa: E402, F401 (gin configurables)
from nerfocus_jax import utils  # noqa: E402

# Configs are overlays on the IPE MLP's CPU configs, the defaults until the
# grid field won here (demo.gin / llff_demo.gin are now these plus
# fields/grid_means.gin).
BASE_GIN = {
  'blender': 'gin_configs/demo_ipe.gin',
  'llff': 'gin_configs/llff_demo_ipe.gin',
}
CONFIGS = {
  # The IPE MLP, the default until 2026-12-16 (reports before then call it
  # 'default').
  'ipe': [],
  # Today's default: demo.gin / llff_demo.gin are the bases plus this.
  'default': ['gin_configs/fields/grid_means.gin'],
  'mipnerf': ['gin_configs/baselines/mipnerf.gin'],
  'grid': ['gin_configs/fields/grid.gin'],
  'grid_means': ['gin_configs/fields/grid_means.gin'],
  # Multisampled only where a cone is wide (Grid.multisample_wide_only).
  'grid_wide': ['gin_configs/fields/grid_wide.gin'],
  # Read at the means, downweighted by the cross-section alone
  # (Grid.means_scale = 'cross_section').
  'grid_cross': ['gin_configs/fields/grid_means_cross.gin'],
}
SCENES = ('object_1', 'object_2', 'forward_3', 'forward_4')
# Their difference (800 steps, ~20 s) must dwarf the noise in start-up and
# compilation time on a shared machine; (100, 400) let it halve or double.
CALIBRATION_STEPS = (200, 1000)
STAGES = (0.25, 0.5, 1.0)
COC_BANDS = ((0.0, 2.0), (2.0, 6.0), (6.0, np.inf))
# The A = 0 error near depth edges (silhouettes, occlusions) apart from the
# rest of the surfaces: pixels within EDGE_WIDTH_PX of a 4-neighbour pair
# where one hits a surface and the other does not, or whose depths differ
# by more than EDGE_DEPTH_JUMP (a fraction).
EDGE_WIDTH_PX = 2
EDGE_DEPTH_JUMP = 0.1
METRICS = (
  'psnr',
  'ssim',
  'defocus_psnr',
  'defocus_ssim',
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


def parse_configs(text: str) -> dict[str, list[str]]:
  """'default,NAME=a.gin+b.gin' -> {name: overlay gin files}."""
  out = {}
  for item in filter(None, text.split(',')):
    name, _, files = item.partition('=')
    if files:
      out[name] = files.split('+')
    elif name in CONFIGS:
      out[name] = CONFIGS[name]
    else:
      raise SystemExit(f'unknown config {name!r}; known: {list(CONFIGS)}')
    for path in out[name]:
      if not os.path.isfile(os.path.join(common.REPO, path)):
        raise SystemExit(f'config {name}: {path} not found')
  return out


def gin_files_of(layout: str, overlays: list[str]) -> list[str]:
  """A config's gin files: its layout's base config, then its overlays."""
  return [BASE_GIN[layout]] + list(overlays)


def gin_fingerprint(gin_files: list[str]) -> str:
  """A hash of the gin files' bindings, their includes expanded in place.

  Comments and blank lines do not count, so a reworded comment keeps the
  fingerprint. Code defaults (a gin configurable's default argument) are not
  covered: a change there still needs a new --work_dir.
  """
  digest = hashlib.sha256()

  def add(path, depth):
    if depth > 16:
      raise SystemExit(f'{path}: gin includes nest deeper than 16')
    with open(os.path.join(common.REPO, path)) as f:
      lines = [ln.strip() for ln in f.read().splitlines()]
    for line in lines:
      if not line or line.startswith('#'):
        continue
      included = re.fullmatch(r"include\s+['\"](.+)['\"]", line)
      if included:
        add(included.group(1), depth + 1)
      else:
        digest.update(line.encode() + b'\n')

  for path in gin_files:
    add(path, 0)
  return digest.hexdigest()[:16]


def scene_layout(data_dir: str) -> str:
  """'blender' or 'llff', from the scene's scene_info.json."""
  return utils.load_json(os.path.join(data_dir, 'scene_info.json'))['layout']


def timed_train(gin_files, bindings, data_dir, train_dir, log) -> float:
  """Runs (or resumes) train.py; returns its CPU seconds / cores."""
  before = resource.getrusage(resource.RUSAGE_CHILDREN)
  common.train(gin_files, bindings, data_dir, train_dir, log=log, resume=True)
  after = resource.getrusage(resource.RUSAGE_CHILDREN)
  cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
  return cpu / os.cpu_count()


def calibrate(gin_files, data_dir, work_dir, tag) -> float:
  """Seconds per training step of a config on a scene's layout (cached).

  The cache holds {tag: {'seconds_per_step', 'gin_fingerprint'}}; an entry
  of other gin files is measured again. A bare number (caches written before
  fingerprints) is taken as it is.
  """
  path = os.path.join(work_dir, 'calibration.json')
  cache = utils.load_json(path) if os.path.isfile(path) else {}
  fingerprint = gin_fingerprint(gin_files)
  entry = cache.get(tag)
  if isinstance(entry, float):
    return entry
  if entry is not None:
    if entry['gin_fingerprint'] == fingerprint:
      return entry['seconds_per_step']
    print(f'  {tag}: its gin files changed since calibration; measuring again')
  seconds = []
  for steps in CALIBRATION_STEPS:
    train_dir = os.path.join(work_dir, 'calibration', f'{tag}_{steps}')
    if os.path.isdir(train_dir):
      shutil.rmtree(train_dir)
    seconds.append(
      timed_train(
        gin_files,
        [f'Config.max_steps = {steps}', 'Config.eval_every = 0'],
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


def load_scene(gin_files, data_dir, train_dir=None):
  """The test split and the defocus ground truth, as eval.py loads them.

  The parsed gin config stays bound (configs.load_config() gives it), with
  Config.train_dir set when train_dir is given.
  """
  configs.parse_gin(
    [os.path.join(common.REPO, g) for g in gin_files],
    [],
    data_dir=data_dir,
    train_dir=train_dir,
  )
  config = configs.load_config()
  return datasets.load_dataset('test', config), datasets.load_defocus(config)


def view_depths(test, data_dir, indices) -> np.ndarray | None:
  """[len(indices), H, W] true depths of test views, None if a file is missing.

  Object scenes carry them in the test split (its scaled units); forward
  scenes have DATA_DIR/depth/imageNNN.npy (file units) for some frames,
  named by the view's row in poses_bounds.npy.
  """
  if getattr(test, 'depths', None) is not None:
    return test.depths[np.asarray(indices)]
  rows = getattr(test, 'poses_bounds_indices', None)
  if rows is None:
    return None
  paths = [
    os.path.join(data_dir, 'depth', f'image{int(rows[i]):03d}.npy')
    for i in indices
  ]
  if not all(os.path.isfile(p) for p in paths):
    return None
  return np.stack([np.load(p) for p in paths])


def true_depths(test, defocus, data_dir):
  """[M, H, W] z-depth (file units, NaN: no surface) of each defocus frame."""
  depths = view_depths(test, data_dir, test_index_of(test, defocus))
  if depths is None:
    raise FileNotFoundError(f'{data_dir}: no depth maps of the defocus frames')
  if getattr(test, 'depths', None) is not None:
    depths = depths / defocus.scene_scale
  return np.where(depths > 0, depths, np.nan)


def test_index_of(test, defocus):
  """For each defocus frame, the index of its pose in the test split."""
  rows = getattr(test, 'poses_bounds_indices', None)
  if rows is None:
    return np.asarray(defocus.pose_indices)
  lookup = {int(r): i for i, r in enumerate(rows)}
  return np.array([lookup[int(p)] for p in defocus.pose_indices])


def _psnr(a, b):
  return float(image.compute_psnr(a, b))


def _read(path):
  return iio.imread(path)[..., :3].astype(np.float32) / 255.0


def coc_maps(test, defocus, data_dir) -> np.ndarray:
  """[M, H, W] true circle of confusion (px) of each defocus frame's pixels.

  NaN where no surface was hit (those pixels fall in no band).
  """
  depths = true_depths(test, defocus, data_dir)
  return np.stack(
    [
      np.asarray(
        lens.coc_diameter_pixels(
          depths[m],
          defocus.apertures_file[m],
          defocus.focus_dists_file[m],
          defocus.focal,
        )
      )
      for m in range(len(defocus.names))
    ]
  )


def coc_band_scores(rendered, truth, coc) -> dict:
  """PSNR over all frames' pixels within each COC_BANDS band.

  Args:
    rendered: [M, H, W, 3] renders.
    truth: [M, H, W, 3] thin-lens frames.
    coc: [M, H, W] circle of confusion in pixels (coc_maps).

  Returns:
    {'coc_0_2_psnr': dB, 'coc_0_2_pixels': count, ...} (NaN for an empty
    band).
  """
  out = {}
  err = (np.asarray(rendered, np.float64) - truth) ** 2
  for lo, hi in COC_BANDS:
    mask = (coc >= lo) & (coc < hi)
    key = f'coc_{int(lo)}_{12 if hi == np.inf else int(hi)}_psnr'
    band = err[mask]
    out[key] = float(-10 * np.log10(band.mean())) if band.size else float('nan')
    out[key.replace('_psnr', '_pixels')] = int(mask.sum())
  return out


def score_run(train_dir, step, test, defocus, data_dir) -> dict:
  """The floor, own-A = 0 and CoC-band scores of one evaluated run."""
  eval_dir = os.path.join(train_dir, 'eval')
  stem = lambda n: os.path.splitext(n)[0]  # noqa: E731
  idx = test_index_of(test, defocus)
  floor, own, rendered = [], [], []
  for m, name in enumerate(defocus.names):
    truth = defocus.images[m]
    sharp = test.images[idx[m]]
    a0 = _read(
      os.path.join(eval_dir, f'step_{step}', stem(test.names[idx[m]]) + '.png')
    )
    rendered.append(
      _read(os.path.join(eval_dir, f'step_{step}_defocus', stem(name) + '.png'))
    )
    floor.append(_psnr(sharp, truth))
    own.append(_psnr(a0, truth))
  out = {
    'floor_psnr': float(np.mean(floor)),
    'own_a0_psnr': float(np.mean(own)),
  }
  out.update(
    coc_band_scores(
      np.stack(rendered), defocus.images, coc_maps(test, defocus, data_dir)
    )
  )
  return out


def depth_edges(
  depth: np.ndarray, width: int = EDGE_WIDTH_PX, jump: float = EDGE_DEPTH_JUMP
) -> np.ndarray:
  """[H, W] bool: the pixels within width px (Chebyshev) of a depth edge.

  Args:
    depth: [H, W] depths; NaN, inf or <= 0 where no surface was hit.
    width: how far the edge mask reaches from an edge, in pixels.
    jump: the relative depth difference between neighbours that is an edge.
  """
  hit = np.isfinite(depth) & (depth > 0)
  log_depth = np.log(np.where(hit, depth, 1.0))
  edge = np.zeros(depth.shape, bool)
  for axis in (0, 1):
    lo = [slice(None)] * 2
    hi = [slice(None)] * 2
    lo[axis], hi[axis] = slice(None, -1), slice(1, None)
    lo, hi = tuple(lo), tuple(hi)
    cut = (hit[lo] != hit[hi]) | (
      hit[lo]
      & hit[hi]
      & (np.abs(log_depth[lo] - log_depth[hi]) > np.log1p(jump))
    )
    edge[lo] |= cut
    edge[hi] |= cut
  padded = np.pad(edge, width)
  h, w = depth.shape
  grown = np.zeros_like(edge)
  for dy in range(2 * width + 1):
    for dx in range(2 * width + 1):
      grown |= padded[dy : dy + h, dx : dx + w]
  return grown


def region_scores(train_dir, step, test, data_dir) -> dict:
  """A = 0 PSNR over the test views' depth-edge pixels and over the rest.

  Returns {'a0_edge_psnr', 'a0_surface_psnr': dB over all views' pixels
  pooled, 'a0_edge_fraction', 'a0_surface_fraction': their share of the
  pixels}; surface is every other pixel that hits a surface (background
  pixels are in neither). Empty where the scene has no test-view depths.
  """
  depths = view_depths(test, data_dir, range(len(test.names)))
  if depths is None:
    return {}
  eval_dir = os.path.join(train_dir, 'eval', f'step_{step}')
  sums = {'edge': [0.0, 0], 'surface': [0.0, 0]}
  for i, name in enumerate(test.names):
    render = _read(os.path.join(eval_dir, os.path.splitext(name)[0] + '.png'))
    err = np.mean((render - test.images[i]) ** 2, -1)
    edge = depth_edges(depths[i])
    hit = np.isfinite(depths[i]) & (depths[i] > 0)
    for region, mask in (('edge', edge), ('surface', hit & ~edge)):
      sums[region][0] += float(err[mask].sum())
      sums[region][1] += int(mask.sum())
  total = depths.size
  out = {}
  for region, (se, n) in sums.items():
    psnr = float(-10 * np.log10(se / n)) if se > 0 else np.inf
    out[f'a0_{region}_psnr'] = psnr if n else np.nan
    out[f'a0_{region}_fraction'] = n / total
  return out


def check_run_config(train_dir: str, name: str, gin_files: list[str]) -> str:
  """The gin files' fingerprint, written to (or checked against) train_dir.

  Exits with a message if train_dir was trained from other gin files, so a
  config name that now means something else never reuses an old run. A
  directory from before fingerprints is taken as it is.
  """
  fingerprint = gin_fingerprint(gin_files)
  path = os.path.join(train_dir, 'unseen_config.json')
  if os.path.isfile(path):
    recorded = utils.load_json(path)
    if recorded['gin_fingerprint'] != fingerprint:
      raise SystemExit(
        f'config {name}: {train_dir} was trained from '
        f'{recorded["gin_configs"]} (fingerprint '
        f'{recorded["gin_fingerprint"]}), not from {gin_files} '
        f'({fingerprint}); remove it or use another --work_dir'
      )
  elif not os.path.isdir(train_dir):
    os.makedirs(train_dir)
    utils.save_json(
      path, {'gin_configs': gin_files, 'gin_fingerprint': fingerprint}
    )
  return fingerprint


def reusable(result: dict, args) -> bool:
  """Whether a finished run's result stands for this invocation's run.

  It must be of the same budget; to be trained on (not with --reuse_only,
  which reports what is there), of the same --steps_frac too.
  """
  if result.get('budget_s') != args.budget_s:
    return False
  return args.reuse_only or result.get('steps_frac', 1.0) == args.steps_frac


def run_one(name, overlays, scene, args) -> dict | None:
  """Trains, evaluates and scores one config on one scene."""
  data_dir = os.path.join(args.data_root, scene)
  layout = scene_layout(data_dir)
  gin_files = gin_files_of(layout, overlays)
  train_dir = os.path.join(args.work_dir, f'{name}_{scene}')
  result_path = os.path.join(train_dir, 'unseen_result.json')
  if args.reuse_only and not os.path.isfile(result_path):
    print(f'  no finished run in {train_dir}: skipped (--reuse_only)')
    return None
  fingerprint = check_run_config(train_dir, name, gin_files)
  if os.path.isfile(result_path):
    result = utils.load_json(result_path)
    if reusable(result, args):
      if 'a0_edge_psnr' not in result:
        test, _ = load_scene(gin_files, data_dir)
        result.update(region_scores(train_dir, result['steps'], test, data_dir))
        utils.save_json(result_path, result)
      return result
  if args.reuse_only:
    print(f'  {train_dir} is of another budget: skipped (--reuse_only)')
    return None
  # --steps_as: the step count of another config, whose step costs the same.
  cal_name, cal_files = name, gin_files
  if args.steps_as:
    cal_name = args.steps_as
    cal_files = gin_files_of(layout, CONFIGS[cal_name])
  per_step = calibrate(
    cal_files, data_dir, args.work_dir, f'{cal_name}_{layout}'
  )
  steps = int(args.budget_s * args.steps_frac / per_step) // 100 * 100
  steps = max(100, steps)
  bindings = [f'Config.max_steps = {steps}', 'Config.eval_every = 0']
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
  test, defocus = load_scene(gin_files, data_dir)
  result = {
    'config': name,
    'scene': scene,
    'layout': layout,
    'gin_configs': gin_files,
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
    'curve': curve,
  }
  result.update(score_run(train_dir, steps, test, defocus, data_dir))
  result.update(region_scores(train_dir, steps, test, data_dir))
  result['defocus_gain_db'] = result['defocus_psnr'] - result['own_a0_psnr']
  utils.save_json(result_path, result)
  return result


def summarise(results: list[dict]) -> dict:
  """Mean and std over scenes of every metric, for one config."""
  out = {}
  for key in METRICS:
    values = np.array([r.get(key, np.nan) for r in results], np.float64)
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
  ax.grid(alpha=0.3)
  ax.legend(fontsize=7, loc='lower right')
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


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
  parser.add_argument('--configs', default='default,ipe')
  parser.add_argument('--scenes', default=','.join(SCENES))
  parser.add_argument(
    '--data_root', default=os.path.join(common.REPO, 'data', 'validation')
  )
  parser.add_argument('--budget_s', type=float, default=900.0)
  parser.add_argument('--work_dir', default='/tmp/nerfocus_unseen')
  parser.add_argument('--name', default='unseen_scenes')
  parser.add_argument(
    '--reuse_only',
    action='store_true',
    help='Report the finished runs in --work_dir and train nothing: a '
    'config or scene without one is skipped.',
  )
  parser.add_argument(
    '--steps_as',
    default=None,
    choices=sorted(CONFIGS),
    help=(
      "Give every config this config's calibrated steps: for configs whose "
      'step costs the same (P-training on or off, another kernel schedule), '
      'so separate calibrations add only their noise.'
    ),
  )
  parser.add_argument(
    '--steps_frac',
    type=float,
    default=1.0,
    help=(
      'Train this fraction of the calibrated steps: with --steps_as, a '
      "no-P-training partner given only P-training's sharp steps (0.7 for "
      "demo.gin's kernel probabilities) splits P-training's price at A = 0 "
      'into the sharp steps it gives up and the rest.'
    ),
  )
  args = parser.parse_args()
  if not 0 < args.steps_frac <= 1:
    parser.error(f'--steps_frac must be in (0, 1], got {args.steps_frac}')
  os.chdir(common.REPO)  # gin includes are relative to the repository.
  config_files = parse_configs(args.configs)
  scenes, missing = [], []
  for scene in filter(None, args.scenes.split(',')):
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
    'command': 'python benchmarks/unseen_scenes.py ' + ' '.join(sys.argv[1:]),
    'machine': common.machine(),
    'budget_s': args.budget_s,
    'scenes': scenes,
    'missing_scenes': missing,
    # A copy: keep_earlier adds carried-over configs here, not to the runs.
    'configs': dict(config_files),
    'runs': {},
    'summary': {},
  }
  out_path = os.path.join(common.RESULTS, f'{args.name}.json')
  keep_earlier(report, out_path)
  for name, overlays in config_files.items():
    runs = []
    for scene in scenes:
      print(f'{name} on {scene} ...', flush=True)
      result = run_one(name, overlays, scene, args)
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
  os.makedirs(common.RESULTS, exist_ok=True)
  utils.save_json(out_path, report)
  plot(report, os.path.join(common.RESULTS, f'{args.name}.png'))
  print(f'wrote benchmarks/results/{args.name}.json and .png')


if __name__ == '__main__':
  main()
