"""Mask AP (COCO's evaluator) on cases whose AP is known in closed form."""

import math

import numpy as np
import pytest

from mvrope.eval.mask_ap import MaskAP
from mvrope.types import CATEGORIES

CAN, MUG = CATEGORIES.index("can") + 1, CATEGORIES.index("mug") + 1


def _square(r0, c0, size=10, shape=(40, 40)):
    mask = np.zeros(shape, bool)
    mask[r0:r0 + size, c0:c0 + size] = True
    return mask


def test_perfect_predictions_score_100():
    ap = MaskAP()
    for image in range(3):
        gt = [_square(2, 2), _square(20, 20)]
        ap.add(gt, [CAN, MUG], gt, [CAN, MUG], [0.9, 0.8])
    out = ap.summary()
    assert out["ap50"] == pytest.approx(100) and out["ap"] == pytest.approx(100)
    assert out["per_class"]["can"] == pytest.approx(100) and out["per_class"]["mug"] == pytest.approx(100)
    assert math.isnan(out["per_class"]["laptop"])  # no ground truth
    assert out["n_gt"] == 6 and out["n_pred"] == 6


def test_half_the_objects_found_gives_51_of_101_recall_points():
    # precision 1 up to recall 0.5, nothing beyond: COCO's 101-point interpolation counts 0, 0.01 ..
    # 0.50 (51 points) at precision 1 and 50 points at 0
    ap = MaskAP()
    ap.add([_square(2, 2), _square(20, 20)], [CAN, CAN], [_square(2, 2)], [CAN], [0.9])
    assert ap.summary()["ap50"] == pytest.approx(100 * 51 / 101)


def test_a_false_positive_ranked_first_halves_precision():
    # detections by score: miss, hit -> precision 0.5 at recall 1, interpolated 0.5 everywhere
    ap = MaskAP()
    ap.add([_square(2, 2)], [CAN], [_square(25, 25), _square(2, 2)], [CAN, CAN], [0.9, 0.5])
    assert ap.summary()["ap50"] == pytest.approx(50)


def test_iou_between_the_first_two_thresholds_counts_only_at_0_5():
    # 52 of the ground truth's 100 pixels and nothing outside: IoU 0.52 passes 0.50 and fails
    # 0.55 .. 0.95, so AP50 is 100 and the mean over the ten thresholds is 10
    pred = np.zeros((40, 40), bool)
    pred[2:12, 2:12] = True
    pred.flat[np.flatnonzero(pred)[52:]] = False
    ap = MaskAP()
    ap.add([_square(2, 2)], [CAN], [pred], [CAN], [0.7])
    out = ap.summary()
    assert out["ap50"] == pytest.approx(100) and out["ap"] == pytest.approx(10)


def test_the_wrong_class_or_no_predictions_score_0():
    ap = MaskAP()
    ap.add([_square(2, 2)], [CAN], [_square(2, 2)], [MUG], [0.9])
    out = ap.summary()
    assert out["per_class"]["can"] == 0 and out["ap50"] == 0
    empty = MaskAP()
    empty.add([_square(2, 2)], [CAN], [], [], [])
    assert empty.summary()["ap50"] == 0 and empty.summary()["per_class"]["can"] == 0


def test_masks_of_different_sizes_in_one_image_are_refused():
    with pytest.raises(ValueError, match="differ in size"):
        MaskAP().add([_square(2, 2)], [CAN], [np.zeros((30, 40), bool)], [CAN], [0.9])
