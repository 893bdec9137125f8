"""The project's own sequence folder (../shared/CONTRACT.md) as a :class:`mvrope.types.Sequence`.

:class:`mvrope.io.sequence_folder.SequenceFolder` reads the frames, poses and extrinsics; this
adds the IMU files: ``imu.csv`` (the sensor model's readings) becomes ``Sequence.imu`` and
``imu_gt.csv`` (the same signals without noise and bias) ``meta["imu_gt"]``, both as ImuSamples.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from mvrope.errors import ConfigError
from mvrope.io.imu_csv import read_imu_csv
from mvrope.io.sequence_folder import SequenceFolder
from mvrope.types import Sequence


def read_mvrope_folder(path: str | Path, *, undistort: bool = True) -> Sequence:
    """Open a sequence folder written by ``mvrope generate``; ``undistort``: resample the images of
    a camera with a lens onto its pinhole camera as they load (:class:`SequenceFolder`)."""
    if not isinstance(undistort, bool):
        raise ConfigError(f"undistort: expected true or false, got {undistort!r}")
    path = Path(path)
    sequence = SequenceFolder(path, undistort=undistort).to_sequence()
    imu = read_imu_csv(path / "imu.csv") if (path / "imu.csv").is_file() else sequence.imu
    meta = dict(sequence.meta)
    meta["source"] = meta.get("source", "mvrope")
    if (path / "imu_gt.csv").is_file():
        meta["imu_gt"] = read_imu_csv(path / "imu_gt.csv")
    return dataclasses.replace(sequence, imu=imu, meta=meta)
