"""Tests of the interactive viewer: its logic, its server and a real browser."""

import functools
import importlib.util
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import types
import urllib.request

import imageio.v3 as iio
import numpy as np
import pytest

from nerfocus_jax import camera_utils
from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import lens_units
from nerfocus_jax import parallel
from nerfocus_jax import viewer
from nerfocus_jax import viewer_app

REPO = configs.REPO_DIR
DEBUG_GIN = os.path.join(REPO, 'gin_configs', 'debug.gin')
CHROMIUM = shutil.which('chromium') or shutil.which('chromium-browser')
CHROMEDRIVER = shutil.which('chromedriver')


def run_tool(tool, *args, timeout=300):
  env = dict(os.environ, JAX_PLATFORMS='cpu')
  return subprocess.run(
    [sys.executable, os.path.join(REPO, tool), *args],
    capture_output=True,
    text=True,
    env=env,
    timeout=timeout,
    check=False,
  )


def tool_args(scene, train_dir, *extra):
  return [
    f'--gin_configs={DEBUG_GIN}',
    f'--data_dir={scene}',
    f'--train_dir={train_dir}',
    *extra,
  ]


@functools.cache
def load_render_tool():
  """render.py as a module (its keyframe parser), without running it.

  Loaded once: its absl flags can be defined only once per process.
  """
  spec = importlib.util.spec_from_file_location(
    'render_tool', os.path.join(REPO, 'render.py')
  )
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


@pytest.fixture(scope='module')
def run_dir(tiny_scene, tmp_path_factory):
  """A 10-step debug run on the tiny scene (one checkpoint)."""
  train_dir = str(tmp_path_factory.mktemp('viewer') / 'run')
  proc = run_tool(
    'train.py',
    *tool_args(tiny_scene, train_dir, '--gin_bindings=Config.max_steps = 10'),
  )
  assert proc.returncode == 0, proc.stderr
  return train_dir


def fake_client(c2w, fov_y, aspect=2.0, height=300):
  """Stands in for a browser's viser client (its camera only)."""
  wxyz, position = viewer.c2w_to_viser(c2w)
  camera = types.SimpleNamespace(
    wxyz=wxyz,
    position=position,
    fov=fov_y,
    aspect=aspect,
    image_height=height,
    image_width=int(height * aspect),
  )
  return types.SimpleNamespace(camera=camera)


@pytest.fixture(scope='module')
def app(run_dir, tiny_scene, tmp_path_factory):
  """An in-process viewer of run_dir on a free port."""
  configs.parse_gin([DEBUG_GIN], [], data_dir=tiny_scene, train_dir=run_dir)
  config = configs.load_config()
  test = datasets.load_dataset('test', config)
  mesh = parallel.make_mesh()
  model, params, _ = cli.load_trained_model(config, test, mesh)
  save_dir = str(tmp_path_factory.mktemp('viewer_saves'))
  served = viewer_app.ViewerApp(
    config, test, model, params, mesh=mesh, port=0, save_dir=save_dir
  )
  yield served
  served.stop()


def render_now(served, c2w=None, aspect=2.0, **lens):
  """Renders the fake client's view to the end; returns the final Frame."""
  c2w = served.start_c2w if c2w is None else c2w
  served._camera_client = fake_client(c2w, served.fov_y, aspect)
  for key, value in lens.items():
    getattr(served, f'gui_{key}').value = value
  served.rerender()
  assert served.renderer.wait_idle(60)
  assert served.frame.final
  return served.frame


# -- Pure functions.


def test_pose_round_trip():
  rng = np.random.default_rng(0)
  for _ in range(20):
    q = rng.normal(size=4)
    c2w = np.zeros((3, 4))
    c2w[:, :3] = camera_utils.quaternion_to_rotation(q)
    c2w[:, 3] = rng.normal(size=3)
    wxyz, position = viewer.c2w_to_viser(c2w)
    np.testing.assert_allclose(
      viewer.viser_to_c2w(wxyz, position), c2w, atol=1e-9
    )
    # viser's camera frame is OpenCV's: +z looks forward, +y points down.
    rot_cv = camera_utils.quaternion_to_rotation(wxyz)
    np.testing.assert_allclose(rot_cv[:, 2], -c2w[:, 2], atol=1e-9)
    np.testing.assert_allclose(rot_cv[:, 1], -c2w[:, 1], atol=1e-9)
    np.testing.assert_allclose(rot_cv[:, 0], c2w[:, 0], atol=1e-9)


