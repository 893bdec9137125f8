"""The output depth's error on object pixels (mvrope.eval.depth_errors) on closed-form maps."""

import numpy as np
import pytest

from mvrope.eval.depth_errors import ObjectDepthErrors


def test_errors_count_only_object_pixels_the_estimate_covers():
    gt = np.full((4, 6), 1.0)
    mask = np.full((4, 6), 255, np.uint8)
    mask[:, :3] = 1                       # 12 object pixels
    est = gt.copy()
    est[:, :3] += np.array([0.001, 0.002, 0.004])   # per column: 1, 2, 4 mm
    est[0, 0] = 0.0                       # one object pixel not covered
    est[:, 3:] += 1.0                     # background errors must not count
    errors = ObjectDepthErrors()
    errors.add(est, gt, mask)
    s = errors.summary()
    assert s["n_px"] == 11 and s["coverage"] == pytest.approx(11 / 12)
    assert s["median_m"] == pytest.approx(0.002)
    # 90th percentile of [1 x3, 2 x4, 4 x4] mm (numpy's linear interpolation): 4 mm
    assert s["p90_m"] == pytest.approx(0.004)


def test_frames_accumulate_and_no_object_gives_none():
    errors = ObjectDepthErrors()
    empty = np.full((2, 2), 255, np.uint8)
    errors.add(np.ones((2, 2)), np.ones((2, 2)), empty)
    assert errors.summary() is None
    errors.add(np.full((2, 2), 1.01), np.ones((2, 2)), np.zeros((2, 2), np.uint8))
    assert errors.summary()["median_m"] == pytest.approx(0.01) and errors.summary()["coverage"] == 1.0


def test_mismatched_sizes_are_refused():
    with pytest.raises(ValueError, match="differ"):
        ObjectDepthErrors().add(np.ones((2, 2)), np.ones((2, 3)), np.zeros((2, 3), np.uint8))
