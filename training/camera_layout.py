"""The on-disk layout of a CAMERA-style NOCS training set (what ``mvrope dataset make --kind camera``
writes), laid out as the NOCS CAMERA release so that the NOCS authors' loader reads it unchanged:

    DIR/manifest.json
    DIR/<split>/<scene:05d>/<view:04d>_{color,coord,mask,depth}.png, _meta.txt, _gt.pkl
    DIR/obj_models/<split>/<synset>/<model_name>/{bbox.txt, model.obj}

meta.txt has one line per instance of the scene, ids 1..n in order: "<inst_id> <class_id> <synset>
<model_name>"; the loader takes instance i's scale from line i - 1's bbox.txt (max - min corner).
The model files and the synset ids: :mod:`mvrope.io.nocs_models` (shared with the sequence writer).
"""

from __future__ import annotations

from pathlib import Path

from mvrope.io.atomic import write_bytes_atomic
from mvrope.io.nocs_models import NOCS_SYNSETS, bbox_text, camera_model_dir, obj_text
from scenes.asset import ObjectAsset

SCHEMA = "mvrope-camera-dataset/1"
SPLITS = ("train", "val", "test")
VIEW_FILES = ("color.png", "coord.png", "mask.png", "depth.png", "meta.txt", "gt.pkl")
MAX_VIEWS_PER_SCENE = 10
"""The NOCS loader reads views 0000..0009 of every scene folder (load_camera_scenes)."""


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
    return Path(root) / camera_model_dir(split, category, model_name)


def write_model(root: Path, split: str, asset: ObjectAsset) -> None:
    """bbox.txt and model.obj of ``asset`` (each written atomically, skipped when present: pool
    models recur across scenes, so the mesh is formatted once)."""
    folder = model_dir(root, split, asset.category, asset.model_name)
    if not (folder / "bbox.txt").is_file():
        write_bytes_atomic(folder / "bbox.txt", bbox_text(asset).encode())
    if not (folder / "model.obj").is_file():
        write_bytes_atomic(folder / "model.obj", obj_text(asset).encode())
