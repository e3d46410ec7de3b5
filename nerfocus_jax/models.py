"""The NeRFocus model: a field queried on thin-lens composite cones.

The field is mip-NeRF's MLP on integrated (or plain) positional encodings,
or a small MLP head on a scale-aware hash grid (grid.py). For unbounded
scenes the field can be read in mip-NeRF 360's contracted space
(Model.contraction, contraction.py).
"""

from typing import Any
from typing import Optional

from flax import linen as nn
import gin
import jax
import jax.numpy as jnp
import numpy as np

from nerfocus_jax import cones
from nerfocus_jax import contraction
from nerfocus_jax import coord
from nerfocus_jax import grid
from nerfocus_jax import lens
from nerfocus_jax import render
from nerfocus_jax import stepfun
from nerfocus_jax import utils

ENCODINGS = ('ipe', 'pe', 'grid')
# What the coarse levels, which only place the fine samples, query.
COARSE_FIELDS = ('mlp', 'proposal_grid')
BACKGROUNDS = ('declared', 'learned')
# The parameter of a learned background (Model.background = 'learned').
BACKGROUND_KEY = 'background'


def random_split(rng: Optional[jax.Array]):
  """Splits a key, passing None through (None means deterministic)."""
  if rng is None:
    return None, None
  return tuple(jax.random.split(rng))


class _DenseParams(nn.Module):
  """nn.Dense's parameters (named, shaped, initialised as its), not applied.

  For a layer that another one folds into its own product
  (_BroadcastConcatDense's `pre`), so that checkpoints keep nn.Dense's tree.

  Attributes:
    features: output width.
  """

  features: int

  @nn.compact
  def __call__(self, in_features: int) -> tuple[jax.Array, jax.Array]:
    """Returns the kernel [in_features, features] and bias [features]."""
    kernel = self.param(
      'kernel', nn.initializers.lecun_normal(), (in_features, self.features)
    )
    bias = self.param('bias', nn.initializers.zeros_init(), (self.features,))
    return kernel, bias


class _BroadcastConcatDense(nn.Module):
  """nn.Dense of concat([x, broadcast(y)]) without building the concat.

  x holds n samples per ray and y one vector per ray, so the y half of the
  product is taken once per ray and added to every sample's: the same
  layer (parameters named, shaped and initialised as nn.Dense's over the
  concatenation) at a fraction of the cost.

  Attributes:
    features: output width.
  """

  features: int

  @nn.compact
  def __call__(
    self,
    x: jax.Array,
    y: jax.Array,
    pre: Optional[tuple[jax.Array, jax.Array]] = None,
  ) -> jax.Array:
    """Evaluates the layer.

    Args:
      x: [..., n, Dx] per-sample inputs.
      y: [..., Dy] per-ray inputs.
      pre: None, or an affine layer (kernel [Dx, D], bias [D]) that x goes
        through first, with no activation between (mip-NeRF's bottleneck).
        It is folded into this layer's x half: x @ (K_pre @ K_x) is one
        product per sample where the two layers take two, and equals them
        up to float rounding. The layer then sees concat([pre(x), y]).

    Returns:
      [..., n, features] the layer's output on concat([x, y]) per sample.
    """
    dx = x.shape[-1] if pre is None else pre[0].shape[-1]
    kernel = self.param(
      'kernel',
      nn.initializers.lecun_normal(),
      (dx + y.shape[-1], self.features),
    )
    bias = self.param('bias', nn.initializers.zeros_init(), (self.features,))
    kernel_x = kernel[:dx]
    per_ray = y @ kernel[dx:] + bias
    if pre is not None:
      pre_kernel, pre_bias = pre
      per_ray = per_ray + pre_bias @ kernel_x
      kernel_x = pre_kernel @ kernel_x
    return x @ kernel_x + per_ray[..., None, :]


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
    if view_enc is None:
      raw_rgb = dense(3, name='rgb')(x)
    else:
      # The first layer after the view input sees [bottleneck, view_enc];
      # the bottleneck, linear, is folded into that layer's product.
      bottleneck = _DenseParams(self.net_width, name='bottleneck')(x.shape[-1])
      for i in range(self.net_depth_viewdirs):
        if i == 0:
          layer = _BroadcastConcatDense(self.net_width_viewdirs, name='view_0')
          x = nn.relu(layer(x, view_enc, bottleneck))
        else:
          x = nn.relu(dense(self.net_width_viewdirs, name=f'view_{i}')(x))
      if self.net_depth_viewdirs == 0:
        raw_rgb = _BroadcastConcatDense(3, name='rgb')(x, view_enc, bottleneck)
      else:
        raw_rgb = dense(3, name='rgb')(x)
    rgb = nn.sigmoid(raw_rgb) * (1 + 2 * self.rgb_padding) - self.rgb_padding
    density = nn.softplus(raw_density + self.density_bias)
    return rgb, density


