"""The gin-configurable run configuration and the command-line flags."""

import dataclasses
import os
from typing import Optional

from absl import flags
import gin

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
REPO_DIR = os.path.dirname(PACKAGE_DIR)
DEMO_DATA_DIR = os.path.join(REPO_DIR, 'data', 'demo_blender')
DEMO_GIN = os.path.join(REPO_DIR, 'gin_configs', 'demo.gin')
DEFAULT_TRAIN_DIR = os.path.join(REPO_DIR, 'train_dirs', 'demo')

# Tolerance on the sum of the blur-kernel probabilities.
PROB_SUM_ATOL = 1e-6


class ConfigError(ValueError):
  """A configuration value is invalid; the message names the setting."""


@gin.configurable()
@dataclasses.dataclass(frozen=True)
class Config:
  """Everything a run needs besides the model's own hyperparameters.

  Lens quantities are in world units (see docs/conventions.md); blur kernel
  sizes are in pixels.
  """

  # Data.
  # 'blender', 'llff', 'transforms' (nerfstudio / instant-ngp) or 'colmap'.
  dataset_loader: str = 'blender'
  data_dir: str = DEMO_DATA_DIR
  white_bkgd: bool = True  # Composite RGBA on white (else black).
  # Image downsampling factor (0 or 1: full size); LLFF, transforms and
  # COLMAP use a shipped images_N/ copy where there is one.
  factor: int = 0
  # LLFF, COLMAP, transforms (without split lists): every llffhold-th image
  # is a test image.
  llffhold: int = 8
  # transforms and COLMAP: leave out the photos the capture names but that
  # are not on disk (saying how many) instead of stopping with their names.
  skip_missing_images: bool = False
  # transforms and COLMAP: the world frame. 'as_is': the capture's own.
  # 'auto': centred, the cameras' mean up turned to +z, scaled by
  # capture_scale (capture_frame.py). train.py records the frame in
  # TRAIN_DIR/capture_frame.json and every later process of the run uses
  # it; a run directory trained without one keeps the capture's own frame.
  capture_frame: str = 'as_is'
  # The capture's scale: '' (unknown: its own, arbitrary units), 'metric'
  # (its units are metres: phone tracking, e.g. ARKit), or with 'auto' a
  # distance with its unit ('1.2 m', '120 cm'): the median camera-to-subject
  # distance, or the distance between the two capture_scale_cameras
  # (indices of the photos loaded: transforms.json's frames in file order,
  # a COLMAP model's images sorted by name, missing ones skipped).
  capture_scale: str = ''
  capture_scale_cameras: tuple[int, ...] = ()
  use_ndc: bool = False  # LLFF forward-facing scenes: rays in NDC.
  near: float = 2.0  # Blender near bound (LLFF takes bounds from the data).
  far: float = 6.0  # Blender far bound.
  # P-training: kernel sizes (odd, pixels), their shape and probabilities.
  blur_kernel_sizes: tuple[int, ...] = (1,)
  blur_kernel_probs: tuple[float, ...] = (1.0,)
  blur_kernel_shape: str = 'gaussian'  # 'gaussian' or 'disk'.
  # Optional anneal: from step blur_anneal_start * max_steps the kernel
  # probabilities move linearly to blur_kernel_probs_final at max_steps.
  blur_kernel_probs_final: Optional[tuple[float, ...]] = None
  blur_anneal_start: float = 0.5
  # 0: each step's whole batch takes one kernel drawn from
  # blur_kernel_probs (NeRFocus). > 0: of the batch_size rays, this many
  # take one kernel drawn from the blurred kernels' probabilities and the
  # rest are sharp (kernel 0, size 1) every step; the blurred rays are the
  # first sharp pixels again (train_utils.create_train_step). Without a
  # blurred kernel of probability > 0 every ray is sharp.
  blurred_rays: int = 0
  # Optional focal length (world units) for focus breathing; None: f << l.
  focal_length: Optional[float] = None
  # Train through each training image's recorded lens (False: as pinholes).
  use_image_lens: bool = True
  # Render each training ray as this many sub-aperture rays and average them
  # (lens.split_aperture): costs that many times the rays per step; 1 is the
  # plain composite cone. Metric rays only (not with use_ndc).
  train_subapertures: int = 1
  # Render each pixel of a defocus render (eval.py --defocus, render.py;
  # aperture > 0) as the mean of this many sub-aperture cones
  # (lens.split_aperture, brute-force aperture sampling): that many times
  # the render time for a truer blur where the circle of confusion is large
  # (benchmarks/aperture_sampling.py). 1 is the plain composite cone; A = 0
  # renders always use one. Metric rays only (not with use_ndc).
  render_subapertures: int = 1
  # Learn each training image's focus distance jointly with the scene (for
  # photos whose focus is unknown; a recorded one is then only reported), one
  # parameter per image started mid-range in disparity (learned_focus.py).
  # The aperture stays the recorded one. Metric rays only (not with use_ndc).
  learn_focus: bool = False
  # Learning-rate multiplier of the focus parameters (a reparametrisation).
  focus_lr_mult: float = 10.0
  # Learn a per-image affine colour correction (a 3x3 matrix and a bias per
  # training image, exposure.py) applied to the rendered colour of that
  # image's rays in training only; novel views, eval and the viewer render
  # the field uncorrected (the photos' average appearance).
  per_image_exposure: bool = False
  # Optimisation.
  seed: int = 0
  batch_size: int = 4096
  max_steps: int = 1_000_000
  # Stop early at this step with a checkpoint (the schedule still spans
  # max_steps), e.g. to train in stages; 0: train to max_steps.
  stop_at_step: int = 0
  lr_init: float = 5e-4
  lr_final: float = 5e-6
  lr_delay_steps: int = 2500
  lr_delay_mult: float = 0.01
  grad_max_norm: float = 0.0  # 0 disables clipping by global norm.
  grad_max_val: float = 0.0  # 0 disables clipping by value.
  coarse_loss_mult: float = 0.1
  # Weight of the interlevel loss that trains a proposal level
  # (Model.coarse_field = 'proposal_grid'; mip-NeRF 360 uses 1).
  interlevel_loss_mult: float = 1.0
  # Weight of mip-NeRF 360's distortion loss on the fine level's weights
  # (stepfun.lossfun_distortion); 0 leaves it out of the step.
  distortion_loss_mult: float = 0.0
  adam_beta1: float = 0.9
  adam_beta2: float = 0.999
  adam_eps: float = 1e-6
  max_nonfinite_steps: int = 20  # Stop after this many bad steps in a row.
  # Start a new run from the parameters of this run directory's latest
  # checkpoint (fresh optimiser and step), e.g. NeRFocus from a trained NeRF;
  # the model sizes must match. '': a random initialisation.
  init_from: str = ''
  # Training pixels on the devices: 'replicated' (a full copy on each),
  # 'sharded' (each device holds the images i with i % devices == its index;
  # each process reads only its devices' images), or 'auto' (sharded when
  # there is more than one process).
  train_data_sharding: str = 'auto'
  # CPU runs: split the host into this many JAX devices (one XLA CPU device
  # leaves cores idle on this model's step). 0: 2 where the host has 2+
  # cores and Config.batch_size is even, else 1. No effect on GPU/TPU, or
  # where XLA_FLAGS already sets --xla_force_host_platform_device_count.
  cpu_devices: int = 0
  # Logging, checkpoints, rendering.
  train_dir: str = DEFAULT_TRAIN_DIR
  print_every: int = 100
  eval_every: int = 0  # TensorBoard eval image interval; 0: at the end only.
  checkpoint_every: int = 1000
  keep_checkpoints: int = 2
  render_chunk_size: int = 4096
  test_max_images: int = 0  # Evaluate at most this many test images; 0: all.
  disable_jit: bool = False

  def __post_init__(self):
    validate_config(self)