def test_fov_focal_and_fstop():
  focal = viewer.fov_to_focal(viewer.focal_to_fov(111.0, 128), 128)
  assert focal == pytest.approx(111.0)
  assert viewer.aperture_to_fstop(0.025, 0.05) == pytest.approx(2.0)
  assert viewer.aperture_to_fstop(0.0, 0.05) == float('inf')


def test_resolution_levels_and_chunks():
  assert viewer.resolution_levels(128) == [16, 32, 64, 128]
  assert viewer.resolution_levels(40) == [20, 40]
  assert viewer.resolution_levels(16) == [16]
  for height in (16, 64, 128):
    chunk = viewer.level_chunk_size(height, 1.5, 4096, 2)
    assert chunk % 2 == 0 and chunk <= 4096
  assert viewer.level_chunk_size(16, 1.0, 4096, 1) == 256
  assert viewer.level_chunk_size(128, 1.0, 4096, 1) == viewer.MAX_VIEWER_CHUNK
  assert viewer.level_chunk_size(128, 1.0, 512, 1) == 512


def test_focus_from_pixel_and_fallback():
  depth = np.full((8, 10), np.nan, np.float32)
  depth[2:4, 6:9] = 3.0
  depth[3, 7] = 4.5
  pick = viewer.focus_from_pixel(depth, 7, 3)
  assert pick.exact and pick.focus_dist == 4.5 and pick.pixel == (7, 3)
  # No surface at (1, 1): the nearest pixel that has one.
  pick = viewer.focus_from_pixel(depth, 1, 1)
  assert not pick.exact and pick.pixel == (6, 2) and pick.focus_dist == 3.0
  assert viewer.focus_from_pixel(np.full((4, 4), np.nan), 1, 1) is None
  assert viewer.screen_to_pixel((0.999, 0.0), 10, 8) == (9, 0)
  assert viewer.screen_to_pixel((1.0, 1.0), 10, 8) == (9, 7)


def test_keyframes_read_by_render_py(tmp_path):
  path = str(tmp_path / 'view' / 'keyframes.json')
  c2ws = [np.eye(4)[:3], np.eye(4)[:3] + np.array([[0, 0, 0, 1.0]] * 3)]
  for i, c2w in enumerate(c2ws):
    entry = viewer.keyframe_entry(c2w, 0.1 * i, 3.0 + i, image=f'{i}.png')
    assert viewer.append_keyframe(path, entry) == i + 1
  render_tool = load_render_tool()
  poses, apertures, focus, times = render_tool.load_keyframes(path, None)
  np.testing.assert_allclose(poses, np.stack(c2ws))
  np.testing.assert_allclose(apertures, [0.0, 0.1])
  np.testing.assert_allclose(focus, [3.0, 4.0])
  np.testing.assert_allclose(times, [0, 1])
  (tmp_path / 'bad.json').write_text('[1, 2]')
  with pytest.raises(ValueError, match='not a keyframe file'):
    viewer.append_keyframe(str(tmp_path / 'bad.json'), entry)


def test_keyframes_in_photographic_units(tmp_path):
  path = tmp_path / 'keys.json'
  c2w = np.eye(4).tolist()
  path.write_text(
    json.dumps(
      {
        'keyframes': [
          {'transform_matrix': c2w, 'fstop': 2.0, 'focus_distance_m': 1.0},
          {
            'transform_matrix': c2w,
            'fstop': 4.0,
            'focal_length_mm': 100.0,
            'focus_distance': 3.0,
          },
          {'transform_matrix': c2w, 'aperture': 0.1, 'focus_distance_m': 2},
        ]
      }
    )
  )
  render_tool = load_render_tool()
  with pytest.raises(ValueError, match='keyframe 0: "fstop" is in photo'):
    render_tool.load_keyframes(str(path), None, None)
  photo = lens_units.PhotoLens(50.0, 'test', units_per_metre=2.0)
  _, apertures, focus, _ = render_tool.load_keyframes(str(path), None, photo)
  np.testing.assert_allclose(focus, [2.0, 3.0, 4.0])
  # A = f / N * s / (s - f), f in scene units (0.1 and 0.2 here).
  np.testing.assert_allclose(
    apertures, [0.05 * 2.0 / 1.9, 0.05 * 3.0 / 2.8, 0.1], rtol=1e-9
  )
  path.write_text(
    json.dumps(
      {
        'keyframes': [
          {
            'transform_matrix': c2w,
            'aperture': 0.1,
            'fstop': 2.0,
            'focus_distance': 3.0,
          }
        ]
      }
    )
  )
  with pytest.raises(ValueError, match='give "aperture" or "fstop", not both'):
    render_tool.load_keyframes(str(path), None, photo)


