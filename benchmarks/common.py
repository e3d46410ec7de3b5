"""Shared by the benchmark scripts: the named configs, runs, timing.

CONFIGS is the one registry of the configs the benchmarks measure, by name,
and parse_configs the one parser of a --configs flag. gin_fingerprint ties a
run or a calibration to the bindings its config parses to. The scoring of
renders against ground truth is in scoring.py.
"""

from collections.abc import Callable
import dataclasses
import hashlib
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from typing import Any
from typing import Optional

import gin
import jax
import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Each benchmark writes its JSON and figures to RESULTS/<benchmark>/.
RESULTS = os.path.join(REPO, 'benchmarks', 'results')
sys.path.insert(0, REPO)

from nerfocus_jax import batching  # noqa: E402
from nerfocus_jax import cli  # noqa: E402
from nerfocus_jax import configs  # noqa: E402
from nerfocus_jax import datasets  # noqa: E402
from nerfocus_jax import models  # noqa: E402, F401 (gin configurables)
from nerfocus_jax import train_utils  # noqa: E402
from nerfocus_jax import utils  # noqa: E402


@dataclasses.dataclass(frozen=True)
class BenchConfig:
  """A config the benchmarks train or time: gin files per layout, bindings.

  Attributes:
    files: layout ('blender': object scenes, 'llff': forward-facing) -> the
      gin files, relative to the repository, in order.
    bindings: gin bindings applied after the files.
  """

  files: dict[str, tuple[str, ...]]
  bindings: tuple[str, ...] = ()

  def gin_files(self, layout: str) -> list[str]:
    """The gin files for a scene of this layout."""
    if layout not in self.files:
      raise SystemExit(f'no config files for layout {layout!r}')
    return list(self.files[layout])

  def plus(
    self, *overlays: str, bindings: tuple[str, ...] = ()
  ) -> 'BenchConfig':
    """This config with overlay files (on every layout) and bindings."""
    return BenchConfig(
      {layout: files + overlays for layout, files in self.files.items()},
      self.bindings + tuple(bindings),
    )

  def to_json(self) -> dict:
    """The files per layout and the bindings, for a results file."""
    out = {layout: list(files) for layout, files in self.files.items()}
    return {**out, 'bindings': list(self.bindings)} if self.bindings else out


def _gin(name: str) -> str:
  return f'gin_configs/{name}'


