"""Rolling shutter of the colour camera (issue 15): each image row exposed at its own time.

Row r of a frame stamped t is exposed over ``[t_r - T/2, t_r + T/2]`` with ``t_r = t + r *
line_delay_s`` (``line_delay_s = readout_s / (H - 1)``: the first row at t, the last one
``readout_s`` later; T the exposure, 0 for an instantaneous one); the pose written in
groundtruth.txt is the first row's, at t. The scene is rendered at N sub-frame times spread evenly
over the whole span ``[t - T/2, t + readout_s + T/2]``, N chosen so that consecutive renders move
the image by at most ``step_px`` (sized from the frame's depth, at most MAX_RENDERS); each row
then takes the mean in linear light of the renders inside its own exposure window (the nearest
one when T = 0). With ``readout_s = 0`` this is a global shutter's motion blur
(:mod:`sim.sensors.motion_blur`). A vertical edge moving sideways at v px/s is sheared by v * line_delay_s px per row.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from sim.sensors.motion_blur import accumulate_linear, max_image_motion_px, subframe_count, subframe_times

MAX_RENDERS = 128
"""The most renders per frame (exposure and readout together)."""


def line_delay_s(readout_s: float, height: int) -> float:
    """Seconds between the exposures of consecutive rows: the readout spread over H - 1 steps."""
    return readout_s / max(height - 1, 1)


def row_sample_ranges(height: int, t_s: float, exposure_s: float, readout_s: float, start_s: float,
                      step_s: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) per row, inclusive indices of the sub-frame samples (at start + (j + 0.5) step) that
    fall inside each row's exposure window; the nearest single sample where none does."""
    t_rows = t_s + np.arange(height) * line_delay_s(readout_s, height)
    lo = np.ceil((t_rows - 0.5 * exposure_s - start_s) / step_s - 0.5 - 1e-9).astype(int)
    hi = np.floor((t_rows + 0.5 * exposure_s - start_s) / step_s - 0.5 + 1e-9).astype(int)
    nearest = np.clip(np.rint((t_rows - start_s) / step_s - 0.5).astype(int), 0, n - 1)
    empty = hi < lo
    lo, hi = np.clip(lo, 0, n - 1), np.clip(hi, 0, n - 1)
    lo[empty], hi[empty] = nearest[empty], nearest[empty]
    return lo, hi


def rolling_shutter_color(render_color: Callable[[np.ndarray], np.ndarray],
                          pose_at: Callable[[np.ndarray], np.ndarray], t_s: float, exposure_s: float,
                          readout_s: float, K: np.ndarray, depth_m: np.ndarray,
                          step_px: float) -> tuple[np.ndarray, int]:
    """(image, renders) of a rolling-shutter colour camera (see the module docstring).

    render_color : T_world_cam (4, 4) -> (H, W, 3) uint8 render; pose_at : (n,) times (s) ->
    (n, 4, 4) camera poses; t_s : the first row's time (s); depth_m : the frame's depth (m) at t
    in the image of K, which sizes the image motion; step_px : the largest image motion between
    renders (px). The rows are those of the images ``render_color`` returns (a lens's distorted
    image, resampled from a larger pinhole render of K and depth_m, has its own)."""
    start, stop = t_s - 0.5 * exposure_s, t_s + readout_s + 0.5 * exposure_s
    ends = pose_at(np.array([t_s, start, stop]))
    n = min(MAX_RENDERS, subframe_count(max_image_motion_px(ends[0], depth_m, K, ends[1], ends[2]), step_px))
    step_s = (stop - start) / n
    poses = pose_at(subframe_times(0.5 * (start + stop), stop - start, n))
    renders = [np.asarray(render_color(T), dtype=np.uint8) for T in poses]
    height = renders[0].shape[0]
    lo, hi = row_sample_ranges(height, t_s, exposure_s, readout_s, start, step_s, n)
    out = np.empty(renders[0].shape, dtype=np.uint8)
    changes = np.flatnonzero((np.diff(lo) != 0) | (np.diff(hi) != 0)) + 1
    for first, last in zip(np.r_[0, changes], np.r_[changes, height]):
        out[first:last] = accumulate_linear([image[first:last] for image in renders[lo[first]:hi[first] + 1]])
    return out, n
