"""Instance association: IoU chains, one-to-one matching, 3D re-identification on re-entry."""

from dataclasses import replace

import numpy as np
import pytest

from mvrope.errors import ConfigError
from mvrope.objects.association import (AssociationConfig, InstanceAssociator, box_iou, mask_box_and_crop,
                                        mask_iou)
from mvrope.types import CATEGORY_IDS, ObjectObservation

H, W = 240, 320
EXACT = 1e-12
"""IoU as a ratio of pixel counts: the same ratio computed two ways agrees to round-off."""
T_IDENTITY = np.eye(4)


def disc_mask(cx, cy, r, h=H, w=W):
    yy, xx = np.mgrid[:h, :w]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r ** 2


def observation(keyframe, mask, category="mug", centre_cam=None, scale_m=0.2, source_id=1):
    """An observation with its mask; with a pose when centre_cam (m, camera frame) is given."""
    box, crop = mask_box_and_crop(mask)
    sim3 = None
    if centre_cam is not None:
        sim3 = np.eye(4)
        sim3[:3, :3] *= scale_m
        sim3[:3, 3] = centre_cam
    return ObjectObservation(keyframe=keyframe, frame_index=keyframe, source_id=source_id,
                             class_id=CATEGORY_IDS[category], score=1.0, y_symmetric=False,
                             box_xyxy=box, mask_crop=crop, n_pixels=int(mask.sum()), T_cam_obj_sim3=sim3,
                             covariance_pose3=None if sim3 is None else np.eye(6) * 1e-6,
                             log_scale_variance=None if sim3 is None else 1e-6,
                             nocs_extents=None if sim3 is None else np.ones(3) / np.sqrt(3))


def test_mask_iou_from_crops_equals_full_image_iou():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = disc_mask(*rng.uniform(40, 280, size=2), rng.uniform(5, 60))
        b = disc_mask(*rng.uniform(40, 280, size=2), rng.uniform(5, 60))
        full = (a & b).sum() / (a | b).sum()
        box_a, crop_a = mask_box_and_crop(a)
        box_b, crop_b = mask_box_and_crop(b)
        assert abs(mask_iou(box_a, crop_a, box_b, crop_b) - full) < EXACT


def test_box_iou_closed_form_and_disjoint_boxes():
    # [0, 10) x [0, 10) and [5, 15) x [0, 10): intersection 50, union 150
    assert abs(box_iou(np.array([0, 0, 10, 10]), np.array([5, 0, 15, 10])) - 50 / 150) < EXACT
    assert box_iou(np.array([0, 0, 10, 10]), np.array([10, 0, 20, 10])) == 0.0


def test_empty_mask_gives_empty_box():
    box, crop = mask_box_and_crop(np.zeros((H, W), dtype=bool))
    assert box.tolist() == [0, 0, 0, 0] and crop.shape == (0, 0)


def test_overlapping_same_category_masks_across_keyframes_form_one_track():
    assoc = InstanceAssociator(AssociationConfig())
    ids = []
    for k in range(6):  # the disc drifts 6 px per keyframe: IoU ~0.8 with the previous one
        obs = assoc.associate(k, T_IDENTITY, [observation(k, disc_mask(100 + 6 * k, 120, 30))])
        ids.append(obs[0].track_id)
    assert len(set(ids)) == 1


def test_same_mask_of_a_different_category_is_a_different_track_when_labels_gate():
    assoc = InstanceAssociator(AssociationConfig(iou_ignores_class=False))
    a = assoc.associate(0, T_IDENTITY, [observation(0, disc_mask(100, 120, 30), "mug")])
    b = assoc.associate(1, T_IDENTITY, [observation(1, disc_mask(100, 120, 30), "bowl")])
    assert a[0].track_id != b[0].track_id


def test_a_flipped_label_stays_on_its_track_and_the_track_class_is_the_score_vote():
    """A predicted label that flips in one view (mug, bowl, mug) keeps one track by mask IoU; the
    track's class is the largest summed score: 0.9 + 0.8 for the mug against 0.95 for the bowl."""
    assoc = InstanceAssociator(AssociationConfig())
    ids = []
    for k, (category, score) in enumerate((("mug", 0.9), ("bowl", 0.95), ("mug", 0.8))):
        obs = replace(observation(k, disc_mask(100 + 4 * k, 120, 30), category), score=score)
        ids.append(assoc.associate(k, T_IDENTITY, [obs])[0].track_id)
    assert len(set(ids)) == 1
    assert assoc.tracks[ids[0]].class_id == CATEGORY_IDS["mug"]
    assert assoc.tracks[ids[0]].votes == pytest.approx({CATEGORY_IDS["mug"]: 1.7, CATEGORY_IDS["bowl"]: 0.95})