@gin.configurable
class Grid(nn.Module):
  """The hash grid's table and its read-out (grid.py holds the math).

  With scene_sized (the default) train.py replaces box_center,
  box_half_size, max_resolution and log2_table_size by values sized from
  the scene (cli.configure_grid, grid_sizing.sizing_from_scene) and binds
  them in config.gin; set scene_sized = False to use the bound ones.

  Attributes:
    num_levels: L, the number of resolutions.
    log2_table_size: log2 of T, the most entries of one level.
    max_log2_table_size: the cap on log2_table_size when scene sized.
    table_factor: the sizing rule's table entries per finest-level vertex
      of a box face (grid_sizing.sizing_from_scene), when scene sized.
    cells_per_pixel: the sizing rule's finest cells per pixel spacing at the
      nearest depth (2: Nyquist for 1-pixel textures), when scene sized;
      None: one per mean pixel spacing.
    num_features: F, features per entry.
    min_resolution: the coarsest level's cells per box side.
    max_resolution: the finest level's cells per box side.
    box_center: the box's centre (world units, or NDC).
    box_half_size: the box's half side.
    num_multisamples: 6 (Zip-NeRF's hexagonal multisampling of each
      frustum over the composite cone) or 1 (the frustum's mean, downweighted
      by the covariance's RMS standard deviation).
    coarse_multisamples: the same for the coarse levels (which only place
      the fine samples), or None for num_multisamples; 1 saves most of
      their cost.
    means_scale: how a read at the frustum means is downweighted: 'rms'
      (the Gaussian's RMS standard deviation over the three axes, its
      length along the ray included) or 'cross_section' (the standard
      deviation across the ray alone, cones.cross_section_scale).
    downweighting: how a point's features are weighted per level by its
      standard deviation: 'erf' (Zip-NeRF's) or 'gaussian' (a prefilter
      that removes the levels a wide cone spans several cells of;
      grid.downweights).
    multisample_wide_only: multisample only batches that hold a wide cone
      (a P-training kernel wider than one pixel, or a lens with aperture
      > 0) and read the sharp ones at the frustum means; a lax.cond picks
      one branch per batch, so sharp steps cost what the means-only reads do.
    scale_mult: each multisample's standard deviation as a fraction of its
      distance from the axis (Zip-NeRF's unscented_scale_mult).
    init_range: the table starts uniform in [-init_range, init_range].
    scene_sized: size the box, resolution and table by the scene.
  """

  num_levels: int = 12
  log2_table_size: int = 14
  max_log2_table_size: int = 15
  table_factor: float = 4.0
  cells_per_pixel: Optional[float] = None
  num_features: int = 2
  min_resolution: int = 16
  max_resolution: int = 256
  box_center: tuple[float, float, float] = (0.0, 0.0, 0.0)
  box_half_size: float = 2.0
  num_multisamples: int = 6
  coarse_multisamples: Optional[int] = None
  means_scale: str = 'rms'
  downweighting: str = 'erf'
  multisample_wide_only: bool = False
  scale_mult: float = 0.5
  init_range: float = 1e-4
  scene_sized: bool = True

  def setup(self):
    """Validates the options and creates the table."""
    for name in ('num_multisamples', 'coarse_multisamples'):
      value = getattr(self, name)
      if value is not None and value not in grid.MULTISAMPLE_COUNTS:
        raise ValueError(
          f'Grid.{name} must be one of {grid.MULTISAMPLE_COUNTS}, got {value}'
        )
    if self.means_scale not in grid.MEANS_SCALES:
      raise ValueError(
        f'Grid.means_scale must be one of {grid.MEANS_SCALES}, '
        f'got {self.means_scale!r}'
      )
    if self.downweighting not in grid.DOWNWEIGHTINGS:
      raise ValueError(
        f'Grid.downweighting must be one of {grid.DOWNWEIGHTINGS}, '
        f'got {self.downweighting!r}'
      )
    if not self.box_half_size > 0:
      raise ValueError(
        f'Grid.box_half_size must be > 0, got {self.box_half_size}'
      )
    try:
      self.layout = grid.make_layout(
        self.num_levels,
        self.log2_table_size,
        self.num_features,
        self.min_resolution,
        self.max_resolution,
      )
    except ValueError as e:
      raise ValueError(f'Grid: {e}') from e
    shape = (self.layout.num_entries, self.num_features)
    self.table = self.param(
      'table',
      lambda key: jax.random.uniform(
        key, shape, jnp.float32, -self.init_range, self.init_range
      ),
    )

  def __call__(
    self,
    rng: Optional[jax.Array],
    tdist: jax.Array,
    rays: utils.Rays,
    profile: cones.ConeProfile,
    gaussians: tuple[jax.Array, jax.Array],
    is_coarse: bool = False,
    wide: Optional[jax.Array] = None,
    contract: str = 'none',
    foreground: contraction.Foreground = contraction.UNIT_BALL,
  ) -> tuple[jax.Array, jax.Array]:
    """Features of each frustum, and the part of it inside the box.

    Args:
      rng: a PRNG key for the multisample rotations, or None.
      tdist: [..., n + 1] interval endpoints.
      rays: the Rays (batch shape [...]).
      profile: the rays' cones.ConeProfile (arrays [..., 1]).
      gaussians: the frustums' means [..., n, 3] and diagonal covs [..., n, 3].
      is_coarse: a coarse level (static; see coarse_multisamples).
      wide: a scalar bool, whether the batch holds a wide cone (read with
        multisample_wide_only), or None.
      contract: one of contraction.CONTRACTIONS (static): with
        'mipnerf360' every point read (a frustum's mean or each
        multisample) and its standard deviation are contracted by its own
        Jacobian (contraction.contract_points_and_scales) and the box is
        then in contracted space.
      foreground: the contraction's unit ball in world units, (centre,
        radius) (static; Model.foreground_center, Model.foreground_radius).

    Returns:
      features [..., n, L * F] and inside [..., n] in [0, 1].
    """
    count = self.num_multisamples
    if is_coarse and self.coarse_multisamples is not None:
      count = self.coarse_multisamples
    box_center = jnp.asarray(self.box_center, jnp.float32)

    def read(points, scales):
      if contract != 'none':
        points, scales = contraction.contract_points_and_scales(
          points, scales, foreground
        )
      return grid.encode(
        self.table,
        points,
        scales,
        self.layout,
        box_center,
        self.box_half_size,
        self.downweighting,
      )

    def at_means():
      means, covs = gaussians
      if self.means_scale == 'cross_section':
        scales = cones.cross_section_scale(tdist, profile)
      else:
        scales = grid.gaussian_scale(covs)
      return read(means[..., None, :], scales[..., None])

    def multisampled():
      points, perp = cones.multisample(
        rng, tdist, rays.origins, rays.directions, profile
      )
      return read(points, self.scale_mult * perp)

    if count == 1:
      return at_means()
    if self.multisample_wide_only and wide is not None:
      return jax.lax.cond(wide, multisampled, at_means)
    return multisampled()


