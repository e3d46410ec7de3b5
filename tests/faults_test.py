"""Fault tests: SIGKILL, damaged checkpoints and two runs on one directory."""

import os
import shutil
import signal
import subprocess
import sys
import time

import ckpt_util
import jax
import numpy as np
import pytest

from nerfocus_jax import cli
from nerfocus_jax import configs

REPO = configs.REPO_DIR
DEBUG_GIN = os.path.join(REPO, 'gin_configs', 'debug.gin')
STEPS = 40


def _cmd(scene, train_dir):
  return [
    sys.executable,
    os.path.join(REPO, 'train.py'),
    f'--gin_configs={DEBUG_GIN}',
    f'--data_dir={scene}',
    f'--train_dir={train_dir}',
    f'--gin_bindings=Config.max_steps = {STEPS}',
    '--gin_bindings=Config.checkpoint_every = 3',
  ]


def _env():
  return dict(os.environ, JAX_PLATFORMS='cpu')


@pytest.fixture(scope='module')
def straight(tiny_scene, tmp_path_factory):
  """A run of STEPS steps straight through (checkpoints 39 and 40 kept)."""
  train_dir = str(tmp_path_factory.mktemp('faults') / 'straight')
  subprocess.run(
    _cmd(tiny_scene, train_dir), check=True, env=_env(), capture_output=True
  )
  return train_dir


def _final_params(train_dir):
  ckpt = os.path.join(train_dir, 'checkpoints')
  steps = sorted(int(s) for s in os.listdir(ckpt) if s.isdigit())
  path = os.path.join(ckpt, str(steps[-1]), 'default')
  return steps[-1], ckpt_util.restore_on_one_device(path)


def _wait_for_first_checkpoint(proc, train_dir, timeout=120):
  ckpt = os.path.join(train_dir, 'checkpoints')
  start = time.time()
  while time.time() - start < timeout and proc.poll() is None:
    if os.path.isdir(ckpt) and any(s.isdigit() for s in os.listdir(ckpt)):
      return
    time.sleep(0.05)


def test_sigkill_then_resume_matches_uninterrupted(
  tiny_scene, straight, tmp_path
):
  # Each restart also shows that a SIGKILLed run leaves no stale lock.
  env = _env()
  killed = str(tmp_path / 'killed')
  rng = np.random.default_rng(0)
  kills = 0
  for _ in range(2):
    proc = subprocess.Popen(
      _cmd(tiny_scene, killed),
      env=env,
      stdout=subprocess.DEVNULL,
      stderr=subprocess.DEVNULL,
    )
    _wait_for_first_checkpoint(proc, killed)
    # Kill at a random moment of the training loop, saves included.
    time.sleep(rng.uniform(0.0, 1.5))
    if proc.poll() is None:
      proc.send_signal(signal.SIGKILL)
      kills += 1
    proc.wait()
  assert kills >= 1
  final = subprocess.run(
    _cmd(tiny_scene, killed), env=env, capture_output=True, text=True
  )
  assert final.returncode == 0, final.stderr
  step_a, a = _final_params(straight)
  step_b, b = _final_params(killed)
  assert step_a == step_b == STEPS
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
    np.testing.assert_allclose(x, y, atol=1e-6, rtol=0)


def test_sigterm_saves_and_says_where(tiny_scene, tmp_path):
  env = dict(os.environ, JAX_PLATFORMS='cpu')
  train_dir = str(tmp_path / 'run')
  cmd = _cmd(tiny_scene, train_dir)
  cmd[-2] = '--gin_bindings=Config.max_steps = 100000'
  proc = subprocess.Popen(
    cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
  )
  _wait_for_first_checkpoint(proc, train_dir)
  proc.send_signal(signal.SIGTERM)
  _, err = proc.communicate(timeout=120)
  assert proc.returncode != 0
  assert 'SIGTERM: saved checkpoint at step' in err
  assert os.path.join(train_dir, 'checkpoints') in err


def _wait_for_lock(proc, train_dir, timeout=120):
  """Waits until proc holds train_dir's lock (its pid is in the file)."""
  path = os.path.join(train_dir, cli.LOCK_FILE)
  start = time.time()
  while time.time() - start < timeout and proc.poll() is None:
    if os.path.isfile(path) and open(path).read().split()[:1] == [
      str(proc.pid)
    ]:
      return
    time.sleep(0.05)
  raise AssertionError(f'{proc.pid} never locked {train_dir}')


