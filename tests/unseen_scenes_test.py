"""benchmarks/unseen_scenes.py: what it reuses and when it measures again."""

import json
import os
import types

from bench_util import load_benchmark
import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope='module')
def unseen():
  return load_benchmark('unseen_scenes')


def write(path, text):
  path.write_text(text)
  return str(path)


def test_the_shipped_default_and_the_ipe_mlp_differ(unseen):
  common = unseen.common
  ipe = common.CONFIGS['ipe'].gin_files('blender')
  default = common.CONFIGS['default'].gin_files('blender')
  assert common.gin_fingerprint(ipe) != common.gin_fingerprint(default)
  # An overlay that binds nothing new leaves the default's fingerprint, so
  # its runs and calibrations are the default's.
  same = common.parse_configs('same=gin_configs/fields/grid.gin')['same']
  assert common.gin_fingerprint(same.gin_files('blender')) == (
    common.gin_fingerprint(default)
  )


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
  # The same bindings from another file are the same config.
  moved = write(tmp_path / 'moved.gin', '# moved\nConfig.batch_size = 512\n')
  assert unseen.check_run_config(train_dir, 'run', [moved]) == fingerprint
  with pytest.raises(SystemExit, match='remove it or use another') as error:
    unseen.check_run_config(train_dir, 'run', [b])
  assert fingerprint in str(error.value) and a in str(error.value)
  with pytest.raises(SystemExit, match='remove it or use another'):
    unseen.check_run_config(train_dir, 'run', [a], ['Config.batch_size = 1024'])
  legacy = tmp_path / 'legacy_object_1'
  legacy.mkdir()
  assert unseen.check_run_config(str(legacy), 'legacy', [b]) != fingerprint


def test_reuse_only_skips_a_missing_run_and_creates_nothing(unseen, tmp_path):
  args = types.SimpleNamespace(
    data_root=os.path.join(REPO, 'data', 'validation'),
    work_dir=str(tmp_path),
    budget_s=300.0,
    reuse_only=True,
    steps_as=None,
  )
  default = unseen.common.CONFIGS['default']
  assert unseen.run_one('default', default, 'object_1', args) is None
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


def _finished_run(unseen, tmp_path, **result):
  """A work dir with a finished default run on object_1, as run_one left it."""
  data_root = os.path.join(REPO, 'data', 'validation')
  train_dir = tmp_path / 'default_object_1'
  default = unseen.common.CONFIGS['default']
  unseen.check_run_config(
    str(train_dir), 'default', default.gin_files('blender')
  )
  record = {'scene': 'object_1', 'budget_s': 300.0, 'steps': 3300, 'psnr': 30.0}
  record.update(result)
  (train_dir / 'unseen_result.json').write_text(json.dumps(record))
  return types.SimpleNamespace(
    data_root=data_root,
    work_dir=str(tmp_path),
    budget_s=300.0,
    reuse_only=True,
    steps_as=None,
    steps_frac=1.0,
  )


def test_a_run_scored_before_lpips_is_evaluated_again_for_it(
  unseen, tmp_path, monkeypatch
):
  args = _finished_run(unseen, tmp_path, a0_edge_psnr=25.0)
  evals = []

  def fake_run_eval(gin_files, bindings, _data_dir, _train_dir, defocus=False):
    evals.append((gin_files, bindings, defocus))
    return {'psnr': 30.5, 'lpips': 0.05, 'defocus': {'lpips': 0.07}}

  monkeypatch.setattr(unseen.common, 'has_checkpoint', lambda _: True)
  monkeypatch.setattr(unseen.common, 'run_eval', fake_run_eval)
  default = unseen.common.CONFIGS['default']
  result = unseen.run_one('default', default, 'object_1', args)
  assert (result['lpips'], result['defocus_lpips']) == (0.05, 0.07)
  assert result['psnr'] == 30.0  # The recorded scores stay.
  assert evals[0][2] and 'Config.max_steps = 3300' in evals[0][1]
  # Written back: the next rescoring evaluates nothing.
  unseen.run_one('default', default, 'object_1', args)
  assert len(evals) == 1


