"""Issue 19: a generated sequence folder read as the NOCS authors' loader reads it
(hughw19/NOCS_CVPR2019 dataset.py: load_real_scenes, process_data; the reading is written here in
our own code) on a cluttered scene whose frames leave instances out of view, checked against
objects.json, the _gt.pkl and the geometry; the models under obj_models (a user mesh and
procedural ones); and the project's own readers on folders of the new and the old meta files.
With ``NOCS_DATASET_PY`` naming the release's dataset.py, its own process_data reads the folder too."""

from __future__ import annotations

import ast
import json
import os
import pickle
import shutil
import types
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from mvrope.io.mask_folder import MaskFolder
from mvrope.io.nocs_models import NOCS_SYNSETS
from mvrope.io.sequence_folder import MODEL_SUBSET, SequenceFolder
from sim.config import load_scene_config
from sim.generator import generate_sequence

# fx != fy, cx and cy off-centre, W != H; a narrow view of a crowded table, so that frames leave
# instances out of view below others in view (seed 8: frame 0 shows 1, 3, 4, 6, 7, 8 of 8)
SCENE_TOML = """
seed = 8
frames = 3
[objects]
count = [7, 8]
area_m = [0.8, 0.6]
min_gap_m = 0.005
[clutter]
count = [2, 3]
[[object]]
category = "can"
mesh = "my can.obj"
up = "+z"
size = 0.12
collision = "hull"
[camera]
width = 160
height = 120
fx = 220.0
fy = 215.6
cx = 83.5
cy = 57.25
trajectory = "orbit"
radius_m = 0.5
height_m = 0.35
sweep_deg = 20.0
"""
MODEL_TOL_M = 1e-4
"""The issue's bar: a model file's box matches objects.json to 0.1 mm (the files hold 9 decimals
of the NOCS frame and of metres, the OBJ 6: far inside it)."""
TEXT_TOL = 1e-6
"""Round-off of the model files' decimal text (9 decimals; the OBJ's 6)."""
COORD_STEP = 1.0 / 255.0
"""One 8-bit step of the coord map: the dithered rounding errs by up to one step."""
DEPTH_ROUNDING_M = 0.5e-3
"""Depth PNGs hold whole millimetres: z errs by up to half of one."""
RAY_LENGTH_OVER_Z = 1.5
"""|(x/z, y/z, 1)| bound for this field of view: how much a z error moves the 3D point."""


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """DIR/test/seq0: a sequence where the REAL loader of subset "test" looks for scene folders."""
    root = tmp_path_factory.mktemp("nocs_loader")
    scene = root / "scene"
    scene.mkdir()
    trimesh.creation.cylinder(radius=0.04, height=0.12, sections=32).export(str(scene / "my can.obj"))
    (scene / "scene.toml").write_text(SCENE_TOML)
    generate_sequence(load_scene_config(scene / "scene.toml"), root / "data" / "test" / "seq0")
    return root / "data"


@pytest.fixture(scope="module")
def seq(data_dir) -> Path:
    return data_dir / "test" / "seq0"


# ---- the NOCS loader's reading, in our own code --------------------------------------------

def nocs_meta_lines(path: Path) -> list[list[str]]:
    """The loader's parsing: ``line[:-1].split(' ')``, so every line must end in a newline."""
    text = path.read_text()
    assert text.endswith("\n"), path
    return [line[:-1].split(" ") for line in text.splitlines(keepends=True)]


def nocs_real_image_paths(dataset_dir: Path, subset: str) -> list[Path]:
    """load_real_scenes: every folder of DIR/train (subset train) or DIR/test, sorted; in each, the
    sorted ``*_color.png``, an image's path being its folder / the name's part before '_'."""
    folder = dataset_dir / ("train" if subset == "train" else "test")
    paths = []
    for scene in sorted(p for p in folder.glob("*") if p.is_dir()):
        for color in sorted(scene.glob("*_color.png")):
            paths.append(scene / color.name.split("_")[0])
    return paths


