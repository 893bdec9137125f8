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
