"""CAMERA-style training set (``mvrope dataset make --kind camera``): read back with the NOCS
loader's semantics (hughw19/NOCS_CVPR2019 dataset.py, written here in our own code) and checked
against the geometry it came from; splits, resume, determinism and bad input."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from mvrope.cli import main as mvrope_main
from mvrope.types import CATEGORY_IDS
from scenes.domain_randomization import DomainRandomization
from training.camera_dataset import make_camera_dataset, split_scene_counts
from training.camera_layout import NOCS_SYNSETS, SPLITS, VIEW_FILES

SMALL = dict(width=160, height=120, split_fractions=(0.34, 0.33, 0.33), workers=1, shard_size=1)
"""Small frames (H != W, the principal point jittered off centre), one scene per split, one scene a shard."""
COORD_STEP = 1.0 / 255.0
"""One 8-bit step of the coord map: the dithered rounding errs by up to one step."""
DEPTH_ROUNDING_M = 0.5e-3
"""Depth PNGs hold whole millimetres: z errs by up to half of one."""
RAY_LENGTH_OVER_Z = 1.5
"""|(x/z, y/z, 1)| bound for these fields of view: how much a z error moves the 3D point."""
BBOX_TOLERANCE = 1e-6


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("camera") / "data"
    make_camera_dataset(out, 30, seed=3, **SMALL)
    return out


def _views(root: Path):
    for split in SPLITS:
        for scene in sorted((root / split).iterdir()):
            for v in range(10):
                yield split, scene, scene / f"{v:04d}"


def _read_meta(path: Path) -> list[list[str]]:
    # the NOCS loader's parsing: line[:-1].split(' '), so every line ends in a newline
    text = path.read_text()
    assert text.endswith("\n")
    return [line[:-1].split(" ") for line in text.splitlines(keepends=True)]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_has_every_file_the_nocs_loader_reads(dataset):
    manifest = json.loads((dataset / "manifest.json").read_text())
    assert manifest["seed"] == 3 and manifest["kind"] == "camera"
    for split in SPLITS:
        scenes = sorted(p.name for p in (dataset / split).iterdir())
        assert scenes == [f"{i:05d}" for i in range(manifest["splits"][split]["scenes"])] == ["00000"]
        for v in range(10):
            for name in VIEW_FILES:
                assert (dataset / split / "00000" / f"{v:04d}_{name}").is_file()
    color = cv2.imread(str(dataset / "train/00000/0000_color.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(dataset / "train/00000/0000_depth.png"), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(dataset / "train/00000/0000_mask.png"), cv2.IMREAD_UNCHANGED)
    assert color.shape == (120, 160, 3) and color.dtype == np.uint8
    assert depth.shape == (120, 160) and depth.dtype == np.uint16
    assert mask.shape == (120, 160) and mask.dtype == np.uint8


def test_meta_mask_and_bbox_follow_the_nocs_loader(dataset):
    for split, scene, stem in _views(dataset):
        meta = _read_meta(Path(f"{stem}_meta.txt"))
        assert [int(w[0]) for w in meta] == list(range(1, len(meta) + 1))  # line i is instance i + 1
        mask = cv2.imread(f"{stem}_mask.png")[:, :, 2]  # as the loader reads it
        ids = sorted(np.unique(mask).tolist())
        assert ids[-1] == 255 and len(ids) < 20  # the loader's asserts
        gt = pickle.loads(Path(f"{stem}_gt.pkl").read_bytes())
        assert ids[:-1] == gt["inst_ids"].tolist()
        for k, inst_id in enumerate(gt["inst_ids"].tolist()):
            inst, class_id, synset, model_name = meta[inst_id - 1]
            category = next(c for c, s in NOCS_SYNSETS.items() if s == synset)
            assert int(class_id) == CATEGORY_IDS[category] == gt["gt_class_ids"][k]
            assert model_name.startswith(category)
            bbox = np.loadtxt(dataset / "obj_models" / split / synset / model_name / "bbox.txt")
            np.testing.assert_allclose(bbox[0] - bbox[1], gt["gt_scales"][k], atol=BBOX_TOLERANCE)
            assert abs(np.linalg.norm(bbox[0] - bbox[1]) - 1.0) < BBOX_TOLERANCE


def test_model_obj_is_canonical_with_the_bbox_of_bbox_txt(dataset):
    for bbox_path in sorted((dataset / "obj_models").rglob("bbox.txt")):
        bbox = np.loadtxt(bbox_path)
        lines = (bbox_path.parent / "model.obj").read_text().splitlines()
        v = np.array([[float(x) for x in line.split()[1:]] for line in lines if line.startswith("v ")])
        assert any(line.startswith("f ") for line in lines)
        np.testing.assert_allclose(v.max(0), bbox[0], atol=1e-6)
        np.testing.assert_allclose(v.min(0), bbox[1], atol=1e-6)
        np.testing.assert_allclose((bbox[0] + bbox[1]) / 2, 0.0, atol=1e-6)


def test_coord_map_agrees_with_depth_intrinsics_and_gt_pose(dataset):
    checked = 0
    for _, _, stem in _views(dataset):
        gt = pickle.loads(Path(f"{stem}_gt.pkl").read_bytes())
        mask = cv2.imread(f"{stem}_mask.png", cv2.IMREAD_UNCHANGED)
        depth_m = cv2.imread(f"{stem}_depth.png", cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000.0
        coord = cv2.imread(f"{stem}_coord.png")[:, :, ::-1].astype(np.float64) / 255.0
        coord[..., 2] = 1.0 - coord[..., 2]  # the loader's flip of B
        K = gt["K"]
        for k, inst_id in enumerate(gt["inst_ids"].tolist()):
            rows, cols = np.nonzero((mask == inst_id) & (depth_m > 0))
            z = depth_m[rows, cols]
            p_cam = np.stack([(cols - K[0, 2]) / K[0, 0] * z, (rows - K[1, 2]) / K[1, 1] * z, z], axis=1)
            sRT = gt["gt_RTs"][k]
            scale = np.linalg.norm(sRT[:3, 0])
            canonical = (p_cam - sRT[:3, 3]) @ sRT[:3, :3] / scale**2  # (sR)^-1 = R^T / s
            error = np.abs(canonical - (coord[rows, cols] - 0.5))
            tolerance = COORD_STEP + DEPTH_ROUNDING_M * RAY_LENGTH_OVER_Z / scale + 1e-6
            assert error.max() <= tolerance, (stem, inst_id, error.max(), tolerance)
            checked += len(rows)
    assert checked > 10_000


def test_intrinsics_are_jittered_per_view(dataset):
    Ks = [pickle.loads(Path(f"{stem}_gt.pkl").read_bytes())["K"] for _, _, stem in _views(dataset)]
    fx, fy, cx = (np.array([K[i, j] for K in Ks]) for i, j in ((0, 0), (1, 1), (0, 2)))
    assert np.ptp(fx) > 1.0 and np.ptp(cx) > 1.0 and np.any(np.abs(fx - fy) > 0.1)


def test_splits_share_no_object_model(dataset):
    names = {s: {w[3] for scene in (dataset / s).iterdir() for m in scene.glob("*_meta.txt") for w in _read_meta(m)}
             for s in SPLITS}
    assert names["train"] and names["val"] and names["test"]
    assert not names["train"] & names["val"] and not names["train"] & names["test"] and not names["val"] & names["test"]
    for s in SPLITS:
        assert {p.name for p in (dataset / "obj_models" / s).glob("*/*")} == names[s]


def test_resume_remakes_a_deleted_scene_byte_for_byte(dataset, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(dataset, copy)
    shutil.rmtree(copy / "val" / "00000")
    summary = make_camera_dataset(copy, 30, seed=3, **SMALL)
    assert summary.images_made == 10 and summary.scenes_skipped == 2
    assert _files(copy) == _files(dataset)
    again = make_camera_dataset(copy, 30, seed=3, **SMALL)
    assert again.images_made == 0


def test_same_seed_same_bytes_in_one_or_two_processes(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    args = dict(width=96, height=64, split_fractions=(1.0, 0.0, 0.0), views_per_scene=2, shard_size=1)
    make_camera_dataset(one, 4, seed=11, workers=1, **args)
    make_camera_dataset(two, 4, seed=11, workers=2, **args)
    assert _files(one) == _files(two)
    other = tmp_path / "other"
    make_camera_dataset(other, 4, seed=12, workers=1, **args)
    assert _files(other)["train/00000/0000_color.png"] != _files(one)["train/00000/0000_color.png"]


def test_split_counts_round_to_whole_scenes():
    assert split_scene_counts(100, (0.9, 0.05, 0.05)) == {"train": 90, "val": 5, "test": 5}
    assert split_scene_counts(2, (0.9, 0.05, 0.05)) == {"train": 2, "val": 0, "test": 0}
    assert split_scene_counts(3, (0.34, 0.33, 0.33)) == {"train": 1, "val": 1, "test": 1}


def test_background_images_fill_where_nothing_is_hit(tmp_path):
    folder = tmp_path / "bg"
    folder.mkdir()
    cv2.imwrite(str(folder / "magenta.png"), np.full((50, 70, 3), (255, 0, 255), np.uint8))  # BGR
    out = tmp_path / "data"
    bare = DomainRandomization(table_visible_fraction=0.0, floor_visible_fraction=0.0)
    make_camera_dataset(out, 2, seed=0, backgrounds_dir=folder, views_per_scene=2, randomization=bare,
                        width=96, height=64, split_fractions=(1.0, 0.0, 0.0), workers=1)
    depth = cv2.imread(str(out / "train/00000/0000_depth.png"), cv2.IMREAD_UNCHANGED)
    color = cv2.imread(str(out / "train/00000/0000_color.png"))[:, :, ::-1]
    empty = cv2.erode((depth == 0).astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert empty.sum() > 100
    assert np.abs(color[empty].astype(int) - [255, 0, 255]).max() <= 2


def _cli(argv, capsys):
    code = mvrope_main(argv)
    return code, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("extra, message", [
    (["--kind", "sequences"], "--kind"),
    (["--images", "0"], "--images"),
    (["--views-per-scene", "11"], "--views-per-scene"),
    (["--split", "0.5,0.5"], "--split"),
    (["--format", "yolo"], "--format: expected one of nocs, coco, bop"),
    (["--format", "bop", "--frames", "3"], "--frames is for --kind sequences"),
    (["--stereo"], "--stereo is for --kind sequences"),
])
def test_bad_arguments_give_one_line_and_exit_2_without_output(tmp_path, capsys, extra, message):
    out = tmp_path / "data"
    argv = ["dataset", "make", "--out", str(out), "--images", "10", "--no-progress"]
    code, err = _cli(argv + extra, capsys)
    assert code == 2 and len(err) == 1 and message in err[0]
    assert not out.exists()


def test_bad_background_folders_give_one_line_and_exit_2_without_output(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("no images here")
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    cv2.imwrite(str(corrupt / "good.png"), np.zeros((8, 8, 3), np.uint8))
    (corrupt / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    for folder, named in ((empty, "empty"), (corrupt, "broken.jpg"), (tmp_path / "missing", "missing")):
        out = tmp_path / f"data_{folder.name}"
        code, err = _cli(["dataset", "make", "--out", str(out), "--images", "10", "--backgrounds", str(folder),
                          "--no-progress"], capsys)
        assert code == 2 and len(err) == 1 and named in err[0]
        assert not out.exists()


def test_other_arguments_on_an_existing_data_set_are_refused(dataset, capsys):
    code, err = _cli(["dataset", "make", "--out", str(dataset), "--images", "30", "--seed", "4", "--no-progress"],
                     capsys)
    assert code == 2 and len(err) == 1 and "other arguments" in err[0]


def test_cli_makes_full_size_images(tmp_path, capsys):
    out = tmp_path / "data"
    assert mvrope_main(["dataset", "make", "--kind", "camera", "--out", str(out), "--images", "2",
                        "--views-per-scene", "1", "--seed", "5", "--no-progress"]) == 0
    assert "2 images" in capsys.readouterr().out
    color = cv2.imread(str(out / "train/00000/0000_color.png"))
    assert color.shape == (480, 640, 3)


def test_a_data_set_made_before_shards_is_resumed_by_adopting_its_complete_scene_folders(dataset, tmp_path):
    import shutil

    old = tmp_path / "old"
    shutil.copytree(dataset, old)
    shutil.rmtree(old / "shards")  # as the data sets made before shards were: no records,
    manifest = json.loads((old / "manifest.json").read_text())
    del manifest["shard_size"]  # and no shard_size in the manifest
    (old / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    shutil.rmtree(old / "test" / "00000")  # one scene still to make
    summary = make_camera_dataset(old, 30, seed=3, **SMALL)
    assert summary.images_made == 10 and summary.scenes_skipped == 2
    files = _files(old)
    assert {k: v for k, v in files.items() if k != "manifest.json"} == \
        {k: v for k, v in _files(dataset).items() if k != "manifest.json"}


def test_scenes_on_the_command_line_are_scene_folders_of_the_views_asked_for(tmp_path):
    from mvrope.cli import main as mvrope_main

    out = tmp_path / "cli"
    assert mvrope_main(["dataset", "make", "--kind", "camera", "--out", str(out), "--scenes", "2",
                        "--views-per-scene", "1", "--split", "1,0,0", "--workers", "1", "--no-progress"]) == 0
    assert sorted(p.name for p in (out / "train").iterdir()) == ["00000", "00001"]
    assert json.loads((out / "manifest.json").read_text())["splits"]["train"]["images"] == 2
    assert mvrope_main(["dataset", "make", "--kind", "camera", "--out", str(out), "--scenes", "2", "--images", "2",
                        "--no-progress"]) == 2  # one or the other


FORMAT_ARGS = dict(width=96, height=72, views_per_scene=2, split_fractions=(0.5, 0.25, 0.25),
                   models_per_category=(2, 1, 1), shard_size=2)
"""Four scene folders of two 96 x 72 views (train 0, train 1, val 0, test 0) in two shards, the
second across the val/test boundary; a train pool of two models a category, so that models recur."""
FORMAT_IMAGES, FORMAT_SEED = 8, 5
EDGE_PX = 1
"""The rasterisers (pyrender's, the silhouette's fillConvexPoly) may differ on edge pixels."""
POSE_ATOL = 1e-9
"""gt.pkl holds s R and t as float64, BOP R and 1000 t: a division by s and a product apart."""
PLY_RTOL = 1e-6
"""The PLY's vertices: "property float" (float32, as trimesh reads them), six decimals of a mm."""


