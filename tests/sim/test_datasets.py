"""Sharded data sets (issue 16): the same bytes from one process and from a pool, a resumed run
after SIGKILL of the parent or of a worker ends with exactly the uninterrupted data set, and
shards whose files changed are made again."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mvrope.cli import main as mvrope_main
from mvrope.errors import ConfigError, InputFileError
from sim.config import load_scene_config
from sim.datasets.sequences import make_sequence_dataset, scene_seed
from sim.datasets.shards import RECORD_DIR, plan_shards, shard_problem

SCENE = """
frames = 3
[objects]
count = [1, 2]
[camera]
width = 96
height = 72
hfov_deg = 60.0
"""
"""Three 96 x 72 frames of one or two objects: about a second a scene."""


@pytest.fixture
def scene(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(SCENE)
    return path


def tree(root: Path) -> dict[str, str]:
    """Every file under ``root``, hidden ones too (a stale temporary file must not survive), with its SHA-256."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def make_args(scene, out, scenes, workers):
    return ["dataset", "make", "--kind", "sequences", "--out", str(out), "--scenes", str(scenes), "--scene",
            str(scene), "--shard-size", "1", "--workers", str(workers), "--seed", "7", "--no-progress"]


def test_shards_and_seeds_are_a_function_of_the_arguments():
    assert [s.items for s in plan_shards(7, 3)] == [(0, 1, 2), (3, 4, 5), (6,)]
    assert scene_seed(7, 0) == scene_seed(7, 0) != scene_seed(7, 1) != scene_seed(8, 1)
    assert 0 <= scene_seed(7, 3) < 2 ** 31


def test_one_process_and_a_pool_make_the_same_bytes_and_a_rerun_keeps_them(tmp_path, scene):
    assert mvrope_main(make_args(scene, tmp_path / "one", 3, 1)) == 0
    assert mvrope_main(make_args(scene, tmp_path / "two", 3, 2)) == 0
    one = tree(tmp_path / "one")
    assert one == tree(tmp_path / "two")
    assert sorted(p for p in one if p.startswith("sequences/") and p.endswith("sequence.json")) == [
        f"sequences/{i:05d}/sequence.json" for i in range(3)]
    manifest = json.loads((tmp_path / "one" / "manifest.json").read_text())
    assert [s["scenes"][0]["seed"] for s in manifest["shards"]] == [scene_seed(7, i) for i in range(3)]
    for i in range(3):  # each sequence is the scene at its own seed
        assert json.loads((tmp_path / "one" / f"sequences/{i:05d}/sequence.json").read_text())["seed"] == scene_seed(7, i)
    umask = os.umask(0)
    os.umask(umask)
    for rel in ("manifest.json", "shards/00000.json", "sequences/00000/0000_color.png", "sequences/00000/sequence.json"):
        assert (tmp_path / "one" / rel).stat().st_mode & 0o777 == 0o666 & ~umask  # not tempfile's 0600
    assert (tmp_path / "one" / "sequences/00000").stat().st_mode & 0o777 == 0o777 & ~umask
    mtimes = {p: (tmp_path / "one" / p).stat().st_mtime_ns for p in one}
    assert mvrope_main(make_args(scene, tmp_path / "one", 3, 1)) == 0  # complete: nothing is made again
    assert {p: (tmp_path / "one" / p).stat().st_mtime_ns for p in one} == mtimes


def test_a_changed_or_missing_file_makes_its_shard_again(tmp_path, scene):
    out = tmp_path / "ds"
    assert mvrope_main(make_args(scene, out, 3, 1)) == 0
    reference = tree(out)
    (out / "sequences/00001/0001_color.png").write_bytes(b"not a png")
    (out / "sequences/00002/0000_mask.png").unlink()
    shards = plan_shards(3, 1)
    assert shard_problem(out, shards[0]) is None
    assert shard_problem(out, shards[1]) == "changed sequences/00001/0001_color.png"
    assert shard_problem(out, shards[2]) == "missing sequences/00002/0000_mask.png"
    assert mvrope_main(make_args(scene, out, 3, 1)) == 0
    assert tree(out) == reference