class FakeDataset:
  near, far, use_ndc, scene_scale = 2.0, 6.0, False, 1.0


def fake_render_fn(calls, on_call=None, seconds=0.0):
  """A render_fn of constant depth that counts (and can act on) its calls."""

  def render_fn(params, rays):
    del params
    calls.append(rays.origins.shape[0])
    if on_call is not None:
      on_call(len(calls))
    time.sleep(seconds)
    n = rays.origins.shape[0]
    return {
      'rgb': np.full((n, 3), 0.5, np.float32),
      'depth': np.full((n,), 3.0, np.float32),
      'acc': np.ones((n,), np.float32),
    }

  return render_fn


def test_render_is_cancelled_between_chunks():
  generation = viewer.Generation()
  current = generation.bump()
  calls = []
  # The second chunk's call makes a newer request: the render stops there.
  render_fn = fake_render_fn(calls, lambda n: n == 2 and generation.bump())
  view = viewer.View(np.eye(4)[:3], 0.7, 1.0, 0.1, 3.0)
  rays, _ = viewer.view_rays(FakeDataset(), view, 16, 16)
  with pytest.raises(viewer.CancelledError):
    viewer.render_cancellable(
      render_fn, None, rays, 32, lambda: generation.value == current
    )
  assert calls == [32, 32]
  # Uncancelled: every chunk of the same fixed shape, last one padded.
  calls.clear()
  current = generation.value
  out = viewer.render_cancellable(
    fake_render_fn(calls), None, rays, 100, lambda: True
  )
  assert calls == [100, 100, 100] and out['depth'].shape == (16, 16)


def test_progressive_renderer_refines_and_newer_request_wins():
  frames, calls = [], []
  renderer = viewer.ProgressiveRenderer(
    fake_render_fn(calls, seconds=0.01),
    None,
    FakeDataset(),
    frames.append,
    levels=[16, 32, 64],
    chunk_sizes=[256, 256, 256],
  )
  try:
    first = viewer.View(np.eye(4)[:3], 0.7, 1.0, 0.0, 3.0)
    renderer.request(first)
    assert renderer.wait_idle(30)
    assert [f.level for f in frames] == [0, 1, 2] and frames[-1].final
    assert frames[-1].rgb.shape == (64, 64, 3)
    # Throughput is known now: a preview that fits in the budget comes first.
    renderer.preview_seconds = 1e-9
    assert renderer.preview_level(1.0) == 0
    frames.clear()
    # A burst of requests (a drag): only the last view is refined to the end.
    views = [
      viewer.View(np.eye(4)[:3], 0.7, 1.0, 0.0, 3.0 + i) for i in range(5)
    ]
    for view in views:
      renderer.request(view)
      time.sleep(0.005)
    assert renderer.wait_idle(30)
    finals = [f for f in frames if f.final]
    assert len(finals) == 1 and finals[0].view is views[-1]
  finally:
    renderer.stop()


def test_progressive_renderer_adds_a_subaperture_frame():
  """subapertures = 3: a view with an aperture ends with the refined frame."""
  frames, calls = [], []
  renderer = viewer.ProgressiveRenderer(
    fake_render_fn(calls),
    None,
    FakeDataset(),
    frames.append,
    levels=[16, 32],
    chunk_sizes=[256, 255],
    subapertures=3,
  )
  try:
    renderer.request(viewer.View(np.eye(4)[:3], 0.7, 1.0, 0.2, 3.0))
    assert renderer.wait_idle(30)
    assert [(f.level, f.final, f.subapertures) for f in frames] == [
      (0, False, 1),
      (1, False, 1),
      (1, True, 3),
    ]
    # 255 rays per call: 85 pixels' 3 sub-rays each, the same call size.
    assert calls[-1] == 255 and frames[-1].rgb.shape == (32, 32, 3)
    # A pinhole view has nothing to split: no refinement frame.
    frames.clear()
    renderer.request(viewer.View(np.eye(4)[:3], 0.7, 1.0, 0.0, 3.0))
    assert renderer.wait_idle(30)
    assert [(f.final, f.subapertures) for f in frames][-1] == (True, 1)
    assert len([f for f in frames if f.final]) == 1
  finally:
    renderer.stop()


# -- The viewer on a trained run, in this process.