@pytest.fixture(scope="module")
def coco_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("camera-coco") / "data"
    make_camera_dataset(out, FORMAT_IMAGES, seed=FORMAT_SEED, workers=1, fmt="coco", **FORMAT_ARGS)
    return out


@pytest.fixture(scope="module")
def bop_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("camera-bop") / "data"
    make_camera_dataset(out, FORMAT_IMAGES, seed=FORMAT_SEED, workers=1, fmt="bop", **FORMAT_ARGS)
    return out


def _meta_rows(stem: Path) -> dict[int, tuple[int, str]]:
    return {int(w[0]): (int(w[1]), w[3]) for w in _read_meta(Path(f"{stem}_meta.txt"))}


def test_coco_file_of_each_split_reads_back_with_pycocotools_to_the_instance_masks(coco_dataset):
    from pycocotools.coco import COCO

    root, number, n_annotations = coco_dataset, 0, 0
    for split in SPLITS:
        coco = COCO(str(root / "coco" / f"instances_{split}.json"))
        assert {c["name"]: c["id"] for c in coco.loadCats(coco.getCatIds())} == CATEGORY_IDS
        n_images = 0
        for scene in sorted((root / split).iterdir()):
            for v in range(FORMAT_ARGS["views_per_scene"]):
                stem = scene / f"{v:04d}"
                image_id = number * 100 + v + 1  # scene folders numbered over train, val, test
                image = coco.loadImgs(image_id)[0]
                mask = cv2.imread(f"{stem}_mask.png", cv2.IMREAD_UNCHANGED)
                assert image["file_name"] == f"{split}/{scene.name}/{v:04d}_color.png"
                assert (root / image["file_name"]).is_file() and (image["height"], image["width"]) == mask.shape
                anns = {a["id"] - image_id * 256: a for a in coco.loadAnns(coco.getAnnIds(imgIds=image_id))}
                visible = {i: c for i, (c, _) in _meta_rows(stem).items() if c > 0 and (mask == i).any()}
                gt = pickle.loads(Path(f"{stem}_gt.pkl").read_bytes())
                assert set(anns) == set(visible) == set(gt["inst_ids"].tolist()) and anns
                for inst_id, ann in anns.items():
                    truth = mask == inst_id
                    assert np.array_equal(coco.annToMask(ann).astype(bool), truth)  # the RLE decodes exactly
                    rows, cols = np.nonzero(truth)
                    assert ann["bbox"] == [cols.min(), rows.min(), cols.max() - cols.min() + 1,
                                           rows.max() - rows.min() + 1]
                    assert (ann["category_id"], ann["area"], ann["iscrowd"]) == (visible[inst_id], truth.sum(), 0)
                n_images += 1
                n_annotations += len(anns)
            number += 1
        assert len(coco.imgs) == n_images == FORMAT_ARGS["views_per_scene"] * (2 if split == "train" else 1)
    assert n_annotations > 8