def test_other_arguments_on_an_existing_data_set_are_a_one_line_error(tmp_path, scene, capsys):
    out = tmp_path / "ds"
    assert mvrope_main(make_args(scene, out, 2, 1)) == 0
    assert mvrope_main(make_args(scene, out, 3, 1)) == 2
    err = capsys.readouterr().err.strip()
    assert "manifest.json: the folder holds a data set made with other arguments" in err and "\n" not in err
    with pytest.raises(ConfigError, match="--scenes must be a positive number"):
        make_sequence_dataset(tmp_path / "x", load_scene_config(scene), 0)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.txt").write_text("mine")
    with pytest.raises(InputFileError, match="not empty and has no manifest.json"):
        make_sequence_dataset(tmp_path / "full", load_scene_config(scene), 1)


def _start(scene, out, scenes):
    """The command in its own process group, so that SIGKILL of the group takes the parent and its
    workers at once (a machine that goes down)."""
    return subprocess.Popen([sys.executable, "-m", "mvrope.cli", *make_args(scene, out, scenes, 2)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True, text=True)


def _wait_for_records(out: Path, n: int, proc, timeout_s: float = 120.0) -> None:
    t0 = time.monotonic()
    while len(list((out / RECORD_DIR).glob("*.json"))) < n:
        assert proc.poll() is None, f"the run ended before it could be interrupted: {proc.communicate()}"
        assert time.monotonic() - t0 < timeout_s
        time.sleep(0.05)


def _workers(parent_pid: int) -> list[int]:
    """The pool's worker processes (spawned children running spawn_main; not the resource tracker)."""
    children = Path(f"/proc/{parent_pid}/task/{parent_pid}/children").read_text().split()
    return [int(c) for c in children if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes()]


N_SCENES = 8


@pytest.fixture
def reference(tmp_path, scene):
    out = tmp_path / "reference"
    assert mvrope_main(make_args(scene, out, N_SCENES, 1)) == 0
    return tree(out)


def test_sigkill_of_the_parent_and_its_workers_then_a_resumed_run_gives_the_uninterrupted_data_set(
        tmp_path, scene, reference):
    out = tmp_path / "killed"
    proc = _start(scene, out, N_SCENES)
    _wait_for_records(out, 2, proc)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list((out / RECORD_DIR).glob("*.json")))
    assert 2 <= done < N_SCENES  # interrupted with work left
    assert tree(out) != reference
    assert mvrope_main(make_args(scene, out, N_SCENES, 2)) == 0
    assert tree(out) == reference


