"""The on-disk layout of a CAMERA-style NOCS training set (what ``mvrope dataset make --kind camera``
writes), laid out as the NOCS CAMERA release so that the NOCS authors' loader reads it unchanged:

    DIR/manifest.json
    DIR/<split>/<scene:05d>/<view:04d>_{color,coord,mask,depth}.png, _meta.txt, _gt.pkl
    DIR/obj_models/<split>/<synset>/<model_name>/{bbox.txt, model.obj}

meta.txt has one line per instance of the scene, ids 1..n in order: "<inst_id> <class_id> <synset>
<model_name>"; the loader takes instance i's scale from line i - 1's bbox.txt (max - min corner).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mvrope.io.atomic import write_bytes_atomic
from scenes.asset import ObjectAsset

SCHEMA = "mvrope-camera-dataset/1"
SPLITS = ("train", "val", "test")
VIEW_FILES = ("color.png", "coord.png", "mask.png", "depth.png", "meta.txt", "gt.pkl")
MAX_VIEWS_PER_SCENE = 10
"""The NOCS loader reads views 0000..0009 of every scene folder (load_camera_scenes)."""

NOCS_SYNSETS = {"bottle": "02876657", "bowl": "02880940", "camera": "02942699", "can": "02946921",
                "laptop": "03642806", "mug": "03797390"}
"""ShapeNet synset ids of the NOCS categories (as in the NOCS CAMERA release's obj_models)."""


def scene_dir(root: Path, split: str, index: int) -> Path:
    return Path(root) / split / f"{index:05d}"


def view_stem(index: int) -> str:
    return f"{index:04d}"


def scene_complete(folder: Path, views: int) -> bool:
    """Whether ``folder`` holds every file of ``views`` views (scene folders appear atomically,
    so this fails only for folders someone else changed)."""
    return folder.is_dir() and all((folder / f"{view_stem(v)}_{name}").is_file()
                                   for v in range(views) for name in VIEW_FILES)


def meta_line(inst_id: int, class_id: int, category: str, model_name: str) -> str:
    return f"{inst_id} {class_id} {NOCS_SYNSETS[category]} {model_name}"


def model_dir(root: Path, split: str, category: str, model_name: str) -> Path:
    return Path(root) / "obj_models" / split / NOCS_SYNSETS[category] / model_name


def bbox_text(asset: ObjectAsset) -> str:
    """bbox.txt: the canonical box's max corner, then its min corner (rows of x y z)."""
    lo, hi = asset.mesh.bounds
    return "".join(" ".join(f"{c:.9f}" for c in row) + "\n" for row in (hi, lo))


def obj_text(asset: ObjectAsset) -> str:
    """The asset's mesh as Wavefront OBJ in the canonical (NOCS) frame: box diagonal 1, centred."""
    v = np.asarray(asset.mesh.vertices)
    f = np.asarray(asset.mesh.faces) + 1
    lines = [f"# {asset.model_name}: {asset.category}, NOCS canonical frame (y up, box diagonal 1)\n"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in v.tolist()]
    lines += [f"f {a} {b} {c}\n" for a, b, c in f.tolist()]
    return "".join(lines)


def write_model(root: Path, split: str, asset: ObjectAsset) -> None:
    """bbox.txt and model.obj of ``asset`` (each written atomically, skipped when present)."""
    folder = model_dir(root, split, asset.category, asset.model_name)
    if not (folder / "bbox.txt").is_file():
        write_bytes_atomic(folder / "bbox.txt", bbox_text(asset).encode())
    if not (folder / "model.obj").is_file():
        write_bytes_atomic(folder / "model.obj", obj_text(asset).encode())
