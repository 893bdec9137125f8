"""A sequence as a rerun recording: images, depth as world points, boxes, camera path, IMU.

Any recording the readers open (``mvrope.io.readers.read_sequence``: the project's folders, NOCS
REAL275, TUM RGB-D, EuRoC) is logged with what it has; entity paths in
:mod:`mvrope.viewer.recording`. Frames load one at a time, so memory stays that of one frame.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from mvrope.types import BACKGROUND_ID, Sequence
from mvrope.viewer.recording import depth_points, import_rerun, log_box, log_camera, log_mask, set_frame_time

CATEGORY_COLORS = {"bottle": (31, 119, 180), "bowl": (255, 127, 14), "camera": (44, 160, 44),
                   "can": (214, 39, 40), "laptop": (148, 103, 189), "mug": (140, 86, 75)}
"""One colour per NOCS category (matplotlib's tab10), for masks and boxes."""
GT_COLOR = (0, 200, 0)
ESTIMATE_COLOR = (230, 60, 200)
IMU_DECIMATION = 4
"""Every 4th IMU sample is plotted (200 Hz readings at 800 Hz look the same and log 4x faster)."""


def instance_annotations(rec, path: str, objects: list[dict]) -> None:
    """Label and colour of each instance id of the masks below ``path`` (static)."""
    rr = import_rerun()
    infos = [rr.AnnotationInfo(id=BACKGROUND_ID, label="background", color=(0, 0, 0, 0))]
    for o in objects:
        infos.append(rr.AnnotationInfo(id=int(o["inst_id"]), label=f"{o['category']} {o['inst_id']}",
                                       color=CATEGORY_COLORS.get(o["category"], (200, 200, 200))))
    rec.log(path, rr.AnnotationContext(infos), static=True)


def read_objects_json(path: str | Path) -> list[dict]:
    """objects.json of a sequence folder ([] where there is none)."""
    objects_path = Path(path) / "objects.json"
    if not objects_path.is_file():
        return []
    return json.loads(objects_path.read_text())


def log_ground_truth(rec, sequence: Sequence, objects: list[dict]) -> None:
    """The ground-truth camera path and object boxes (static)."""
    rr = import_rerun()
    if sequence.T_world_cam is not None:
        rec.log("world/gt/trajectory", rr.LineStrips3D([sequence.T_world_cam[:, :3, 3]], colors=[GT_COLOR]),
                static=True)
    for o in objects:
        log_box(rec, f"world/gt/objects/{o['inst_id']}", np.asarray(o["T_world_obj"]), o["scale"],
                f"{o['category']} {o['inst_id']}", GT_COLOR, static=True)


def log_imu(rec, sequence: Sequence) -> None:
    """IMU readings as scalar plots on the "time" timeline (all at once, as columns)."""
    rr = import_rerun()
    imu = sequence.imu
    if imu is None:
        return
    t = imu.timestamps_s[::IMU_DECIMATION]
    for name, values in (("gyro", imu.gyro_rad_s[::IMU_DECIMATION]), ("accel", imu.accel_m_s2[::IMU_DECIMATION])):
        for axis, column in zip("xyz", values.T):
            rec.send_columns(f"imu/{name}/{axis}", indexes=[rr.TimeColumn("time", duration=t)],
                             columns=rr.Scalars.columns(scalars=column))


def log_frames(rec, sequence: Sequence, indices: list[int], point_stride: int = 4,
               progress: Callable[[int, int], None] | None = None) -> int:
    """Frames ``indices``: camera, images, world points of its depth; returns frames logged."""
    rr = import_rerun()
    I = sequence.intrinsics
    for n, index in enumerate(indices):
        frame = sequence.frame(index)
        set_frame_time(rec, index, frame.timestamp_s)
        T = frame.T_world_cam if frame.T_world_cam is not None else np.eye(4)
        log_camera(rec, "world/camera", T, I.K, I.width, I.height)
        rec.log("world/camera/image/rgb", rr.Image(frame.color_rgb))
        depth = frame.depth_m if frame.depth_m is not None else frame.depth_gt_m
        if depth is not None:
            rec.log("world/camera/image/depth", rr.DepthImage(depth, meter=1.0))
            if frame.T_world_cam is not None:
                points, colors = depth_points(depth, I.K, T, point_stride, frame.color_rgb)
                rec.log("world/points", rr.Points3D(points, colors=colors, radii=0.002))
        if frame.mask is not None:
            log_mask(rec, "world/camera/image/mask", frame.mask)
        if frame.nocs is not None:
            nocs = np.where(np.isfinite(frame.nocs), frame.nocs, 0.0)
            rec.log("world/camera/image/nocs", rr.Image((nocs * 255).astype(np.uint8)))
        if progress is not None:
            progress(n + 1, len(indices))
    return len(indices)


def log_sequence(rec, sequence: Sequence, objects: list[dict], every: int = 1, point_stride: int = 4,
                 progress: Callable[[int, int], None] | None = None) -> int:
    """The whole sequence (see the module docstring); returns the number of frames logged."""
    instance_annotations(rec, "world/camera/image/mask", objects)
    log_ground_truth(rec, sequence, objects)
    log_imu(rec, sequence)
    return log_frames(rec, sequence, list(range(0, len(sequence), every)), point_stride, progress)