def nocs_scale_factors(lines: list[list[str]], obj_model_dir: Path, subset: str) -> np.ndarray:
    """process_data's per-line box: REAL lines (3 words) np.loadtxt of real_<subset>/<name>.txt
    over its norm; CAMERA lines (4 words) bbox.txt's first row minus its second."""
    out = np.zeros((len(lines), 3))
    for i, words in enumerate(lines):
        if len(words) == 3:
            extents = np.loadtxt(obj_model_dir / f"real_{subset}" / f"{words[2]}.txt")
            out[i] = extents / np.linalg.norm(extents)
        else:
            assert len(words) == 4
            bbox = np.loadtxt(obj_model_dir / subset / words[2] / words[3] / "bbox.txt")
            out[i] = bbox[0] - bbox[1]
    return out


def nocs_load_mask(image_path: Path, obj_model_dir: Path, subset: str):
    """load_mask + process_data: (masks (H, W, N), coords (H, W, N, 3), class_ids (N,), scales
    (N, 3), the instance ids in that order); instance k's scale is meta line inst_id - 1's."""
    lines = nocs_meta_lines(Path(f"{image_path}_meta.txt"))
    inst_dict = {int(w[0]): int(w[1]) for w in lines}
    mask = cv2.imread(f"{image_path}_mask.png")[:, :, 2].astype(np.int32)
    coord = cv2.imread(f"{image_path}_coord.png")[:, :, :3][:, :, (2, 1, 0)].astype(np.float32) / 255
    coord[:, :, 2] = 1 - coord[:, :, 2]
    ids = sorted(np.unique(mask).tolist())
    assert ids[-1] == 255 and len(ids) < 20  # the loader's asserts
    ids = ids[:-1]
    scale_factor = nocs_scale_factors(lines, obj_model_dir, subset)
    inst_dict = {i: c for i, c in inst_dict.items() if c != 0 and i in ids}
    masks, coords, class_ids, scales, order = [], [], [], [], []
    for inst_id in ids:
        if inst_id not in inst_dict:
            continue
        inst = mask == inst_id
        assert inst.sum() > 0
        masks.append(inst)
        coords.append(np.clip(coord * inst[..., None], 0, 1))
        class_ids.append(inst_dict[inst_id])
        scales.append(scale_factor[inst_id - 1])
        order.append(inst_id)
    return (np.stack(masks, -1), np.stack(coords, 2), np.array(class_ids), np.array(scales), order)


# ---- tests ------------------------------------------------------------------------------------

def _objects(seq: Path) -> dict[int, dict]:
    return {o["inst_id"]: o for o in json.loads((seq / "objects.json").read_text())}


def _gt(image_path: Path) -> dict:
    return pickle.loads(Path(f"{image_path}_gt.pkl").read_bytes())


def test_meta_lists_every_instance_in_order_in_every_frame(seq):
    objects = _objects(seq)
    assert sorted(objects) == list(range(1, len(objects) + 1))
    gaps = 0
    for image_path in nocs_real_image_paths(seq.parents[1], "test"):
        lines = nocs_meta_lines(Path(f"{image_path}_meta.txt"))
        assert [int(w[0]) for w in lines] == sorted(objects)  # line i - 1 is instance i
        assert [(int(w[1]), w[2]) for w in lines] == [(objects[i]["class_id"], objects[i]["model_name"])
                                                      for i in sorted(objects)]
        assert all(len(w) == 3 for w in lines)  # the REAL form, even for "my can.obj"
        in_view = _gt(image_path)["inst_ids"].tolist()
        gaps += in_view != list(range(1, len(in_view) + 1))
    assert gaps, "the scene must leave an instance out of view below one in view (the issue's case)"


