"""COCO instance annotations of a data set (``--format coco``; issue 16).

Beside the data set's own folders, COCO files that ``pycocotools.coco.COCO`` reads: the sequences
kind writes one, ``DIR/coco/instances.json``; the camera kind one per split,
``DIR/coco/instances_<split>.json`` (COCO's own ``instances_train2017.json`` naming). One image per
colour image (``file_name`` relative to DIR), one annotation per instance of a NOCS class in its
mask (compressed RLE through pycocotools, area in pixels, box [x, y, w, h], ``iscrowd`` 0), the
six NOCS categories with their class ids; distractors (class 0, or not in the meta file) are
left out. Ids are functions of the data (sequences: image ``scene * IMAGE_ID_STRIDE + frame + 1``;
camera: :func:`training.camera_formats.coco_image_id`; annotation: ``image * 256 + inst_id``), so
each shard writes its part (``coco/shards/NNNNN.json``, or ``coco/shards/<split>/NNNNN.json``, in
its checksummed record) on its own and the merge, once every shard is complete, is the same
whichever worker made which part.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from mvrope.errors import InputFileError
from mvrope.io.atomic import write_text_atomic
from mvrope.io.coco_masks import encode_rle, mask_bbox
from mvrope.io.sequence_folder import frame_stem, read_mask_png, read_meta
from mvrope.types import BACKGROUND_ID, CATEGORIES, CATEGORY_IDS

IMAGE_ID_STRIDE = 1_000_000
"""Image ids per scene of the sequences kind: frame indices stay below it."""
ANNOTATIONS_PER_IMAGE = 256
"""Annotation ids per image: instance ids are 8-bit."""
CATEGORIES_JSON = [{"id": CATEGORY_IDS[c], "name": c, "supercategory": "nocs"} for c in CATEGORIES]
_NOCS_CLASS_IDS = frozenset(CATEGORY_IDS.values())


def fragment_path(shard_index: int, split: str | None = None) -> str:
    """A shard's COCO part: of the one file (``split`` None) or of that split's file."""
    return f"coco/shards/{shard_index:05d}.json" if split is None else f"coco/shards/{split}/{shard_index:05d}.json"


def instances_path(split: str | None = None) -> str:
    return "coco/instances.json" if split is None else f"coco/instances_{split}.json"


def frame_annotations(mask: np.ndarray, instances: Iterable[tuple[int, int]], image_id: int) -> list[dict]:
    """The annotations of one frame: each (inst_id, class_id) of a NOCS class with pixels in ``mask``
    ((H, W) uint8 instance ids), in the order given."""
    out = []
    for inst_id, class_id in instances:
        if inst_id == BACKGROUND_ID or class_id not in _NOCS_CLASS_IDS:
            continue
        instance = mask == inst_id
        area = int(instance.sum())
        if area == 0:
            continue
        out.append({"id": image_id * ANNOTATIONS_PER_IMAGE + inst_id, "image_id": image_id,
                    "category_id": int(class_id), "segmentation": encode_rle(instance), "area": float(area),
                    "bbox": mask_bbox(instance), "iscrowd": 0})
    return out


def image_part(file_name: str, image_id: int, mask: np.ndarray, instances: Iterable[tuple[int, int]]) -> dict:
    """One image's COCO entries: {"images": [its image], "annotations": [...]}."""
    image = {"id": image_id, "file_name": file_name, "height": int(mask.shape[0]), "width": int(mask.shape[1])}
    return {"images": [image], "annotations": frame_annotations(mask, instances, image_id)}


def join_parts(parts: Iterable[dict]) -> dict:
    parts = list(parts)
    return {"images": [i for p in parts for i in p["images"]],
            "annotations": [a for p in parts for a in p["annotations"]]}


def sequence_fragment(root: Path, folder: str, scene_index: int) -> dict:
    """COCO images and annotations of the sequence folder ``root / folder`` (scene ``scene_index``)."""
    parts = []
    path = Path(root) / folder
    n_frames = len(json.loads((path / "sequence.json").read_text())["timestamps"])
    for index in range(n_frames):
        stem = path / frame_stem(index)
        meta_path = Path(f"{stem}_meta.txt")
        meta = read_meta(meta_path) if meta_path.is_file() else []
        parts.append(image_part(f"{folder}/{frame_stem(index)}_color.png", scene_index * IMAGE_ID_STRIDE + index + 1,
                                read_mask_png(Path(f"{stem}_mask.png")), [(i, c) for i, c, _ in meta]))
    return join_parts(parts)


def write_fragment(root: Path, shard_index: int, parts: list[dict], split: str | None = None) -> str:
    """The shard's COCO part (of ``split``'s file: its folders' fragments in order), written
    atomically; its relative path."""
    rel = fragment_path(shard_index, split)
    write_text_atomic(Path(root) / rel, json.dumps(join_parts(parts), separators=(",", ":")) + "\n")
    return rel


def read_fragment(path: Path) -> dict:
    """A shard's COCO part; a file that is not one is a one-line InputFileError."""
    try:
        part = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise InputFileError(path, f"not a readable COCO part: {exc}") from None
    if not (isinstance(part, dict) and isinstance(part.get("images"), list)
            and isinstance(part.get("annotations"), list)):
        raise InputFileError(path, "not a COCO part: expected an object with 'images' and 'annotations' lists")
    return part


def merge_fragments(root: Path, shard_indices: list[int], info: dict, split: str | None = None) -> Path:
    """:func:`instances_path` (of ``split``) from those shards' parts, in shard order (atomically)."""
    part = join_parts(read_fragment(Path(root) / fragment_path(k, split)) for k in shard_indices)
    out = Path(root) / instances_path(split)
    doc = {"info": info, **part, "categories": CATEGORIES_JSON}
    write_text_atomic(out, json.dumps(doc, separators=(",", ":")) + "\n")
    return out
