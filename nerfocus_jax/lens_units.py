"""Photographic lens settings (f-number, millimetres, metres) in scene units.

The model's lens is an aperture diameter A and a focus distance l in scene
units (docs/conventions.md); photographers set an f-number N, a focal
length f in mm and a focus distance s in metres. Converting needs the
scene's scale (scene units per metre) and a focal length.

Which aperture. A thin lens of focal length f focused at s puts the sensor
at the image distance v = s f / (s - f). A point at distance d images at
v_d = d f / (d - f), so the aperture of diameter D = f / N blurs it on the
sensor into a circle of confusion

  c = D |v_d - v| / v_d = (f / N) f / (s - f) |d - s| / d.

The project's camera is a pinhole of focal length F that projects the
bicone diameter A |s - d| / s at depth d: c' = A |s - d| / s * F / d. For
a camera given by its focal length and pixel pitch (F = f: the focal length
in pixels is f / pitch, as EXIF, a field of view at a sensor width and
Blender's camera all give), c' = c exactly when

  A = (f / N) s / (s - f) = (f / N) v / f,

which is what fstop_to_thin_lens_aperture returns. A = f / N (lens.py's
fstop_to_aperture, Blender's aperture_fstop = f / A) blurs by (s - f) / s
of the thin lens: 5 % less at f = 50 mm and s = 1 m, 0.5 % less at 10 m.
(A camera calibrated while focused at s has F = v, for which f / N would be
exact; the difference is below a third of a stop, 12 % in N, wherever s is
over 9 f.)

Host-side numpy on settings, not traced arrays: these run in the tools
before rays are made.
"""

import dataclasses
import math
from typing import Optional
from typing import Union

import numpy as np

from nerfocus_jax import lens

ArrayLike = Union[float, np.ndarray]

MM_PER_METRE = 1000.0
# The width of a full-frame (35 mm film) sensor: focal lengths derived from
# a field of view at this width are "35 mm equivalent".
FULL_FRAME_WIDTH_MM = 36.0


def focal_length_mm_from_fov(
  focal_px: float, width_px: float, sensor_width_mm: float = FULL_FRAME_WIDTH_MM
) -> float:
  """The focal length, mm, of a camera's field of view at a sensor width.

  Args:
    focal_px: focal length along x, pixels.
    width_px: image width, pixels (at the same resolution as focal_px).
    sensor_width_mm: the sensor's width, mm (36: full-frame equivalent).

  Returns:
    sensor_width_mm * focal_px / width_px.
  """
  if focal_px <= 0 or width_px <= 0 or sensor_width_mm <= 0:
    raise ValueError(
      'focal length, image width and sensor width must be > 0, got '
      f'{focal_px}, {width_px}, {sensor_width_mm}'
    )
  return sensor_width_mm * focal_px / width_px


def fstop_to_thin_lens_aperture(
  fstop: ArrayLike, focal_length: ArrayLike, focus_dist: ArrayLike
) -> np.ndarray:
  """The aperture A whose bicone blurs as a thin lens at f-number N does.

  A = (f / N) s / (s - f) (the module's docstring derives it).

  Args:
    fstop: [...] f-number N (> 0).
    focal_length: [...] focal length f, any length unit.
    focus_dist: [...] focus distance s, the unit of focal_length.

  Returns:
    [...] aperture diameter A, the unit of focal_length.

  Raises:
    ValueError: N or f not > 0, or s not beyond f (a thin lens focuses
      only beyond its focal length).
  """
  fstop, focal_length, focus_dist = (
    np.asarray(x, np.float64) for x in (fstop, focal_length, focus_dist)
  )
  pinhole_aperture = lens.fstop_to_aperture(fstop, focal_length)
  if np.any(focus_dist <= focal_length):
    raise ValueError(
      f'focus distance {np.min(focus_dist):.4g} is not beyond the focal '
      f'length {np.max(focal_length):.4g} (same units): a lens cannot '
      'focus there'
    )
  return pinhole_aperture * focus_dist / (focus_dist - focal_length)


