"""A run streamed to rerun as it goes (``mvrope run --view`` / ``--view-save FILE.rrd``).

Each keyframe, as the object stage fuses it, in the SLAM's own world frame (the first keyframe's
camera; the alignment to the ground truth is known only at the end):

    slam/camera                 the keyframe's estimated pose, with its image, mask and depth
    slam/map/<k>                keyframe k's depth (the SLAM's, or the sensor's with oracle poses)
                                as world points, from its time on
Then, once OUT/ is written, the whole run beside its ground truth (:mod:`mvrope.viewer.run_view`).
"""

from __future__ import annotations

from pathlib import Path

from mvrope.types import Frame, Keyframe, Sequence
from mvrope.viewer.recording import depth_points, import_rerun, log_camera, log_mask, set_frame_time
from mvrope.viewer.run_view import log_run
from mvrope.viewer.sequence_view import instance_annotations


class LiveRunView:
    """The hooks of :func:`mvrope.run_folder.run_sequence_folder` for one recording stream."""

    def __init__(self, rec, point_stride: int = 4):
        self.rec, self.point_stride = rec, point_stride
        self.n_keyframes = 0
        self._K = None

    def start(self, sequence: Sequence) -> None:
        """Before the first keyframe: the recording's camera, and the SLAM frame's axes (its
        first keyframe's camera: right, down, forward)."""
        self._K = sequence.intrinsics.K
        self.rec.log("slam", import_rerun().ViewCoordinates.RDF, static=True)
        instance_annotations(self.rec, "slam/camera/image/mask", [])  # predicted ids: background only

    def keyframe(self, keyframe: Keyframe, frame: Frame) -> None:
        rr = import_rerun()
        K = self._K
        h, w = frame.color_rgb.shape[:2]
        set_frame_time(self.rec, keyframe.frame_index, keyframe.timestamp_s)
        log_camera(self.rec, "slam/camera", keyframe.T_world_cam, K, w, h)
        self.rec.log("slam/camera/image/rgb", rr.Image(frame.color_rgb))
        log_mask(self.rec, "slam/camera/image/mask", keyframe.mask)
        self.rec.log("slam/camera/image/depth", rr.DepthImage(keyframe.depth_m, meter=1.0))
        points, colors = depth_points(keyframe.depth_m, K, keyframe.T_world_cam, self.point_stride, frame.color_rgb)
        self.rec.log(f"slam/map/{keyframe.index}", rr.Points3D(points, colors=colors, radii=0.002))
        self.n_keyframes += 1

    def finish(self, out_dir: Path, sequence: Sequence) -> None:
        log_run(self.rec, out_dir, sequence, point_stride=self.point_stride)