# The Config fields that count something and must be >= 1.
_POSITIVE_INT_FIELDS = (
  'batch_size',
  'max_steps',
  'checkpoint_every',
  'print_every',
  'render_chunk_size',
  'max_nonfinite_steps',
  'keep_checkpoints',
  'train_subapertures',
  'render_subapertures',
)


def validate_config(config: Config):
  """Raises ConfigError naming the first invalid setting.

  The checks run in a fixed order, so a config with several invalid
  settings always names the same one.
  """
  loaders = ('blender', 'llff', 'transforms', 'colmap')
  if config.dataset_loader not in loaders:
    raise ConfigError(
      f'Config.dataset_loader must be one of {", ".join(loaders)}, got '
      f'{config.dataset_loader!r}'
    )
  _validate_blur_kernels(config)
  _validate_capture_frame(config)
  if config.cpu_devices < 0:
    raise ConfigError(
      f'Config.cpu_devices must be >= 0, got {config.cpu_devices}'
    )
  if config.train_data_sharding not in ('auto', 'replicated', 'sharded'):
    raise ConfigError(
      'Config.train_data_sharding must be "auto", "replicated" or "sharded", '
      f'got {config.train_data_sharding!r}'
    )
  if config.blur_kernel_shape not in ('gaussian', 'disk'):
    raise ConfigError(
      'Config.blur_kernel_shape must be "gaussian" or "disk", got '
      f'{config.blur_kernel_shape!r}'
    )
  for name in _POSITIVE_INT_FIELDS:
    if getattr(config, name) < 1:
      raise ConfigError(
        f'Config.{name} must be >= 1, got {getattr(config, name)}'
      )
  if not config.near < config.far or config.near < 0:
    raise ConfigError(
      f'Config.near and Config.far must satisfy 0 <= near < far, got '
      f'near={config.near}, far={config.far}'
    )
  _validate_lens_options(config)
  if config.lr_init <= 0 or config.lr_final <= 0:
    raise ConfigError('Config.lr_init and Config.lr_final must be > 0')