def test_the_nocs_loader_gets_the_generators_masks_classes_scales_and_nocs(seq):
    objects = _objects(seq)
    intr = json.loads((seq / "sequence.json").read_text())["intrinsics"]
    paths = nocs_real_image_paths(seq.parents[1], "test")
    assert [p.name for p in paths] == ["0000", "0001", "0002"]
    checked = 0
    for image_path in paths:
        gt = _gt(image_path)
        masks, coords, class_ids, scales, order = nocs_load_mask(image_path, seq / "obj_models", MODEL_SUBSET)
        recorded = cv2.imread(f"{image_path}_mask.png", cv2.IMREAD_UNCHANGED)
        assert order == gt["inst_ids"].tolist() == sorted(set(np.unique(recorded).tolist()) - {255})
        assert class_ids.tolist() == gt["gt_class_ids"].tolist() == [objects[i]["class_id"] for i in order]
        np.testing.assert_allclose(scales, [objects[i]["nocs_scale"] for i in order], atol=TEXT_TOL)
        np.testing.assert_allclose(scales, gt["gt_scales"], atol=TEXT_TOL)
        depth_m = cv2.imread(f"{image_path}_depth_gt.png", cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000.0
        for k, inst_id in enumerate(order):
            assert np.array_equal(masks[..., k], recorded == inst_id)
            rows, cols = np.nonzero(masks[..., k] & (depth_m > 0))
            z = depth_m[rows, cols]
            p_cam = np.stack([(cols - intr["cx"]) / intr["fx"] * z, (rows - intr["cy"]) / intr["fy"] * z, z], 1)
            sRT = gt["gt_RTs"][k]
            s = np.cbrt(np.linalg.det(sRT[:3, :3]))
            canonical = (p_cam - sRT[:3, 3]) @ sRT[:3, :3] / s**2  # (sR)^-1 = R^T / s
            error = np.abs(canonical - (coords[rows, cols, k] - 0.5))
            tolerance = COORD_STEP + DEPTH_ROUNDING_M * RAY_LENGTH_OVER_Z / s + 1e-6
            assert error.max() <= tolerance, (image_path.name, inst_id, error.max(), tolerance)
            checked += len(rows)
    assert checked > 1000


def test_bbox_txt_and_real_extents_of_user_and_procedural_models_match_objects_json(seq):
    objects = _objects(seq)
    users = [o for o in objects.values() if o["parameters"].get("user_mesh")]
    assert [o["model_name"] for o in users] == ["can_user00_my_can"]
    assert len(users) < len(objects)  # procedural ones too
    models = seq / "obj_models"
    expected = set()
    for o in objects.values():
        folder = models / MODEL_SUBSET / NOCS_SYNSETS[o["category"]] / o["model_name"]
        real = models / f"real_{MODEL_SUBSET}" / o["model_name"]
        expected |= {folder / "bbox.txt", folder / "model.obj", Path(f"{real}.txt"), Path(f"{real}.obj")}
        # bbox.txt is in the NOCS frame (box diagonal 1, centred), as the release's
        bbox = np.loadtxt(folder / "bbox.txt")
        assert bbox.shape == (2, 3)
        np.testing.assert_allclose(bbox[0] - bbox[1], o["nocs_scale"], atol=TEXT_TOL)
        np.testing.assert_allclose((bbox[0] - bbox[1]) * o["scale_m"], o["scale"], atol=MODEL_TOL_M)
        np.testing.assert_allclose(bbox[0] + bbox[1], 0.0, atol=TEXT_TOL)
        assert abs(np.linalg.norm(bbox[0] - bbox[1]) - 1.0) < TEXT_TOL
        v = _obj_vertices(folder / "model.obj")
        np.testing.assert_allclose([v.max(0), v.min(0)], bbox, atol=TEXT_TOL)
        # real_test/<name>.txt: the metric extents, as the release's; its .obj the metric mesh
        np.testing.assert_allclose(np.loadtxt(f"{real}.txt"), o["scale"], atol=TEXT_TOL)
        v = _obj_vertices(Path(f"{real}.obj"))
        np.testing.assert_allclose(v.max(0) - v.min(0), o["scale"], atol=MODEL_TOL_M)
    assert {p for p in models.rglob("*") if p.is_file()} == expected


def _obj_vertices(path: Path) -> np.ndarray:
    lines = path.read_text().splitlines()
    assert any(line.startswith("f ") for line in lines)
    return np.array([[float(x) for x in line.split()[1:]] for line in lines if line.startswith("v ")])


def test_project_readers_give_the_instances_in_view_for_new_and_old_meta_files(seq, tmp_path):
    # old: meta files as the generator wrote them before issue 19, the instances in view only
    old = tmp_path / "old"
    shutil.copytree(seq, old)
    for meta in sorted(old.glob("*_meta.txt")):
        in_view = set(_gt(Path(str(meta)[:-len("_meta.txt")]))["inst_ids"].tolist())
        lines = [line for line in meta.read_text().splitlines(keepends=True) if int(line.split()[0]) in in_view]
        meta.write_text("".join(lines))
    for folder in (seq, old):
        reader, masks = SequenceFolder(folder), MaskFolder(folder, 3, (120, 160))
        for i in range(len(reader)):
            frame = reader.frame(i)
            in_view = _gt(folder / f"{i:04d}")["inst_ids"].tolist()
            assert [inst.inst_id for inst in frame.instances] == in_view
            assert all(inst.T_cam_obj_sim3 is not None for inst in frame.instances)
            _, labels = masks.load(i, (120, 160))
            assert [inst_id for inst_id, _ in labels] == in_view


def test_visible_only_meta_files_give_the_nocs_loader_wrong_boxes(seq):
    # why the issue exists: with the out-of-view lines dropped, line inst_id - 1 is another
    # instance's (or past the end of the file, an IndexError in the loader)
    gt = _gt(seq / "0000")
    in_view = gt["inst_ids"].tolist()
    lines = [w for w in nocs_meta_lines(seq / "0000_meta.txt") if int(w[0]) in in_view]
    factors = nocs_scale_factors(lines, seq / "obj_models", MODEL_SUBSET)
    wrong = [inst_id for k, inst_id in enumerate(in_view)
             if inst_id > len(factors) or not np.allclose(factors[inst_id - 1], gt["gt_scales"][k], atol=TEXT_TOL)]
    assert wrong and wrong != [i for i in in_view if i > len(factors)]  # some box is another instance's


NOCS_DATASET_PY = os.environ.get("NOCS_DATASET_PY")


@pytest.mark.skipif(not (NOCS_DATASET_PY and os.path.isfile(NOCS_DATASET_PY)),
                    reason="set NOCS_DATASET_PY to the official NOCS dataset.py")
def test_the_official_process_data_reads_the_folder_as_our_reading_does(seq):
    # the release's NOCSDataset.process_data, loaded from the user's copy of dataset.py (numpy and
    # os only; the rest of the file imports TensorFlow-era packages)
    tree = ast.parse(Path(NOCS_DATASET_PY).read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "NOCSDataset")
    fn = next(n for n in cls.body if isinstance(n, ast.FunctionDef) and n.name == "process_data")
    env = {"np": np, "os": os}
    exec(compile(ast.Module(body=[fn], type_ignores=[]), NOCS_DATASET_PY, "exec"), env)
    official = types.SimpleNamespace(subset=MODEL_SUBSET,
                                     config=types.SimpleNamespace(OBJ_MODEL_DIR=str(seq / "obj_models")))
    for image_path in nocs_real_image_paths(seq.parents[1], "test"):
        inst_dict = {int(w[0]): int(w[1]) for w in nocs_meta_lines(Path(f"{image_path}_meta.txt"))}
        mask_im = cv2.imread(f"{image_path}_mask.png")[:, :, 2]
        coord_map = cv2.imread(f"{image_path}_coord.png")[:, :, :3][:, :, (2, 1, 0)]
        masks, coords, class_ids, scales = env["process_data"](official, mask_im, coord_map, inst_dict,
                                                               f"{image_path}_meta.txt")
        ours = nocs_load_mask(image_path, seq / "obj_models", MODEL_SUBSET)
        gt = _gt(image_path)
        assert np.array_equal(masks, ours[0]) and np.array_equal(class_ids, gt["gt_class_ids"])
        np.testing.assert_allclose(coords, ours[1], atol=1e-7)
        np.testing.assert_allclose(scales, gt["gt_scales"], atol=TEXT_TOL)
