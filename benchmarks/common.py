"""Helpers shared by the benchmark scripts: training runs, loading, timing."""

import os
import platform
import subprocess
import sys
import time

import jax

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(REPO, 'benchmarks', 'results')
sys.path.insert(0, REPO)

from nerfocus_jax import utils  # noqa: E402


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


def has_checkpoint(train_dir: str) -> bool:
  """Whether train_dir holds at least one finished checkpoint."""
  ckpt = os.path.join(train_dir, 'checkpoints')
  return os.path.isdir(ckpt) and any(s.isdigit() for s in os.listdir(ckpt))


def train(
  gin_files, bindings, data_dir, train_dir, log=None, resume=False
) -> float:
  """Runs train.py; returns seconds.

  Unless resume, a train_dir that already holds a checkpoint is left alone
  (returns NaN); with resume, train.py continues from it.
  """
  if has_checkpoint(train_dir) and not resume:
    return float('nan')
  cmd = [sys.executable, os.path.join(REPO, 'train.py')]
  cmd += [f'--gin_configs={g}' for g in gin_files]
  cmd += [f'--gin_bindings={b}' for b in bindings]
  cmd += [f'--data_dir={data_dir}', f'--train_dir={train_dir}']
  start = time.time()
  with open(log or os.devnull, 'a') as f:
    subprocess.run(cmd, check=True, stdout=f, stderr=subprocess.STDOUT)
  return time.time() - start


def loop_seconds(train_dir: str) -> float:
  """Training-loop seconds train.py recorded in TRAIN_DIR/timing.json."""
  runs = utils.load_json(os.path.join(train_dir, 'timing.json'))
  return float(sum(r['seconds'] for r in runs))


def finished_eval(train_dir, step):
  """The metrics eval.py --defocus wrote for train_dir at step, or None."""
  path = os.path.join(train_dir, 'eval', 'metrics.json')
  if not os.path.isfile(path):
    return None
  metrics = utils.load_json(path)
  if metrics['step'] != step or 'defocus' not in metrics:
    return None
  return metrics


def run_eval(gin_files, bindings, data_dir, train_dir, defocus=False):
  """Runs eval.py; returns the metrics dict it wrote."""
  cmd = [sys.executable, os.path.join(REPO, 'eval.py')]
  cmd += [f'--gin_configs={g}' for g in gin_files]
  cmd += [f'--gin_bindings={b}' for b in bindings]
  cmd += [f'--data_dir={data_dir}', f'--train_dir={train_dir}']
  if defocus:
    cmd.append('--defocus')
  subprocess.run(
    cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
  )
  return utils.load_json(os.path.join(train_dir, 'eval', 'metrics.json'))
