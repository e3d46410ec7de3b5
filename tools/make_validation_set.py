"""Renders the validation set of unseen scenes, with its checks, in one go.

  .venv_scenes/bin/python tools/make_validation_set.py
    [--out_dir data/validation] [--scenes object_1,forward_3] [--skip_checks]

Four scenes drawn from content seeds the defaults were never tuned on (two
object scenes in the NeRF-synthetic layout, two forward-facing scenes in the
LLFF layout; tools/scene_spec.py), each with its thin-lens defocus ground
truth (every test pose at three lens settings, circles of confusion up to
12 px) and the z-depth of those poses. Sample counts are reduced from the
demo scenes' (256 in-focus and 1024 thin-lens samples per pixel against 512
and 4096) to fit about half an hour on 2 cores; the seed-agreement check of
each scene (written to OUT_DIR/SCENE_CHECKS.json) says whether the
path-tracing noise stays below 35 dB PSNR.
"""

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
SAMPLES = 256
DEFOCUS_SAMPLES = 1024
# name -> (layout, content seed, extra flags). The pose seed is the content
# seed too, so no scene shares the demo's cameras.
SCENES = {
  'object_1': ('blender', 1, ['--num_train=60', '--num_val=2', '--num_test=6']),
  'object_2': ('blender', 2, ['--num_train=60', '--num_val=2', '--num_test=6']),
  'forward_3': ('llff', 3, ['--width=128']),
  'forward_4': ('llff', 4, ['--width=128']),
}
MIN_AGREEMENT_DB = 35.0


def scene_flags(name: str, out_dir: str) -> list[str]:
  """The make_scene.py flags of one validation scene."""
  layout, seed, extra = SCENES[name]
  return [
    f'--layout={layout}',
    f'--scene_seed={seed}',
    f'--seed={seed}',
    f'--samples={SAMPLES}',
    f'--defocus_samples={DEFOCUS_SAMPLES}',
    f'--out_dir={os.path.join(out_dir, name)}',
    *extra,
  ]


def _run(flags: list[str]) -> None:
  cmd = [sys.executable, os.path.join(HERE, 'make_scene.py'), *flags]
  print('+ ' + ' '.join(cmd), flush=True)
  subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def main() -> None:
  """Renders (and checks) each named scene in turn."""
  parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  parser.add_argument(
    '--out_dir', default=os.path.join(REPO, 'data', 'validation')
  )
  parser.add_argument('--scenes', default=','.join(SCENES))
  parser.add_argument('--skip_checks', action='store_true')
  args = parser.parse_args()
  names = [n for n in args.scenes.split(',') if n]
  unknown = [n for n in names if n not in SCENES]
  if unknown:
    parser.error(f'unknown scene(s) {unknown}; known: {list(SCENES)}')
  checks_json = os.path.join(args.out_dir, 'SCENE_CHECKS.json')
  os.makedirs(args.out_dir, exist_ok=True)
  start = time.time()
  for name in names:
    scene_start = time.time()
    flags = scene_flags(name, args.out_dir)
    _run(flags + ['--clean'])
    if not args.skip_checks:
      # Seed agreement only: the aperture and depth-pass checks do not
      # depend on the scene (data/SCENE_CHECKS.json has them).
      _run(
        flags
        + ['--check', '--skip_aperture_check', f'--checks_json={checks_json}']
      )
      with open(checks_json) as f:
        checks = json.load(f)
      key = f'seed_agreement_{SCENES[name][0]}'
      checks[name] = checks.pop(key)
      with open(checks_json, 'w') as f:
        json.dump(checks, f, indent=2)
        f.write('\n')
      worst = min(
        checks[name]['in_focus_min_psnr'], checks[name]['defocus_min_psnr']
      )
      status = 'ok' if worst >= MIN_AGREEMENT_DB else 'BELOW 35 dB'
      print(f'{name}: seed agreement >= {worst:.2f} dB ({status})')
    print(f'{name}: {time.time() - scene_start:.0f} s', flush=True)
  print(f'validation set in {args.out_dir}: {time.time() - start:.0f} s')


if __name__ == '__main__':
  main()
