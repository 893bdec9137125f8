"""Object model files in the NOCS release's ``obj_models`` layout (hughw19/NOCS_CVPR2019), which
its loader (``dataset.py``: ``process_data``, ``load_objs``) reads for each meta line::

    obj_models/<subset>/<synset>/<model>/bbox.txt    CAMERA lines "inst_id class_id synset model":
                                                    the canonical box, max corner row then min corner
                                                    row (NOCS frame: box diagonal 1, centred); the
                                                    loader's scale is the first row minus the second
    obj_models/<subset>/<synset>/<model>/model.obj   the mesh in the NOCS frame
    obj_models/real_<subset>/<model>.txt             REAL lines "inst_id class_id model": the metric
                                                    box extents x y z (m), one row, as the release's
                                                    scanned models; the loader divides them by their norm
    obj_models/real_<subset>/<model>.obj             the metric mesh (m), as the release's

The writers take an asset of the NOCS canonical frame (``scenes.asset.ObjectAsset`` or anything
with ``category``, ``model_name`` and a trimesh ``mesh``) and return {path under the data set's
root: bytes}, so the caller writes them as its folder is written (atomically).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

NOCS_SYNSETS = {"bottle": "02876657", "bowl": "02880940", "camera": "02942699", "can": "02946921",
                "laptop": "03642806", "mug": "03797390"}
"""ShapeNet synset ids of the NOCS categories (as in the NOCS CAMERA release's obj_models)."""
MODELS_FOLDER = "obj_models"


class ModelAsset(Protocol):
    """What the writers need of an asset: its category, file-name safe model name and its mesh
    (a trimesh.Trimesh) in the NOCS canonical frame."""

    category: str
    model_name: str
    mesh: object


def camera_model_dir(subset: str, category: str, model_name: str) -> str:
    """``obj_models/<subset>/<synset>/<model>``: where a CAMERA meta line's model lives."""
    return f"{MODELS_FOLDER}/{subset}/{NOCS_SYNSETS[category]}/{model_name}"


def real_model_stem(subset: str, model_name: str) -> str:
    """``obj_models/real_<subset>/<model>``: a REAL meta line's ``.txt`` and ``.obj`` without the suffix."""
    return f"{MODELS_FOLDER}/real_{subset}/{model_name}"


def _row(values) -> str:
    return " ".join(f"{float(c):.9f}" for c in values) + "\n"


def bbox_text(asset: ModelAsset) -> str:
    """bbox.txt: the canonical box's max corner, then its min corner (rows of x y z, NOCS frame)."""
    lo, hi = asset.mesh.bounds
    return _row(hi) + _row(lo)


def extents_text(extents_m: np.ndarray) -> str:
    """A REAL model's ``.txt``: its metric box extents x y z (m) on one row."""
    return _row(np.asarray(extents_m, dtype=np.float64).reshape(3))


def obj_text(asset: ModelAsset, scale_m: float | None = None) -> str:
    """The asset's mesh as Wavefront OBJ: in the canonical (NOCS) frame (box diagonal 1, centred),
    or times ``scale_m`` (the metric box diagonal, m) for a REAL model."""
    v = np.asarray(asset.mesh.vertices, dtype=np.float64)
    f = np.asarray(asset.mesh.faces) + 1
    if scale_m is None:
        header = f"# {asset.model_name}: {asset.category}, NOCS canonical frame (y up, box diagonal 1)\n"
    else:
        v = v * scale_m
        header = f"# {asset.model_name}: {asset.category}, metres (NOCS canonical axes, box diagonal {scale_m:.6f} m)\n"
    # one %-format over all numbers: the same text as a line at a time, in half the time
    return (header + ("v %.6f %.6f %.6f\n" * len(v)) % tuple(v.ravel().tolist())
            + ("f %d %d %d\n" * len(f)) % tuple(f.ravel().tolist()))


def camera_model_files(asset: ModelAsset, subset: str) -> dict[str, bytes]:
    """bbox.txt and model.obj of ``asset`` (NOCS frame) under ``obj_models/<subset>/<synset>/<model>/``."""
    folder = camera_model_dir(subset, asset.category, asset.model_name)
    return {f"{folder}/bbox.txt": bbox_text(asset).encode(), f"{folder}/model.obj": obj_text(asset).encode()}


def real_model_files(asset: ModelAsset, subset: str, scale_m: float) -> dict[str, bytes]:
    """``obj_models/real_<subset>/<model>.txt`` (metric extents) and ``.obj`` (metric mesh) of
    ``asset`` at the metric box diagonal ``scale_m`` (m)."""
    lo, hi = asset.mesh.bounds
    stem = real_model_stem(subset, asset.model_name)
    return {f"{stem}.txt": extents_text(scale_m * (np.asarray(hi) - np.asarray(lo))).encode(),
            f"{stem}.obj": obj_text(asset, scale_m).encode()}