def test_re_identification_by_3d_position_still_requires_the_track_class():
    """Out of IoU reach (the track's last view is beyond the window), a view at the same 3D
    centre rejoins its track only with the track's class."""
    cfg = AssociationConfig(iou_window=1)
    for category, same in (("mug", True), ("bowl", False)):
        assoc = InstanceAssociator(cfg)
        first = assoc.associate(0, T_IDENTITY, [observation(0, disc_mask(60, 120, 30), "mug", [0, 0, 1.0])])
        later = assoc.associate(5, T_IDENTITY, [observation(5, disc_mask(250, 120, 30), category, [0, 0, 1.0])])
        assert (later[0].track_id == first[0].track_id) is same


def test_each_track_takes_at_most_one_observation_per_keyframe_by_best_iou():
    assoc = InstanceAssociator(AssociationConfig())
    first = assoc.associate(0, T_IDENTITY, [observation(0, disc_mask(100, 120, 30))])[0].track_id
    # two candidates overlap the track; the better-overlapping one (shift 4 px) keeps it
    obs = assoc.associate(1, T_IDENTITY, [observation(1, disc_mask(116, 120, 30), source_id=1),
                                          observation(1, disc_mask(104, 120, 30), source_id=2)])
    by_source = {o.source_id: o.track_id for o in obs}
    assert by_source[2] == first
    assert by_source[1] != first


def test_object_leaving_and_reentering_view_is_reidentified_by_3d_position():
    assoc = InstanceAssociator(AssociationConfig(iou_window=2))
    centre_world = np.array([0.05, -0.02, 0.7])
    other_world = np.array([0.35, 0.0, 0.7])  # a second mug, 30 cm away
    seen = []
    for k in range(3):
        obs = assoc.associate(k, T_IDENTITY, [
            observation(k, disc_mask(100 + 3 * k, 120, 30), centre_cam=centre_world, source_id=1),
            observation(k, disc_mask(250, 120, 30), centre_cam=other_world, source_id=2)])
        seen.append({o.source_id: o.track_id for o in obs})
    # keyframes 3-6: out of view. Keyframe 7: back, with the camera moved (mask elsewhere, IoU 0).
    T_world_cam = np.eye(4)
    T_world_cam[:3, 3] = [0.1, 0.0, 0.0]
    back = assoc.associate(7, T_world_cam, [observation(7, disc_mask(40, 200, 25),
                                                        centre_cam=centre_world - [0.1, 0.0, 0.0])])
    assert back[0].track_id == seen[0][1]
    assert seen[0][1] != seen[0][2], "two mugs 30 cm apart stay two tracks"


def test_reidentification_rejects_a_same_category_object_beyond_the_gate():
    assoc = InstanceAssociator(AssociationConfig(iou_window=1))
    a = assoc.associate(0, T_IDENTITY, [observation(0, disc_mask(100, 120, 30), centre_cam=[0.0, 0.0, 0.7])])
    # 15 cm away with a 20 cm diagonal: beyond 0.5 x 0.2 m = 10 cm
    b = assoc.associate(5, T_IDENTITY, [observation(5, disc_mask(250, 120, 30), centre_cam=[0.15, 0.0, 0.7])])
    assert a[0].track_id != b[0].track_id


def test_pose_graph_estimate_overrides_the_median_view_centre_for_reidentification():
    assoc = InstanceAssociator(AssociationConfig(iou_window=1))
    a = assoc.associate(0, T_IDENTITY, [observation(0, disc_mask(100, 120, 30), centre_cam=[0.0, 0.0, 0.7])])
    assoc.set_track_estimate(a[0].track_id, np.array([0.3, 0.0, 0.7]), 0.2)
    b = assoc.associate(5, T_IDENTITY, [observation(5, disc_mask(250, 120, 30), centre_cam=[0.31, 0.0, 0.7])])
    assert b[0].track_id == a[0].track_id


def test_observation_without_pose_cannot_be_reidentified_and_starts_a_track():
    assoc = InstanceAssociator(AssociationConfig(iou_window=1))
    a = assoc.associate(0, T_IDENTITY, [observation(0, disc_mask(100, 120, 30), centre_cam=[0.0, 0.0, 0.7])])
    b = assoc.associate(5, T_IDENTITY, [observation(5, disc_mask(250, 120, 30))])
    assert b[0].track_id != a[0].track_id


@pytest.mark.parametrize("kwargs", [{"iou_threshold": 0.0}, {"iou_kind": "polygon"}, {"iou_window": 0},
                                    {"reid_gate_fraction": -1.0}])
def test_bad_association_config_is_a_config_error(kwargs):
    with pytest.raises(ConfigError):
        AssociationConfig(**kwargs)