def test_viewer_serves_on_localhost_only(app):
  assert app.port > 0
  with urllib.request.urlopen(f'http://127.0.0.1:{app.port}/') as response:
    assert response.status == 200
    assert b'<html' in response.read(4096).lower()
  listening = listening_addresses(app.port)
  assert listening == {'127.0.0.1'}


def listening_addresses(port):
  """Local addresses with a TCP socket listening on port (/proc/net)."""
  found = set()
  for name in ('tcp', 'tcp6'):
    path = f'/proc/net/{name}'
    if not os.path.exists(path):
      continue
    with open(path) as f:
      next(f)
      for line in f:
        fields = line.split()
        address, hex_port = fields[1].split(':')
        if int(hex_port, 16) != port or fields[3] != '0A':  # 0A: LISTEN
          continue
        if name == 'tcp':
          found.add(socket.inet_ntoa(bytes.fromhex(address)[::-1]))
        else:
          found.add(f'ipv6:{address}')
  return found


def test_click_focuses_at_rendered_depth(app):
  frame = render_now(app, aperture=0.0)
  height, width = frame.depth.shape
  assert (height, width) == (16, 32)
  y, x = np.argwhere(np.isfinite(frame.depth))[len(frame.depth) // 2]
  click = types.SimpleNamespace(
    screen_pos=((x + 0.5) / width, (y + 0.5) / height)
  )
  app._on_click(click)
  expected = frame.depth[y, x]
  assert app.gui_focus.value == pytest.approx(expected, rel=0.02)
  assert f'pixel ({x}, {y})' in app.messages[-1]
  # The new focus is rendered.
  assert app.renderer.wait_idle(60)
  assert app.frame.view.focus_dist == pytest.approx(expected, rel=0.02)


def test_click_without_surface_falls_back(app):
  frame = render_now(app)
  depth = np.full_like(frame.depth, np.nan)
  depth[10, 20] = 4.25
  app.frame = frame.__class__(**{**frame.__dict__, 'depth': depth})
  app._on_click(types.SimpleNamespace(screen_pos=(0.01, 0.01)))
  assert app.gui_focus.value == pytest.approx(4.25)
  assert 'falls back to the nearest rendered depth' in app.messages[-1]
  assert 'pixel (20, 10)' in app.messages[-1]
  app.frame = frame.__class__(**{**frame.__dict__, 'depth': depth * np.nan})
  app._on_click(types.SimpleNamespace(screen_pos=(0.5, 0.5)))
  assert 'no surface anywhere' in app.messages[-1]
  assert app.gui_focus.value == pytest.approx(4.25)


def test_bad_request_keeps_viewer_running(app):
  render_now(app)
  app._on_click(types.SimpleNamespace(screen_pos=None))
  assert app.messages[-1].startswith('error:')
  app.gui_mode.value = 'f-number'
  app.gui_focal.value = 0.0  # f-number mode: A = f / N is not > 0.
  assert 'error:' in app.messages[-1] and 'must be > 0' in app.messages[-1]
  app.gui_focal.value = 0.05
  app.gui_fstop.value = 2.0
  frame = render_now(app)
  assert frame.view.aperture == pytest.approx(0.025)
  app.gui_mode.value = 'diameter'


def test_no_recompilation_while_dragging(app):
  render_now(app)
  compiled = app.renderer.render_fn._cache_size()
  rng = np.random.default_rng(1)
  for i in range(4):
    c2w = app.start_c2w.copy()
    c2w[:, 3] += 0.1 * rng.normal(size=3)
    render_now(
      app, c2w, aspect=1.2 + 0.3 * i, aperture=0.05 * i, focus=3.0 + 0.1 * i
    )
  assert app.renderer.render_fn._cache_size() == compiled


def test_save_writes_png_and_keyframe(app):
  frame = render_now(app, aperture=0.1, focus=3.5)
  png, keyframes = app.save()
  assert iio.imread(png).shape == frame.rgb.shape
  render_tool = load_render_tool()
  poses, apertures, focus, _ = render_tool.load_keyframes(keyframes, None)
  np.testing.assert_allclose(poses[-1], frame.view.c2w, atol=1e-6)
  assert apertures[-1] == pytest.approx(0.1)
  assert focus[-1] == pytest.approx(3.5)


def test_photographic_lens_controls(run_dir, tiny_scene, tmp_path):
  """With a scale: f-number of a thin lens in mm, focus also in metres."""
  configs.parse_gin([DEBUG_GIN], [], data_dir=tiny_scene, train_dir=run_dir)
  config = configs.load_config()
  test = datasets.load_dataset('test', config)
  mesh = parallel.make_mesh()
  model, params, _ = cli.load_trained_model(config, test, mesh)
  # 2 scene units a metre: 50 mm is 0.1 units.
  photo = lens_units.PhotoLens(50.0, 'test', units_per_metre=2.0)
  served = viewer_app.ViewerApp(
    config,
    test,
    model,
    params,
    mesh=mesh,
    port=0,
    save_dir=str(tmp_path),
    photo=photo,
  )
  try:
    assert served.gui_focal.label == 'focal length (mm)'
    assert served.gui_focal.value == 50.0
    served.gui_focus.value = 3.0
    assert served.gui_focus_m.value == pytest.approx(1.5)
    served.gui_focus_m.value = 2.0
    assert served.gui_focus.value == pytest.approx(4.0)
    served.gui_mode.value = 'f-number'
    served.gui_fstop.value = 2.0
    # A = (f / N) s / (s - f), f = 0.1 and s = 4 scene units.
    expected = 0.05 * 4.0 / 3.9
    assert served.aperture == pytest.approx(expected)
    frame = render_now(served)
    assert frame.view.aperture == pytest.approx(expected)
    assert '(f/2 at 50 mm, focus 2 m)' in served.gui_status.content
    _, keyframes = served.save()
    saved = json.load(open(keyframes))['keyframes'][-1]
    assert saved['aperture'] == pytest.approx(expected)
    assert saved['photo']['fstop'] == pytest.approx(2.0)
    assert saved['photo']['focus_distance_m'] == pytest.approx(2.0)
    # The diameter shows its thin-lens f-number.
    served.gui_mode.value = 'diameter'
    served.gui_aperture.value = 0.02
    assert served.gui_fstop.value == pytest.approx(0.1 * 4 / (3.9 * 0.02), 1e-3)
  finally:
    served.stop()


# -- view.py as a user runs it.


def test_view_py_starts_serves_and_stops(run_dir, tiny_scene):
  env = dict(os.environ, JAX_PLATFORMS='cpu')
  proc = subprocess.Popen(
    [
      sys.executable,
      os.path.join(REPO, 'view.py'),
      *tool_args(tiny_scene, run_dir, '--port=0'),
    ],
    stdout=subprocess.PIPE,
    stderr=subprocess.PIPE,
    text=True,
    env=env,
  )
  try:
    url = None
    deadline = time.monotonic() + 120
    while url is None and time.monotonic() < deadline:
      line = proc.stdout.readline()
      if not line:
        break
      if line.startswith('serving the viewer at '):
        url = line.split()[4]
    assert url is not None, proc.stderr.read()
    assert url.startswith('http://127.0.0.1:')
    with urllib.request.urlopen(url) as response:
      assert response.status == 200
    assert listening_addresses(int(url.rsplit(':', 1)[1])) == {'127.0.0.1'}
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
  finally:
    if proc.poll() is None:
      proc.kill()
  assert proc.returncode == 0, err
  assert 'viewer stopped' in out
  assert 'Traceback' not in err


def test_view_py_bad_input(tiny_scene, tmp_path):
  empty = str(tmp_path / 'empty_run')
  os.makedirs(empty)
  env = dict(os.environ, JAX_PLATFORMS='cpu')
  with socket.socket() as taken:
    taken.bind(('127.0.0.1', 0))
    taken.listen()
    port = taken.getsockname()[1]
    # Both at once: each is mostly Python start-up.
    procs = [
      subprocess.Popen(
        [sys.executable, os.path.join(REPO, 'view.py'), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
      )
      for args in (
        tool_args(tiny_scene, empty, '--port=0'),
        tool_args(tiny_scene, empty, f'--port={port}'),
      )
    ]
    results = [(p.communicate(timeout=300)[1], p.returncode) for p in procs]
  (no_checkpoint, rc_empty), (in_use, rc_port) = results
  assert rc_empty == 2 and 'no checkpoint found' in no_checkpoint
  assert rc_port == 2 and f'port {port} on 127.0.0.1 is in use' in in_use
  assert 'Traceback' not in no_checkpoint + in_use


# -- A real browser.


def start_chromium(width=1000, height=640):
  """Headless Debian Chromium driven by Selenium (nothing leaves 127.0.0.1)."""
  from selenium import webdriver
  from selenium.webdriver.chrome.service import Service

  options = webdriver.ChromeOptions()
  options.binary_location = CHROMIUM
  profile = tempfile.mkdtemp(prefix='viewer_chromium_')
  for arg in (
    '--headless',
    '--no-sandbox',
    '--disable-gpu',
    '--disable-quic',
    '--no-first-run',
    '--disable-background-networking',
    '--disable-component-update',
    '--disable-sync',
    '--enable-unsafe-swiftshader',
    f'--user-data-dir={profile}',
    f'--window-size={width},{height}',
  ):
    options.add_argument(arg)
  driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
  return driver, profile


def wait_for(predicate, timeout=30.0, what='condition'):
  deadline = time.monotonic() + timeout
  while time.monotonic() < deadline:
    if predicate():
      return
    time.sleep(0.05)
  raise AssertionError(f'timed out waiting for {what}')


def canvas_pixels(canvas):
  return iio.imread(io.BytesIO(canvas.screenshot_as_png))[..., :3]


@pytest.mark.skipif(
  CHROMIUM is None or CHROMEDRIVER is None,
  reason='needs Debian chromium and chromium-driver (apt-get install '
  'chromium chromium-driver) for the headless browser test',
)
def test_browser_focus_control_and_click(app):
  pytest.importorskip(
    'selenium', reason='needs selenium (pip install selenium)'
  )
  from selenium.webdriver.common.action_chains import ActionChains
  from selenium.webdriver.common.by import By
  from selenium.webdriver.common.keys import Keys

  app._camera_client = None
  app.gui_aperture.value = 0.3
  driver, profile = start_chromium()
  try:
    driver.get(f'http://127.0.0.1:{app.port}/')
    # The page's script adds the canvas after the page loads.
    wait_for(
      lambda: driver.find_elements(By.TAG_NAME, 'canvas'), what='the canvas'
    )
    canvas = driver.find_element(By.TAG_NAME, 'canvas')
    wait_for(lambda: app._camera_client is not None, what='the browser camera')
    wait_for(
      lambda: (
        app.frame is not None and app.frame.final and app.renderer.wait_idle(0)
      ),
      60,
      'the first full render',
    )
    time.sleep(0.5)  # The browser decodes and draws the image.
    before = canvas_pixels(canvas)

    # Move the focus slider with the keyboard, as a user can.
    label = driver.find_element(By.XPATH, '//label[text()="focus distance"]')
    slider = driver.find_element(By.ID, label.get_attribute('for'))
    thumb = slider.find_element(By.CSS_SELECTOR, '[role="slider"]')
    focus_before = app.gui_focus.value
    ActionChains(driver).click(thumb).perform()
    thumb.send_keys(*[Keys.ARROW_RIGHT] * 40)
    wait_for(lambda: app.gui_focus.value > focus_before, what='the focus')
    wait_for(
      lambda: (
        app.renderer.wait_idle(0)
        and app.frame.final
        and app.frame.view.focus_dist == app.gui_focus.value
      ),
      60,
      'the refocused render',
    )
    time.sleep(0.5)
    after = canvas_pixels(canvas)
    assert np.abs(after.astype(float) - before).mean() > 0.5

    # Click a pixel that shows a surface, left of the control panel.
    frame = app.frame
    height, width = frame.depth.shape
    rows, cols = np.nonzero(np.isfinite(frame.depth))
    near_centre = np.argmin((rows - height / 2) ** 2 + (cols - width / 3) ** 2)
    y, x = int(rows[near_centre]), int(cols[near_centre])
    size = canvas.size
    offset_x = (x + 0.5) / width * size['width'] - size['width'] / 2
    offset_y = (y + 0.5) / height * size['height'] - size['height'] / 2
    count = len(app.messages)
    ActionChains(driver).move_to_element_with_offset(
      canvas, int(offset_x), int(offset_y)
    ).click().perform()
    wait_for(lambda: len(app.messages) > count, what='the click')
    assert app.messages[-1].startswith('focus '), app.messages[-1]
    assert f'pixel ({x}, {y})' in app.messages[-1]
    # The focus the page shows (the slider's number box).
    shown = driver.find_element(
      By.XPATH, f'(//*[@id="{slider.get_attribute("id")}"]/following::input)[1]'
    )
    wait_for(
      lambda: (
        abs(float(shown.get_attribute('value')) - frame.depth[y, x])
        <= 0.02 * frame.depth[y, x]
      ),
      10,
      'the focus shown in the page to equal the depth at the clicked pixel',
    )
    assert app.gui_focus.value == pytest.approx(frame.depth[y, x], rel=0.02)
  finally:
    driver.quit()
    shutil.rmtree(profile, ignore_errors=True)
