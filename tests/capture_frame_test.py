"""Tests for capture_frame.py and the capture loaders' world frame."""

import json
import os
import sys
import types

import numpy as np
import pytest

from nerfocus_jax import capture_frame
from nerfocus_jax import checkpoints
from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import pose_align
from nerfocus_jax.datasets import capture

sys.path.insert(0, os.path.join(configs.REPO_DIR, 'tools'))
import export_capture  # noqa: E402
import scene_fixtures  # noqa: E402

Z = np.array([0.0, 0.0, 1.0])


def _look_at(position, up=Z):
  """[3, 4] NeRF c2w at position looking at the origin, +y towards up."""
  back = position / np.linalg.norm(position)
  right = np.cross(up, back)
  right /= np.linalg.norm(right)
  return np.stack([right, np.cross(back, right), back, position], axis=1)


def _orbit(dist=4.0, per_ring=12):
  """[3 * per_ring, 3, 4] three full rings of cameras around the origin."""
  c2ws = []
  for elevation in (0.2, 0.5, 0.9):
    for azimuth in np.linspace(0, 2 * np.pi, per_ring, endpoint=False):
      c2ws.append(
        _look_at(
          dist
          * np.array(
            [
              np.cos(azimuth) * np.cos(elevation),
              np.sin(azimuth) * np.cos(elevation),
              np.sin(elevation),
            ]
          )
        )
      )
  return np.stack(c2ws)


def _random_similarity(seed, scale=2.7):
  rng = np.random.default_rng(seed)
  rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
  rot *= np.sign(np.linalg.det(rot))
  return pose_align.Similarity(scale, rot, rng.normal(size=3) * 5)


def _mean_up(c2ws):
  up = c2ws[:, :3, 1].astype(np.float64).mean(0)
  return up / np.linalg.norm(up)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_auto_frame_undoes_a_random_similarity(seed):
  truth = _orbit()
  moved = _random_similarity(seed).apply_poses(truth)
  frame = capture_frame.auto_frame(moved)
  framed = frame.similarity.apply_poses(moved)
  assert frame.centre == 'optical axes'
  np.testing.assert_allclose(_mean_up(framed), Z, atol=1e-6)
  np.testing.assert_allclose(
    capture_frame.axes_centre(framed), np.zeros(3), atol=1e-6
  )
  # Back to the orbit up to a turn about z: heights and distances kept,
  # in the capture's own units (no scale given).
  np.testing.assert_allclose(framed[:, 2, 3], 2.7 * truth[:, 2, 3], atol=1e-9)
  np.testing.assert_allclose(
    np.linalg.norm(framed[:, :3, 3], axis=-1), 2.7 * 4.0, rtol=1e-12
  )
  assert frame.units == capture_frame.CAPTURE_UNITS
  assert frame.units_per_metre is None
  assert 'arbitrary' in frame.describe()


def test_scale_from_a_distance_is_exact():
  moved = _random_similarity(3).apply_poses(_orbit())
  for text, metres in (('1.2 m', 1.2), ('60cm', 0.6), ('1500 mm', 1.5)):
    frame = capture_frame.auto_frame(moved, scale=text)
    framed = frame.similarity.apply_poses(moved)
    dists = np.linalg.norm(framed[:, :3, 3], axis=-1)
    np.testing.assert_allclose(np.median(dists), metres, rtol=1e-12)
    assert frame.units == capture_frame.METRES
    assert frame.units_per_metre == 1.0
    assert frame.describe().endswith(
      f'scale from camera-to-subject {text}: 1 unit = 1 m'
    )
  frame = capture_frame.auto_frame(moved, scale='250 mm', scale_cameras=(0, 7))
  framed = frame.similarity.apply_poses(moved)
  np.testing.assert_allclose(
    np.linalg.norm(framed[0, :3, 3] - framed[7, :3, 3]), 0.25, rtol=1e-12
  )
  metric = capture_frame.auto_frame(moved, scale='metric')
  assert metric.similarity.scale == 1.0 and metric.units_per_metre == 1.0


