"""NOCS REAL275 / CAMERA scene reader, on small scene folders written in the release's format."""

import pickle

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mvrope.errors import ConfigError, InputFileError
from mvrope.io.nocs_coord import encode_coord_rgb
from mvrope.io.readers import read_nocs_scene, read_sequence

W, H = 640, 480  # the release's image size
REAL_K = (591.0125, 590.16775, 322.525, 244.11084)  # NOCS detect_eval.py, REAL
CAMERA_K = (577.5, 577.5, 319.5, 239.5)  # NOCS detect_eval.py, CAMERA
MM = 1e-3
NOCS_STEP_TOL = np.sqrt(3) * 0.5 / 255
"""A NOCS point read from an 8-bit coord image is within half a step per axis of the truth."""
FLOAT32_TOL = 1e-6
"""Depth is float32 metres: about 1e-7 relative."""


def backproject(depth_m, K, us, vs):
    fx, fy, cx, cy = K
    z = depth_m[vs, us]
    return np.stack([(us - cx) * z / fx, (vs - cy) * z / fy, z], axis=1)


def write_bgr(path, rgb):
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


class Scene:
    """A scene folder in the REAL (3-column meta, uint16 mm depth) or CAMERA layout, with truth."""

    def __init__(self, folder, variant, n_frames=3, seed=0):
        rng = np.random.default_rng(seed)
        folder.mkdir(parents=True)
        self.folder, self.variant = folder, variant
        self.K = REAL_K if variant == "real" else CAMERA_K
        self.truth = []
        u, v = np.meshgrid(np.arange(W), np.arange(H))
        for k in range(n_frames):
            stem = folder / f"{k:04d}"
            color = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            write_bgr(f"{stem}_color.png", color)
            depth_mm = np.round((0.7 + 0.0004 * u + 0.0002 * v + 0.01 * k) / MM).astype(np.uint16)
            depth_mm[::37, ::41] = 0  # no reading
            mask = np.full((H, W), 255, np.uint8)
            coord = np.zeros((H, W, 3), np.uint8)
            # (inst_id, class_id, box): 1 bottle, 2 mug, 3 a can listed but out of view, 5 a distractor
            objects = [(1, 1, (100, 150, 60, 110)), (2, 6, (400, 460, 300, 340))]
            if variant == "camera":
                objects.append((5, 0, (500, 560, 50, 90)))
            RTs = []
            for inst_id, class_id, (u0, u1, v0, v1) in objects:
                mask[v0:v1, u0:u1] = inst_id
                vs, us = np.nonzero(mask == inst_id)
                X = backproject(depth_mm * MM, self.K, us, vs)
                X = X[depth_mm[vs, us] > 0]
                vs, us = vs[depth_mm[vs, us] > 0], us[depth_mm[vs, us] > 0]
                R = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
                t = X.mean(axis=0)
                s = 2.6 * np.max(np.linalg.norm(X - t, axis=1))
                canonical = (X - t) @ R / s  # R^T (X - t) / s, within +-0.39
                coord[vs, us] = encode_coord_rgb(canonical)
                sRT = np.eye(4)
                sRT[:3, :3], sRT[:3, 3] = s * R, t
                if class_id > 0:
                    RTs.append(sRT)
            if variant == "real":
                assert cv2.imwrite(f"{stem}_depth.png", depth_mm)
                assert cv2.imwrite(f"{stem}_mask.png", mask)
                meta = "1 1 bottle_red_stanford_norm\n2 6 mug_daniel_norm\n3 4 can_arizona_tea_norm\n"
            else:
                encoded = np.zeros((H, W, 3), np.uint8)  # BGR as stored: G = mm // 256, R = mm % 256
                object_mm = np.where(mask == 255, 32001, depth_mm).astype(np.uint16)
                encoded[..., 1], encoded[..., 2] = object_mm // 256, object_mm % 256
                assert cv2.imwrite(f"{stem}_depth.png", encoded)
                mask3 = np.stack([np.full_like(mask, 7), np.full_like(mask, 9), mask], axis=-1)  # ids in red
                assert cv2.imwrite(f"{stem}_mask.png", mask3)
                meta = ("1 1 02876657 d851cbc873de1c4d3b6eb309177a6753\n2 6 03797390 a1d293f5cc20d01ad7f470ee20dce9e0\n"
                        "3 4 02946921 fe6be0860c63aa1d8b2bef3e2ebe6ebc\n5 0 00000000 table_distractor\n")
                depth_mm = np.where(mask == 255, 0, depth_mm)
                mask = np.where(mask == 5, 255, mask)  # the distractor becomes background
            write_bgr(f"{stem}_coord.png", coord)
            (folder / f"{k:04d}_meta.txt").write_text(meta)
            self.truth.append({"color": color, "depth_mm": depth_mm, "mask": mask, "RTs": np.array(RTs)})


@pytest.fixture
def real_scene(tmp_path):
    return Scene(tmp_path / "Real" / "test" / "scene_1", "real")


