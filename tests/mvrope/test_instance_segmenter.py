"""Instances from segmentation maps: closed-form maps whose instances are known pixel for pixel."""

import numpy as np
import pytest

from mvrope.objects.instance_segmenter import (BACKGROUND, SegmenterConfig, depth_edges, instances_from_maps,
                                               maps_from_logits)
from mvrope.types import CATEGORIES
from training.nocs_dataset import segmentation_targets

H, W = 60, 80
CAN, MUG = CATEGORIES.index("can") + 1, CATEGORIES.index("mug") + 1


def _probs(class_map: np.ndarray, confidence: np.ndarray | float = 0.9) -> np.ndarray:
    """(7, H, W) probabilities with ``confidence`` on the pixel's class, the rest shared."""
    confidence = np.broadcast_to(np.asarray(confidence, dtype=np.float64), class_map.shape)
    probs = np.repeat(((1 - confidence) / 6)[None], 1 + len(CATEGORIES), axis=0)
    np.put_along_axis(probs, class_map[None], confidence[None], axis=0)
    return probs


def _two_touching_squares(class_left=CAN, class_right=CAN):
    """Class map with two 20 x 20 squares side by side (columns 10..29 and 30..49), their true
    instance mask (ids 1 and 2) and the contour the training targets mark on it."""
    truth = np.full((H, W), BACKGROUND, np.uint8)
    truth[10:30, 10:30] = 1
    truth[10:30, 30:50] = 2
    class_map = np.zeros((H, W), np.int64)
    class_map[truth == 1], class_map[truth == 2] = class_left, class_right
    _, contour = segmentation_targets(truth, {1: class_left, 2: class_right}, H, W)
    return class_map, truth, contour


def _as_sets(mask: np.ndarray, ids) -> list[frozenset]:
    return sorted((frozenset(np.flatnonzero(mask == i)) for i in ids), key=min)


def test_contour_splits_touching_instances_of_one_class_back_into_their_exact_pixels():
    class_map, truth, contour = _two_touching_squares()
    result = instances_from_maps(_probs(class_map), contour)
    assert result.class_ids == (CAN, CAN)
    # the cut pixels (both sides of the shared edge) return to the core one pixel away, not the
    # one two pixels away, so the instances are the squares exactly
    assert _as_sets(result.mask, result.instance_ids) == _as_sets(truth, (1, 2))
    assert np.all(result.mask[truth == BACKGROUND] == BACKGROUND)


def test_without_a_cut_touching_instances_of_one_class_are_one():
    class_map, truth, _ = _two_touching_squares()
    result = instances_from_maps(_probs(class_map), np.zeros((H, W)))
    assert result.class_ids == (CAN,)
    assert np.array_equal(result.mask != BACKGROUND, truth != BACKGROUND)


def test_a_depth_jump_cuts_where_the_contour_is_missing():
    class_map, truth, _ = _two_touching_squares()
    depth = np.full((H, W), 1.0)
    depth[truth == 1], depth[truth == 2] = 0.50, 0.60  # 10 cm > 2 cm + 3 % of 0.6 m
    result = instances_from_maps(_probs(class_map), np.zeros((H, W)), depth)
    assert _as_sets(result.mask, result.instance_ids) == _as_sets(truth, (1, 2))
    # a jump under the bound does not cut: 3 cm < 2 cm + 3 % of 0.53 m = 3.6 cm
    depth[truth == 2] = 0.53
    assert len(instances_from_maps(_probs(class_map), np.zeros((H, W)), depth).instance_ids) == 1


def test_depth_edges_ignore_invalid_depth_and_follow_the_relative_bound():
    depth = np.full((H, W), 2.0)
    depth[:, 40:] = 2.07  # 7 cm < 2 cm + 3 % of 2 m = 8 cm: no edge
    depth[20, 5] = np.nan  # holes are not edges, nor are their neighbours
    depth[30, 5] = 0.0
    assert not depth_edges(depth, SegmenterConfig()).any()
    depth[:, 40:] = 2.2
    edges = depth_edges(depth, SegmenterConfig())
    assert np.array_equal(np.flatnonzero(edges.any(0)), [39, 40])


def test_touching_instances_of_two_classes_are_split_by_the_contour_and_keep_their_classes():
    class_map, truth, contour = _two_touching_squares(CAN, MUG)
    result = instances_from_maps(_probs(class_map), contour)
    by_class = {c: frozenset(np.flatnonzero(result.mask == i)) for i, c in zip(result.instance_ids, result.class_ids)}
    assert by_class == {CAN: frozenset(np.flatnonzero(truth == 1)), MUG: frozenset(np.flatnonzero(truth == 2))}


