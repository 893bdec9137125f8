"""Keyframe selection: DROID-SLAM's motion filter on classical flow.

A frame becomes a keyframe when the mean flow from the last keyframe, over the confident pixels
and in grid pixels (1/8 resolution), exceeds a threshold (DROID ``filter_thresh`` 2.4; MV-ROPE
2.0). Tracking is lost when too few pixels match the last keyframe at all (textureless view,
sudden jump, occluded lens): the frame is then reported, not integrated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONFIDENT = 0.5
"""A pixel's flow counts as a match above this confidence (see mvrope.slam.flow)."""


@dataclass(frozen=True)
class MotionFilterConfig:
    """thresh_grid_px : mean flow (grid px) that makes a keyframe; min_match_fraction : fraction
    of pixels that must match the last keyframe, below it tracking is lost; max_interval_s : a
    frame this long (s) after the last keyframe is a keyframe whatever its flow (None: no limit;
    the SLAM sets it with the IMU, whose terms need keyframes where the camera accelerates, and
    slow motion is where it does)."""

    thresh_grid_px: float = 1.0
    min_match_fraction: float = 0.2
    max_interval_s: float | None = None


@dataclass(frozen=True)
class MotionDecision:
    """mean_flow_grid_px : mean flow over the matched pixels (grid px); match_fraction : matched
    pixels / all; is_keyframe; lost : too few matches."""

    mean_flow_grid_px: float
    match_fraction: float
    is_keyframe: bool
    lost: bool


def motion_decision(flow_px: np.ndarray, confidence: np.ndarray, grid_factor: int,
                    config: MotionFilterConfig, since_keyframe_s: float = 0.0) -> MotionDecision:
    """Decide on a frame from its full-resolution flow from the last keyframe (H, W, 2) px, its
    per-pixel confidence (H, W) and the time since that keyframe (s)."""
    matched = confidence > CONFIDENT
    fraction = float(matched.mean())
    if fraction < config.min_match_fraction:
        return MotionDecision(float("nan"), fraction, False, True)
    magnitude = np.sqrt(flow_px[..., 0] ** 2 + flow_px[..., 1] ** 2)  # (fancy-indexed norm: 10x slower)
    mean = float(magnitude[matched].mean(dtype=np.float64)) / grid_factor
    late = config.max_interval_s is not None and since_keyframe_s >= config.max_interval_s
    return MotionDecision(mean, fraction, mean > config.thresh_grid_px or late, False)