def test_up_rotation_is_the_smallest_and_handles_antiparallel():
  rng = np.random.default_rng(4)
  for up in [*rng.normal(size=(5, 3)), Z, -Z, [1e-14, 0, -1.0]]:
    rot = capture_frame.up_rotation(np.asarray(up))
    unit = np.asarray(up) / np.linalg.norm(up)
    np.testing.assert_allclose(rot @ unit, Z, atol=1e-12)
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    angle = np.degrees(np.arccos(np.clip(unit @ Z, -1, 1)))
    turned = pose_align.rotation_angles_deg(np.eye(3), rot)
    np.testing.assert_allclose(turned, angle, atol=1e-5)
  # A capture shot upside down: its up recovered as +z.
  flipped = pose_align.Similarity(
    1.0, np.diag([1.0, -1.0, -1.0]), np.zeros(3)
  ).apply_poses(_orbit())
  np.testing.assert_allclose(_mean_up(flipped), -Z, atol=1e-12)
  frame = capture_frame.auto_frame(flipped)
  np.testing.assert_allclose(
    _mean_up(frame.similarity.apply_poses(flipped)), Z, atol=1e-12
  )


def _forward_rig(sim):
  """[9, 3, 4] a 3x3 grid of parallel cameras looking along +y, moved."""
  c2ws = [
    np.concatenate([np.eye(3)[:, [0, 2, 1]] * [1, 1, -1], [[x], [0], [z]]], 1)
    for x in (-0.3, 0.0, 0.3)
    for z in (-0.2, 0.0, 0.2)
  ]
  return sim.apply_poses(np.stack(c2ws))


def test_forward_facing_rig_centres_on_cameras_or_points():
  sim = _random_similarity(5, scale=0.5)
  rig = _forward_rig(sim)
  np.testing.assert_allclose(-rig[0, :3, 2], sim.rotation @ [0, 1, 0])
  assert capture_frame.object_centre(rig) is None
  frame = capture_frame.auto_frame(rig)
  framed = frame.similarity.apply_poses(rig)
  assert frame.centre == 'cameras'
  np.testing.assert_allclose(framed[:, :3, 3].mean(0), 0, atol=1e-12)
  np.testing.assert_allclose(_mean_up(framed), Z, atol=1e-12)
  points = sim.apply_points(
    np.random.default_rng(6).uniform(-1, 1, (101, 3)) + [0, 5, 0]
  )
  frame = capture_frame.auto_frame(rig, points)
  assert frame.centre == 'points'
  # The points' per-axis median, in the capture's frame, is the origin.
  np.testing.assert_allclose(
    frame.similarity.apply_points(np.median(points, 0)), 0, atol=1e-12
  )


def test_record_round_trips_through_json():
  moved = _random_similarity(7).apply_poses(_orbit())
  for frame in (
    capture_frame.auto_frame(moved, scale='1.2 m'),
    capture_frame.as_is_frame(5, reason='why'),
  ):
    text = json.dumps(capture_frame.frame_to_dict(frame))
    back = capture_frame.frame_from_dict(json.loads(text), 'x.json')
    for key in ('method', 'centre', 'scale_from', 'units', 'reason'):
      assert getattr(back, key) == getattr(frame, key)
    assert back.units_per_metre == frame.units_per_metre
    assert back.num_cameras == frame.num_cameras
    assert back.similarity.scale == frame.similarity.scale
    np.testing.assert_array_equal(
      back.similarity.rotation, frame.similarity.rotation
    )
    np.testing.assert_array_equal(
      back.similarity.translation, frame.similarity.translation
    )
  record = capture_frame.frame_to_dict(frame)
  with pytest.raises(ValueError, match='x.json: scale not > 0'):
    capture_frame.frame_from_dict(dict(record, scale=-1.0), 'x.json')
  with pytest.raises(ValueError, match='x.json: not a capture frame'):
    capture_frame.frame_from_dict({'scale': 1.0}, 'x.json')


@pytest.mark.parametrize(
  'scale,cams,match',
  [
    ('0 m', (), 'must be a distance > 0'),
    ('-1.2m', (), 'must be a distance > 0'),
    ('1.2 furlongs', (), 'not a distance this reader understands'),
    ('1.2', (), 'give a number and a unit'),
    ('1 m', (0, 99), r'two indices of the capture.s 36 cameras \(0 to 35\)'),
    ('1 m', (-1, 2), 'two indices'),
    ('1 m', (3, 3), 'cameras 3 and 3 are at the same place'),
    ('', (0, 1), 'needs Config.capture_scale = their distance'),
  ],
)
def test_bad_scales_are_one_line_errors(scale, cams, match):
  with pytest.raises(ValueError, match=match):
    capture_frame.auto_frame(_orbit(), scale=scale, scale_cameras=cams)