@pytest.fixture(scope='module')
def damaged_resume(tiny_scene, straight, tmp_path_factory):
  """A copy of straight with its newest checkpoint cut short, resumed.

  While the resuming train.py holds the lock (paused, so that it cannot
  finish first), a second train.py is started on the same directory. One
  pair of runs serves the tests of both behaviours.
  """
  damaged = str(tmp_path_factory.mktemp('faults') / 'damaged')
  shutil.copytree(straight, damaged)
  newest = os.path.join(damaged, 'checkpoints', str(STEPS))
  files = sorted(
    (
      os.path.join(root, name)
      for root, _, names in os.walk(newest)
      for name in names
    ),
    key=os.path.getsize,
  )
  for path in files[-3:]:  # A partial copy: the three largest cut short.
    os.truncate(path, 100)
  num_events = len(_events(damaged))
  cmd = _cmd(tiny_scene, damaged)
  first = subprocess.Popen(
    cmd,
    env=_env(),
    stdout=subprocess.DEVNULL,
    stderr=subprocess.PIPE,
    text=True,
  )
  try:
    _wait_for_lock(first, damaged)
    first.send_signal(signal.SIGSTOP)
    start = time.time()
    second = subprocess.run(
      cmd, env=_env(), capture_output=True, text=True, timeout=120
    )
    seconds = time.time() - start
    first.send_signal(signal.SIGCONT)
    _, first_err = first.communicate(timeout=300)
  finally:
    if first.poll() is None:
      first.kill()
  return {
    'dir': damaged,
    'new_events': len(_events(damaged)) - num_events,
    'first': (first.pid, first.returncode, first_err),
    'second': second,
    'second_seconds': seconds,
  }


def _events(train_dir):
  return [f for f in os.listdir(train_dir) if f.startswith('events.out')]


def test_truncated_newest_checkpoint_resumes_from_the_previous(
  straight, damaged_resume
):
  damaged = damaged_resume['dir']
  _, returncode, err = damaged_resume['first']
  assert returncode == 0, err
  assert 'Traceback' not in err
  lines = [line for line in err.splitlines() if 'cannot be read' in line]
  assert len(lines) == 1, err
  ckpt = os.path.join(damaged, 'checkpoints')
  assert lines[0].startswith(
    f'checkpoint {STEPS} in {ckpt}/{STEPS} cannot be read ('
  )
  assert lines[0].endswith(f'moved to {ckpt}/corrupt-{STEPS}')
  assert f'resuming from step {STEPS - 1}' in err
  assert sorted(os.listdir(ckpt)) == ['39', '40', 'corrupt-40']
  # Step 40 again, from 39: what the uninterrupted run has at 40.
  step_a, a = _final_params(straight)
  step_b, b = _final_params(damaged)
  assert step_a == step_b == STEPS
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
    np.testing.assert_allclose(x, y, atol=1e-6, rtol=0)


def test_a_second_trainer_on_one_dir_exits_and_the_first_finishes(
  damaged_resume,
):
  pid, returncode, err = damaged_resume['first']
  second = damaged_resume['second']
  assert second.returncode != 0
  assert 'Traceback' not in second.stderr
  assert second.stderr.strip().splitlines()[-1] == (
    f'train.py: error: {damaged_resume["dir"]} is in use by another '
    f'train.py (process {pid} on {os.uname().nodename}); wait for it to '
    'end or use another --train_dir'
  )
  # Start-up only (imports, a loaded machine); it trains nothing.
  assert damaged_resume['second_seconds'] < 60
  assert returncode == 0, err
  assert f'done: step {STEPS}' in err
  # The second wrote no event file (nor anything else but its error).
  assert damaged_resume['new_events'] == 1


def test_the_lock_dies_with_its_holder(tmp_path):
  train_dir = str(tmp_path)
  lock = cli.lock_train_dir(train_dir)
  with pytest.raises(cli.TrainDirBusyError, match=f'process {os.getpid()} '):
    cli.lock_train_dir(train_dir)
  lock.close()
  holder = subprocess.Popen(
    [
      sys.executable,
      '-c',
      'import sys, time; from nerfocus_jax import cli; '
      'lock = cli.lock_train_dir(sys.argv[1]); time.sleep(600)',
      train_dir,
    ],
    env=_env(),
  )
  try:
    _wait_for_lock(holder, train_dir)
    with pytest.raises(cli.TrainDirBusyError, match=f'process {holder.pid} '):
      cli.lock_train_dir(train_dir)
  finally:
    holder.send_signal(signal.SIGKILL)
    holder.wait()
  cli.lock_train_dir(train_dir).close()
