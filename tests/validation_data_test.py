"""Checks the shipped validation set of unseen scenes (data/validation/).

The scenes come from tools/make_validation_set.py; these checks need no
Blender: the recorded content must be what the content seed draws today,
the loaders must read every scene with its defocus ground truth, and the
ground truth must have the circles of confusion and the path-tracing
agreement the validation set promises.
"""

import json
import os
import sys

import numpy as np
import pytest

from nerfocus_jax import configs
from nerfocus_jax import datasets

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VALIDATION_DIR = os.path.join(REPO, 'data', 'validation')
sys.path.insert(0, os.path.join(REPO, 'tools'))

import make_validation_set  # noqa: E402
import scene_spec  # noqa: E402

SCENES = sorted(make_validation_set.SCENES)


def _info(name):
  with open(os.path.join(VALIDATION_DIR, name, 'scene_info.json')) as f:
    return json.load(f)


def _config(name):
  layout = make_validation_set.SCENES[name][0]
  data_dir = os.path.join(VALIDATION_DIR, name)
  if layout == 'blender':
    return configs.Config(dataset_loader='blender', data_dir=data_dir)
  return configs.Config(
    dataset_loader='llff', data_dir=data_dir, white_bkgd=False, use_ndc=True
  )


def test_the_set_has_two_object_and_two_forward_scenes():
  layouts = [make_validation_set.SCENES[n][0] for n in SCENES]
  assert layouts.count('blender') == 2 and layouts.count('llff') == 2
  seeds = [make_validation_set.SCENES[n][1] for n in SCENES]
  assert 0 not in seeds and len(set(seeds)) == len(seeds)


@pytest.mark.parametrize('name', SCENES)
def test_recorded_content_is_what_the_seed_draws(name):
  info = _info(name)
  layout, seed, _ = make_validation_set.SCENES[name]
  assert info['layout'] == layout and info['scene_seed'] == seed
  assert info['samples'] == make_validation_set.SAMPLES
  assert info['defocus_samples'] == make_validation_set.DEFOCUS_SAMPLES
  drawn = scene_spec.draw_scene(layout, seed, info['width'])
  assert json.loads(json.dumps(drawn)) == info['content']


@pytest.mark.parametrize('name', SCENES)
def test_scene_loads_with_defocus_truth_and_depth(name):
  config = _config(name)
  test = datasets.load_dataset('test', config)
  defocus = datasets.load_defocus(config)
  assert defocus is not None
  poses = np.unique(defocus.pose_indices)
  assert len(poses) >= 3
  assert len(defocus.names) == 3 * len(poses)
  assert np.all(np.isfinite(test.images)) and test.images.shape[0] >= 3
  data_dir = config.data_dir
  max_coc = []
  for m in range(len(defocus.names)):
    if make_validation_set.SCENES[name][0] == 'blender':
      depth = test.depths[defocus.pose_indices[m]]
    else:
      path = os.path.join(
        data_dir, 'depth', f'image{defocus.pose_indices[m]:03d}.npy'
      )
      depth = np.load(path)
    z = depth[np.isfinite(depth) & (depth > 0)]
    assert z.size > 0.1 * depth.size
    aperture = defocus.apertures_file[m]
    focus = defocus.focus_dists_file[m]
    coc = aperture * np.abs(focus - z) / focus * defocus.focal / z
    max_coc.append(coc.max())
  # The large-aperture setting reaches 12 px; none goes far beyond.
  assert 11.0 <= max(max_coc) <= 12.5


def test_seed_agreement_of_every_scene_is_at_least_35_db():
  with open(os.path.join(VALIDATION_DIR, 'SCENE_CHECKS.json')) as f:
    checks = json.load(f)
  for name in SCENES:
    assert checks[name]['in_focus_min_psnr'] >= 35.0, name
    assert checks[name]['defocus_min_psnr'] >= 35.0, name
