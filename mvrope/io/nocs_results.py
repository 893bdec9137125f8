"""Result pickles in the official NOCS format: load, validate, save (atomically).

One pickle per image holds a dict of numpy arrays (the format of the NOCS release,
github.com/hughw19/NOCS_CVPR2019, and of the papers that reuse its evaluation):

    gt_class_ids (G,), gt_RTs (G, 4, 4), gt_scales (G, 3), gt_handle_visibility (G,),
    pred_class_ids (P,), pred_RTs (P, 4, 4), pred_scales (P, 3), pred_scores (P,)

Other keys (``pred_bboxes``, ``image_path``, ``inst_ids``, ...) are ignored on reading. Pickles
are read through :mod:`mvrope.io.safe_pickle`, which refuses anything but numpy arrays and builtin
containers, so a crafted file cannot run code.
"""

from __future__ import annotations

import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from mvrope.errors import InputFileError
from mvrope.io.atomic import write_bytes_atomic
from mvrope.io.safe_pickle import RefusedPickleError, safe_load
from mvrope.types import CATEGORIES

REQUIRED_KEYS: tuple[str, ...] = (
    "gt_class_ids", "gt_RTs", "gt_scales", "gt_handle_visibility",
    "pred_class_ids", "pred_RTs", "pred_scales", "pred_scores",
)


def _numeric(name: str, value) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except ValueError:
        raise ValueError(f"{name}: not a rectangular array") from None
    if arr.size and not ((np.issubdtype(arr.dtype, np.number) and not np.issubdtype(arr.dtype, np.complexfloating))
                         or arr.dtype == bool):
        raise ValueError(f"{name}: expected real numbers, got dtype {arr.dtype}")
    if arr.size and not np.all(np.isfinite(arr.astype(np.float64))):
        raise ValueError(f"{name}: values must be finite")
    return arr


def _as_ids(name: str, value) -> np.ndarray:
    ids = _numeric(name, value)
    if ids.ndim > 1:
        raise ValueError(f"{name}: expected shape (N,), got {ids.shape}")
    ids = ids.reshape(-1).astype(np.float64)
    if not np.all(ids == np.round(ids)):
        raise ValueError(f"{name}: class ids must be integers")
    ids = ids.astype(np.int64)
    bad = ids[(ids < 1) | (ids > len(CATEGORIES))]
    if bad.size:
        raise ValueError(f"{name}: class id {int(bad[0])} is not a NOCS class (1..{len(CATEGORIES)})")
    return ids


def _as_array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as an array of exactly ``shape``; an empty array of any shape when N = 0."""
    arr = _numeric(name, value)
    if arr.size == 0 and shape[0] == 0:
        return np.zeros(shape, dtype=arr.dtype if arr.dtype != object else np.float64)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


def _as_poses(name: str, value, n: int) -> np.ndarray:
    RTs = _as_array(name, value, (n, 4, 4)).astype(np.float64)
    for i in range(n):
        # The original asserts this exactly (compute_RT_degree_cm_symmetry) and exits otherwise.
        if not np.array_equal(RTs[i, 3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError(f"{name}[{i}]: last row is {RTs[i, 3].tolist()}, not [0, 0, 0, 1]")
    det = np.linalg.det(RTs[:, :3, :3]) if n else np.zeros(0)
    if np.any(det <= 0):
        i = int(np.flatnonzero(det <= 0)[0])
        raise ValueError(f"{name}[{i}]: the 3x3 block has determinant {det[i]:.3g}, not a scaled rotation")
    return RTs


def _as_scales(name: str, value, n: int) -> np.ndarray:
    scales = _as_array(name, value, (n, 3)).astype(np.float64)
    if np.any(scales <= 0):
        raise ValueError(f"{name}: box extents must be positive")
    return scales


@dataclass(frozen=True)
class NocsResult:
    """Ground truth and predictions of one image in the official NOCS results format.

    gt_class_ids : (G,) int64, NOCS class ids (1 bottle ... 6 mug).
    gt_RTs : (G, 4, 4) float64, T_cam_obj with the size scale folded into the 3x3 block
        ([sR | t], metres), last row exactly [0, 0, 0, 1].
    gt_scales : (G, 3) float64, box extents in the object frame (NOCS-normalised when the RT
        carries the scale; metric box = s * scales).
    gt_handle_visibility : (G,) bool, whether a mug's handle is visible (ignored for others).
    pred_class_ids, pred_RTs, pred_scales : (P,), (P, 4, 4), (P, 3), as for the ground truth.
    pred_scores : (P,) float, detection confidence; its stored dtype is kept so that score ties
        sort as in the official code.
    Construction validates shapes and values and raises ValueError naming the key.
    """

    gt_class_ids: np.ndarray
    gt_RTs: np.ndarray
    gt_scales: np.ndarray
    gt_handle_visibility: np.ndarray
    pred_class_ids: np.ndarray
    pred_RTs: np.ndarray
    pred_scales: np.ndarray
    pred_scores: np.ndarray

    def __post_init__(self):
        gt_ids = _as_ids("gt_class_ids", self.gt_class_ids)
        pred_ids = _as_ids("pred_class_ids", self.pred_class_ids)
        n_gt, n_pred = gt_ids.size, pred_ids.size
        handle = _as_array("gt_handle_visibility", self.gt_handle_visibility, (n_gt,))
        scores = _as_array("pred_scores", self.pred_scores, (n_pred,))
        if not np.issubdtype(scores.dtype, np.floating):
            scores = scores.astype(np.float64)
        values = {
            "gt_class_ids": gt_ids,
            "gt_RTs": _as_poses("gt_RTs", self.gt_RTs, n_gt),
            "gt_scales": _as_scales("gt_scales", self.gt_scales, n_gt),
            "gt_handle_visibility": handle.astype(bool),
            "pred_class_ids": pred_ids,
            "pred_RTs": _as_poses("pred_RTs", self.pred_RTs, n_pred),
            "pred_scales": _as_scales("pred_scales", self.pred_scales, n_pred),
            "pred_scores": np.array(scores),
        }
        for key, value in values.items():
            value.setflags(write=False)
            object.__setattr__(self, key, value)

    def to_dict(self) -> dict:
        """The pickle's dict: plain numpy arrays under :data:`REQUIRED_KEYS`."""
        return {key: np.array(getattr(self, key)) for key in REQUIRED_KEYS}

    @classmethod
    def from_dict(cls, d: Mapping) -> "NocsResult":
        missing = [key for key in REQUIRED_KEYS if key not in d]
        if missing:
            raise ValueError(f"missing key(s) {', '.join(missing)}")
        return cls(**{key: d[key] for key in REQUIRED_KEYS})