def write_real_gts(scene, gt_dir, frames=(0, 1)):
    gt_dir.mkdir(parents=True, exist_ok=True)
    for k in frames:  # the release's gts/real_test pickles hold the image path and the poses only
        gt = {"image_path": f"data/real/test/scene_1/{k:04d}", "gt_RTs": scene.truth[k]["RTs"]}
        (gt_dir / f"results_real_test_scene_1_{k:04d}.pkl").write_bytes(pickle.dumps(gt))


def test_real_scene_has_release_intrinsics_mm_depth_and_numbered_timestamps(real_scene):
    seq = read_nocs_scene(real_scene.folder)
    I = seq.intrinsics
    assert (I.fx, I.fy, I.cx, I.cy, I.width, I.height) == (*REAL_K, W, H)
    assert seq.meta["variant"] == "real" and seq.T_world_cam is None and len(seq) == 3
    assert np.allclose(seq.timestamps_s, np.arange(3) / 30.0)
    for k in range(3):
        f = seq.frame(k)
        assert np.array_equal(f.color_rgb, real_scene.truth[k]["color"])
        assert np.allclose(f.depth_m, real_scene.truth[k]["depth_mm"] * MM, rtol=FLOAT32_TOL, atol=0)
        assert np.array_equal(f.depth_m == 0, real_scene.truth[k]["depth_mm"] == 0)
        assert np.array_equal(f.mask, real_scene.truth[k]["mask"])
        assert [(i.inst_id, i.class_id, i.model_name) for i in f.instances] == \
            [(1, 1, "bottle_red_stanford_norm"), (2, 6, "mug_daniel_norm")]  # can 3 is not in the mask
        assert np.all(np.isnan(f.nocs[f.mask == 255])) and not np.any(np.isnan(f.nocs[f.mask != 255]))


def test_a_frame_read_for_some_parts_equals_the_full_read_there_and_skips_the_rest(real_scene):
    seq = read_nocs_scene(real_scene.folder)
    full, depth_only, mask_only = seq.frame(1), seq.frame(1, {"depth_m"}), seq.frame(1, {"mask"})
    assert np.array_equal(depth_only.depth_m, full.depth_m) and np.array_equal(depth_only.color_rgb, full.color_rgb)
    assert depth_only.mask is None and depth_only.nocs is None and depth_only.instances == ()
    assert np.array_equal(mask_only.mask, full.mask) and mask_only.nocs is None and mask_only.depth_m is None


def test_ground_truth_pose_maps_the_nocs_map_onto_the_backprojected_depth(real_scene, tmp_path):
    gt_dir = tmp_path / "gts" / "real_test"
    write_real_gts(real_scene, gt_dir)
    seq = read_sequence(real_scene.folder, gt_dir=gt_dir)
    for k in (0, 1):
        f = seq.frame(k)
        for inst in f.instances:
            vs, us = np.nonzero((f.mask == inst.inst_id) & (f.depth_m > 0))
            X_depth = backproject(f.depth_m.astype(np.float64), REAL_K, us, vs)
            canonical = f.nocs[vs, us].astype(np.float64) - 0.5
            X_nocs = canonical @ inst.T_cam_obj_sim3[:3, :3].T + inst.T_cam_obj_sim3[:3, 3]
            s = np.cbrt(np.linalg.det(inst.T_cam_obj_sim3[:3, :3]))
            assert np.max(np.linalg.norm(X_nocs - X_depth, axis=1)) <= s * NOCS_STEP_TOL + FLOAT32_TOL
            assert inst.nocs_extents is None and inst.handle_visible
    assert all(i.T_cam_obj_sim3 is None for i in seq.frame(2).instances)  # no pickle for image 2


def test_box_extents_come_from_models_dir_normalised_to_unit_diagonal(real_scene, tmp_path):
    gt_dir, models = tmp_path / "gts" / "real_test", tmp_path / "obj_models" / "real_test"
    write_real_gts(real_scene, gt_dir)
    models.mkdir(parents=True)
    np.savetxt(models / "bottle_red_stanford_norm.txt", [0.3, 0.8, 0.3])
    np.savetxt(models / "mug_daniel_norm.txt", [0.6, 0.5, 0.4])
    f = read_nocs_scene(real_scene.folder, gt_dir=gt_dir, models_dir=models).frame(0)
    assert np.allclose(f.instances[0].nocs_extents, np.array([0.3, 0.8, 0.3]) / np.linalg.norm([0.3, 0.8, 0.3]))
    assert np.isclose(np.linalg.norm(f.instances[1].nocs_extents), 1.0)


