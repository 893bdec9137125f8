"""Calibration error of the colour camera (issue 15): the intrinsics a sequence reports differ
from the ones it was rendered with.

A real camera's intrinsics come from a calibration that is off by a little; the pipeline only ever
sees the calibrated values. The scene is rendered with the true intrinsics; sequence.json's
"intrinsics" are the reported (wrong) ones, its "intrinsics_true" the truth (for tests and
ablations). Reported: fx' = fx (1 + focal_error_rel), fy' = fy (1 + focal_error_rel),
cx' = cx + cx_error_px, cy' = cy + cy_error_px.
"""

from __future__ import annotations

import dataclasses

from mvrope.types import Intrinsics


def has_calibration_error(params) -> bool:
    """Whether a CameraModelParams (or None, the ideal camera) reports other intrinsics than the true ones."""
    return params is not None and (params.focal_error_rel != 0 or params.cx_error_px != 0 or params.cy_error_px != 0)


def reported_intrinsics(true: Intrinsics, params) -> Intrinsics:
    """The intrinsics the camera of ``params`` (a CameraModelParams, or None) reports."""
    if not has_calibration_error(params):
        return true
    scale = 1.0 + params.focal_error_rel
    return dataclasses.replace(true, fx=true.fx * scale, fy=true.fy * scale,
                               cx=true.cx + params.cx_error_px, cy=true.cy + params.cy_error_px)