def _validate_blur_kernels(config: Config):
  """Checks the P-training kernel bank: sizes, probabilities, anneal.

  Raises:
    ConfigError: a size is not an odd positive integer, the probabilities
      (or the final ones) do not match the sizes or do not sum to 1, or
      blur_anneal_start is outside [0, 1].
  """
  sizes = tuple(config.blur_kernel_sizes)
  probs = tuple(config.blur_kernel_probs)
  if not sizes:
    raise ConfigError('Config.blur_kernel_sizes is empty')
  for size in sizes:
    if int(size) != size or size < 1 or size % 2 != 1:
      raise ConfigError(
        f'Config.blur_kernel_sizes must be odd positive integers, got {sizes}'
      )
  if len(probs) != len(sizes):
    raise ConfigError(
      f'Config.blur_kernel_probs has {len(probs)} entries but '
      f'Config.blur_kernel_sizes has {len(sizes)}'
    )
  if any(p < 0 for p in probs):
    raise ConfigError(f'Config.blur_kernel_probs must be >= 0, got {probs}')
  if abs(sum(probs) - 1.0) > PROB_SUM_ATOL:
    raise ConfigError(
      f'Config.blur_kernel_probs must sum to 1, got {probs} '
      f'(sum {sum(probs):.8g})'
    )
  final = config.blur_kernel_probs_final
  if final is not None:
    final = tuple(final)
    if len(final) != len(sizes) or any(p < 0 for p in final):
      raise ConfigError(
        'Config.blur_kernel_probs_final needs one probability >= 0 per '
        f'kernel size {sizes}, got {final}'
      )
    if abs(sum(final) - 1.0) > PROB_SUM_ATOL:
      raise ConfigError(
        f'Config.blur_kernel_probs_final must sum to 1, got {final}'
      )
  if not 0.0 <= config.blur_anneal_start <= 1.0:
    raise ConfigError(
      'Config.blur_anneal_start must be in [0, 1], got '
      f'{config.blur_anneal_start}'
    )
  _validate_blurred_rays(config)


