"""Image files of real recordings: decode with OpenCV, convert to the project's in-memory forms.

Every problem (missing, corrupt or truncated file, unexpected type or size) is an
InputFileError naming the file.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from mvrope.errors import InputFileError


def read_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Decode an image file as OpenCV stores it (BGR channel order, dtype as in the file)."""
    path = Path(path)
    try:
        found = path.is_file()  # raises for a name the system refuses (ENAMETOOLONG, EACCES on a folder)
    except OSError as exc:
        raise InputFileError(path, f"cannot read: {exc.strerror or exc}") from None
    if not found:
        raise InputFileError(path, "file not found")
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise InputFileError(path, f"cannot read: {exc.strerror or exc}") from None
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise InputFileError(path, "not a readable image (corrupt, truncated or not an image)")
    return image


def to_rgb8(image: np.ndarray, path: str | Path) -> np.ndarray:
    """(H, W) grey, (H, W, 3) BGR or (H, W, 4) BGRA uint8 -> (H, W, 3) uint8 RGB (grey replicated)."""
    if image.dtype != np.uint8:
        raise InputFileError(path, f"expected an 8-bit image, got {image.dtype}")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    raise InputFileError(path, f"expected a grey, RGB or RGBA image, got shape {image.shape}")


def read_rgb8(path: str | Path) -> np.ndarray:
    """An 8-bit colour or grey image file as (H, W, 3) uint8 RGB."""
    return to_rgb8(read_image(path), path)


def read_depth_u16(path: str | Path) -> np.ndarray:
    """A single-channel 16-bit depth PNG as (H, W) uint16, in the file's units."""
    image = read_image(path)
    if image.dtype != np.uint16 or image.ndim != 2:
        raise InputFileError(path, f"depth must be a single-channel uint16 PNG, got {image.dtype} {image.shape}")
    return image


def check_size(image: np.ndarray, width: int, height: int, path: str | Path, what: str) -> None:
    """Raise unless ``image`` is ``height`` x ``width`` pixels; ``what`` names the reference size."""
    if image.shape[:2] != (height, width):
        raise InputFileError(path, f"size {image.shape[1]}x{image.shape[0]} does not match {what} {width}x{height}")
