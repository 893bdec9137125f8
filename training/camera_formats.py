"""COCO and BOP copies of a CAMERA-style training set (``mvrope dataset make --kind camera --format
coco|bop``), written by :mod:`sim.datasets.coco` and :mod:`sim.datasets.bop` beside the NOCS layout.

COCO: one file per split, ``DIR/coco/instances_<split>.json``; image ids
:func:`coco_image_id` of the scene folder's number in the data set (train, then val, then test: the
shard items) and the view, so the three files never share an id; annotations from each view's
mask and meta.txt (the instances of a NOCS class with pixels in the mask).

BOP: ``DIR/bop/<split>/<scene:06d>/`` per scene folder, image I = view I with its own jittered K
(the one in its _gt.pkl); models in ``DIR/bop/models``, shared by the splits. An object id names
the pool model (:func:`bop_obj_id`), not the scene: every split draws its objects from a fixed
pool (``scenes.asset_pool``) in which model k of a category has one mesh and one metric scale,
whichever scene draws it, so a model that recurs (in other scenes, or twice in one) is one BOP
object with one PLY, as a BOP data set's objects recur over its scenes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mvrope.io.readers.nocs_dataset import read_nocs_mask, read_nocs_meta
from mvrope.types import CATEGORY_IDS
from sim.datasets import bop, coco
from training.camera_layout import SPLITS, scene_dir, view_stem

COCO_IMAGE_ID_STRIDE = 100
"""Image ids per scene folder, above MAX_VIEWS_PER_SCENE (10): image 1234506 is view 5 of scene
folder 12345."""
BOP_SPLIT_STRIDE = 100_000
BOP_CLASS_STRIDE = 10_000
MAX_BOP_MODELS_PER_CATEGORY = BOP_CLASS_STRIDE - 1
"""obj id = (split number 1..3) * 100000 + class id * 10000 + k + 1: six digits, as obj_OOOOOO.ply."""


def coco_image_id(scene_number: int, view: int) -> int:
    """The COCO image id of view ``view`` of the data set's scene folder ``scene_number``."""
    return scene_number * COCO_IMAGE_ID_STRIDE + view + 1


def coco_scene_part(root: Path, split: str, index: int, scene_number: int, views: int) -> dict:
    """The COCO images and annotations of scene folder ``index`` of ``split`` (from its files)."""
    parts = []
    for v in range(views):
        stem = scene_dir(root, split, index) / view_stem(v)
        meta = read_nocs_meta(Path(f"{stem}_meta.txt"))
        parts.append(coco.image_part(f"{split}/{index:05d}/{view_stem(v)}_color.png", coco_image_id(scene_number, v),
                                     read_nocs_mask(Path(f"{stem}_mask.png")), [(r.inst_id, r.class_id) for r in meta]))
    return coco.join_parts(parts)


def bop_obj_id(split: str, category: str, k: int) -> int:
    """The BOP object id of model ``k`` of ``category`` in ``split``'s pool."""
    if not 0 <= k < MAX_BOP_MODELS_PER_CATEGORY:
        raise ValueError(f"BOP object ids hold models 0..{MAX_BOP_MODELS_PER_CATEGORY - 1} of a category, got {k}")
    return (SPLITS.index(split) + 1) * BOP_SPLIT_STRIDE + CATEGORY_IDS[category] * BOP_CLASS_STRIDE + k + 1


def write_bop_scene(root: Path, split: str, index: int, views, pool) -> tuple[list[str], dict]:
    """The BOP scene folder of scene folder ``index`` of ``split`` and its models; (paths written,
    models_info entries by obj id). ``views``: its :class:`training.camera_scene.SceneViews`;
    ``pool``: the split's :class:`scenes.asset_pool.AssetPool` (model names to pool indices)."""
    models, instances = {}, []
    for obj in views.scene.objects:
        asset = obj.asset
        k = pool.model_index(asset.category, asset.model_name)
        if obj.scale_m != pool.scale_m(asset.category, k):  # one id, one mesh: the pool's size of the model
            raise ValueError(f"{asset.model_name} at scale {obj.scale_m} m, not its pool scale")
        obj_id = bop_obj_id(split, asset.category, k)
        if obj_id not in models:
            models[obj_id] = bop.BopModel(obj_id, asset.category,
                                          np.asarray(asset.mesh.vertices, np.float64) * obj.scale_m * 1000.0,
                                          np.asarray(asset.mesh.faces))
        instances.append(bop.BopInstance(obj.inst_id, models[obj_id], views.T_world_obj[obj.inst_id]))
    folder = scene_dir(root, split, index)
    out_rel = bop.scene_folder(index, split)
    bop.write_scene(root, out_rel, instances, [bop.BopView(folder / view_stem(v), K, T)
                                               for v, (K, T) in enumerate(zip(views.K, views.T_world_cam))])
    written, infos = bop.write_models(root, [models[k] for k in sorted(models)])
    return [out_rel, *written], infos