@gin.configurable
class ProposalGrid(nn.Module):
  """A density-only dense grid over the field's box that places samples.

  mip-NeRF 360's proposal, made cheap: trilinear density from a single
  dense level (8 rows a sample, no MLP), trained only by the interlevel
  loss to bound the field's weights (stepfun.lossfun_outer).

  A wide cone reads the field off its axis, up to its radius. So that the
  proposal never skips a frustum such a cone still reads, a point whose
  cone is at least a cell wide reads a max pyramid of the table
  (grid.max_pyramid) at the level that covers its cross-section
  (grid.max_pyramid_level): an upper bound on the table's density within
  the cone's radius of the point; its lower bound is 0. The weights take
  alpha from the upper bound and transmittance from the lower
  (render.bounding_weights), so no density between the bounds gives a
  frustum more weight than the proposal does: nothing in front of a wide
  cone's frustum hides it. The pyramid dilates along the ray as much as
  across it.

  Attributes:
    resolution: cells per box side.
    density_bias: added before the softplus; the table starts at 0.
    cone_levels: levels of the max pyramid above the table (the widest
      cone it bounds has a radius of grid.MAX_PYRAMID_COVER 2^cone_levels
      - 1 cells); 0 reads every point on the axis alone.
  """

  resolution: int = 64
  density_bias: float = -1.0
  cone_levels: int = 0

  def setup(self):
    """Creates the table, one dense level of (resolution + 1)^3 rows."""
    if self.cone_levels < 0:
      raise ValueError(
        f'ProposalGrid.cone_levels must be >= 0, got {self.cone_levels}'
      )
    rows = (self.resolution + 1) ** 3
    self.layout = grid.make_layout(
      1, max(4, (rows - 1).bit_length()), 1, self.resolution, self.resolution
    )
    self.table = self.param(
      'table', nn.initializers.zeros_init(), (self.layout.num_entries, 1)
    )

  def __call__(
    self,
    points: jax.Array,
    radii: jax.Array,
    box_center: jax.Array,
    box_half_size: float,
  ) -> tuple[jax.Array, jax.Array]:
    """Bounds on the density over each cone's cross-section at points.

    Args:
      points: [..., 3] points on the rays' axes (world or NDC units).
      radii: [...] the composite cone's radius at each point (same units).
      box_center: [3] the box's centre.
      box_half_size: the box's half side.

    Returns:
      Upper and lower bounds [...] on the density over the cross-section:
      for a cone under a cell wide, or with cone_levels 0, both the
      density at the point (0 outside the box); for a wider one the max
      pyramid's read (0 where the cross-section misses the box) and 0.
    """
    side = 2 * box_half_size
    x = (points - (box_center - box_half_size)) / side
    if self.cone_levels == 0:
      inside = jnp.all((x >= 0) & (x <= 1), axis=-1)
      raw = grid.interpolate(self.table, x, self.layout)[..., 0, 0]
      density = nn.softplus(raw + self.density_bias) * inside
      return density, density
    level = grid.max_pyramid_level(
      radii / side * self.resolution, self.cone_levels
    )
    # The raw values are pooled: max commutes with the monotone softplus.
    pyramid = grid.max_pyramid(
      self.table.reshape((self.resolution + 1,) * 3), self.cone_levels
    )
    clipped = jnp.clip(x, 0.0, 1.0)
    raw = grid.read_max_pyramid(self.table, pyramid, clipped, level)[..., 0]
    # A cross-section that reaches into the box is read at the box point
    # nearest its centre, no farther from any of its points in the box.
    wide = level > 0
    reach = jnp.where(wide, radii / side, 0.0)[..., None]
    meets = jnp.all(jnp.abs(x - clipped) <= reach, axis=-1)
    density = nn.softplus(raw + self.density_bias) * meets
    return density, jnp.where(wide, 0.0, density)