def test_a_run_without_its_checkpoint_keeps_no_lpips(unseen, tmp_path):
  args = _finished_run(unseen, tmp_path, a0_edge_psnr=25.0)
  default = unseen.common.CONFIGS['default']
  result = unseen.run_one('default', default, 'object_1', args)
  assert 'lpips' not in result
  summary = unseen.summarise([result, {**result, 'lpips': None}])
  assert np.isnan(summary['lpips']['mean'])
  assert summary['psnr']['mean'] == 30.0


def test_a_run_of_another_config_is_an_error_on_reuse(unseen, tmp_path):
  args = _finished_run(unseen, tmp_path)
  ipe = unseen.common.CONFIGS['ipe']
  (tmp_path / 'ipe_object_1').mkdir()
  os.rename(
    tmp_path / 'default_object_1' / unseen.RUN_CONFIG,
    tmp_path / 'ipe_object_1' / unseen.RUN_CONFIG,
  )
  (tmp_path / 'ipe_object_1' / 'unseen_result.json').write_text('{}')
  with pytest.raises(SystemExit, match='was trained from .*demo.gin'):
    unseen.run_one('ipe', ipe, 'object_1', args)


def test_splits_come_from_the_validation_set(unseen, tmp_path):
  shipped = unseen.load_splits(os.path.join(REPO, 'data', 'validation'))
  assert set(unseen.FIRST_SCENES) <= set(shipped['tune'])
  assert shipped['test'] and not set(shipped['tune']) & set(shipped['test'])
  # A validation set without a splits.json is the first four, all tune.
  assert unseen.load_splits(str(tmp_path)) == {
    'tune': list(unseen.FIRST_SCENES),
    'test': [],
  }
  # Defective scenes: each split also without them.
  (tmp_path / 'splits.json').write_text(
    json.dumps(
      {
        'tune': ['a', 'b'],
        'test': ['c', 'd'],
        'defects': {'b': 'why', 'd': 'why'},
      }
    )
  )
  assert unseen.load_splits(str(tmp_path)) == {
    'tune': ['a', 'b'],
    'test': ['c', 'd'],
    'tune_sound': ['a'],
    'test_sound': ['c'],
  }
  # The shipped set has no defective scene since the backdrop scenes were
  # rendered again with a cyclorama (docs/scenes.md).
  assert 'tune_sound' not in shipped and 'test_sound' not in shipped


def test_split_summaries_mean_over_each_splits_scenes(unseen):
  runs = [
    {'scene': scene, 'psnr': psnr, 'num_params': 1}
    for scene, psnr in (('a', 30.0), ('b', 32.0), ('c', 20.0))
  ]
  out = unseen.split_summaries(runs, {'tune': ['a', 'b'], 'test': ['c', 'd']})
  assert out['tune']['psnr']['mean'] == 31.0
  assert out['test']['psnr']['mean'] == 20.0
  assert out['test']['scenes'] == ['c']
  assert unseen.split_summaries(runs, {'tune': ['x'], 'test': []}) == {}


def test_an_unbounded_scene_brings_its_own_near_and_far(unseen, tmp_path):
  common = unseen.common
  bounded = tmp_path / 'object'
  bounded.mkdir()
  (bounded / 'scene_info.json').write_text(json.dumps({'layout': 'blender'}))
  assert common.scene_bindings(str(bounded)) == ()
  walk = tmp_path / 'walk'
  walk.mkdir()
  info = {'layout': 'blender', 'bounded': False, 'near': 1.2, 'far': 33.0}
  (walk / 'scene_info.json').write_text(json.dumps(info))
  # Its own near and far; the foreground ball is the training cameras'
  # (unbounded.gin), found by train.py.
  assert common.scene_bindings(str(walk)) == (
    'Config.near = 1.2',
    'Config.far = 33.0',
  )