def splits_batch(config: Config) -> bool:
  """Whether a step's batch is split into sharp and blurred rays.

  Config.blurred_rays > 0 and a blurred kernel with a probability (with the
  sharp kernel alone, or the blurred ones at probability 0, every ray is
  sharp and each step draws its kernel as without it).
  """
  return config.blurred_rays > 0 and sum(config.blur_kernel_probs[1:]) > 0


def _validate_blurred_rays(config: Config):
  """Checks Config.blurred_rays against the kernel bank and the batch.

  Raises:
    ConfigError: it is negative or not below batch_size, or it is set with
      blurred kernels while kernel 0 is not the sharp kernel (size 1) or
      the probabilities anneal.
  """
  count = config.blurred_rays
  if int(count) != count or not 0 <= count < config.batch_size:
    raise ConfigError(
      'Config.blurred_rays must be an integer in [0, Config.batch_size = '
      f'{config.batch_size}), got {count}; with a smaller batch, lower it '
      'too (the grid configs blur 64 of 512 rays)'
    )
  if not splits_batch(config):
    return
  sizes = tuple(config.blur_kernel_sizes)
  if sizes[0] != 1:
    raise ConfigError(
      'Config.blurred_rays needs the sharp kernel first '
      f'(Config.blur_kernel_sizes[0] = 1), got sizes {sizes}'
    )
  if config.blur_kernel_probs_final is not None:
    raise ConfigError(
      'Config.blurred_rays does not combine with the kernel anneal '
      '(Config.blur_kernel_probs_final): set one of them'
    )


def _validate_capture_frame(config: Config):
  """Checks Config.capture_frame and the scale options' combination.

  The distance's unit is checked where the capture is loaded
  (capture_frame.parse_length_m).

  Raises:
    ConfigError: an unknown capture_frame, capture_scale_cameras not two
      indices, or a distance given with capture_frame = 'as_is'.
  """
  if config.capture_frame not in ('as_is', 'auto'):
    raise ConfigError(
      'Config.capture_frame must be "as_is" or "auto", got '
      f'{config.capture_frame!r}'
    )
  cams = tuple(config.capture_scale_cameras)
  if cams and len(cams) != 2:
    raise ConfigError(
      f'Config.capture_scale_cameras must be two camera indices, got {cams}'
    )
  scale = str(config.capture_scale).strip().lower()
  if config.capture_frame == 'as_is' and (cams or scale not in ('', 'metric')):
    raise ConfigError(
      f'Config.capture_scale = {config.capture_scale!r} scales the capture: '
      "it needs Config.capture_frame = 'auto' (with 'as_is' only 'metric' "
      'applies)'
    )


def _validate_lens_options(config: Config):
  """Checks the lens options: sub-apertures, learned focus, focal length.

  Raises:
    ConfigError: an option that needs metric rays is set with use_ndc,
      learn_focus is set without use_image_lens, or focus_lr_mult or
      focal_length is not > 0.
  """
  if config.train_subapertures > 1 and config.use_ndc:
    raise ConfigError(
      'Config.train_subapertures > 1 needs metric rays: it is not supported '
      'with Config.use_ndc'
    )
  if config.render_subapertures > 1 and config.use_ndc:
    raise ConfigError(
      'Config.render_subapertures > 1 needs metric rays: it is not supported '
      'with Config.use_ndc'
    )
  if config.learn_focus and config.use_ndc:
    raise ConfigError(
      'Config.learn_focus needs metric rays: it is not supported with '
      'Config.use_ndc'
    )
  if config.learn_focus and not config.use_image_lens:
    raise ConfigError(
      "Config.learn_focus learns the focus of the images' lenses: it needs "
      'Config.use_image_lens = True'
    )
  if config.focus_lr_mult <= 0:
    raise ConfigError(
      f'Config.focus_lr_mult must be > 0, got {config.focus_lr_mult}'
    )
  if config.focal_length is not None and config.focal_length <= 0:
    raise ConfigError(
      f'Config.focal_length must be > 0 or None, got {config.focal_length}'
    )


