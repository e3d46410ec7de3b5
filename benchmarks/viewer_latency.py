"""Viewer latency per field: preview after a change, and the full image.

  python benchmarks/viewer_latency.py [--configs=ipe,default,grid_multisample]
    [--data_dir=data/validation/object_1] [--changes=8]
    [--work_dir=/tmp/nerfocus_viewer_latency] [--name=viewer_latency]

For each config (a name from common.CONFIGS or NAME=a.gin+b.gin, the
default config plus those overlays, on the scene's layout): a short
training run (--steps; render time does not depend
on the weights, only on the field and its sample counts) on the scene, then,
in a fresh process per config, the viewer's own ProgressiveRenderer
(nerfocus_jax/viewer.py) as view.py builds it, with every level compiled
first as the viewer does at start-up. Each change is a new focus distance
requested while the renderer is idle ('after a change') or half way
through the full-resolution render ('during the full render'); measured
are the seconds from the request to its preview frame and to its final
frame, medians over --changes, with the preview level chosen, the peak
resident memory of the process and the field's parameter count. The goal
(issue 16) is a preview within 0.3 s. Writes
benchmarks/results/viewer_latency/NAME.json.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import common  # noqa: E402

BENCHMARK = 'viewer_latency'


def measure(gin_files, bindings, data_dir, train_dir, changes) -> dict:
  """In this process: the viewer's renderer on a trained run."""
  from nerfocus_jax import cli  # noqa: PLC0415
  from nerfocus_jax import configs  # noqa: PLC0415
  from nerfocus_jax import datasets  # noqa: PLC0415
  from nerfocus_jax import models  # noqa: PLC0415
  from nerfocus_jax import parallel  # noqa: PLC0415
  from nerfocus_jax import renderer  # noqa: PLC0415
  from nerfocus_jax import viewer  # noqa: PLC0415

  configs.parse_gin(
    gin_files, list(bindings), data_dir=data_dir, train_dir=train_dir
  )
  config = configs.load_config()
  test = datasets.load_dataset('test', config)
  mesh = parallel.make_mesh()
  model, params, _ = cli.load_trained_model(config, test, mesh)
  aspect = test.width / test.height
  levels = viewer.resolution_levels(test.height)
  chunks = [
    viewer.level_chunk_size(
      h, aspect, config.render_chunk_size, len(mesh.devices.flat)
    )
    for h in levels
  ]
  frames = []
  arrived = threading.Condition()

  def on_frame(frame):
    with arrived:
      frames.append((time.perf_counter(), frame))
      arrived.notify_all()

  progressive = viewer.ProgressiveRenderer(
    renderer.create_render_fn(model, config),
    params,
    test,
    on_frame,
    levels,
    chunks,
    mesh=mesh,
  )
  c2w = test.camtoworlds[0][:3, :4].astype(np.float64)
  fov = viewer.focal_to_fov(test.focal, test.height)
  start = viewer.View(c2w, fov, aspect, 0.0, 1.0)
  for i in range(len(levels)):  # compiles every level, as view.py does
    frame = progressive.render_level(start, i, 0)
  aperture, focus = viewer.default_lens(frame.depth, frame.focal)

  def wait_for(view, final):
    with arrived:
      while True:
        for t, f in frames:
          if f.view is view and (f.final or not final):
            return t, f
        arrived.wait(60)

  idle, busy = [], []
  for k in range(changes):
    view = viewer.View(c2w, fov, aspect, aperture, focus * (1 + 0.02 * k))
    t0 = time.perf_counter()
    progressive.request(view)
    t_prev, f_prev = wait_for(view, final=False)
    t_full, _ = wait_for(view, final=True)
    progressive.wait_idle(60)
    idle.append((t_prev - t0, t_full - t0, f_prev.level))
    # A change half way through the full-resolution render.
    view = viewer.View(c2w, fov, aspect, aperture, focus * (1.5 + 0.02 * k))
    progressive.request(view)
    time.sleep(0.5 * (t_full - t_prev))
    view2 = viewer.View(c2w, fov, aspect, aperture, focus * (0.8 + 0.01 * k))
    t0 = time.perf_counter()
    progressive.request(view2)
    t_prev, f_prev = wait_for(view2, final=False)
    progressive.wait_idle(60)
    busy.append((t_prev - t0, f_prev.level))
  progressive.stop()
  heights = [levels[i] for _, _, i in idle]
  return {
    'gin_files': gin_files,
    'num_params': models.num_params(params),
    'levels': levels,
    'chunk_sizes': chunks,
    'preview_after_change_s': float(np.median([p for p, _, _ in idle])),
    'preview_after_change_max_s': float(np.max([p for p, _, _ in idle])),
    'preview_height_px': int(np.median(heights)),
    'full_image_s': float(np.median([f for _, f, _ in idle])),
    'full_image_height_px': int(levels[-1]),
    'preview_during_full_render_s': float(np.median([p for p, _ in busy])),
    'peak_rss_mib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
  }


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument(
    '--configs',
    default='ipe,default,grid_multisample',
    help=common.CONFIGS_HELP,
  )
  parser.add_argument(
    '--data_dir', default=os.path.join(common.REPO, 'data/validation/object_1')
  )
  parser.add_argument('--steps', type=int, default=100)
  parser.add_argument('--changes', type=int, default=8)
  parser.add_argument('--work_dir', default='/tmp/nerfocus_viewer_latency')
  parser.add_argument(
    '--name',
    default=BENCHMARK,
    help='the results file: benchmarks/results/viewer_latency/NAME.json',
  )
  parser.add_argument('--measure', help=argparse.SUPPRESS)
  args = parser.parse_args()
  os.chdir(common.REPO)  # gin includes are relative to the repository.
  layout = common.scene_layout(args.data_dir)
  if args.measure:  # the child process: one --configs entry
    name, config = common.parse_config(args.measure)
    train_dir = os.path.join(args.work_dir, name)
    result = measure(
      config.gin_files(layout),
      config.bindings,
      args.data_dir,
      train_dir,
      args.changes,
    )
    print('RESULT ' + json.dumps(result), flush=True)
    return
  os.makedirs(args.work_dir, exist_ok=True)
  results = {}
  common.parse_configs(args.configs)  # Checks every entry first.
  for entry in filter(None, args.configs.split(',')):
    name, config = common.parse_config(entry)
    train_dir = os.path.join(args.work_dir, name)
    common.train(
      config.gin_files(layout),
      list(config.bindings)
      + [f'Config.max_steps = {args.steps}', 'Config.eval_every = 0'],
      args.data_dir,
      train_dir,
      log=train_dir + '.log',
    )
    out = subprocess.run(
      [sys.executable, __file__, f'--measure={entry}']
      + [f'--data_dir={args.data_dir}', f'--changes={args.changes}']
      + [f'--work_dir={args.work_dir}'],
      check=True,
      capture_output=True,
      text=True,
    ).stdout
    line = [x for x in out.splitlines() if x.startswith('RESULT ')][-1]
    results[name] = json.loads(line[len('RESULT ') :])
    r = results[name]
    print(
      f'{name}: preview {r["preview_after_change_s"]:.3f} s '
      f'({r["preview_height_px"]} px high), during the full render '
      f'{r["preview_during_full_render_s"]:.3f} s, full image '
      f'{r["full_image_s"]:.2f} s, {r["peak_rss_mib"]:.0f} MiB',
      flush=True,
    )
  load = os.getloadavg()
  report = {
    'command': common.command_line(),
    'machine': common.machine(),
    'load_average_at_end': [round(x, 2) for x in load],
    'data_dir': os.path.relpath(args.data_dir, common.REPO),
    'results': results,
  }
  path = os.path.join(common.results_dir(BENCHMARK), f'{args.name}.json')
  with open(path, 'w') as f:
    json.dump(report, f, indent=2)
  print(f'wrote {os.path.relpath(path, common.REPO)}')


if __name__ == '__main__':
  main()
