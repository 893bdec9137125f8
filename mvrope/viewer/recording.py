"""A rerun recording stream to a file or a viewer (rerun-sdk is the optional extra ``view``).

Entity layout shared by the sequence and the run views (the README lists it):

    world                          z up (the generated scenes' world frame)
    world/camera                   the camera pose T_world_cam at each frame (OpenCV axes, RDF)
    world/camera/image             its pinhole (K), with rgb, depth, mask, nocs below it
    world/points                   the frame's depth as a point cloud in the world frame
    world/gt/trajectory            the ground-truth camera path (static)
    world/gt/objects/<inst_id>     each ground-truth object's metric box (static)
    imu/gyro/{x,y,z}, imu/accel/{x,y,z}   IMU readings (rad/s, m/s^2) on the "time" timeline
Timelines: "frame" (frame index) and "time" (the frame's timestamp, s).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mvrope.errors import ConfigError
from mvrope.geometry.camera import backproject_pixels

APPLICATION_ID = "mvrope"
MASK_OPACITY = 0.45
"""Instance masks are drawn over the colour image at this opacity (their background transparent,
:func:`mvrope.viewer.sequence_view.instance_annotations`), so the colour shows through."""


def import_rerun():
    """The rerun module; a one-line ConfigError naming the extra when it is not installed."""
    try:
        import rerun
    except ImportError:
        raise ConfigError("the viewer needs rerun-sdk, the optional extra 'view': "
                          "pip install 'mvrope-sim[view]' (or: pip install rerun-sdk==0.47.0)") from None
    return rerun


def open_recording(name: str, save: str | Path | None = None, spawn: bool = False, blueprint=None):
    """A RecordingStream named ``name`` (its recording id too, so that a file is reproducible),
    writing to ``save`` (.rrd) and/or a viewer it spawns, with ``blueprint`` (one of
    :mod:`mvrope.viewer.layout`'s) as the default layout of both."""
    rr = import_rerun()
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=name)
    if save is not None:
        save = Path(save)
        if not save.parent.is_dir():
            raise ConfigError(f"--save {save}: folder {save.parent} does not exist")
        rec.save(str(save), default_blueprint=blueprint)
    if spawn:
        try:
            rec.spawn(default_blueprint=blueprint)
        except Exception as exc:  # no display, no viewer binary: say so in one line
            raise ConfigError(f"could not start the rerun viewer ({exc}); use --save FILE.rrd") from None
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    return rec


def log_mask(rec, path: str, mask: np.ndarray) -> None:
    """An instance mask (ids; colours and labels from the annotation context) over the colour image."""
    rr = import_rerun()
    rec.log(path, rr.SegmentationImage(mask, opacity=MASK_OPACITY))


def set_frame_time(rec, frame_index: int, timestamp_s: float) -> None:
    rec.set_time("frame", sequence=int(frame_index))
    rec.set_time("time", duration=float(timestamp_s))


def log_camera(rec, path: str, T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int) -> None:
    """The camera pose at ``path`` and its pinhole at ``path/image`` (OpenCV axes: right, down, forward)."""
    rr = import_rerun()
    T = np.asarray(T_world_cam, dtype=np.float64)
    rec.log(path, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    rec.log(f"{path}/image", rr.Pinhole(image_from_camera=np.asarray(K, dtype=np.float64), width=int(width),
                                         height=int(height), camera_xyz=rr.ViewCoordinates.RDF,
                                         image_plane_distance=0.05))


def log_box(rec, path: str, T_world_obj: np.ndarray, size_m, label: str, color, static: bool = False) -> None:
    """An object's metric box (extents ``size_m``, centred on its canonical origin) posed by T_world_obj."""
    rr = import_rerun()
    T = np.asarray(T_world_obj, dtype=np.float64)
    R = T[:3, :3] / np.cbrt(max(np.linalg.det(T[:3, :3]), 1e-12))  # rigid part of a possibly scaled pose
    rec.log(path, rr.Boxes3D(centers=[T[:3, 3]], half_sizes=[np.asarray(size_m, dtype=np.float64) / 2],
                             quaternions=[rr.Quaternion(xyzw=Rotation.from_matrix(R).as_quat())],
                             labels=[label], colors=[color]), static=static)


def depth_points(depth_m: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, stride: int,
                 color_rgb: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """((N, 3) world points, (N, 3) uint8 colours or None) of every ``stride``-th pixel with depth."""
    d = depth_m[::stride, ::stride]
    v, u = np.nonzero(d > 0)
    z = d[v, u]
    u, v = u * stride, v * stride
    T = np.asarray(T_world_cam, dtype=np.float64)
    points = backproject_pixels(K, np.stack([u, v], axis=1), z) @ T[:3, :3].T + T[:3, 3]
    colors = None if color_rgb is None else color_rgb[v, u]
    return points, colors
