"""A photo's EXIF tags: its orientation (turning pixels by it), focal length.

A camera stores a photo's pixels as its sensor read them and records how to
turn them for display in the EXIF orientation tag (1: as stored; 6: turn 90
degrees clockwise; ...). COLMAP computes its cameras and poses on the pixels
as stored: Bitmap::Read (src/colmap/sensor/bitmap.cc) opens photos with
OpenImageIO and "oiio:reorient" = 0 from COLMAP 4.0 on, with FreeImage_Load
and no JPEG_EXIFROTATE before (recent versions read the tag only as a
gravity prior). nerfstudio's ns-process-data
(process_data_utils.copy_images_list) re-encodes images/ and images_N/
with ffmpeg -noautorotate, which keeps the pixels as stored and drops the
tag, before COLMAP runs on them, and its data parser reads photos with PIL,
unturned. base.load_image reads pixels as stored too. Tools that read
photos turned (OpenCV's imread does by default) give poses of the turned
photos: capture.py turns a photo by its tag where the stored array does not
fit its camera and the turned one does.
"""

from typing import Optional

import numpy as np
from PIL import Image

# The EXIF tag number of the orientation.
ORIENTATION_TAG = 0x0112
# The Exif sub-IFD and its FocalLength (mm), as in the EXIF 2.3 standard.
EXIF_IFD = 0x8769
FOCAL_LENGTH_TAG = 0x920A


def read_orientation(path: str) -> int:
  """A photo's EXIF orientation, 1 (as stored) where it has none.

  Args:
    path: an image file (JPEG, PNG, ...).

  Returns:
    The orientation 1 to 8; 1 also for an unreadable file or a value outside
    1 to 8 (base.load_image reports unreadable files).
  """
  try:
    with Image.open(path) as img:
      orientation = img.getexif().get(ORIENTATION_TAG, 1)
  except (OSError, ValueError, SyntaxError):
    return 1
  try:
    orientation = int(orientation)
  except (TypeError, ValueError):
    return 1
  return orientation if 1 <= orientation <= 8 else 1


def apply_orientation(img: np.ndarray, orientation: int) -> np.ndarray:
  """The stored pixels of a photo turned as its EXIF orientation says.

  The same as PIL.ImageOps.exif_transpose: 2 mirrors left-right, 3 turns by
  180 degrees, 4 mirrors top-bottom, 5 transposes, 6 turns 90 degrees
  clockwise, 7 transposes across the anti-diagonal, 8 turns 90 degrees
  counter-clockwise; 1 (or anything else) leaves the pixels as stored.

  Args:
    img: [H, W, ...] the stored pixels.
    orientation: the EXIF orientation, 1 to 8.

  Returns:
    [H, W, ...] (orientations 1 to 4) or [W, H, ...] (5 to 8) pixels as
    displayed.
  """
  if orientation == 2:
    return img[:, ::-1]
  if orientation == 3:
    return img[::-1, ::-1]
  if orientation == 4:
    return img[::-1]
  if orientation == 5:
    return np.swapaxes(img, 0, 1)
  if orientation == 6:
    return np.swapaxes(img, 0, 1)[:, ::-1]
  if orientation == 7:
    return np.swapaxes(img[::-1, ::-1], 0, 1)
  if orientation == 8:
    return np.swapaxes(img, 0, 1)[::-1]
  return img


def focal_length_mm(path: str) -> Optional[float]:
  """A photo's EXIF FocalLength in mm, or None where it has none.

  Only the header is read. A missing, unreadable or zero value is None: the
  focal length is a default for photographic lens settings, never required.
  """
  try:
    with Image.open(path) as img:
      exif = img.getexif()
      value = exif.get_ifd(EXIF_IFD).get(FOCAL_LENGTH_TAG)
      if value is None:
        value = exif.get(FOCAL_LENGTH_TAG)
      mm = float(value) if value is not None else None
  except (OSError, ValueError, TypeError, ZeroDivisionError):
    return None
  return mm if mm is not None and np.isfinite(mm) and mm > 0 else None