def thin_lens_aperture_to_fstop(
  aperture: ArrayLike, focal_length: ArrayLike, focus_dist: ArrayLike
) -> np.ndarray:
  """The inverse of fstop_to_thin_lens_aperture: N = f s / ((s - f) A).

  Args:
    aperture: [...] aperture diameter A (>= 0).
    focal_length: [...] focal length f, the unit of aperture.
    focus_dist: [...] focus distance s (> f), the unit of aperture.

  Returns:
    [...] f-number N; inf where A = 0 (a pinhole), NaN where s is not
    beyond f (no thin lens focuses there).
  """
  aperture, focal_length, focus_dist = (
    np.asarray(x, np.float64) for x in (aperture, focal_length, focus_dist)
  )
  # A = 0 is a pinhole: the f-number is infinite, not a division error.
  safe = np.where(aperture > 0, aperture, 1.0)
  fstop = focal_length * focus_dist / ((focus_dist - focal_length) * safe)
  fstop = np.where(aperture > 0, fstop, np.inf)
  return np.where(focus_dist > focal_length, fstop, np.nan)


def missing_scale_error(what: str) -> ValueError:
  """The one-line error for a photographic setting without a scene scale."""
  return ValueError(
    f"{what} is in photographic units and needs the scene's scale: give "
    '--units_per_metre (scene units per metre; 1 for a scene in metres)'
  )


@dataclasses.dataclass(frozen=True)
class PhotoLens:
  """A scene's scale and a lens focal length: photographic <-> scene units.

  Attributes:
    focal_length_mm: the lens focal length for f-numbers, mm.
    focal_length_source: where focal_length_mm came from, for messages.
    units_per_metre: scene units (of the scene's files) per metre, or None
      where the scale is unknown (then every conversion raises).
  """

  focal_length_mm: float
  focal_length_source: str
  units_per_metre: Optional[float] = None

  def __post_init__(self):
    if not (math.isfinite(self.focal_length_mm) and self.focal_length_mm > 0):
      raise ValueError(
        f'focal length must be > 0 mm, got {self.focal_length_mm} '
        f'({self.focal_length_source})'
      )
    upm = self.units_per_metre
    if upm is not None and not (math.isfinite(upm) and upm > 0):
      raise ValueError(f'--units_per_metre must be > 0, got {upm}')

  def describe(self) -> str:
    """One line: the focal length, where it came from, and the scale."""
    scale = (
      'scale unknown'
      if self.units_per_metre is None
      else f'{self.units_per_metre:g} scene units per metre'
    )
    return (
      f'photographic lens: {self.focal_length_mm:.4g} mm (from '
      f'{self.focal_length_source}), {scale}'
    )

  @property
  def has_scale(self) -> bool:
    """Whether the scene's scale is known."""
    return self.units_per_metre is not None

  def scale(self, what: str) -> float:
    """Scene units per metre, or a one-line error naming what needed it."""
    if self.units_per_metre is None:
      raise missing_scale_error(what)
    return self.units_per_metre

  def metres_to_units(self, metres: ArrayLike, what: str) -> np.ndarray:
    """A distance in metres in scene units."""
    return np.asarray(metres, np.float64) * self.scale(what)

  def units_to_metres(self, units: ArrayLike) -> np.ndarray:
    """A distance in scene units in metres (needs the scale)."""
    return np.asarray(units, np.float64) / self.scale('a distance in metres')

  def focal_length_units(
    self, what: str, focal_length_mm: Optional[float] = None
  ) -> float:
    """The focal length (this one, or focal_length_mm) in scene units."""
    mm = self.focal_length_mm if focal_length_mm is None else focal_length_mm
    return mm / MM_PER_METRE * self.scale(what)

  def aperture(
    self,
    fstop: ArrayLike,
    focus_dist: ArrayLike,
    what: str,
    focal_length_mm: Optional[float] = None,
  ) -> np.ndarray:
    """The scene-unit aperture of an f-number at a focus distance.

    Args:
      fstop: [...] f-number N.
      focus_dist: [...] focus distance, scene units.
      what: the setting asking, for the error without a scale.
      focal_length_mm: a focal length other than this lens's, mm.

    Returns:
      [...] aperture diameter A, scene units (fstop_to_thin_lens_aperture).
    """
    return fstop_to_thin_lens_aperture(
      fstop, self.focal_length_units(what, focal_length_mm), focus_dist
    )

  def fstop(
    self,
    aperture: ArrayLike,
    focus_dist: ArrayLike,
    focal_length_mm: Optional[float] = None,
  ) -> np.ndarray:
    """The f-number of a scene-unit aperture at a scene-unit focus distance.

    Args:
      aperture: [...] aperture diameter A, scene units.
      focus_dist: [...] focus distance, scene units.
      focal_length_mm: a focal length other than this lens's, mm.

    Returns:
      [...] f-number N (inf for A = 0, NaN where the focus is not beyond
      the focal length).
    """
    return thin_lens_aperture_to_fstop(
      aperture,
      self.focal_length_units('an f-number', focal_length_mm),
      focus_dist,
    )