def define_common_flags():
  """Defines the flags shared by train.py, eval.py and render.py."""
  flags.DEFINE_multi_string(
    'gin_configs', None, 'Gin config files (default: gin_configs/demo.gin).'
  )
  flags.DEFINE_multi_string(
    'gin_bindings', None, 'Gin bindings, e.g. "Config.max_steps = 100".'
  )
  flags.DEFINE_string('data_dir', None, 'Scene directory (Config.data_dir).')
  flags.DEFINE_string('train_dir', None, 'Run directory (Config.train_dir).')


def parse_gin(
  gin_configs: Optional[list[str]],
  gin_bindings: Optional[list[str]],
  data_dir: Optional[str] = None,
  train_dir: Optional[str] = None,
):
  """Parses gin files and bindings; data_dir/train_dir override the Config.

  Args:
    gin_configs: gin files; None or empty selects gin_configs/demo.gin.
    gin_bindings: extra bindings, applied after the files.
    data_dir: if given, binds Config.data_dir.
    train_dir: if given, binds Config.train_dir.

  Raises:
    ConfigError: a file is missing or a binding is unknown or malformed.
  """
  gin_configs = list(gin_configs or [DEMO_GIN])
  bindings = list(gin_bindings or [])
  if data_dir is not None:
    bindings.append(f'Config.data_dir = {data_dir!r}')
  if train_dir is not None:
    bindings.append(f'Config.train_dir = {train_dir!r}')
  gin_configs = [_find_gin_file(path) for path in gin_configs]
  gin.clear_config()
  # Includes name files relative to the repository ('gin_configs/x.gin'), a
  # user's own relative to the working directory. gin tries the working
  # directory first, and there its Python-path reader fails (a TypeError)
  # on 'gin_configs' when the repository is on sys.path as a namespace
  # package: parse from the repository, with the user's directory searched
  # after it.
  here = os.getcwd()
  gin.add_config_file_search_path(REPO_DIR)
  gin.add_config_file_search_path(here)
  try:
    os.chdir(REPO_DIR)
    gin.parse_config_files_and_bindings(
      gin_configs, bindings, skip_unknown=False
    )
  except (OSError, ValueError, KeyError, SyntaxError) as e:
    first_line = str(e).strip().splitlines()[0] if str(e).strip() else repr(e)
    raise ConfigError(f'bad gin config or binding: {first_line}') from e
  finally:
    os.chdir(here)


def _find_gin_file(path: str) -> str:
  """The absolute path of a gin file given on the command line.

  A relative path that is not below the working directory is taken
  relative to the repository (where gin_configs/ lives), as Config.data_dir
  is.

  Raises:
    ConfigError: the file exists in neither place.
  """
  if os.path.isfile(path):
    return os.path.abspath(path)
  in_repo = os.path.join(REPO_DIR, path)
  if not os.path.isabs(path) and os.path.isfile(in_repo):
    return in_repo
  raise ConfigError(f'gin config file not found: {path}')


def load_config(save_dir: Optional[str] = None) -> Config:
  """Builds the Config from the parsed gin state.

  Args:
    save_dir: if given, the operative gin config is written there as
      config.gin (as multinerf does at startup).

  Returns:
    The validated Config.
  """
  try:
    config = Config()
  except TypeError as e:
    raise ConfigError(f'bad gin binding for Config: {e}') from e
  # A relative data_dir that is not below the working directory is taken
  # relative to the repository (where the bundled scenes live).
  if not os.path.isabs(config.data_dir) and not os.path.exists(config.data_dir):
    in_repo = os.path.join(REPO_DIR, config.data_dir)
    if os.path.exists(in_repo):
      config = dataclasses.replace(config, data_dir=in_repo)
  if save_dir is not None:
    os.makedirs(save_dir, exist_ok=True)
    with open(os.path.join(save_dir, 'config.gin'), 'w') as f:
      f.write(gin.config_str())
  return config