DEFAULT = BenchConfig(
  {'blender': (_gin('demo.gin'),), 'llff': (_gin('llff_demo.gin'),)}
)
IPE = BenchConfig(
  {'blender': (_gin('demo_ipe.gin'),), 'llff': (_gin('llff_demo_ipe.gin'),)}
)
NO_PTRAINING = _gin('baselines/mipnerf.gin')
MULTISAMPLE = _gin('fields/grid_multisample.gin')
ANNEAL = _gin('blur/anneal.gin')
# Name -> config. Names say what the config is: its field ('default' is the
# shipped default, the grid read at the frustum means; 'ipe' the IPE MLP of
# mip-NeRF and the paper; 'paper' the paper's sizes), then what an overlay
# changes. Every config P-trains unless named otherwise.
CONFIGS = {
  'default': DEFAULT,
  'default_no_ptraining': DEFAULT.plus(NO_PTRAINING),
  'default_anneal': DEFAULT.plus(ANNEAL),
  # A colour correction per training image (Config.per_image_exposure).
  'default_exposure': DEFAULT.plus(
    bindings=('Config.per_image_exposure = True',)
  ),
  'grid_multisample': DEFAULT.plus(MULTISAMPLE),
  'grid_multisample_no_ptraining': DEFAULT.plus(MULTISAMPLE, NO_PTRAINING),
  # The coarse pass multisampled too (it reads the means by default).
  'grid_multisample_both_passes': DEFAULT.plus(
    MULTISAMPLE, bindings=('Grid.coarse_multisamples = None',)
  ),
  'grid_wide': DEFAULT.plus(_gin('fields/grid_wide.gin')),
  'grid_cross_section': DEFAULT.plus(_gin('fields/grid_cross_section.gin')),
  # The finest level at 2 cells per pixel (Grid.cells_per_pixel).
  'grid_nyquist': DEFAULT.plus(_gin('fields/grid_nyquist.gin')),
  # ... with a table of up to 2^17 rows, and wide cones multisampled too.
  'grid_nyquist_table17': DEFAULT.plus(
    _gin('fields/grid_nyquist.gin'), _gin('fields/grid_table17.gin')
  ),
  # Wide cones read no fine level (Grid.downweighting = 'gaussian').
  'grid_prefilter': DEFAULT.plus(_gin('fields/grid_prefilter.gin')),
  'grid_nyquist_table17_prefilter': DEFAULT.plus(
    _gin('fields/grid_nyquist.gin'),
    _gin('fields/grid_table17.gin'),
    _gin('fields/grid_prefilter.gin'),
  ),
  'grid_nyquist_table17_wide': DEFAULT.plus(
    _gin('fields/grid_nyquist.gin'),
    _gin('fields/grid_table17.gin'),
    _gin('fields/grid_wide.gin'),
  ),
  # The coarse pass as a density-only proposal grid (Model.coarse_field)
  # is the default's since fields/grid.gin took it: results named
  # 'grid_proposal' were measured with it as an overlay. The default before
  # that: the coarse pass through the grid and a coarse
  # MLP, 32 + 32 samples.
  'grid_coarse_mlp': DEFAULT.plus(_gin('fields/grid_coarse_mlp.gin')),
  # The proposal's density bounded over a wide cone's cross-section.
  'grid_proposal_cone': DEFAULT.plus(
    _gin('fields/grid_proposal.gin'), _gin('fields/grid_proposal_cone.gin')
  ),
  # The default not told the background colour: for photos whose backdrop
  # is in the image (tools/flatten_alpha.py).
  'default_no_bkgd': DEFAULT.plus(bindings=('Config.white_bkgd = False',)),
  # ... with the backdrop's colour learned (gin_configs/backdrop.gin).
  'default_learned_bkgd': DEFAULT.plus(_gin('backdrop.gin')),
  # Unbounded scenes: mip-NeRF 360's contraction, samples in disparity and
  # the proposal grid (gin_configs/unbounded.gin).
  'unbounded': DEFAULT.plus(_gin('unbounded.gin')),
  # The same for an object scene (the Blender layout's objects fit in a
  # ball of radius 1.3): the backdrop of its photos goes to the far 1e3.
  'unbounded_object': DEFAULT.plus(
    _gin('unbounded.gin'), bindings=('Model.foreground_radius = 1.5',)
  ),
  'ipe': IPE,
  'ipe_anneal': IPE.plus(ANNEAL),
  # mip-NeRF: the IPE MLP without P-training.
  'mipnerf': IPE.plus(NO_PTRAINING),
  # NeRF: positional encoding of the frustum means, no P-training.
  'nerf': IPE.plus(_gin('baselines/nerf.gin')),
  'paper': BenchConfig(
    {'blender': (_gin('blender.gin'),), 'llff': (_gin('llff.gin'),)}
  ),
}
CONFIGS_HELP = (
  'Comma-separated configs: names from benchmarks/common.py CONFIGS '
  f'({", ".join(CONFIGS)}), or NAME=a.gin+b.gin, the default config '
  '(demo.gin / llff_demo.gin) with those overlay files after it, in order.'
)