def test_config_checks_the_frame_options():
  with pytest.raises(configs.ConfigError, match='"as_is" or "auto"'):
    configs.Config(capture_frame='up')
  with pytest.raises(configs.ConfigError, match='needs Config.capture_frame'):
    configs.Config(capture_scale='1.2 m')
  with pytest.raises(configs.ConfigError, match='two camera indices'):
    configs.Config(capture_frame='auto', capture_scale_cameras=(1,))
  configs.Config(capture_scale='metric')


def _moved_capture(tiny_scene, out, sim, num_points=0):
  """The tiny scene exported as transforms.json, then moved by sim."""
  export_capture.export_transforms(tiny_scene, out, num_points=num_points)
  path = os.path.join(out, 'transforms.json')
  with open(path) as f:
    meta = json.load(f)
  for frame in meta['frames']:
    pose = np.array(frame['transform_matrix'])[:3, :4]
    moved = sim.apply_poses(pose)
    frame['transform_matrix'] = np.concatenate([moved, [[0, 0, 0, 1]]]).tolist()
  meta['frames'][0]['lens'] = {'aperture': 0.1, 'focus_distance': 3.5}
  with open(path, 'w') as f:
    json.dump(meta, f)
  if num_points:
    ply = os.path.join(out, meta['ply_file_path'])
    points = datasets.transforms.read_ply_points(ply)
    export_capture.write_ply(ply, sim.apply_points(points))
  return np.stack([np.array(f['transform_matrix']) for f in meta['frames']])


def _load(out, train_dir, split='train', **kwargs):
  return scene_fixtures.load_split(
    'transforms', out, split, train_dir=str(train_dir), **kwargs
  )


