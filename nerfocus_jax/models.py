"""The NeRFocus model: mip-NeRF's MLP queried on thin-lens composite cones."""

from typing import Any
from typing import Optional

from flax import linen as nn
import gin
import jax
import jax.numpy as jnp

from nerfocus_jax import coord
from nerfocus_jax import lens
from nerfocus_jax import render
from nerfocus_jax import stepfun
from nerfocus_jax import utils

ENCODINGS = ('ipe', 'pe')


def random_split(rng: Optional[jax.Array]):
  """Splits a key, passing None through (None means deterministic)."""
  if rng is None:
    return None, None
  return tuple(jax.random.split(rng))


@gin.configurable
class MLP(nn.Module):
  """mip-NeRF's MLP: density from the position, colour also from the view.

  Attributes:
    net_depth: layers of the position trunk.
    net_width: width of the position trunk.
    net_depth_viewdirs: layers after the view-direction input.
    net_width_viewdirs: width of those layers.
    skip_layer: the trunk input is concatenated back every skip_layer layers.
    density_bias: added before the softplus (mip-NeRF: -1).
    rgb_padding: sigmoid output is stretched to [-pad, 1 + pad].
  """

  net_depth: int = 8
  net_width: int = 256
  net_depth_viewdirs: int = 1
  net_width_viewdirs: int = 128
  skip_layer: int = 4
  density_bias: float = -1.0
  rgb_padding: float = 0.001

  @nn.compact
  def __call__(
    self, x: jax.Array, view_enc: Optional[jax.Array]
  ) -> tuple[jax.Array, jax.Array]:
    """Evaluates the MLP.

    Args:
      x: [..., n, F] encoded sample positions.
      view_enc: [..., V] encoded view directions, or None.

    Returns:
      rgb [..., n, 3] in [-pad, 1 + pad] and density [..., n] (>= 0).
    """
    dense = nn.Dense
    inputs = x
    for i in range(self.net_depth):
      x = nn.relu(dense(self.net_width, name=f'trunk_{i}')(x))
      if self.skip_layer > 0 and i % self.skip_layer == 0 and i > 0:
        x = jnp.concatenate([x, inputs], axis=-1)
    raw_density = dense(1, name='density')(x)[..., 0]
    if view_enc is not None:
      bottleneck = dense(self.net_width, name='bottleneck')(x)
      view_enc = jnp.broadcast_to(
        view_enc[..., None, :], bottleneck.shape[:-1] + view_enc.shape[-1:]
      )
      x = jnp.concatenate([bottleneck, view_enc], axis=-1)
      for i in range(self.net_depth_viewdirs):
        x = nn.relu(dense(self.net_width_viewdirs, name=f'view_{i}')(x))
    raw_rgb = dense(3, name='rgb')(x)
    rgb = nn.sigmoid(raw_rgb) * (1 + 2 * self.rgb_padding) - self.rgb_padding
    density = nn.softplus(raw_density + self.density_bias)
    return rgb, density


