"""What every export reads from a sequence folder (../shared/CONTRACT.md): the frames as recorded,
the camera's calibration with its lens, the poses, the IMU and the body state the generator knows.

Images come through :func:`mvrope.io.readers.mvrope_folder.read_mvrope_folder` with
``undistort=False``: a camera with a lens is exported as it recorded (distorted), with its
distortion in the target format's own terms. The calibration is the one the sequence states
(sequence.json "intrinsics": with a camera model's calibration error, the reported one, as a
user of the device would have it); the timestamps are the frames' stamps (sequence.json
"timestamps", the camera clock's, with its offset and jitter where the camera model has them) and
the poses those of groundtruth.txt at them, so each export reads back to what the project's own
pipeline gets from the folder.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import mvrope
from mvrope.errors import InputFileError
from mvrope.geometry.lens_distortion import LensDistortion
from mvrope.types import Frame, ImuSamples, Intrinsics, Sequence

log = logging.getLogger(__name__)

EXPORT_SCHEMA = "mvrope-export/1"
EXPORT_INFO_FILE = "export.json"
"""Written beside each export: what it came from (sequence, generator, seed) and what maps to what."""

IMU_NOISE_KEYS = ("gyro_noise_density", "gyro_random_walk", "accel_noise_density", "accel_random_walk",
                  "gyro_bias_sigma", "accel_bias_sigma")
"""sequence.json sensors.imu.params entries that are noise figures (each scaled by noise_scale)."""


@dataclass(frozen=True)
class BodyState:
    """Ground truth of the IMU body (EuRoC's body frame) at each frame timestamp.

    T_world_imu : (N, 4, 4) float64, the sequence's T_world_cam times T_cam_imu
    velocity_world_m_s : (N, 3) float64 IMU velocity in the world frame (m/s), or None (unknown)
    angular_velocity_imu_rad_s : (N, 3) float64 body angular rate in the IMU frame (rad/s), or None
    gyro_bias_rad_s, accel_bias_m_s2 : (N, 3) float64 the biases in the readings at that time, or None
    """

    T_world_imu: np.ndarray
    velocity_world_m_s: np.ndarray | None = None
    angular_velocity_imu_rad_s: np.ndarray | None = None
    gyro_bias_rad_s: np.ndarray | None = None
    accel_bias_m_s2: np.ndarray | None = None

    @property
    def complete(self) -> bool:
        """Velocity and both biases are known (EuRoC's 17-column state)."""
        return all(a is not None for a in (self.velocity_world_m_s, self.gyro_bias_rad_s, self.accel_bias_m_s2))


def seconds_to_ns(t_s: np.ndarray) -> np.ndarray:
    """(N,) seconds -> (N,) int64 nanoseconds, rounded (the IMU files' own conversion)."""
    return np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)


class ExportSource:
    """A sequence folder opened for export. Attributes (all read-only):

    path; sequence : the Sequence as recorded (no undistortion); meta : sequence.json;
    intrinsics : the stated pinhole part of the camera; lens : its LensDistortion or None;
    timestamps_s (N,) and timestamps_ns (N,) int64; T_world_cam (N, 4, 4) or None; imu : the
    sensor model's readings (imu.csv) or None; imu_ns (M,) int64; T_cam_imu, T_left_right (4, 4)
    or None; imu_params : the IMU's effective noise figures (noise_scale applied) and rate_hz,
    or None; fps : the camera's frame rate (Hz).
    """

    def __init__(self, path: str | Path):
        from mvrope.io.readers.mvrope_folder import read_mvrope_folder

        self.path = Path(path)
        if not self.path.exists():
            raise InputFileError(self.path, "not found")
        if not (self.path / "sequence.json").is_file():
            raise InputFileError(self.path, "not a sequence folder (no sequence.json)")
        self.sequence: Sequence = read_mvrope_folder(self.path, undistort=False)
        self.meta: dict = self.sequence.meta
        self.intrinsics: Intrinsics = self.sequence.intrinsics
        self.lens: LensDistortion | None = LensDistortion.from_dict(self.meta["intrinsics"])
        self.timestamps_s = np.asarray(self.sequence.timestamps_s, dtype=np.float64)
        self.timestamps_ns = seconds_to_ns(self.timestamps_s)
        self.T_world_cam = self.sequence.T_world_cam
        self.imu: ImuSamples | None = self.sequence.imu
        self.imu_ns = None if self.imu is None else seconds_to_ns(self.imu.timestamps_s)
        self.T_cam_imu = self.sequence.T_cam_imu
        self.T_left_right = self.sequence.T_left_right
        self.imu_params = self._imu_params()
        self.fps = self._fps()
        self._body_state: BodyState | None = None

    def __len__(self) -> int:
        return len(self.timestamps_s)

    @property
    def has_stereo(self) -> bool:
        return self.T_left_right is not None

    @property
    def has_imu(self) -> bool:
        return self.imu is not None and self.T_cam_imu is not None

    def frame(self, index: int, parts: set[str]) -> Frame:
        return self.sequence.frame(index, parts)

    def _imu_params(self) -> dict | None:
        params = ((self.meta.get("sensors") or {}).get("imu") or {}).get("params")
        if not isinstance(params, dict):
            return None
        scale = float(params.get("noise_scale", 1.0))
        out = {key: float(params[key]) * scale for key in IMU_NOISE_KEYS if isinstance(params.get(key), (int, float))}
        if isinstance(params.get("rate_hz"), (int, float)):
            out["rate_hz"] = float(params["rate_hz"])
        return out

    def _fps(self) -> float:
        fps = ((self.meta.get("scene") or {}).get("camera") or {}).get("fps")
        if isinstance(fps, (int, float)) and fps > 0:
            return float(fps)
        return 1.0 / float(np.median(np.diff(self.timestamps_s))) if len(self) > 1 else 30.0

    @property
    def imu_rate_hz(self) -> float:
        rate = (self.imu_params or {}).get("rate_hz")
        if rate:
            return rate
        return 1.0 / float(np.median(np.diff(self.imu.timestamps_s))) if len(self.imu.timestamps_s) > 1 else 200.0

    def require_nonnegative_times(self, what: str) -> None:
        """Nanosecond formats store unsigned times: refuse a frame or IMU sample before 0 s."""
        first = min(self.timestamps_s[0], self.imu.timestamps_s[0] if self.imu is not None else np.inf)
        if first < 0:
            raise InputFileError(self.path / "sequence.json", f"a timestamp is before 0 s ({first:.9f} s); "
                                                              f"{what} stores unsigned nanoseconds")

    def body_state(self) -> BodyState | None:
        """The IMU body's ground truth at the frame timestamps (None without an IMU or poses);
        velocity and biases where the generator's simulation reproduces (:mod:`.sim_truth`)."""
        if not self.has_imu or self.T_world_cam is None:
            return None
        if self._body_state is None:
            from mvrope.export.sim_truth import reproduce_body_state

            self._body_state = reproduce_body_state(self)
        return self._body_state

    def provenance(self) -> dict:
        """export.json's account of the source."""
        return {"schema": EXPORT_SCHEMA, "exported_by": {"name": "mvrope", "version": mvrope.__version__},
                "source": str(self.path.resolve()), "source_schema": self.meta.get("schema"),
                "generator": self.meta.get("generator"), "seed": self.meta.get("seed"), "frames": len(self),
                "intrinsics": self.meta.get("intrinsics"),
                **({"shutter": self.meta["sensors"]["shutter"]}
                   if "shutter" in (self.meta.get("sensors") or {}) else {})}
