"""A generated sequence: contract layout, exact and self-consistent ground truth, determinism."""

import hashlib
import json
import pickle

import cv2
import numpy as np
import pytest

from mvrope.cli import main as mvrope_main
from mvrope.eval.sequence_consistency import check_sequence
from mvrope.geometry.camera import backproject_pixels, project_points
from mvrope.geometry.transforms import invert_transform, transform_points
from mvrope.io.sequence_folder import SequenceFolder
from mvrope.types import CATEGORY_IDS
from sim.config import load_scene_config
from sim.generator import frame_ground_truth, generate_sequence, prepare_scene
from sim.render.nocs_map import object_pixels_canonical
from sim.render.pyrender_compat import import_pyrender
from sim.render.scene_renderer import SceneRenderer

ROTATION_TOL_DEG = 0.1
TRANSLATION_TOL_M = 0.001
"""Issue 2: Umeyama on (stored NOCS, back-projected stored depth) gives the pose to 0.1 deg, 1 mm."""
DEPTH_ROUNDING_M = 0.0005
"""Depth PNGs hold whole millimetres: a stored depth is off by at most half of one."""

# fx != fy, cx and cy off-centre, W != H: catches axis and half-pixel slips
SCENE_TOML = """
seed = 11
frames = 6
[objects]
count = [4, 5]
[camera]
width = 320
height = 240
fx = 262.0
fy = 258.0
cx = 163.5
cy = 117.25
trajectory = "orbit"
radius_m = 0.6
height_m = 0.4
sweep_deg = 60.0
"""


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "scene.toml"
    path.write_text(SCENE_TOML)
    return path