def posed_ground_truth(ground_truth):
    """The instances (mvrope.types.FrameInstance) of a frame that carry a pose and extents: a NOCS
    result's ground-truth rows, in order."""
    return [g for g in ground_truth if g.T_cam_obj_sim3 is not None and g.nocs_extents is not None]


def read_pickle_dict(path: str | os.PathLike) -> dict:
    """A pickled dict (a NOCS results or ground-truth pickle); any problem is InputFileError."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            # latin1 lets numpy arrays pickled by Python 2 (older NOCS releases) load.
            data = safe_load(f, encoding="latin1")
    except FileNotFoundError:
        raise InputFileError(path, "file not found") from None
    except OSError as exc:
        raise InputFileError(path, f"cannot read: {exc.strerror or exc}") from None
    except RefusedPickleError as exc:
        named = f"{exc.module}.{exc.name}"
        named = named if named.isprintable() else repr(named)  # a crafted name may hold a newline
        raise InputFileError(path, f"not loaded: it names {named}, which a NOCS pickle never "
                                   f"needs (only numpy arrays and builtin containers are allowed)") from None
    except Exception as exc:  # a truncated or foreign pickle fails in many ways
        detail = " ".join(str(exc).split())
        raise InputFileError(path, f"not a readable pickle ({type(exc).__name__}: {detail})") from None
    if not isinstance(data, Mapping):
        raise InputFileError(path, f"expected a dict of arrays, got {type(data).__name__}")
    return dict(data)


def load_results(path: str | os.PathLike) -> NocsResult:
    """Read and validate one result pickle; any problem raises InputFileError naming the file."""
    data = read_pickle_dict(path)
    try:
        return NocsResult.from_dict(data)
    except ValueError as exc:
        raise InputFileError(path, str(exc)) from None


def load_results_dir(directory: str | os.PathLike) -> tuple[list[Path], list[NocsResult]]:
    """All ``*.pkl`` in ``directory`` (not recursive), sorted by name, each validated."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputFileError(directory, "not a directory")
    paths = sorted(directory.glob("*.pkl"))
    if not paths:
        raise InputFileError(directory, "no *.pkl result files")
    return paths, [load_results(p) for p in paths]


def save_results(path: str | os.PathLike, result: NocsResult, extra: Mapping | None = None) -> None:
    """Write one result pickle atomically; ``extra`` keys (e.g. ``image_path``) are added as is."""
    d = dict(extra or {})
    d.update(result.to_dict())
    write_bytes_atomic(path, pickle.dumps(d, protocol=pickle.HIGHEST_PROTOCOL))
