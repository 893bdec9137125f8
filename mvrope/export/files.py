"""Small writers the export formats share: numbers in YAML, PNG images, quaternions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mvrope.io.sequence_folder import encode_png


def yaml_float(value: float) -> str:
    """A float as YAML 1.1 (PyYAML) and OpenCV's FileStorage both read it back exactly: the
    shortest round-trip repr, with a '.' in the mantissa (YAML 1.1 reads "1e-05" as a string)."""
    text = repr(float(value))
    if "e" in text and "." not in text.split("e")[0]:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def yaml_list(values) -> str:
    """A flow list of floats: [a, b, c]."""
    return "[" + ", ".join(yaml_float(v) for v in np.asarray(values, dtype=np.float64).reshape(-1)) + "]"


def write_png(path: Path, image: np.ndarray) -> None:
    """An (H, W, 3) uint8 RGB or (H, W) uint8 / uint16 image as PNG (lossless), parents created."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(encode_png(image))


def quaternions_xyzw(T: np.ndarray) -> np.ndarray:
    """(N, 4, 4) rigid poses -> (N, 4) unit quaternions (x, y, z, w) of their rotations, w >= 0."""
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    return Rotation.from_matrix(T[:, :3, :3]).as_quat(canonical=True)