@gin.configurable
class Model(nn.Module):
  """Hierarchical sampling of composite cones, one shared MLP (mip-NeRF).

  Attributes:
    num_samples: intervals per level, coarse first (static).
    encoding: 'ipe' (mip-NeRF, NeRFocus), 'pe' (the NeRF baseline: the
      frustum means through plain positional encoding) or 'grid' (the
      scale-aware hash grid, Grid, shared by all levels, under the MLP as a
      small head; density is zero outside the grid's box).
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
    coarse_field: what the coarse levels query: 'mlp' (the field through
      the MLP or coarse MLP, trained by the colour loss, mip-NeRF) or
      'proposal_grid' (a ProposalGrid over the grid's box, trained by the
      interlevel loss; encoding 'grid' only).
    contraction: where the field is read: 'none' (world space, or NDC)
      or 'mipnerf360' (mip-NeRF 360's contraction of unbounded metric
      scenes whose foreground is in the unit ball, contraction.py): the
      frustums are made in world space, and the field reads contracted
      Gaussians (IPE: the linearised means and covariances, PE: the
      means; the grid and the proposal grid: each point and its
      isotropic scale), in the box [-2, 2]^3 (the grid's box must be that
      one; the grid sizing binds it). Metric rays only (not NDC).
      gin_configs/unbounded.gin turns it on.
    foreground_center: with a contraction, the centre of the foreground
      ball that the contraction leaves as it is (world units).
    foreground_radius: its radius (> 0): space is read in units of it, so
      beyond it the contraction squeezes the background into the radius-2
      ball. None: the ball that holds the training cameras
      (grid_sizing.foreground_from_cameras), which train.py's scene-sized
      grid finds and binds (centre too) and records in the run directory.
    background: what the rays' remaining transmittance shows: 'declared'
      (white or black, as Config.white_bkgd says) or 'learned' (one RGB
      colour trained with the field, for photos of an object before a plain
      backdrop whose colour nobody declared; train_utils starts it at the
      training images' border colour, border_background_logit).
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
  coarse_field: str = 'mlp'
  contraction: str = 'none'
  foreground_center: tuple[float, float, float] = (0.0, 0.0, 0.0)
  foreground_radius: Optional[float] = 1.0
  background: str = 'declared'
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
    if self.ray_shape not in cones.RAY_SHAPES:
      raise ValueError(
        f'Model.ray_shape must be one of {cones.RAY_SHAPES}, got '
        f'{self.ray_shape!r}'
      )
    if not self.num_samples or min(self.num_samples) < 1:
      raise ValueError(
        f'Model.num_samples must be positive, got {self.num_samples}'
      )
    if self.coarse_field not in COARSE_FIELDS:
      raise ValueError(
        f'Model.coarse_field must be one of {COARSE_FIELDS}, got '
        f'{self.coarse_field!r}'
      )
    if self.coarse_field == 'proposal_grid' and self.encoding != 'grid':
      raise ValueError(
        "Model.coarse_field = 'proposal_grid' needs Model.encoding = 'grid' "
        "(it covers the grid's box)"
      )
    if self.foreground_radius is None:
      if self.contraction != 'none':
        raise ValueError(
          'Model.foreground_radius = None (the ball of the training cameras) '
          "is found by train.py's scene-sized grid (Model.encoding = 'grid', "
          'Grid.scene_sized = True); otherwise bind Model.foreground_center '
          'and Model.foreground_radius'
        )
    elif not self.foreground_radius > 0 or len(self.foreground_center) != 3:
      raise ValueError(
        'Model.foreground_center must be 3 numbers and '
        'Model.foreground_radius > 0, got '
        f'{self.foreground_center} and {self.foreground_radius}'
      )
    if self.background not in BACKGROUNDS:
      raise ValueError(
        f'Model.background must be one of {BACKGROUNDS}, got '
        f'{self.background!r}'
      )
    if self.contraction not in contraction.CONTRACTIONS:
      raise ValueError(
        f'Model.contraction must be one of {contraction.CONTRACTIONS}, got '
        f'{self.contraction!r}'
      )
    self.background_logit = None
    if self.background == 'learned':
      self.background_logit = self.param(
        BACKGROUND_KEY, nn.initializers.zeros, (3,)
      )
    self.mlp = MLP(name='mlp')
    self.grid = Grid(name='grid') if self.encoding == 'grid' else None
    if self.grid is not None and self.contraction != 'none':
      box = (tuple(self.grid.box_center), self.grid.box_half_size)
      wanted = (
        contraction.CONTRACTED_BOX_CENTER,
        contraction.CONTRACTED_BOX_HALF_SIZE,
      )
      if box != wanted:
        raise ValueError(
          f'Model.contraction = {self.contraction!r} reads the grid in '
          f'contracted space: Grid.box_center must be {wanted[0]} and '
          f'Grid.box_half_size {wanted[1]}, got {box[0]} and {box[1]}'
        )
    self.proposal = None
    if self.coarse_field == 'proposal_grid' and len(self.num_samples) > 1:
      self.proposal = ProposalGrid(name='proposal')
    if (
      self.proposal is None
      and self.coarse_net_depth > 0
      and len(self.num_samples) > 1
    ):
      self.coarse_mlp = MLP(
        net_depth=self.coarse_net_depth,
        net_width=self.coarse_net_width,
        name='coarse_mlp',
      )
    else:
      self.coarse_mlp = None

  def _encode(
    self,
    rng: Optional[jax.Array],
    tdist: jax.Array,
    rays: utils.Rays,
    profile: cones.ConeProfile,
    is_coarse: bool,
    wide: Optional[jax.Array],
  ) -> tuple[jax.Array, Optional[jax.Array]]:
    """One level's frustums, encoded for the MLP.

    Returns:
      the encoding [..., n, F] and, for the grid, the part of each frustum
      inside its box [..., n] (else None).
    """
    means, covs = render.cast_rays(
      tdist, rays.origins, rays.directions, profile, diag=True
    )
    if self.encoding == 'grid':
      return self.grid(
        rng,
        tdist,
        rays,
        profile,
        (means, covs),
        is_coarse,
        wide,
        self.contraction,
        self._foreground(),
      )
    if self.contraction != 'none':
      means, covs = contraction.contract_gaussians(
        means, covs, self._foreground()
      )
    if self.encoding == 'ipe':
      x = coord.integrated_pos_enc(
        means, covs, self.min_deg_point, self.max_deg_point
      )
    else:
      x = coord.pos_enc(
        means, self.min_deg_point, self.max_deg_point, append_identity=False
      )
    return x, None

  def _foreground(self) -> tuple[tuple[float, float, float], float]:
    """The contraction's unit ball: (centre, radius) in world units."""
    return tuple(float(c) for c in self.foreground_center), float(
      self.foreground_radius
    )

  def _sample(
    self,
    rng: Optional[jax.Array],
    rays: utils.Rays,
    tdist: Optional[jax.Array],
    weights: Optional[jax.Array],
    num_samples: int,
  ) -> jax.Array:
    """A level's interval endpoints [..., num_samples + 1].

    The first level's are stratified between near and far; each later
    level's resampled from the previous level's endpoints and weights.
    """
    if tdist is None:
      return stepfun.sample_intervals(
        rng, rays.near, rays.far, num_samples, self.lindisp
      )
    return stepfun.resample_intervals(
      rng, tdist, weights, num_samples, self.resample_padding
    )

  def _proposal_weights(
    self, tdist: jax.Array, rays: utils.Rays, profile: cones.ConeProfile
  ) -> jax.Array:
    """The proposal's compositing weights [..., n] of the intervals.

    Its density is read at each interval's midpoint on the ray's axis,
    bounded over the composite cone's cross-section there (ProposalGrid),
    and the weights bound those of any density between the bounds. With
    a contraction the points and the radii are contracted (the radius by
    the isotropic |det J|^(1/3)).
    """
    t_mids = 0.5 * (tdist[..., 1:] + tdist[..., :-1])
    points = (
      rays.origins[..., None, :]
      + rays.directions[..., None, :] * t_mids[..., None]
    )
    radii = cones.composite_radius(t_mids, profile)
    if self.contraction != 'none':
      points, radii = contraction.contract_points_and_scales(
        points, radii, self._foreground()
      )
    density_max, density_min = self.proposal(
      points,
      radii,
      jnp.asarray(self.grid.box_center, jnp.float32),
      self.grid.box_half_size,
    )
    return render.bounding_weights(
      density_max, density_min, tdist, rays.directions
    )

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
      'acc' [...], 'weights' [..., n] and 'tdist' [..., n + 1]; a proposal
      level (coarse_field 'proposal_grid') has 'weights' and 'tdist' only.
    """
    coc_slope, t_focus = lens.defocus_profile(
      rays.aperture, rays.focus_dist, rays.ndc_near, rays.ndc_focal
    )
    radii = (
      rays.radii
      * radius_scale
      * lens.pixel_radius_scale(rays.focus_dist, self.focal_length)
    )
    profile = cones.cone_profile(
      radii, coc_slope, t_focus, self.ray_shape, self.lens_model
    )
    wide = None
    if self.grid is not None and self.grid.multisample_wide_only:
      # Whether any cone of the batch is wider than its pixel's (the others
      # are read at the frustum means).
      wide = jnp.any(jnp.asarray(radius_scale) > 1) | jnp.any(rays.aperture > 0)
    if self.deg_view > 0:
      view_enc = coord.pos_enc(rays.viewdirs, 0, self.deg_view, True)
    else:
      view_enc = None

    if self.background_logit is None:
      background = float(self.white_bkgd)
    else:
      background = nn.sigmoid(self.background_logit)
    outputs = []
    tdist, weights = None, None
    for level, num_samples in enumerate(self.num_samples):
      key, rng = random_split(rng)
      tdist = self._sample(key, rays, tdist, weights, num_samples)
      is_coarse = level < len(self.num_samples) - 1
      if is_coarse and self.proposal is not None:
        weights = self._proposal_weights(tdist, rays, profile)
        outputs.append({'weights': weights, 'tdist': tdist})
        continue
      grid_key = None
      if self.encoding == 'grid':
        grid_key, rng = random_split(rng)
      x, inside = self._encode(grid_key, tdist, rays, profile, is_coarse, wide)
      mlp = self.coarse_mlp if (is_coarse and self.coarse_mlp) else self.mlp
      rgb, density = mlp(x, view_enc)
      if inside is not None:
        # The box bounds the scene: no density outside it.
        density = density * inside
      with jax.named_scope('composite'):
        out = render.volumetric_rendering(
          rgb, density, tdist, rays.directions, background
        )
      weights = out['weights']
      out['tdist'] = tdist
      outputs.append(out)
    return outputs


def border_background_logit(
  images: np.ndarray, margin: float = 1e-3
) -> np.ndarray:
  """A learned background's starting logit: the images' border colour.

  Started grey, a learned background loses the race to the field, which
  paints a plain backdrop as a haze within its first steps and leaves the
  background no transmittance to learn from. The per-channel median of
  every image's outermost rows and columns is the backdrop where the object
  sits inside the frame. The clip stays close to it: a white backdrop
  started at 0.98 had the field paint a white haze before it while the
  colour climbed, 1.8 dB on object_9 (docs/experiments.md, 'Where the
  2.2 dB went').

  Args:
    images: [N, H, W, 3] training images in [0, 1].
    margin: the colour is clipped to [margin, 1 - margin] (a finite logit).

  Returns:
    [3] float32 logits (models.Model's 'background' parameter).
  """
  images = np.asarray(images)
  border = np.concatenate(
    [
      images[:, 0].reshape(-1, 3),
      images[:, -1].reshape(-1, 3),
      images[:, :, 0].reshape(-1, 3),
      images[:, :, -1].reshape(-1, 3),
    ]
  )
  colour = np.clip(np.median(border, axis=0), margin, 1 - margin)
  return np.log(colour / (1 - colour)).astype(np.float32)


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