def test_as_is_loads_the_file_s_poses_bit_for_bit(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  poses = _moved_capture(tiny_scene, out, _random_similarity(8), 200)
  ds = _load(out, tmp_path / 'run')
  assert ds.capture_frame.is_as_is and ds.units_per_metre is None
  np.testing.assert_array_equal(
    ds.all_camtoworlds, poses[:, :3, :4].astype(np.float32)
  )
  points = datasets.transforms.read_ply_points(
    os.path.join(out, 'sparse_pc.ply')
  )
  intrinsics = np.tile(ds.intrinsics[0].astype(np.float64), (len(poses), 1))
  bounds = capture.scene_bounds(
    poses[:, :3, :4], intrinsics, (16, 16), points, 'x'
  )
  assert (ds.near, ds.far) == (bounds.near, bounds.far)
  np.testing.assert_array_equal(ds.bounds.box, bounds.box)
  np.testing.assert_allclose(ds.lens_apertures[0], 0.1)


def test_auto_turns_up_to_z_and_scales_everything(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  poses = _moved_capture(tiny_scene, out, _random_similarity(9, 0.3), 200)
  as_is = _load(out, tmp_path / 'run0')
  ds = _load(out, tmp_path / 'run1', capture_frame='auto', capture_scale='2m')
  frame = ds.capture_frame
  assert frame.method == 'auto' and ds.units_per_metre == 1.0
  np.testing.assert_allclose(_mean_up(ds.all_camtoworlds), Z, atol=1e-6)
  dists = np.linalg.norm(ds.all_camtoworlds[:, :3, 3], axis=-1)
  np.testing.assert_allclose(np.median(dists), 2.0, rtol=1e-6)
  np.testing.assert_allclose(
    ds.all_camtoworlds,
    frame.similarity.apply_poses(poses[:, :3, :4]),
    atol=1e-6,
  )
  # Points went through the same similarity: near/far scale with it.
  scale = frame.similarity.scale
  assert ds.bounds.rule == as_is.bounds.rule == 'points'
  np.testing.assert_allclose(
    [ds.near, ds.far], np.multiply([as_is.near, as_is.far], scale), rtol=1e-5
  )
  np.testing.assert_allclose(ds.lens_apertures[0], 0.1 * scale, rtol=1e-6)
  np.testing.assert_allclose(ds.lens_focus_dists[0], 3.5 * scale, rtol=1e-6)
  # The render path orbits the new centre about +z.
  path = ds.spiral_path(8)
  np.testing.assert_allclose(path[:, 2, 3], path[0, 2, 3], atol=1e-5)
  np.testing.assert_allclose(
    np.linalg.norm(path[:, :3, 3], axis=-1), np.median(dists), rtol=1e-4
  )


def _flags(units_per_metre=None):
  return types.SimpleNamespace(
    units_per_metre=units_per_metre,
    focal_length_mm=50.0,
    sensor_width_mm=36.0,
  )


def test_the_run_keeps_the_frame_it_was_trained_in(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  poses = _moved_capture(tiny_scene, out, _random_similarity(10), 0)
  raw = poses[:, :3, :4].astype(np.float32)
  auto = {'capture_frame': 'auto', 'capture_scale': 'metric'}
  # A run directory an earlier train.py left, without a recorded frame:
  # the capture's own frame, whatever the config now asks.
  old = tmp_path / 'old'
  old.mkdir()
  (old / 'config.gin').write_text('')
  ds = _load(out, old, 'test', **auto)
  assert (
    ds.capture_frame.is_as_is and 'trained before' in ds.capture_frame.reason
  )
  np.testing.assert_array_equal(ds.all_camtoworlds, raw)
  # A new run records its frame; later loads read it, even with 'as_is'.
  new = tmp_path / 'new'
  new.mkdir()
  train = _load(out, new, **auto)
  cli.report_capture_frame(configs.Config(train_dir=str(new)), train, True)
  assert os.path.isfile(new / capture_frame.FRAME_FILE)
  again = _load(out, new, 'test')
  assert again.capture_frame.method == 'auto'
  np.testing.assert_array_equal(again.all_camtoworlds, train.all_camtoworlds)
  # Its scale reaches the photographic lens; the flag still overrides.
  assert cli.photo_lens(_flags(), again).units_per_metre == 1.0
  assert cli.photo_lens(_flags(100.0), again).units_per_metre == 100.0
  # A metric capture kept as is is still in metres; one of unknown scale
  # leaves the lens without a scale.
  assert cli.photo_lens(_flags(), ds).units_per_metre == 1.0
  plain = _load(out, tmp_path / 'plain', 'test')
  assert cli.photo_lens(_flags(), plain).units_per_metre is None


def test_colmap_loader_frames_its_model(tiny_scene, tmp_path):
  pytest.importorskip('pycolmap')
  out = str(tmp_path / 'cap')
  export_capture.export_colmap(tiny_scene, out, num_points=200)
  config = {'train_dir': str(tmp_path / 'run'), 'capture_frame': 'auto'}
  ds = scene_fixtures.load_split('colmap', out, 'train', **config)
  as_is = scene_fixtures.load_split(
    'colmap', out, 'train', train_dir=str(tmp_path / 'run0')
  )
  assert ds.capture_frame.method == 'auto'
  np.testing.assert_allclose(_mean_up(ds.all_camtoworlds), Z, atol=1e-6)
  np.testing.assert_allclose(ds.near, as_is.near, rtol=1e-5)


def test_loader_errors_name_the_file(tiny_scene, tmp_path):
  out = str(tmp_path / 'cap')
  _moved_capture(tiny_scene, out, _random_similarity(11), 0)
  with pytest.raises(
    datasets.DataError, match=r'transforms.json: Config.capture_scale = .1 ft'
  ):
    _load(out, tmp_path / 'a', capture_frame='auto', capture_scale='1 ft')
  run = tmp_path / 'b'
  run.mkdir()
  (run / capture_frame.FRAME_FILE).write_text('{"scale": 1}')
  with pytest.raises(datasets.DataError, match='^[^:]*json: not a capture'):
    _load(out, run)


def test_earlier_run_files_are_those_train_py_writes():
  assert checkpoints.CHECKPOINT_SUBDIR in capture.EARLIER_RUN_FILES
  assert 'config.gin' in capture.EARLIER_RUN_FILES