def _projection_agrees(vertices_mm, R, t, K, full, visib) -> bool:
    """The pose and K put the model where its masks are: the visible pixels lie in the silhouette,
    every vertex in the image projects into it, and it lies in the vertices' projected hull (EDGE_PX)."""
    grow = np.ones((2 * EDGE_PX + 1,) * 2, np.uint8)
    grown = cv2.dilate(full.astype(np.uint8), grow) > 0
    p = vertices_mm @ R.T + t
    uv = np.rint(p[:, :2] / p[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < full.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < full.shape[0])
    hull = np.zeros(full.shape, np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(uv.astype(np.int32)), 1)
    return bool(np.all(grown[visib]) and np.all(grown[uv[inside, 1], uv[inside, 0]])
                and np.all(cv2.dilate(hull, grow)[full] > 0))


def test_bop_poses_and_each_views_own_K_are_those_of_gt_pkl_and_project_the_models_onto_their_masks(bop_dataset):
    import trimesh

    from mvrope.types import CATEGORIES, SYMMETRIC_CATEGORIES

    root = bop_dataset
    infos = json.loads((root / "bop/models/models_info.json").read_text())
    obj_ids, scenes_of = {}, {}
    for split in SPLITS:
        for scene in sorted((root / split).iterdir()):
            folder = root / "bop" / split / f"{int(scene.name):06d}"
            cameras, gts, gt_infos = (json.loads((folder / f"{n}.json").read_text())
                                      for n in ("scene_camera", "scene_gt", "scene_gt_info"))
            assert sorted(cameras) == sorted(gts) == ["0", "1"]
            for v in range(FORMAT_ARGS["views_per_scene"]):
                stem = scene / f"{v:04d}"
                gt = pickle.loads(Path(f"{stem}_gt.pkl").read_bytes())
                K = np.array(cameras[str(v)]["cam_K"]).reshape(3, 3)
                assert np.array_equal(K, gt["K"]) and cameras[str(v)]["depth_scale"] == 1.0  # the view's own K
                for name, src in (("rgb", "color"), ("depth", "depth")):
                    assert (folder / f"{name}/{v:06d}.png").read_bytes() == Path(f"{stem}_{src}.png").read_bytes()
                mask = cv2.imread(f"{stem}_mask.png", cv2.IMREAD_UNCHANGED)
                meta, seen = _meta_rows(stem), set()
                for k, (g, info) in enumerate(zip(gts[str(v)], gt_infos[str(v)], strict=True)):
                    full = cv2.imread(str(folder / f"mask/{v:06d}_{k:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
                    visib = cv2.imread(str(folder / f"mask_visib/{v:06d}_{k:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
                    R, t, obj_id = np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"]), g["obj_id"]
                    assert obj_id // 100_000 == SPLITS.index(split) + 1
                    mesh = trimesh.load(root / f"bop/models/obj_{obj_id:06d}.ply", process=False)
                    assert _projection_agrees(mesh.vertices, R, t, K, full, visib)
                    assert (info["px_count_all"], info["px_count_visib"]) == (full.sum(), visib.sum())
                    size = mesh.vertices.max(0) - mesh.vertices.min(0)
                    model = infos[str(obj_id)]
                    assert np.allclose([model["size_x"], model["size_y"], model["size_z"]], size, rtol=PLY_RTOL)
                    assert size.max() * (1 - PLY_RTOL) <= model["diameter"] <= np.linalg.norm(size) * (1 + PLY_RTOL)
                    category = CATEGORIES[obj_id // 10_000 % 10 - 1]
                    assert ("symmetries_continuous" in model) == (category in SYMMETRIC_CATEGORIES)
                    if not visib.any():  # in the image but hidden: no instance to compare with
                        continue
                    (inst_id,) = np.unique(mask[visib]).tolist()
                    assert np.array_equal(visib, mask == inst_id)
                    class_id, model_name = meta[inst_id]
                    assert CATEGORY_IDS[category] == class_id and model_name.startswith(category)
                    assert obj_ids.setdefault((split, model_name), obj_id) == obj_id  # one model, one id
                    scenes_of.setdefault(obj_id, set()).add(f"{split}/{scene.name}")
                    j = gt["inst_ids"].tolist().index(inst_id)
                    sRT = gt["gt_RTs"][j]
                    s = np.linalg.norm(sRT[:3, 0])
                    assert np.allclose(R, sRT[:3, :3] / s, atol=POSE_ATOL)
                    assert np.allclose(t, 1000 * sRT[:3, 3], atol=1000 * POSE_ATOL)
                    assert np.allclose(size, 1000 * s * gt["gt_scales"][j], rtol=PLY_RTOL)  # the metric box, mm
                    seen.add(inst_id)
                assert seen == set(gt["inst_ids"].tolist())  # every visible instance is in scene_gt
    assert len(set(obj_ids.values())) == len(obj_ids)  # other models, other ids
    assert any(len(s) > 1 for s in scenes_of.values())  # a model that recurs over scenes keeps its id
    assert {str(i) for i in scenes_of} <= set(infos) == {p.stem[4:] for p in (root / "bop/models").glob("obj_*.ply")}


@pytest.mark.parametrize("fmt", ["coco", "bop"])
def test_formats_are_the_same_bytes_from_two_workers_and_after_a_resume(fmt, request, tmp_path):
    reference = _files(request.getfixturevalue(f"{fmt}_dataset"))
    two = tmp_path / "two"
    make_camera_dataset(two, FORMAT_IMAGES, seed=FORMAT_SEED, workers=2, fmt=fmt, **FORMAT_ARGS)
    assert _files(two) == reference
    # only shard 1 (val 0, test 0) is made again; the merged files are merged again
    if fmt == "coco":  # shard 1's part of val, merged files missing or changed
        damaged, images = {"coco/shards/val/00001.json": None, "coco/instances_test.json": None,
                           "coco/instances_train.json": b"{}", "coco/.instances_val.json.x1.partial": b"cut"}, 4
    else:  # a mask and a shared model file (a val model) of shard 1, the merged models_info
        damaged, images = {"bop/val/000000/mask_visib/000000_000000.png": None, "bop/models/models_info.json": None,
                           sorted(p for p in reference if p.startswith("bop/models/obj_2"))[0]: b"ply\n",
                           "bop/models/.obj_110001.ply.x1.partial": b"cut"}, 4
    for rel, data in damaged.items():  # and a write cut short
        (two / rel).unlink() if data is None else (two / rel).write_bytes(data)
    summary = make_camera_dataset(two, FORMAT_IMAGES, seed=FORMAT_SEED, workers=1, fmt=fmt, **FORMAT_ARGS)
    assert summary.images_made == images and _files(two) == reference


@pytest.mark.parametrize("fmt, made", [
    ("coco", ["coco/instances_train.json", "coco/instances_val.json", "coco/instances_test.json"]),
    ("bop", ["bop/models/models_info.json", "bop/train/000000/scene_gt.json", "bop/train/000000/scene_camera.json"]),
])
def test_cli_makes_the_camera_kind_in_coco_and_bop(tmp_path, capsys, fmt, made):
    out = tmp_path / "data"
    assert mvrope_main(["dataset", "make", "--kind", "camera", "--format", fmt, "--out", str(out), "--scenes", "1",
                        "--views-per-scene", "1", "--split", "1,0,0", "--workers", "1", "--no-progress"]) == 0
    assert all((out / rel).is_file() for rel in made)
    assert json.loads((out / "manifest.json").read_text())["format"] == fmt
    assert mvrope_main(["dataset", "make", "--kind", "camera", "--out", str(out), "--scenes", "1",
                        "--views-per-scene", "1", "--split", "1,0,0", "--no-progress"]) == 2  # nocs: other arguments
    assert "other arguments" in capsys.readouterr().err


def test_a_pool_too_large_for_bop_object_ids_is_refused_before_anything_is_written(tmp_path):
    from mvrope.errors import ConfigError

    with pytest.raises(ConfigError, match="--format bop: object ids hold at most 9999"):
        make_camera_dataset(tmp_path / "data", 2, models_per_category=(10_000, 1, 1), fmt="bop")
    assert not (tmp_path / "data").exists()
