"""The colour camera's clock (issue 15): a constant offset from the IMU's clock and per-frame jitter.

The scene is rendered at the true frame times t_k (the IMU's clock, which the IMU samples share).
A sequence reports t'_k = t_k + time_offset_s + e_k, e_k ~ N(0, timestamp_jitter_s^2) drawn from
the camera's own stream; sequence.json's "timestamps" and groundtruth.txt's stamps are the reported
ones (so a trajectory estimated on them associates with the ground truth frame by frame, and each
ground-truth pose is the frame's true one), "timestamps_true" the truth.
"""

from __future__ import annotations

import numpy as np


def has_clock_error(params) -> bool:
    """Whether a CameraModelParams (or None, the ideal camera) reports other times than the true ones."""
    return params is not None and (params.time_offset_s != 0 or params.timestamp_jitter_s != 0)


def reported_timestamps(true_s: np.ndarray, params, rng: np.random.Generator) -> np.ndarray:
    """(N,) seconds the camera of ``params`` stamps its frames with; the truth when it has no clock
    error. Raises ValueError if the jitter would reorder frames (the rig's checks keep it far below)."""
    true_s = np.asarray(true_s, dtype=np.float64)
    if not has_clock_error(params):
        return true_s
    out = true_s + params.time_offset_s + params.timestamp_jitter_s * rng.standard_normal(true_s.shape)
    if out.size > 1 and not np.all(np.diff(out) > 0):
        raise ValueError("timestamp jitter reordered frames")
    return out
