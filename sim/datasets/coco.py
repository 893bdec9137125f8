"""COCO instance annotations of a data set (``--format coco``; issue 16).

Beside the data set's own folders, ``DIR/coco/instances.json`` in the COCO format that
``pycocotools.coco.COCO`` reads: one image per colour image (``file_name`` relative to DIR), one
annotation per instance in its mask (compressed RLE through pycocotools, area in pixels, box
[x, y, w, h], ``iscrowd`` 0), the six NOCS categories with their class ids. Ids are functions of
the data (image: ``scene * IMAGE_ID_STRIDE + frame + 1``; annotation: ``image * 256 + inst_id``), so
each shard writes its part (``coco/shards/NNNNN.json``, in its checksummed record) on its own and
the merge, once every shard is complete, is the same whichever worker made which part.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mvrope.io.atomic import write_text_atomic
from mvrope.io.coco_masks import encode_rle, mask_bbox
from mvrope.io.sequence_folder import frame_stem, read_mask_png, read_meta
from mvrope.types import BACKGROUND_ID, CATEGORIES, CATEGORY_IDS

IMAGE_ID_STRIDE = 1_000_000
"""Image ids per scene: frame indices stay below it."""
CATEGORIES_JSON = [{"id": CATEGORY_IDS[c], "name": c, "supercategory": "nocs"} for c in CATEGORIES]


def fragment_path(shard_index: int) -> str:
    return f"coco/shards/{shard_index:05d}.json"


def frame_annotations(mask: np.ndarray, meta: list[tuple[int, int, str]], image_id: int) -> list[dict]:
    """The annotations of one frame: each instance of its meta.txt that has pixels in its mask."""
    out = []
    for inst_id, class_id, _ in meta:
        if inst_id == BACKGROUND_ID:
            continue
        instance = mask == inst_id
        area = int(instance.sum())
        if area == 0:
            continue
        out.append({"id": image_id * 256 + inst_id, "image_id": image_id, "category_id": int(class_id),
                    "segmentation": encode_rle(instance), "area": float(area), "bbox": mask_bbox(instance),
                    "iscrowd": 0})
    return out


def sequence_fragment(root: Path, folder: str, scene_index: int) -> dict:
    """COCO images and annotations of the sequence folder ``root / folder`` (scene ``scene_index``)."""
    images, annotations = [], []
    path = Path(root) / folder
    n_frames = len(json.loads((path / "sequence.json").read_text())["timestamps"])
    for index in range(n_frames):
        stem = path / frame_stem(index)
        mask = read_mask_png(Path(f"{stem}_mask.png"))
        image_id = scene_index * IMAGE_ID_STRIDE + index + 1
        images.append({"id": image_id, "file_name": f"{folder}/{frame_stem(index)}_color.png",
                       "height": int(mask.shape[0]), "width": int(mask.shape[1])})
        meta_path = Path(f"{stem}_meta.txt")
        annotations += frame_annotations(mask, read_meta(meta_path) if meta_path.is_file() else [], image_id)
    return {"images": images, "annotations": annotations}


def write_fragment(root: Path, shard_index: int, parts: list[dict]) -> str:
    """The shard's COCO part (its folders' fragments in order), written atomically; its relative path."""
    rel = fragment_path(shard_index)
    merged = {"images": [i for p in parts for i in p["images"]],
              "annotations": [a for p in parts for a in p["annotations"]]}
    write_text_atomic(Path(root) / rel, json.dumps(merged, separators=(",", ":")) + "\n")
    return rel


def merge_fragments(root: Path, shard_indices: list[int], info: dict) -> Path:
    """``coco/instances.json`` from every shard's part, in shard order (atomically)."""
    images, annotations = [], []
    for k in shard_indices:
        part = json.loads((Path(root) / fragment_path(k)).read_text())
        images += part["images"]
        annotations += part["annotations"]
    out = Path(root) / "coco" / "instances.json"
    doc = {"info": info, "images": images, "annotations": annotations, "categories": CATEGORIES_JSON}
    write_text_atomic(out, json.dumps(doc, separators=(",", ":")) + "\n")
    return out
