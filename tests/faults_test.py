"""Fault tests: SIGKILL at random moments, then resume; SIGTERM saves."""

import os
import signal
import subprocess
import sys
import time

import ckpt_util
import jax
import numpy as np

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


def test_sigkill_then_resume_matches_uninterrupted(tiny_scene, tmp_path):
  env = dict(os.environ, JAX_PLATFORMS='cpu')
  straight = str(tmp_path / 'straight')
  subprocess.run(
    _cmd(tiny_scene, straight), check=True, env=env, capture_output=True
  )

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
