"""Serves an interactive defocus viewer of a trained run in the browser.

  python view.py --gin_configs=... --data_dir=DIR --train_dir=DIR [--port=8080]

Open http://127.0.0.1:PORT (this machine only). Orbit, pan and zoom with
the mouse from a test pose; set the aperture (a diameter, or an f-number
with a focal length) and the focus distance in scene units; click the image
to focus at that pixel's rendered depth; "save" writes the image and
appends the camera and lens to TRAIN_DIR/view/keyframes.json, which
`render.py --mode=path --keyframes=FILE` reads. Ctrl+C stops.

With --units_per_metre (scene units per metre; default: the recorded
capture frame's, where its scale is known) the f-number is a thin
lens's at a focal length in mm (--focal_length_mm; default: the photos'
EXIF, else the field of view at --sensor_width_mm) and the focus distance
is also shown, and editable, in metres.
"""

import signal
import threading

from absl import app
from absl import flags

from nerfocus_jax import cli
from nerfocus_jax import configs
from nerfocus_jax import datasets
from nerfocus_jax import parallel
from nerfocus_jax import viewer_app

configs.define_common_flags()
cli.define_distributed_flags()
cli.define_lens_unit_flags()
flags.DEFINE_integer('port', 8080, 'Port on 127.0.0.1 (0: any free port).')
flags.DEFINE_integer('pose_index', 0, 'Test-split pose to start at.')
flags.DEFINE_string(
  'save_dir', None, 'Where "save" writes (default TRAIN_DIR/view).'
)
FLAGS = flags.FLAGS


@cli.exit_on_user_error('view.py')
def main(argv):
  """Serves the viewer until Ctrl+C or SIGTERM."""
  del argv
  if not 0 <= FLAGS.port <= 65535:
    raise ValueError(f'--port must be in [0, 65535], got {FLAGS.port}')
  # Before the model loads: a taken port fails in a second, not a minute.
  viewer_app.check_port_free(FLAGS.port)
  config = cli.setup_config(FLAGS)
  test = datasets.load_dataset('test', config)
  cli.report_capture_frame(config, test)
  if not 0 <= FLAGS.pose_index < test.size:
    raise ValueError(
      f'--pose_index={FLAGS.pose_index} out of range (test split has '
      f'{test.size} poses)'
    )
  photo = cli.photo_lens(FLAGS, test)
  if photo.has_scale:
    print(photo.describe(), flush=True)
  mesh = parallel.make_mesh()
  model, params, _ = cli.load_trained_model(config, test, mesh)
  viewer = viewer_app.ViewerApp(
    config,
    test,
    model,
    params,
    mesh=mesh,
    port=FLAGS.port,
    save_dir=FLAGS.save_dir,
    pose_index=FLAGS.pose_index,
    photo=photo,
  )
  stop = threading.Event()
  for sig in (signal.SIGINT, signal.SIGTERM):
    signal.signal(sig, lambda *_: stop.set())
  print(
    f'serving the viewer at http://{viewer_app.HOST}:{viewer.port} '
    '(Ctrl+C stops)',
    flush=True,
  )
  try:
    stop.wait()
  finally:
    viewer.stop()
  print('viewer stopped', flush=True)


if __name__ == '__main__':
  app.run(main)