@pytest.fixture(scope="module")
def sequence(scene_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("gen") / "seq"
    generate_sequence(load_scene_config(scene_file), out)
    return SequenceFolder(out)


def test_sequence_folder_has_every_file_of_the_contract(sequence):
    names = {p.name for p in sequence.path.iterdir()}
    assert {"sequence.json", "groundtruth.txt", "objects.json"} <= names
    for i in range(len(sequence)):
        for suffix in ("color.png", "depth.png", "depth_gt.png", "mask.png", "coord.png", "meta.txt", "gt.pkl"):
            assert f"{i:04d}_{suffix}" in names
    meta = sequence.meta
    assert meta["schema"] and meta["seed"] == 11 and meta["depth_scale"] == 1000
    assert meta["intrinsics"] == {"fx": 262.0, "fy": 258.0, "cx": 163.5, "cy": 117.25, "width": 320, "height": 240}
    assert len(meta["timestamps"]) == 6 and np.all(np.diff(meta["timestamps"]) > 0)
    assert meta["scene"]["camera"]["trajectory"] == "orbit" and "sensors" in meta
    assert not any(n.endswith(".partial") for n in names)


def test_stored_nocs_maps_back_onto_stored_depth(sequence):
    # Per pixel, the only differences allowed are the PNGs' own roundings: NOCS to 1/255 of the
    # box diagonal (dithered: up to one step per axis, so a median of ~0.63 steps over 3 axes)
    # and depth to 0.5 mm.
    checks = check_sequence(sequence)
    assert len(checks) >= 10
    for c in checks:
        obj = next(o for o in sequence.objects if o["inst_id"] == c.inst_id)
        step_m = obj["scale_m"] / 255
        assert c.nocs_median_error_m < 0.75 * step_m + DEPTH_ROUNDING_M, c
    small = [c for c in checks if next(o for o in sequence.objects if o["inst_id"] == c.inst_id)["scale_m"] < 0.3]
    assert small and np.median([c.nocs_median_error_m for c in small]) < 0.001


def test_umeyama_on_stored_nocs_and_depth_recovers_the_stored_pose(sequence):
    checks = [c for c in check_sequence(sequence) if not np.isnan(c.rotation_error_deg)]
    assert len(checks) >= 10
    worst_rot = max(c.rotation_error_deg for c in checks)
    worst_trans = max(c.translation_error_m for c in checks)
    print(f"Umeyama on stored ground truth: worst {worst_rot:.4f} deg, {worst_trans * 1000:.3f} mm "
          f"over {len(checks)} object views")
    assert worst_rot < ROTATION_TOL_DEG and worst_trans < TRANSLATION_TOL_M


def test_masks_meta_pickles_and_objects_json_agree(sequence):
    objects = {o["inst_id"]: o for o in sequence.objects}
    for o in objects.values():
        assert o["class_id"] == CATEGORY_IDS[o["category"]]
        assert np.allclose(o["scale"], np.asarray(o["nocs_scale"]) * o["scale_m"])
        assert np.isclose(np.linalg.norm(o["nocs_scale"]), 1.0, atol=1e-6)
        assert o["symmetric"] == (o["category"] in ("bottle", "bowl", "can"))
    for i in range(len(sequence)):
        frame = sequence.frame(i)
        in_mask = set(np.unique(frame.mask).tolist()) - {255}
        assert {inst.inst_id for inst in frame.instances} == in_mask
        with open(sequence.path / f"{i:04d}_gt.pkl", "rb") as f:
            gt = pickle.load(f)
        assert gt["inst_ids"].tolist() == [inst.inst_id for inst in frame.instances]
        T_cam_world = invert_transform(sequence.T_world_cam[i])
        for k, inst in enumerate(frame.instances):
            obj = objects[inst.inst_id]
            assert inst.class_id == obj["class_id"] == gt["gt_class_ids"][k]
            assert inst.model_name == obj["model_name"]
            expected = T_cam_world @ np.asarray(obj["T_world_obj"])
            expected[:3, :3] *= obj["scale_m"]
            assert np.allclose(gt["gt_RTs"][k], expected, atol=1e-9)
            assert np.allclose(gt["gt_scales"][k], obj["nocs_scale"])
            has_handle = obj["category"] == "mug"
            assert gt["gt_handle_visibility"][k] in ((0, 1) if has_handle else (1,))
        # the stored coord image is 0 exactly off the objects, and on them only where a NOCS value
        # rounds to 0 in every channel (a box corner: essentially never)
        coord = cv2.imread(str(sequence.path / f"{i:04d}_coord.png"), cv2.IMREAD_UNCHANGED)
        off = frame.mask == 255
        assert np.all(coord[off] == 0)
        assert np.mean(np.all(coord[~off] == 0, axis=1)) < 1e-3


def test_groundtruth_reprojects_static_points_consistently_across_frames(sequence):
    # World points seen in frame i - 1 (from its depth and pose) must reappear in frame i where
    # frame i's pose projects them, at the depth frame i measures there. Depth is read bilinearly at the
    # sub-pixel projection; occluded points (measured depth nearer by > 1 cm) are left out.
    K = sequence.intrinsics.K
    rng = np.random.default_rng(0)
    for i in range(1, len(sequence)):
        before = sequence.frame(i - 1).depth_gt_m
        rows, cols = np.nonzero(before > 0)  # table, floor and objects alike: all are static
        pick = rng.choice(rows.size, 3000, replace=False)
        uv0 = np.stack([cols[pick], rows[pick]], axis=1)
        p_world = transform_points(sequence.T_world_cam[i - 1],
                                   backproject_pixels(K, uv0, before[rows[pick], cols[pick]]))
        depth = sequence.frame(i).depth_gt_m
        p_cam = transform_points(invert_transform(sequence.T_world_cam[i]), p_world)
        uv = project_points(K, p_cam).astype(np.float32)
        seen_linear = cv2.remap(depth, uv[:, 0:1], uv[:, 1:2], cv2.INTER_LINEAR, borderValue=0).ravel()
        seen_nearest = cv2.remap(depth, uv[:, 0:1], uv[:, 1:2], cv2.INTER_NEAREST, borderValue=0).ravel()
        # not across a depth edge: bilinear and nearest agree to 1 % of the depth
        smooth = (seen_nearest > 0) & (np.abs(seen_linear - seen_nearest) < 0.01 * seen_nearest)
        visible = smooth & (seen_linear > p_cam[:, 2] - 0.01)
        assert visible.mean() > 0.3, visible.mean()  # steps of up to 25 cm leave a third in view
        err = np.abs(seen_linear[visible] - p_cam[visible, 2])
        # 0.5 mm depth rounding in both frames, plus bilinear interpolation of curved surfaces
        assert np.median(err) < 0.0005 and np.percentile(err, 90) < 0.0015, (i, np.median(err), np.percentile(err, 90))


def _rendered_object_pixels(scene_file, frame_index):
    """(config, settled scene, T_world_cam, rendered frame, object pixels in canonical coordinates)
    of one frame, rendered in memory (no PNG)."""
    config = load_scene_config(scene_file)
    settled = prepare_scene(config)
    with SceneRenderer(settled.scene, settled.physics.T_world_obj, settled.physics.T_world_distractor,
                       settled.intrinsics) as renderer:
        T = settled.T_world_cam[frame_index]
        frame = renderer.render(T)
    T_cam_world = invert_transform(T)
    objects = {o.inst_id: o for o in settled.scene.objects}
    pixels = object_pixels_canonical(frame.depth_m, frame.inst_ids, settled.intrinsics.K,
                                     {i: T_cam_world @ settled.physics.T_world_obj[i] for i in objects},
                                     {i: o.scale_m for i, o in objects.items()})
    return config, settled, T, frame, pixels


def test_exact_nocs_in_memory_is_within_one_step_and_unbiased(scene_file):
    # Against the float depth of the renderer (before any PNG), the stored coord values differ
    # from 255 * NOCS by at most one step (dither + rounding), with zero mean.
    config, settled, T, frame, pixels = _rendered_object_pixels(scene_file, 2)
    coord, _, _ = frame_ground_truth(settled, frame, T, config.render.handle_min_pixels, np.random.default_rng(5))
    exact = np.clip(pixels.canonical + 0.5, 0, 1) * 255
    exact[:, 2] = 255 - exact[:, 2]
    stored = coord[pixels.rows, pixels.cols].astype(np.float64)
    diff = stored - exact
    assert np.all(np.abs(diff) <= 1.0 + 1e-9)
    assert np.all(np.abs(diff.mean(axis=0)) < 0.01)  # zero-mean to ~1/sqrt(N) of a step
    assert np.all(np.abs(pixels.canonical) <= 0.5 + 1e-6)  # every object pixel lies in its unit box


def test_object_pixels_come_in_one_block_per_instance_in_raster_order(scene_file):
    _, _, _, frame, pixels = _rendered_object_pixels(scene_file, 1)
    assert pixels.visible_ids() == sorted(set(np.unique(frame.inst_ids).tolist()) - {255})
    end = 0
    for inst_id in pixels.visible_ids():
        start, end_k = pixels.blocks[inst_id]
        assert start == end  # blocks tile the pixel list in ascending id order
        end = end_k
        rows, cols = np.nonzero(frame.inst_ids == inst_id)  # raster order
        assert np.array_equal(pixels.rows[start:end], rows) and np.array_equal(pixels.cols[start:end], cols)
        assert np.all(pixels.inst_ids[start:end] == inst_id)
        assert pixels.canonical_of(inst_id).shape == (end - start, 3)
    assert end == pixels.canonical.shape[0]


def test_renderer_reads_back_what_pyrender_reads_back(scene_file):
    # The renderer reads the framebuffer itself (no resolve blits, vectorised depth): the same
    # depth bit for bit, the same ids and colour; its colour-only view is the full view's colour.
    config = load_scene_config(scene_file)
    settled = prepare_scene(config)
    with SceneRenderer(settled.scene, settled.physics.T_world_obj, settled.physics.T_world_distractor,
                       settled.intrinsics, blur_sigma_px=0.0) as renderer:
        T = settled.T_world_cam[3]
        frame = renderer.render(T)
        rgba, depth = renderer._renderer.render(renderer._scene, flags=import_pyrender().RenderFlags.RGBA)
        color_only = renderer.render_color(T)
    assert frame.depth_m.dtype == np.float32 and np.array_equal(frame.depth_m, depth)
    assert np.array_equal(frame.inst_ids, rgba[..., 3]) and np.array_equal(frame.color_rgb, rgba[..., :3])
    assert np.array_equal(color_only, frame.color_rgb)
    assert len(set(np.unique(frame.inst_ids).tolist()) - {255}) >= 2  # objects in view, not only the table


def test_same_seed_same_bytes_and_another_seed_differs(scene_file, tmp_path):
    config = load_scene_config(scene_file).replace(frames=2)

    def digest(path):
        return {p.relative_to(path).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(path.rglob("*")) if p.is_file()}  # with the models under obj_models/

    a = digest(generate_sequence(config, tmp_path / "a").out_dir)
    b = digest(generate_sequence(config, tmp_path / "b").out_dir)
    c = digest(generate_sequence(config.replace(seed=12), tmp_path / "c").out_dir)
    assert a == b
    assert a["0000_color.png"] != c["0000_color.png"] and a["objects.json"] != c["objects.json"]


def test_settled_objects_rest_on_the_table_without_interpenetrating(scene_file):
    settled = prepare_scene(load_scene_config(scene_file))
    for obj in settled.scene.objects:
        v = obj.scale_m * np.asarray(obj.asset.mesh.vertices)
        world = transform_points(settled.physics.T_world_obj[obj.inst_id], v)
        assert abs(world[:, 2].min()) < 0.002, obj.asset.model_name  # objects placed apart rest on the table
    assert settled.physics.settled and settled.physics.max_penetration_m < 0.001


@pytest.mark.parametrize("toml, named", [
    ("[objects]\ncategories = ['teapot']", "teapot"),
    ("[[object]]\ncategory = 'mug'\nmesh = 'missing.obj'", "missing.obj"),
    ("[[object]]\ncategory = 'mug'\nmesh = 'broken.obj'", "broken.obj"),
    ("[objects]\ncounts = 3", "objects.counts"),
    ("frames = 'many'", "frames"),
])
def test_bad_input_is_one_line_exit_2_and_leaves_no_folder(tmp_path, capsys, toml, named):
    (tmp_path / "broken.obj").write_text("v 0 0 0\nv 1 x 0\nf 1 2 3 garbage\n")
    scene = tmp_path / "scene.toml"
    scene.write_text("frames = 2\n" + toml if not toml.startswith("frames") else toml)
    out = tmp_path / "seq"
    code = mvrope_main(["generate", "--out", str(out), "--scene", str(scene), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert named in err and len(err.splitlines()) == 1
    assert not out.exists()
    assert not any(p.name.startswith(".seq") for p in tmp_path.iterdir())


def test_cli_generate_writes_a_sequence_and_a_summary(tmp_path, capsys, scene_file):
    out = tmp_path / "seq"
    assert mvrope_main(["generate", "--out", str(out), "--scene", str(scene_file), "--frames", "2",
                        "--seed", "3", "--no-progress"]) == 0
    assert "2 frames" in capsys.readouterr().out
    meta = json.loads((out / "sequence.json").read_text())
    assert meta["seed"] == 3 and len(meta["timestamps"]) == 2
    # an existing folder is not overwritten without --overwrite
    assert mvrope_main(["generate", "--out", str(out), "--scene", str(scene_file), "--frames", "2",
                        "--no-progress"]) == 2