@gin.configurable
class Model(nn.Module):
  """Hierarchical sampling of composite cones, one shared MLP (mip-NeRF).

  Attributes:
    num_samples: intervals per level, coarse first (static).
    encoding: 'ipe' (mip-NeRF, NeRFocus) or 'pe' (the NeRF baseline: the
      frustum means through plain positional encoding).
    min_deg_point: lowest encoding frequency exponent.
    max_deg_point: highest encoding frequency exponent (exclusive).
    deg_view: view-direction encoding degree; 0 disables view dependence.
    ray_shape: 'cone' or 'cylinder' for the pixel footprint.
    lens_model: 'diameter_sum' (paper) or 'variance_sum'.
    lindisp: sample linearly in disparity.
    resample_padding: mip-NeRF's histogram padding for resampling.
    coarse_net_depth: if > 0, the coarse levels use their own, smaller MLP
      of this depth (and coarse_net_width) instead of sharing the fine one.
    coarse_net_width: width of that coarse MLP.
    white_bkgd: composite onto white (set from Config).
    focal_length: focus breathing focal length (world units) or None (set
      from Config).
  """

  num_samples: tuple[int, ...] = (128, 128)
  encoding: str = 'ipe'
  min_deg_point: int = 0
  max_deg_point: int = 16
  deg_view: int = 4
  ray_shape: str = 'cone'
  lens_model: str = 'diameter_sum'
  lindisp: bool = False
  resample_padding: float = 0.01
  coarse_net_depth: int = 0
  coarse_net_width: int = 0
  white_bkgd: bool = True
  focal_length: Optional[float] = None

  def setup(self):
    """Validates the static options and builds the MLPs."""
    if self.encoding not in ENCODINGS:
      raise ValueError(
        f'Model.encoding must be one of {ENCODINGS}, got {self.encoding!r}'
      )
    if self.lens_model not in lens.LENS_MODELS:
      raise ValueError(
        f'Model.lens_model must be one of {lens.LENS_MODELS}, got '
        f'{self.lens_model!r}'
      )
    if self.ray_shape not in render.RAY_SHAPES:
      raise ValueError(
        f'Model.ray_shape must be one of {render.RAY_SHAPES}, got '
        f'{self.ray_shape!r}'
      )
    if not self.num_samples or min(self.num_samples) < 1:
      raise ValueError(
        f'Model.num_samples must be positive, got {self.num_samples}'
      )
    self.mlp = MLP(name='mlp')
    if self.coarse_net_depth > 0 and len(self.num_samples) > 1:
      self.coarse_mlp = MLP(
        net_depth=self.coarse_net_depth,
        net_width=self.coarse_net_width,
        name='coarse_mlp',
      )
    else:
      self.coarse_mlp = None

  def __call__(
    self,
    rng: Optional[jax.Array],
    rays: utils.Rays,
    radius_scale: jax.Array,
  ) -> list[dict[str, jax.Array]]:
    """Renders rays through the thin lens they carry.

    Args:
      rng: a PRNG key for stratified and hierarchical sampling, or None for
        deterministic (evaluation) sampling.
      rays: a Rays with batch shape [...]; rays.aperture and rays.focus_dist
        are the per-ray lens (world units; aperture 0 is a pinhole).
      radius_scale: [..., 1] or scalar factor on the pixel cone radii, the
        P-training kernel's lens.radius_scale_from_kernel_variance (1 at
        evaluation).

    Returns:
      One dict per level, coarse first, with 'rgb' [..., 3], 'depth' [...],
      'acc' [...], 'weights' [..., n] and 'tdist' [..., n + 1].
    """
    coc_slope, t_focus = lens.defocus_profile(
      rays.aperture, rays.focus_dist, rays.ndc_near, rays.ndc_focal
    )
    radii = (
      rays.radii
      * radius_scale
      * lens.pixel_radius_scale(rays.focus_dist, self.focal_length)
    )
    if self.deg_view > 0:
      view_enc = coord.pos_enc(rays.viewdirs, 0, self.deg_view, True)
    else:
      view_enc = None

    outputs = []
    tdist, weights = None, None
    for level, num_samples in enumerate(self.num_samples):
      key, rng = random_split(rng)
      if level == 0:
        tdist = stepfun.sample_intervals(
          key, rays.near, rays.far, num_samples, self.lindisp
        )
      else:
        tdist = stepfun.resample_intervals(
          key, tdist, weights, num_samples, self.resample_padding
        )
      means, covs = render.cast_rays(
        tdist,
        rays.origins,
        rays.directions,
        radii,
        coc_slope,
        t_focus,
        self.ray_shape,
        diag=True,
        lens_model=self.lens_model,
      )
      if self.encoding == 'ipe':
        x = coord.integrated_pos_enc(
          means, covs, self.min_deg_point, self.max_deg_point
        )
      else:
        x = coord.pos_enc(
          means, self.min_deg_point, self.max_deg_point, append_identity=False
        )
      is_coarse = level < len(self.num_samples) - 1
      mlp = self.coarse_mlp if (is_coarse and self.coarse_mlp) else self.mlp
      rgb, density = mlp(x, view_enc)
      out = render.volumetric_rendering(
        rgb, density, tdist, rays.directions, self.white_bkgd
      )
      weights = out['weights']
      out['tdist'] = tdist
      outputs.append(out)
    return outputs


def construct_model(
  rng: jax.Array, rays: utils.Rays, config: Any
) -> tuple[Model, Any]:
  """Builds the gin-configured Model and initialises its parameters.

  Args:
    rng: a PRNG key for the parameter initialisation.
    rays: example rays (any batch shape) to trace the shapes.
    config: the configs.Config; white_bkgd and focal_length are read here.

  Returns:
    The Model and its variables.
  """
  model = Model(white_bkgd=config.white_bkgd, focal_length=config.focal_length)
  example = jax.tree.map(
    lambda x: jnp.asarray(x).reshape(-1, x.shape[-1])[:2], rays
  )
  init_rng, sample_rng = jax.random.split(rng)
  # Jitted, the initialisation compiles once (about a second) instead of
  # dispatching every op of a first trace (several seconds per process).
  init = model.init if config.disable_jit else jax.jit(model.init)
  variables = init(init_rng, sample_rng, example, jnp.ones((1, 1)))
  return model, variables


def num_params(params: Any) -> int:
  """The number of scalar parameters in a pytree."""
  return int(sum(x.size for x in jax.tree.leaves(params)))
