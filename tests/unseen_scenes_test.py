"""benchmarks/unseen_scenes.py: what it reuses, and how it splits the error."""

import os
import types

from bench_util import load_benchmark
import imageio.v3 as iio
import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope='module')
def unseen():
  return load_benchmark('unseen_scenes')


def write(path, text):
  path.write_text(text)
  return str(path)


def test_fingerprint_follows_includes_and_ignores_comments(unseen, tmp_path):
  inner = write(tmp_path / 'inner.gin', 'Config.batch_size = 512\n')
  outer = write(tmp_path / 'outer.gin', f"include '{inner}'\nConfig.lr = 1\n")
  reworded = write(
    tmp_path / 'reworded.gin',
    f"# a new comment\n\ninclude '{inner}'\n  Config.lr = 1\n",
  )
  base = unseen.gin_fingerprint([outer])
  assert unseen.gin_fingerprint([reworded]) == base
  (tmp_path / 'inner.gin').write_text('Config.batch_size = 256\n')
  assert unseen.gin_fingerprint([outer]) != base


def test_the_shipped_default_and_the_ipe_mlp_differ(unseen):
  ipe = unseen.gin_files_of('blender', unseen.CONFIGS['ipe'])
  default = unseen.gin_files_of('blender', unseen.CONFIGS['default'])
  assert unseen.gin_fingerprint(ipe) != unseen.gin_fingerprint(default)
  # Two names for the same files share their calibration's meaning.
  grid_means = unseen.gin_files_of('blender', unseen.CONFIGS['grid_means'])
  assert unseen.gin_fingerprint(grid_means) == unseen.gin_fingerprint(default)


def test_calibration_is_measured_again_when_the_config_changes(
  unseen, tmp_path, monkeypatch
):
  calls = []

  def fake_timed_train(_gin_files, bindings, *_):
    calls.append(bindings[0])
    steps = int(bindings[0].split('=')[1])
    return 5.0 + 0.01 * steps * (1 + len(calls) // 3)

  monkeypatch.setattr(unseen, 'timed_train', fake_timed_train)
  config = write(tmp_path / 'a.gin', 'Config.batch_size = 512\n')
  work = str(tmp_path / 'work')
  os.makedirs(work)
  first = unseen.calibrate([config], 'data', work, 'a_blender')
  assert first == pytest.approx(0.01)
  assert unseen.calibrate([config], 'data', work, 'a_blender') == first
  assert len(calls) == 2
  (tmp_path / 'a.gin').write_text('Config.batch_size = 1024\n')
  second = unseen.calibrate([config], 'data', work, 'a_blender')
  assert len(calls) == 4
  assert second == pytest.approx(0.02)


def test_a_bare_number_from_an_old_cache_is_kept(unseen, tmp_path):
  config = write(tmp_path / 'a.gin', 'Config.batch_size = 512\n')
  (tmp_path / 'calibration.json').write_text('{"a_blender": 0.075}')
  assert unseen.calibrate([config], 'data', str(tmp_path), 'a_blender') == 0.075


def test_a_run_dir_of_other_gin_files_is_an_error(unseen, tmp_path):
  a = write(tmp_path / 'a.gin', 'Config.batch_size = 512\n')
  b = write(tmp_path / 'b.gin', 'Config.batch_size = 1024\n')
  train_dir = str(tmp_path / 'run_object_1')
  fingerprint = unseen.check_run_config(train_dir, 'run', [a])
  assert unseen.check_run_config(train_dir, 'run', [a]) == fingerprint
  with pytest.raises(SystemExit, match='remove it or use another'):
    unseen.check_run_config(train_dir, 'run', [b])
  legacy = tmp_path / 'legacy_object_1'
  legacy.mkdir()
  assert unseen.check_run_config(str(legacy), 'legacy', [b]) != fingerprint


def test_depth_edges_mark_silhouettes_and_jumps_but_not_slopes(unseen):
  depth = np.full((20, 30), np.nan)
  depth[5:15, 5:12] = 2.0  # an object against no surface
  depth[5:15, 12:20] = np.linspace(2.0, 2.1, 8)  # a gentle slope beside it
  depth[5:15, 20:25] = 3.0  # a 43 % jump behind the slope's end
  edges = unseen.depth_edges(depth, width=1, jump=0.1)
  # The silhouette's outline, 1 px either side.
  assert edges[4, 8] and edges[5, 8] and edges[6, 8]
  assert not edges[7, 8] and not edges[2, 8]
  # The slope (1.4 % per pixel) is no edge; the jump at column 19/20 is.
  assert not edges[10, 14] and not edges[10, 17]
  assert edges[10, 18] and edges[10, 19] and edges[10, 20] and edges[10, 21]
  assert not edges[10, 22]
  assert not edges[0, 0]


def test_region_scores_pool_the_error_by_region(unseen, tmp_path):
  depth = np.full((1, 16, 16), np.nan)
  depth[0, 4:12, 4:12] = 2.0
  truth = np.zeros((1, 16, 16, 3), np.float32)
  render = np.zeros((16, 16, 3), np.float32)
  edges = unseen.depth_edges(depth[0])
  render[edges] = 0.2  # edge error 0.04 -> 13.98 dB, surfaces exact
  step_dir = tmp_path / 'eval' / 'step_7'
  step_dir.mkdir(parents=True)
  iio.imwrite(step_dir / 'r_0.png', np.round(render * 255).astype(np.uint8))
  test = types.SimpleNamespace(depths=depth, names=['r_0.png'], images=truth)
  scores = unseen.region_scores(str(tmp_path), 7, test, str(tmp_path))
  assert scores['a0_edge_psnr'] == pytest.approx(-10 * np.log10(0.04))
  assert scores['a0_surface_psnr'] == np.inf
  inner = np.isfinite(depth[0]) & ~edges
  assert scores['a0_surface_fraction'] == inner.sum() / 256


def test_reuse_only_skips_a_missing_run_and_creates_nothing(unseen, tmp_path):
  args = types.SimpleNamespace(
    data_root=os.path.join(REPO, 'data', 'validation'),
    work_dir=str(tmp_path),
    budget_s=300.0,
    reuse_only=True,
    steps_as=None,
  )
  assert unseen.run_one('default', [], 'object_1', args) is None
  assert os.listdir(tmp_path) == []


def test_a_finished_run_is_trained_on_only_at_its_own_steps_frac(unseen):
  def args(steps_frac, reuse_only=False, budget_s=300.0):
    return types.SimpleNamespace(
      budget_s=budget_s, steps_frac=steps_frac, reuse_only=reuse_only
    )

  old = {'budget_s': 300.0, 'steps': 3300}  # before --steps_frac: 1
  partner = {'budget_s': 300.0, 'steps': 2300, 'steps_frac': 0.7}
  assert unseen.reusable(old, args(1.0))
  assert not unseen.reusable(old, args(0.7))
  assert unseen.reusable(partner, args(0.7))
  assert not unseen.reusable(partner, args(1.0))
  # --reuse_only reports whatever finished at the budget, steps and all.
  assert unseen.reusable(partner, args(1.0, reuse_only=True))
  assert not unseen.reusable(partner, args(0.7, True, budget_s=900.0))