def test_an_instance_takes_the_class_most_of_its_probability_says_and_scores_its_mean():
    # one object whose pixels the head splits between two classes (a can read partly as a bottle):
    # one instance, not two halves, of the class with the larger summed probability
    class_map, truth, _ = _two_touching_squares(CAN, MUG)
    bottle = CATEGORIES.index("bottle") + 1
    class_map[truth == 2] = bottle  # left square "can" at 0.9, right square "bottle" at 0.6
    confidence = np.where(truth == 1, 0.9, 0.6)
    result = instances_from_maps(_probs(class_map, confidence), np.zeros((H, W)))
    assert result.class_ids == (CAN,)
    assert np.array_equal(result.mask != BACKGROUND, truth != BACKGROUND)
    # mean P(can): 0.9 on the left half, (1 - 0.6) / 6 on the right half
    np.testing.assert_allclose(result.scores, [(0.9 + 0.4 / 6) / 2], atol=1e-12)


def test_small_blobs_are_dropped_and_scores_are_mean_class_probability_in_order():
    class_map, truth, contour = _two_touching_squares()
    class_map[45:53, 60:68] = MUG  # 64 px < min_core_pixels
    confidence = np.where(truth == 2, 0.8, 0.6)
    result = instances_from_maps(_probs(class_map, confidence), contour)
    assert result.class_ids == (CAN, CAN) and result.instance_ids == (1, 2)
    np.testing.assert_allclose(result.scores, [0.8, 0.6], atol=1e-12)
    assert frozenset(np.flatnonzero(result.mask == 1)) == frozenset(np.flatnonzero(truth == 2))
    assert np.all(result.mask[45:53, 60:68] == BACKGROUND)


def test_an_instance_under_min_pixels_is_dropped_even_with_a_large_enough_core():
    class_map = np.zeros((H, W), np.int64)
    class_map[10:24, 10:24] = CAN  # 196 px: its core passes 80, the instance fails 200
    assert instances_from_maps(_probs(class_map), np.zeros((H, W))).instance_ids == ()
    class_map[10:25, 10:25] = CAN  # 225 px
    assert len(instances_from_maps(_probs(class_map), np.zeros((H, W))).instance_ids) == 1


def test_an_empty_map_gives_no_instances():
    result = instances_from_maps(_probs(np.zeros((H, W), np.int64)), np.zeros((H, W)))
    assert result.instance_ids == () and np.all(result.mask == BACKGROUND)


def test_maps_from_logits_resizes_and_normalises():
    logits = np.zeros((8, 6, 8), np.float32)
    logits[CAN] = np.log(3.0)  # softmax over 7 classes: 3 / (6 + 3) for the can
    logits[-1] = np.log(4.0)  # sigmoid(log 4) = 0.8
    probs, contour = maps_from_logits(logits, 24, 32)
    assert probs.shape == (7, 24, 32) and contour.shape == (24, 32)
    np.testing.assert_allclose(probs.sum(0), 1.0, atol=1e-6)
    np.testing.assert_allclose(probs[CAN], 1 / 3, atol=1e-6)
    np.testing.assert_allclose(contour, 0.8, atol=1e-6)


def test_mismatched_maps_and_bad_config_are_refused():
    probs = _probs(np.zeros((H, W), np.int64))
    with pytest.raises(ValueError, match="do not fit"):
        instances_from_maps(probs, np.zeros((H, W + 1)))
    with pytest.raises(ValueError, match="sizes differ"):
        instances_from_maps(probs, np.zeros((H, W)), np.ones((H + 1, W)))
    with pytest.raises(Exception, match="contour_threshold"):
        SegmenterConfig(contour_threshold=1.0)


def test_segmentation_targets_mark_classes_and_every_instance_edge():
    truth = np.full((8, 8), BACKGROUND, np.uint8)
    truth[2:6, 1:4] = 1
    truth[2:6, 4:7] = 2
    truth[0, 0] = 3  # a distractor: class 0 in the meta, background in both targets
    semantic, contour = segmentation_targets(truth, {1: CAN, 2: MUG, 3: 0}, 8, 8)
    assert semantic[3, 2] == CAN and semantic[3, 5] == MUG and semantic[0, 0] == 0 and semantic[7, 7] == 0
    interior = np.zeros((8, 8), bool)
    interior[3:5, 2] = interior[3:5, 5] = True  # the only pixels of 1 and 2 with a 3 x 3 window of their own id
    assert np.array_equal(contour.astype(bool), (truth < 3) & ~interior)
    half_semantic, half_contour = segmentation_targets(truth, {1: CAN, 2: MUG}, 4, 4)
    assert half_semantic.shape == half_contour.shape == (4, 4)