def parse_configs(text: str) -> dict[str, BenchConfig]:
  """A --configs flag: 'default,NAME=a.gin+b.gin' -> {name: config}.

  A bare name is looked up in CONFIGS; NAME=a.gin+b.gin is the default
  config with those overlays (paths relative to the repository or absolute).

  Raises:
    SystemExit: an unknown name (the message lists the known ones), or a
      gin file that does not exist.
  """
  out = {}
  for item in filter(None, text.split(',')):
    name, _, files = item.partition('=')
    if files:
      out[name] = DEFAULT.plus(*files.split('+'))
    elif name in CONFIGS:
      out[name] = CONFIGS[name]
    else:
      raise SystemExit(f'unknown config {name!r}; known: {", ".join(CONFIGS)}')
    for layout_files in out[name].files.values():
      for path in layout_files:
        if not os.path.isfile(os.path.join(REPO, path)):
          raise SystemExit(f'config {name}: {path} not found')
  return out


def parse_config(text: str) -> tuple[str, BenchConfig]:
  """A --config flag: one entry of parse_configs' form -> (name, config)."""
  parsed = parse_configs(text)
  if len(parsed) != 1:
    raise SystemExit(f'expected one config, got {text!r}')
  return next(iter(parsed.items()))


def scene_layout(data_dir: str) -> str:
  """'blender' or 'llff', from the scene's scene_info.json."""
  return utils.load_json(os.path.join(data_dir, 'scene_info.json'))['layout']


def scene_bindings(data_dir: str) -> tuple[str, ...]:
  """Gin bindings a scene needs beyond its layout's config files.

  An unbounded scene (scene_info.json 'bounded': false, the walk-around)
  gets the near and far its scene_info.json recommends instead of the
  Blender layout's near 2 / far 6; every other scene none. (A contraction's
  foreground ball comes from the training cameras: unbounded.gin,
  grid_sizing.foreground_from_cameras.)
  """
  info = utils.load_json(os.path.join(data_dir, 'scene_info.json'))
  if info.get('bounded', True):
    return ()
  return (f'Config.near = {info["near"]}', f'Config.far = {info["far"]}')


def gin_fingerprint(gin_files: list[str], bindings=()) -> str:
  """A hash of the bindings the gin files (then bindings) parse to.

  gin.config_str() of a clean parse: comments, blank lines and how the
  bindings are split into files and includes do not count, so a reworded
  comment or a reorganised config keeps its fingerprint; a changed value
  changes it. Code defaults (a configurable's default argument) are not
  covered: a change there still needs a new --work_dir. It leaves gin
  cleared: every user of gin here parses afresh (configs.parse_gin).

  Args:
    gin_files: paths relative to the repository, or absolute.
    bindings: gin bindings applied after the files.
  """
  configs.parse_gin(
    [os.path.join(REPO, path) for path in gin_files], list(bindings)
  )
  text = gin.config_str()
  gin.clear_config()
  return hashlib.sha256(text.encode()).hexdigest()[:16]


def results_dir(benchmark: str) -> str:
  """RESULTS/<benchmark>, made if missing: where a benchmark writes."""
  path = os.path.join(RESULTS, benchmark)
  os.makedirs(path, exist_ok=True)
  return path


def save_report(path: str, fields: dict, in_process: bool = False):
  """Writes a benchmark's results JSON: its command and machine, then fields.

  Args:
    path: the file, under results_dir(benchmark) unless --out says otherwise.
    fields: the results.
    in_process: as for machine().
  """
  os.makedirs(os.path.dirname(path), exist_ok=True)
  report = {'command': command_line(), 'machine': machine(in_process)}
  utils.save_json(path, {**report, **fields})


def save_chart(fig, ax, path: str, dpi: int = 120, **legend):
  """Finishes a benchmark's chart (grid, legend), writes it and closes it.

  Args:
    fig: the matplotlib figure.
    ax: its axes.
    path: the PNG file.
    dpi: its resolution.
    **legend: ax.legend's arguments (default fontsize 6).
  """
  import matplotlib.pyplot as plt  # noqa: PLC0415 (only where charts are)

  ax.grid(alpha=0.3)
  ax.legend(**(legend or {'fontsize': 6}))
  fig.tight_layout()
  fig.savefig(path, dpi=dpi)
  plt.close(fig)


