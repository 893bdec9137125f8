"""Random camera views of a settled scene for training images: look-at poses and jittered intrinsics.

Each view looks at a point near the centre of a random subset of the objects, from a random
distance, elevation (so camera height) and azimuth, with a random roll about the optical axis;
its intrinsics jitter the focal lengths and the principal point around a nominal camera.
Frames: world z up (../shared/CONTRACT.md); the pose is an OpenCV camera's T_world_cam.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from mvrope.geometry.transforms import make_transform
from mvrope.types import Intrinsics

NOCS_CAMERA_FOCAL_PX = 577.5
"""fx = fy of the NOCS CAMERA data set's renders at 640x480 (Wang et al., CVPR 2019, dataset code)."""


@dataclass(frozen=True)
class ViewRandomization:
    """Ranges ([min, max], uniform) of the random views."""

    distance_m: tuple[float, float] = (0.3, 1.1)
    elevation_deg: tuple[float, float] = (12.0, 80.0)
    roll_deg: tuple[float, float] = (-25.0, 25.0)
    target_jitter_m: float = 0.05
    focal_scale: tuple[float, float] = (0.8, 1.25)
    """focal length over NOCS_CAMERA_FOCAL_PX (scaled to the image width)"""
    aspect_jitter: float = 0.03
    """fy / fx within 1 +- this"""
    principal_jitter: float = 0.04
    """cx, cy within this fraction of the image width / height of the image centre"""

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


def look_at_T_world_cam(eye_world: np.ndarray, target_world: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """(4, 4) T_world_cam of an OpenCV camera at ``eye_world`` whose optical axis (+z) passes
    through ``target_world``, image up towards world +z, then rolled by ``roll_rad`` about +z."""
    z = np.asarray(target_world, dtype=np.float64) - np.asarray(eye_world, dtype=np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:  # looking straight down or up: any image x will do
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    return make_transform(np.stack([x, y, z], axis=1), eye_world)


def sample_intrinsics(width: int, height: int, params: ViewRandomization, rng: np.random.Generator) -> Intrinsics:
    fx = NOCS_CAMERA_FOCAL_PX * width / 640.0 * rng.uniform(*params.focal_scale)
    fy = fx * rng.uniform(1.0 - params.aspect_jitter, 1.0 + params.aspect_jitter)
    cx = (width - 1) / 2 + rng.uniform(-1, 1) * params.principal_jitter * width
    cy = (height - 1) / 2 + rng.uniform(-1, 1) * params.principal_jitter * height
    return Intrinsics(float(fx), float(fy), float(cx), float(cy), width, height)


def sample_view(object_centres_world: np.ndarray, width: int, height: int, params: ViewRandomization,
                rng: np.random.Generator) -> tuple[np.ndarray, Intrinsics]:
    """(T_world_cam, intrinsics) of one random view at the objects (centres (N, 3), N >= 1)."""
    centres = np.asarray(object_centres_world, dtype=np.float64).reshape(-1, 3)
    subset = rng.choice(len(centres), size=int(rng.integers(1, len(centres) + 1)), replace=False)
    target = centres[subset].mean(axis=0) + rng.normal(0.0, params.target_jitter_m, 3)
    distance = rng.uniform(*params.distance_m)
    elevation = np.radians(rng.uniform(*params.elevation_deg))
    azimuth = rng.uniform(0, 2 * np.pi)
    eye = target + distance * np.array([np.cos(elevation) * np.cos(azimuth),
                                        np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    T = look_at_T_world_cam(eye, target, np.radians(rng.uniform(*params.roll_deg)))
    return T, sample_intrinsics(width, height, params, rng)