def test_sigkill_of_a_worker_is_a_one_line_error_and_a_resumed_run_gives_the_uninterrupted_data_set(
        tmp_path, scene, reference):
    out = tmp_path / "worker-killed"
    proc = _start(scene, out, N_SCENES)
    _wait_for_records(out, 1, proc)
    workers = _workers(proc.pid)
    assert workers
    os.kill(workers[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    line = err.strip().splitlines()[-1]
    assert "a worker process died" in line and "run the same command again to resume" in line
    assert len(list((out / RECORD_DIR).glob("*.json"))) < N_SCENES
    assert mvrope_main(make_args(scene, out, N_SCENES, 2)) == 0
    assert tree(out) == reference


def test_a_local_ray_instance_makes_the_same_bytes_as_the_process_pool(tmp_path, scene):
    pytest.importorskip("ray", reason="Ray is the optional extra '.[ray]' (scripts/setup.sh --test installs it)")
    assert mvrope_main(make_args(scene, tmp_path / "pool", 3, 2)) == 0
    assert mvrope_main([*make_args(scene, tmp_path / "ray", 3, 1), "--ray", "auto"]) == 0
    assert tree(tmp_path / "ray") == tree(tmp_path / "pool")


def test_a_ray_address_nothing_answers_at_is_a_one_line_error_before_anything_is_written(tmp_path, scene, capsys):
    pytest.importorskip("ray", reason="Ray is the optional extra '.[ray]' (scripts/setup.sh --test installs it)")
    out = tmp_path / "ray"
    assert mvrope_main([*make_args(scene, out, 1, 1), "--ray", "127.0.0.1:1"]) == 2  # port 1: nothing listens
    err = capsys.readouterr().err.strip()
    assert err.endswith("--ray 127.0.0.1:1: no Ray cluster answers there (Connection refused)") and "\n" not in err
    assert not out.exists()


def test_coco_annotations_read_back_with_pycocotools_equal_the_instance_masks(tmp_path, scene):
    from pycocotools.coco import COCO

    from mvrope.io.sequence_folder import SequenceFolder
    from mvrope.types import BACKGROUND_ID

    out = tmp_path / "coco"
    assert mvrope_main([*make_args(scene, out, 3, 2), "--format", "coco"]) == 0
    coco = COCO(str(out / "coco" / "instances.json"))
    assert sorted(c["name"] for c in coco.loadCats(coco.getCatIds())) == sorted(
        ["bottle", "bowl", "camera", "can", "laptop", "mug"])
    n_images = n_instances = 0
    for scene_index in range(3):
        sequence = SequenceFolder(out / f"sequences/{scene_index:05d}", undistort=False)
        for i in range(len(sequence)):
            frame = sequence.frame(i)
            image_id = scene_index * 1_000_000 + i + 1
            image = coco.loadImgs(image_id)[0]
            assert (out / image["file_name"]).is_file() and (image["height"], image["width"]) == frame.mask.shape
            anns = {a["id"] - image_id * 256: a for a in coco.loadAnns(coco.getAnnIds(imgIds=image_id))}
            present = {inst.inst_id: inst.class_id for inst in frame.instances
                       if inst.inst_id != BACKGROUND_ID and (frame.mask == inst.inst_id).any()}
            assert set(anns) == set(present)
            for inst_id, ann in anns.items():
                truth = frame.mask == inst_id
                assert np.array_equal(coco.annToMask(ann).astype(bool), truth)  # RLE decodes to the mask exactly
                assert ann["category_id"] == present[inst_id] and ann["area"] == truth.sum()
                rows, cols = np.nonzero(truth)
                assert ann["bbox"] == [cols.min(), rows.min(), cols.max() - cols.min() + 1, rows.max() - rows.min() + 1]
            n_images += 1
            n_instances += len(anns)
    assert len(coco.imgs) == n_images == 9 and len(coco.anns) == n_instances > 0


def test_summary_counts_the_instances_and_draws_a_contact_sheet(tmp_path, scene):
    import cv2

    from mvrope.io.sequence_folder import SequenceFolder
    from mvrope.types import CATEGORIES

    out = tmp_path / "ds"
    assert mvrope_main(make_args(scene, out, 2, 1)) == 0
    assert mvrope_main(["dataset", "summary", str(out), "--no-progress"]) == 0
    figures = json.loads((out / "summary.json").read_text())
    expected, sizes = {}, {}
    for k in range(2):
        sequence = SequenceFolder(out / f"sequences/{k:05d}", undistort=False)
        for o in sequence.objects:
            sizes.setdefault(o["category"], []).append(100 * max(o["scale"]))
        for i in range(len(sequence)):
            frame = sequence.frame(i)
            for inst in frame.instances:
                if (frame.mask == inst.inst_id).any():
                    category = CATEGORIES[inst.class_id - 1]
                    expected[category] = expected.get(category, 0) + 1
    assert figures["images_read"] == 6
    assert figures["splits"]["sequences"]["instances_per_category"] == expected
    for category, p in figures["object_size_cm"].items():  # the metric box's largest side, from gt.pkl
        assert min(sizes[category]) * (1 - 1e-6) <= p["p5"] <= p["p50"] <= p["p95"] <= max(sizes[category]) * (1 + 1e-6)
        if len(set(sizes[category])) == 1:
            assert p["p50"] == pytest.approx(sizes[category][0], rel=1e-6)
    sheet = cv2.imread(str(out / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[1] == 4 * 480


def test_bop_copy_follows_the_toolkit_conventions_and_agrees_with_the_sequence(tmp_path, scene):
    # BOP's own conventions (docs/bop_datasets_format.md): models in mm, cam_R_m2c row-major and
    # cam_t_m2c in mm so that K (R x + t) projects a model point, mask = full silhouette, mask_visib
    # = visible pixels. Checked against the sequence's own ground truth.
    import cv2
    import trimesh

    from mvrope.io.sequence_folder import SequenceFolder

    out = tmp_path / "bop"
    assert mvrope_main([*make_args(scene, out, 2, 1), "--format", "bop"]) == 0
    infos = json.loads((out / "bop/models/models_info.json").read_text())
    for s in range(2):
        sequence = SequenceFolder(out / f"sequences/{s:05d}", undistort=False)
        folder = out / f"bop/train/{s:06d}"
        cameras = json.loads((folder / "scene_camera.json").read_text())
        gts = json.loads((folder / "scene_gt.json").read_text())
        gt_infos = json.loads((folder / "scene_gt_info.json").read_text())
        objects = {o["inst_id"]: o for o in sequence.objects}
        for inst_id, o in objects.items():  # models: the metric box in mm
            obj_id = s * 1000 + inst_id
            mesh = trimesh.load(out / f"bop/models/obj_{obj_id:06d}.ply", process=False)
            size = mesh.vertices.max(0) - mesh.vertices.min(0)
            assert np.allclose(size, 1000 * np.asarray(o["scale"]), rtol=1e-5)
            info = infos[str(obj_id)]
            assert np.allclose([info["size_x"], info["size_y"], info["size_z"]], size, rtol=1e-5)
            assert info["diameter"] <= np.linalg.norm(size) + 1e-6 and info["diameter"] >= size.max() - 1e-6
            assert ("symmetries_continuous" in info) == o["symmetric"]
        for i in range(len(sequence)):
            frame = sequence.frame(i)
            K = np.array(cameras[str(i)]["cam_K"]).reshape(3, 3)
            assert np.allclose(K, sequence.intrinsics.K) and cameras[str(i)]["depth_scale"] == 1.0
            assert (folder / f"rgb/{i:06d}.png").read_bytes() == (sequence.path / f"{i:04d}_color.png").read_bytes()
            assert (folder / f"depth/{i:06d}.png").read_bytes() == (sequence.path / f"{i:04d}_depth.png").read_bytes()
            for k, (gt, info) in enumerate(zip(gts[str(i)], gt_infos[str(i)])):
                inst_id = gt["obj_id"] - s * 1000
                R, t = np.array(gt["cam_R_m2c"]).reshape(3, 3), np.array(gt["cam_t_m2c"])
                T_truth = np.linalg.inv(frame.T_world_cam) @ np.array(objects[inst_id]["T_world_obj"])
                assert np.allclose(R, T_truth[:3, :3], atol=1e-9) and np.allclose(t, 1000 * T_truth[:3, 3], atol=1e-6)
                full = cv2.imread(str(folder / f"mask/{i:06d}_{k:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
                visib = cv2.imread(str(folder / f"mask_visib/{i:06d}_{k:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
                assert np.array_equal(visib, frame.mask == inst_id)
                # the rendered visible pixels lie in the silhouette (rasterisers differ on edge pixels: 1 px)
                grown = cv2.dilate(full.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                assert np.all(grown[visib])
                # every model vertex in front of the camera projects into the silhouette (1 px)
                mesh = trimesh.load(out / f"bop/models/obj_{gt['obj_id']:06d}.ply", process=False)
                p = mesh.vertices @ R.T + t
                uv = np.rint(p[:, :2] / p[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]).astype(int)
                inside = (uv[:, 0] >= 0) & (uv[:, 0] < full.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < full.shape[0])
                assert np.all(grown[uv[inside, 1], uv[inside, 0]])
                # and the silhouette lies in the convex hull of the projected vertices (1 px): not too big
                hull = np.zeros(full.shape, np.uint8)
                cv2.fillConvexPoly(hull, cv2.convexHull(uv.astype(np.int32)), 1)
                assert np.all(cv2.dilate(hull, np.ones((3, 3), np.uint8))[full] > 0)
                assert info["px_count_all"] == full.sum() and info["px_count_visib"] == visib.sum()
                assert info["visib_fract"] == pytest.approx(visib.sum() / full.sum())


def test_coco_annotations_leave_out_distractors_and_instances_not_in_the_mask():
    from sim.datasets.coco import frame_annotations

    mask = np.full((6, 8), 255, np.uint8)
    mask[1:3, 2:5] = 1  # a distractor (class 0), as CAMERA's meta files mark them
    mask[4, 6] = 2
    annotations = frame_annotations(mask, [(1, 0), (2, 3), (3, 5)], image_id=7)  # 3: listed, not in view
    assert [(a["id"], a["category_id"], a["area"], a["bbox"]) for a in annotations] == [(7 * 256 + 2, 3, 1.0,
                                                                                         [6.0, 4.0, 1.0, 1.0])]


def test_an_unreadable_shard_part_is_a_one_line_error_naming_it(tmp_path):
    from sim.datasets import bop
    from sim.datasets.coco import fragment_path, merge_fragments

    for rel, merge in ((fragment_path(0, "val"), lambda: merge_fragments(tmp_path, [0], {}, "val")),
                       (bop.info_fragment_path(0), lambda: bop.merge_models_info(tmp_path, [0]))):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text('{"images": [')
        with pytest.raises(InputFileError, match="not a readable") as info:
            merge()
        assert rel in str(info.value) and "\n" not in str(info.value)
    (tmp_path / fragment_path(0, "val")).write_text("[]")
    with pytest.raises(InputFileError, match="not a COCO part"):
        merge_fragments(tmp_path, [0], {}, "val")
