"""A data set in the BOP format (``--format bop``; issue 16), as the BOP toolkit lays it out
(Hodan et al., BOP: Benchmark for 6D Object Pose Estimation, docs/bop_datasets_format.md)::

    DIR/bop/models/obj_OOOOOO.ply         each object's mesh in millimetres, its model frame = the NOCS
                                          canonical frame times the object's metric scale
    DIR/bop/models/models_info.json       per object: diameter, min_x/y/z, size_x/y/z (mm), and
                                          symmetries_continuous about y for bottles, bowls and cans
    DIR/bop/SPLIT/SSSSSS/rgb/IIIIII.png   the colour image (the data set's own PNG bytes)
    DIR/bop/SPLIT/SSSSSS/depth/IIIIII.png the depth, uint16 millimetres (depth_scale 1.0)
    DIR/bop/SPLIT/SSSSSS/mask/IIIIII_GGGGGG.png        the object's full silhouette (amodal), 0/255
    DIR/bop/SPLIT/SSSSSS/mask_visib/IIIIII_GGGGGG.png  its visible pixels (the instance mask), 0/255
    DIR/bop/SPLIT/SSSSSS/scene_camera.json  cam_K, depth_scale, cam_R_w2c, cam_t_w2c (mm) per image
    DIR/bop/SPLIT/SSSSSS/scene_gt.json      per image: obj_id, cam_R_m2c (row-major), cam_t_m2c (mm)
    DIR/bop/SPLIT/SSSSSS/scene_gt_info.json per image: bbox_obj, bbox_visib ([x, y, w, h] px),
                                          px_count_all, px_count_valid, px_count_visib, visib_fract

The sequences kind: SPLIT is ``train``, scene S the data set's scene index, image I the frame
index, and object ids are ``S * OBJ_IDS_PER_SCENE + inst_id`` (every generated scene has shapes of
its own). The camera kind (:mod:`training.camera_formats`): SPLIT is the split (train, val, test),
S the scene folder, I the view, each view with its own K, and object ids name the pool model, so a
model that recurs has one id. The objects of an image (GGGGGG) are those whose silhouette falls in
it, by instance id. The silhouette is the union of the object's front-facing triangles projected
through K (``cv2.fillConvexPoly``): exact for a closed mesh, no renderer needed. A camera with lens
distortion is refused (BOP's images are pinhole).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mvrope.errors import InputFileError
from mvrope.io.atomic import write_bytes_atomic, write_text_atomic
from mvrope.io.coco_masks import mask_bbox
from mvrope.io.sequence_folder import encode_png, frame_stem, read_depth_png_m, read_mask_png
from mvrope.types import SYMMETRIC_CATEGORIES, Intrinsics

OBJ_IDS_PER_SCENE = 1000
"""Object ids per scene: instance ids stay below it."""


def scene_folder(scene_index: int, split: str = "train") -> str:
    return f"bop/{split}/{scene_index:06d}"


def model_path(obj_id: int) -> str:
    return f"bop/models/obj_{obj_id:06d}.ply"


def info_fragment_path(shard_index: int) -> str:
    return f"bop/models/shards/{shard_index:05d}.json"


def silhouette(vertices_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W) bool full silhouette of a closed mesh (vertices in the camera frame, m): the union of
    its front-facing triangles in front of the camera, projected through K."""
    out = np.zeros((height, width), np.uint8)
    tri = vertices_cam[faces]  # (F, 3, 3)
    in_front = np.all(tri[..., 2] > 1e-4, axis=1)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    facing = np.einsum("ij,ij->i", normals, tri[:, 0]) < 0  # the normal points toward the camera
    tri = tri[in_front & facing]
    if len(tri) == 0:
        return out.astype(bool)
    uv = tri[..., :2] / tri[..., 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    shift = 4  # 1/16 px fixed point, pixel centres at integers
    pts = np.rint(uv * (1 << shift)).astype(np.int64)
    lo, hi = -(1 << 28), 1 << 28
    pts = np.clip(pts, lo, hi).astype(np.int32)
    for p in pts:
        cv2.fillConvexPoly(out, p, 1, lineType=cv2.LINE_8, shift=shift)
    return out.astype(bool)


def model_ply(vertices_mm: np.ndarray, faces: np.ndarray) -> bytes:
    """An ASCII PLY of the mesh (vertices in mm), as the BOP models are."""
    header = (f"ply\nformat ascii 1.0\nelement vertex {len(vertices_mm)}\nproperty float x\nproperty float y\n"
              f"property float z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    body = "".join(f"{x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in vertices_mm.tolist())
    body += "".join(f"3 {a} {b} {c}\n" for a, b, c in faces.tolist())
    return (header + body).encode("ascii")


def model_info(vertices_mm: np.ndarray, category: str) -> dict:
    """models_info.json's entry: diameter (largest vertex distance, from the convex hull), box, symmetry."""
    from scipy.spatial import ConvexHull, distance

    hull = vertices_mm[ConvexHull(vertices_mm).vertices]
    lo, hi = vertices_mm.min(0), vertices_mm.max(0)
    info = {"diameter": float(distance.pdist(hull).max()), "min_x": float(lo[0]), "min_y": float(lo[1]),
            "min_z": float(lo[2]), "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]),
            "size_z": float(hi[2] - lo[2])}
    if category in SYMMETRIC_CATEGORIES:  # surfaces of revolution about the canonical y axis
        info["symmetries_continuous"] = [{"axis": [0, 1, 0], "offset": [0, 0, 0]}]
    return info


@dataclass(frozen=True)
class BopModel:
    """An object model as BOP stores it.

    obj_id : its BOP object id (>= 1); category : its NOCS category (for the symmetry)
    vertices_mm : (V, 3) float64 model-frame vertices (mm); faces : (F, 3) int vertex indices
    """

    obj_id: int
    category: str
    vertices_mm: np.ndarray
    faces: np.ndarray

    def __post_init__(self):
        if self.obj_id < 1:
            raise ValueError(f"BOP object ids start at 1, got {self.obj_id}")
        if self.vertices_mm.ndim != 2 or self.vertices_mm.shape[1] != 3 or self.faces.ndim != 2 \
                or self.faces.shape[1] != 3:
            raise ValueError(f"expected (V, 3) vertices and (F, 3) faces, got {self.vertices_mm.shape} "
                             f"and {self.faces.shape}")


@dataclass(frozen=True)
class BopInstance:
    """An instance in a scene: ``inst_id`` in the instance masks, its ``model``, its pose
    ``T_world_obj`` ((4, 4) float64, model frame to world, m)."""

    inst_id: int
    model: BopModel
    T_world_obj: np.ndarray


@dataclass(frozen=True)
class BopView:
    """One image: ``stem`` (its files ``{stem}_color.png``, ``_depth.png`` uint16 mm and ``_mask.png``
    uint8 instance ids), the pinhole ``K`` ((3, 3), px) it was rendered with and ``T_world_cam``
    ((4, 4), m, OpenCV camera axes)."""

    stem: Path
    K: np.ndarray
    T_world_cam: np.ndarray


def write_models(root: Path, models: list[BopModel]) -> tuple[list[str], dict]:
    """Each model's PLY (atomically; a model that recurs is written again with the same bytes);
    (paths written, models_info entries by obj id)."""
    written, infos = [], {}
    for model in models:
        write_bytes_atomic(Path(root) / model_path(model.obj_id), model_ply(model.vertices_mm, model.faces))
        written.append(model_path(model.obj_id))
        infos[str(model.obj_id)] = model_info(model.vertices_mm, model.category)
    return written, infos


def write_scene(root: Path, out_rel: str, instances: list[BopInstance], views: list[BopView]) -> None:
    """The BOP scene folder ``root / out_rel``: image i is ``views[i]``; its objects are the
    ``instances`` whose silhouette falls in it, in instance-id order."""
    out = Path(root) / out_rel
    cameras, gts, gt_infos = {}, {}, {}
    for index, view in enumerate(views):
        stem, K = view.stem, view.K
        T_cam_world = np.linalg.inv(view.T_world_cam)
        cameras[str(index)] = {"cam_K": K.reshape(-1).tolist(), "depth_scale": 1.0,
                               "cam_R_w2c": T_cam_world[:3, :3].reshape(-1).tolist(),
                               "cam_t_w2c": (1000.0 * T_cam_world[:3, 3]).tolist()}
        mask = read_mask_png(Path(f"{stem}_mask.png"))
        depth_m = read_depth_png_m(Path(f"{stem}_depth.png"))
        H, W = mask.shape
        gts[str(index)], gt_infos[str(index)] = [], []
        for inst in sorted(instances, key=lambda i: i.inst_id):
            T_cam_obj = T_cam_world @ inst.T_world_obj
            v_cam = inst.model.vertices_mm / 1000.0 @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
            full = silhouette(v_cam, inst.model.faces, K, H, W)
            if not full.any():
                continue
            visible = mask == inst.inst_id
            k = len(gts[str(index)])
            gts[str(index)].append({"cam_R_m2c": T_cam_obj[:3, :3].reshape(-1).tolist(),
                                    "cam_t_m2c": (1000.0 * T_cam_obj[:3, 3]).tolist(),
                                    "obj_id": inst.model.obj_id})
            n_all, n_visib = int(full.sum()), int(visible.sum())
            gt_infos[str(index)].append({"bbox_obj": [int(x) for x in mask_bbox(full)],
                                         "bbox_visib": [int(x) for x in mask_bbox(visible)],
                                         "px_count_all": n_all, "px_count_valid": int((full & (depth_m > 0)).sum()),
                                         "px_count_visib": n_visib, "visib_fract": n_visib / n_all})
            for name, m in (("mask", full), ("mask_visib", visible)):
                write_bytes_atomic(out / name / f"{index:06d}_{k:06d}.png", encode_png(m.astype(np.uint8) * 255))
        write_bytes_atomic(out / "rgb" / f"{index:06d}.png", Path(f"{stem}_color.png").read_bytes())
        write_bytes_atomic(out / "depth" / f"{index:06d}.png", Path(f"{stem}_depth.png").read_bytes())
    for name, doc in (("scene_camera.json", cameras), ("scene_gt.json", gts), ("scene_gt_info.json", gt_infos)):
        write_text_atomic(out / name, json.dumps(doc, indent=1) + "\n")


def write_bop_scene(root: Path, sequence_rel: str, scene_index: int, settled) -> tuple[list[str], dict]:
    """The BOP scene folder and model files of one generated sequence; (paths written, models_info
    entries by obj id). ``settled``: the sequence's :class:`sim.generator.SettledScene`."""
    from mvrope.io.sequence_folder import SequenceFolder

    root = Path(root)
    sequence = SequenceFolder(root / sequence_rel, undistort=False)
    if "distortion_model" in sequence.meta["intrinsics"]:
        raise ValueError("BOP images are pinhole: a camera with lens distortion cannot be written as BOP")
    # ground truth needs the camera the images were rendered with (the reported one may carry an error)
    K = Intrinsics.from_dict(sequence.meta.get("intrinsics_true", sequence.meta["intrinsics"])).K
    instances = [BopInstance(o.inst_id, BopModel(scene_index * OBJ_IDS_PER_SCENE + o.inst_id, o.asset.category,
                                                 np.asarray(o.asset.mesh.vertices, np.float64) * o.scale_m * 1000.0,
                                                 np.asarray(o.asset.mesh.faces)),
                             settled.physics.T_world_obj[o.inst_id]) for o in settled.scene.objects]
    out_rel = scene_folder(scene_index)
    models_written, infos = write_models(root, [inst.model for inst in instances])
    views = [BopView(sequence.path / frame_stem(i), K, sequence.T_world_cam[i]) for i in range(len(sequence))]
    write_scene(root, out_rel, instances, views)
    return [out_rel, *models_written], infos


def write_info_fragment(root: Path, shard_index: int, infos: dict) -> str:
    rel = info_fragment_path(shard_index)
    write_text_atomic(Path(root) / rel, json.dumps(infos, indent=1, sort_keys=True) + "\n")
    return rel


def merge_models_info(root: Path, shard_indices: list[int]) -> Path:
    """``bop/models/models_info.json`` from every shard's part (atomically)."""
    infos = {}
    for k in shard_indices:
        path = Path(root) / info_fragment_path(k)
        try:
            part = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise InputFileError(path, f"not a readable models_info part: {exc}") from None
        if not isinstance(part, dict):
            raise InputFileError(path, "not a models_info part: expected an object of obj ids")
        infos.update(part)
    out = Path(root) / "bop" / "models" / "models_info.json"
    ordered = {key: infos[key] for key in sorted(infos, key=int)}
    write_text_atomic(out, json.dumps(ordered, indent=1) + "\n")
    return out