def test_camera_scene_decodes_its_depth_encoding_and_drops_distractors(tmp_path):
    scene = Scene(tmp_path / "camera" / "val" / "00000", "camera", n_frames=2)
    gt_dir = tmp_path / "gts" / "val"
    gt_dir.mkdir(parents=True)
    gt = {"image_path": "data/camera/val/00000/0000", "gt_RTs": scene.truth[0]["RTs"],
          "gt_class_ids": np.array([1, 6]), "gt_scales": np.array([[0.2, 0.9, 0.2], [0.5, 0.4, 0.6]]),
          "handle_visibility": np.array([1, 0]), "gt_bboxes": np.zeros((2, 4)), "obj_list": [], "image_id": 0}
    (gt_dir / "results_val_00000_0000.pkl").write_bytes(pickle.dumps(gt))
    seq = read_sequence(scene.folder, gt_dir=gt_dir)
    I = seq.intrinsics
    assert seq.meta["variant"] == "camera" and (I.fx, I.fy, I.cx, I.cy) == CAMERA_K
    f = seq.frame(0)
    assert np.allclose(f.depth_m, scene.truth[0]["depth_mm"] * MM, rtol=FLOAT32_TOL, atol=0)  # 32001 -> 0
    assert np.array_equal(f.mask, scene.truth[0]["mask"])  # red channel, distractor 5 -> 255
    assert [(i.inst_id, i.model_name) for i in f.instances] == \
        [(1, "02876657/d851cbc873de1c4d3b6eb309177a6753"), (2, "03797390/a1d293f5cc20d01ad7f470ee20dce9e0")]
    assert np.allclose(f.instances[1].nocs_extents, [0.5, 0.4, 0.6])
    assert [i.handle_visible for i in f.instances] == [True, False]
    assert np.allclose(f.instances[0].T_cam_obj_sim3, scene.truth[0]["RTs"][0])


def test_camera_composed_depth_replaces_the_object_only_depth(tmp_path):
    scene = Scene(tmp_path / "camera" / "train" / "00000", "camera", n_frames=1)
    composed_dir = tmp_path / "camera_full_depths" / "train" / "00000"
    composed_dir.mkdir(parents=True)
    full_mm = np.full((H, W), 1234, np.uint16)
    assert cv2.imwrite(str(composed_dir / "0000_composed.png"), full_mm)
    f = read_nocs_scene(scene.folder, composed_depth_dir=composed_dir).frame(0)
    assert np.allclose(f.depth_m, 1.234, rtol=FLOAT32_TOL, atol=0)


def _corrupt(path):
    path.write_bytes(path.read_bytes()[:200])


@pytest.mark.parametrize("damage, culprit, problem", [
    (lambda d: (d / "0001_mask.png").unlink(), "0001_mask.png", "file not found"),
    (lambda d: _corrupt(d / "0001_depth.png"), "0001_depth.png", "not a readable image"),
    (lambda d: cv2.imwrite(str(d / "0001_mask.png"), np.zeros((10, 20), np.uint8)), "0001_mask.png", "does not match"),
    (lambda d: (d / "0001_meta.txt").write_text("1 1 bottle\n2 x mug\n"), "0001_meta.txt", "line 2"),
    (lambda d: (d / "0001_meta.txt").write_text("1 9 bottle\n"), "0001_meta.txt", "class id 9"),
    (lambda d: cv2.imwrite(str(d / "0001_depth.png"), np.zeros((H, W), np.uint8)), "0001_depth.png", "unsupported depth"),
])
def test_bad_frame_files_are_input_errors_naming_the_file(real_scene, damage, culprit, problem):
    damage(real_scene.folder)
    seq = read_nocs_scene(real_scene.folder)
    seq.frame(0)  # intact
    with pytest.raises(InputFileError, match=problem) as info:
        seq.frame(1)
    assert culprit in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("make_gt, problem", [
    (lambda RTs: {"gt_RTs": RTs[:1]}, "1 ground-truth poses for 2 instances"),
    (lambda RTs: {"gt_RTs": RTs, "gt_class_ids": np.array([1, 2])}, "do not match"),
    (lambda RTs: {"gt_RTs": RTs, "gt_scales": np.ones((2, 2))}, "gt_scales: expected shape"),
    (lambda RTs: {"image_path": "x"}, "missing key 'gt_RTs'"),
    (None, "not a readable pickle"),
])
def test_bad_ground_truth_pickles_are_input_errors_naming_the_pickle(real_scene, tmp_path, make_gt, problem):
    gt_dir = tmp_path / "gts"
    write_real_gts(real_scene, gt_dir)
    path = gt_dir / "results_real_test_scene_1_0001.pkl"
    data = pickle.dumps(make_gt(real_scene.truth[1]["RTs"])) if make_gt else path.read_bytes()[:30]
    path.write_bytes(data)
    seq = read_nocs_scene(real_scene.folder, gt_dir=gt_dir)
    with pytest.raises(InputFileError, match=problem) as info:
        seq.frame(1)
    assert str(path) in str(info.value)


def test_folder_level_problems_are_input_or_config_errors(real_scene, tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputFileError, match="no NNNN_color.png"):
        read_nocs_scene(tmp_path / "empty")
    with pytest.raises(InputFileError, match="scene_1"):
        (tmp_path / "other_gts").mkdir()
        read_nocs_scene(real_scene.folder, gt_dir=tmp_path / "other_gts")
    with pytest.raises(ConfigError, match="variant"):
        read_nocs_scene(real_scene.folder, variant="synthetic")