def machine(in_process: bool = False) -> str:
  """A short description of this machine for the reports.

  Args:
    in_process: the benchmark computes in this process, so its device count
      is the one measured; otherwise (train.py and eval.py subprocesses, which
      split the CPU themselves, see cli.set_cpu_devices) it is left out and
      the tables give each run's own.
  """
  devices = jax.devices()
  count = f'{len(devices)} ' if in_process else ''
  return (
    f'{platform.machine()}, {os.cpu_count()} cores, '
    f'{count}{devices[0].platform} device(s), jax {jax.__version__}'
  )


def time_fn(fn: Callable[[], object], repeats: int) -> float:
  """Median seconds per call of fn() (which must block), after warm-up."""
  fn()
  fn()
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    fn()
    times.append(time.perf_counter() - start)
  return float(np.median(times))


def cpu_seconds() -> float:
  """This process's CPU time (user + system) over the machine's cores."""
  usage = resource.getrusage(resource.RUSAGE_SELF)
  return (usage.ru_utime + usage.ru_stime) / os.cpu_count()


def time_rounds(
  calls: dict[str, Callable[[], object]], repeats: int, rounds: int
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
  """Wall and CPU seconds per call of each blocking call, in alternating rounds.

  Each round times repeats calls of every entry in turn, so a slow spell of
  a shared machine falls on all of them alike; a line per round shows
  progress. The calls are taken as warm (compiled) already.

  Args:
    calls: name -> a no-argument call that blocks until its work is done.
    repeats: calls timed together in a round.
    rounds: how many rounds.

  Returns:
    {name: [wall seconds per call, one a round]} and the same of CPU
    seconds (cpu_seconds, over the machine's cores).
  """
  wall = {name: [] for name in calls}
  cpu = {name: [] for name in calls}
  for r in range(rounds):
    for name, fn in calls.items():
      start, start_cpu = time.perf_counter(), cpu_seconds()
      for _ in range(repeats):
        fn()
      wall[name].append((time.perf_counter() - start) / repeats)
      cpu[name].append((cpu_seconds() - start_cpu) / repeats)
    print(
      f'round {r + 1}/{rounds}: '
      + ', '.join(f'{n} {wall[n][-1] * 1000:.1f} ms' for n in calls),
      flush=True,
    )
  return wall, cpu


def synthetic_rays(n: int, rng: np.random.Generator) -> utils.Rays:
  """Draws n random rays of an object scene (t in [2, 6], lens off)."""
  dirs = rng.normal(size=(n, 3)).astype(np.float32)
  dirs[:, 2] = -1.0
  ones = np.ones((n, 1), np.float32)
  return utils.Rays(
    origins=rng.normal(size=(n, 3)).astype(np.float32) * 0.1,
    directions=dirs,
    viewdirs=dirs / np.linalg.norm(dirs, axis=-1, keepdims=True),
    radii=ones * 1e-3,
    near=ones * 2.0,
    far=ones * 6.0,
    aperture=ones * 0.0,
    focus_dist=ones * 4.0,
    ndc_near=ones * 0.0,
    ndc_focal=ones * 0.0,
  )


class RaysOnly:
  """The minimum of a Dataset that create_train_state needs: its rays."""

  def __init__(self, rays: utils.Rays):
    self.rays = rays


@dataclasses.dataclass
class StepRunner:
  """A config's jitted train step on a scene's rays, compiled and warm.

  Attributes:
    run: run() takes one step (a fresh batch of pixels) and blocks.
    holder: {'state', 'rng', 'step'}: the state run() updates.
    train_step: the jitted step, train_step(rng, state, data, indices).
    model: the Model.
    config: the Config.
    data: the device-resident batching.TrainData.
    sizing: the grid sizing (cli.configure_grid), or None.
  """

  run: Callable[[], None]
  holder: dict
  train_step: Callable
  model: Any
  config: Any
  data: Any
  sizing: Optional[dict]

  def indices(self, step: int) -> np.ndarray:
    """Step's pixel indices (run() draws the same ones)."""
    num_pixels = self.data.rays.origins.shape[0]
    return np.random.default_rng([0, step]).integers(
      0, num_pixels, self.config.batch_size, np.int32
    )


def build_step(gin_files, bindings, data_dir) -> StepRunner:
  """One config's jitted train step on a scene's rays, compiled.

  The step is compiled here, while this config's gin bindings are the
  parsed ones, and taken once.
  """
  with tempfile.TemporaryDirectory() as tmp:
    configs.parse_gin(gin_files, bindings, data_dir=data_dir, train_dir=tmp)
    config = configs.load_config()
    dataset = datasets.load_dataset('train', config)
    sizing = cli.configure_grid(config, dataset, write=True)
    num_exposure = dataset.num_split_images if config.per_image_exposure else 0
    model, state, lr_fn = train_utils.create_train_state(
      jax.random.PRNGKey(0), dataset, config, 0, num_exposure
    )
    data = jax.device_put(batching.make_train_data(dataset, config))
  train_step = jax.jit(
    train_utils.create_train_step(
      model, dataclasses.replace(config, disable_jit=True), lr_fn
    )
  )
  holder = {'state': state, 'rng': jax.random.PRNGKey(1), 'step': 0}
  runner = StepRunner(
    lambda: None, holder, train_step, model, config, data, sizing
  )

  def run_step():
    holder['step'] += 1
    holder['state'], stats, holder['rng'] = train_step(
      holder['rng'], holder['state'], data, runner.indices(holder['step'])
    )
    jax.block_until_ready(stats['loss'])

  runner.run = run_step
  run_step()
  return runner


def has_checkpoint(train_dir: str) -> bool:
  """Whether train_dir holds at least one finished checkpoint."""
  ckpt = os.path.join(train_dir, 'checkpoints')
  return os.path.isdir(ckpt) and any(s.isdigit() for s in os.listdir(ckpt))


def _command(script, gin_files, bindings, data_dir, train_dir) -> list[str]:
  cmd = [sys.executable, os.path.join(REPO, script)]
  cmd += [f'--gin_configs={g}' for g in gin_files]
  cmd += [f'--gin_bindings={b}' for b in bindings]
  return cmd + [f'--data_dir={data_dir}', f'--train_dir={train_dir}']


def train(
  gin_files, bindings, data_dir, train_dir, log=None, resume=False
) -> float:
  """Runs train.py; returns seconds.

  Unless resume, a train_dir that already holds a checkpoint is left alone
  (returns NaN); with resume, train.py continues from it.
  """
  if has_checkpoint(train_dir) and not resume:
    return float('nan')
  cmd = _command('train.py', gin_files, bindings, data_dir, train_dir)
  start = time.time()
  with open(log or os.devnull, 'a') as f:
    subprocess.run(cmd, check=True, stdout=f, stderr=subprocess.STDOUT)
  return time.time() - start


def loop_seconds(train_dir: str) -> float:
  """Training-loop seconds train.py recorded in TRAIN_DIR/timing.json."""
  runs = utils.load_json(os.path.join(train_dir, 'timing.json'))
  return float(sum(r['seconds'] for r in runs))


def finished_eval(train_dir, step):
  """The metrics eval.py --defocus wrote for train_dir at step, or None.

  Metrics from before eval.py scored LPIPS (no 'lpips_net') are stale.
  """
  path = os.path.join(train_dir, 'eval', 'metrics.json')
  if not os.path.isfile(path):
    return None
  metrics = utils.load_json(path)
  if metrics['step'] != step or 'defocus' not in metrics:
    return None
  if 'lpips_net' not in metrics:
    return None
  return metrics


def lpips_scores(metrics: dict) -> dict:
  """'lpips' (A = 0) and 'defocus_lpips' of eval.py's metrics (None: none)."""
  return {
    'lpips': metrics.get('lpips'),
    'defocus_lpips': metrics.get('defocus', {}).get('lpips'),
  }


def run_eval(gin_files, bindings, data_dir, train_dir, defocus=False):
  """Runs eval.py; returns the metrics dict it wrote."""
  cmd = _command('eval.py', gin_files, bindings, data_dir, train_dir)
  if defocus:
    cmd.append('--defocus')
  subprocess.run(
    cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
  )
  return utils.load_json(os.path.join(train_dir, 'eval', 'metrics.json'))


def trained_to(train_dir: str, step: int) -> bool:
  """Whether train.py's timing.json says train_dir reached step."""
  path = os.path.join(train_dir, 'timing.json')
  if not os.path.isfile(path):
    return False
  return max(t['to_step'] for t in utils.load_json(path)) >= step


def seed_run_name(config_name: str, size: str, seed: int) -> str:
  """The work-dir name of a staged run (speed_accuracy, price_of_defocus)."""
  return f'{config_name}_{size}_s{seed}'


def train_in_stages(
  name, gin_files, bindings, stages, data_dir, work_dir
) -> list[dict]:
  """Trains WORK_DIR/name in stages; returns its test PSNR-over-time curve.

  The run's schedule is for the last stage (Config.stop_at_step ends the
  others); after each it is evaluated on the test split. Each stage's
  evaluation is kept in TRAIN_DIR/curve.json: once a run has moved past a
  stage, its checkpoint is gone and cannot be evaluated again.

  Args:
    name: the run's directory name under work_dir.
    gin_files: its gin files.
    bindings: its gin bindings (seed, sizes); max_steps is added.
    stages: increasing steps to stop and evaluate at.
    data_dir: the scene.
    work_dir: where the run and its log live.

  Returns:
    Per stage: stop_at_step, step, seconds (the training loop's own wall
    clock, TRAIN_DIR/timing.json), psnr, ssim, num_params.
  """
  train_dir = os.path.join(work_dir, name)
  bindings = list(bindings) + [
    f'Config.max_steps = {stages[-1]}',
    'Config.eval_every = 0',
  ]
  curve_path = os.path.join(train_dir, 'curve.json')
  done = {}
  if os.path.isfile(curve_path):
    done = {p['stop_at_step']: p for p in utils.load_json(curve_path)}
  curve = []
  for stage in stages:
    if stage in done:
      curve.append(done[stage])
      continue
    if trained_to(train_dir, stage + 1):
      raise RuntimeError(
        f'{train_dir} is trained past step {stage} but has no evaluation '
        'of it; use another --work_dir or add the stage to the first run'
      )
    if not trained_to(train_dir, stage):
      train(
        gin_files,
        bindings + [f'Config.stop_at_step = {stage}'],
        data_dir,
        train_dir,
        log=os.path.join(work_dir, name + '.log'),
        resume=True,
      )
    metrics = run_eval(gin_files, bindings, data_dir, train_dir)
    timing = utils.load_json(os.path.join(train_dir, 'timing.json'))
    curve.append(
      {
        'stop_at_step': stage,
        'step': metrics['step'],
        'seconds': sum(t['seconds'] for t in timing if t['to_step'] <= stage),
        'psnr': metrics['psnr'],
        'ssim': metrics['ssim'],
        'num_params': metrics['num_params'],
      }
    )
    done[stage] = curve[-1]
    utils.save_json(curve_path, [done[k] for k in sorted(done)])
    print(f'{name}: {curve[-1]}', flush=True)
  return curve


def command_line() -> str:
  """This benchmark's command as it was typed, for its results file."""
  script = os.path.relpath(os.path.abspath(sys.argv[0]), REPO)
  return ' '.join(['python', script] + sys.argv[1:])
