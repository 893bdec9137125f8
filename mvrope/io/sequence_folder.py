"""The project's sequence folder (../shared/CONTRACT.md, "A sequence on disk"): write and read.

Per-frame files follow the NOCS CAMERA/REAL layout (``0000_color.png`` ...), so NOCS-format
loaders read them unchanged: as the NOCS authors' loader (hughw19/NOCS_CVPR2019 ``dataset.py``)
takes instance i's box from meta line i - 1, every ``NNNN_meta.txt`` lists every instance of the
scene, ids 1..n in order, in view or not ("<inst_id> <class_id> <model_name>", the REAL form), and
the folder carries the models it names (:mod:`mvrope.io.nocs_models`, subset :data:`MODEL_SUBSET`):
``obj_models/real_test/<model>.{txt,obj}`` (metric extents and mesh) and
``obj_models/test/<synset>/<model>/{bbox.txt,model.obj}`` (NOCS frame). The frame's instances are
those in its mask; ``_gt.pkl`` lists those only, in increasing id order.

Writing goes through :class:`mvrope.io.atomic.AtomicDirectory` and a small thread pool (PNG
encoding releases the GIL), so a sequence appears whole or not at all.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pickle
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mvrope.errors import InputFileError
from mvrope.geometry.lens_distortion import LensDistortion, Undistorter, covering_zoom
from mvrope.io.atomic import AtomicDirectory, write_failure
from mvrope.io.frame_files import check_frame_files, check_png_sizes
from mvrope.io.nocs_coord import coord_png_to_nocs
from mvrope.io.nocs_results import read_pickle_dict
from mvrope.io.tum import TumTrajectory, read_tum, write_tum
from mvrope.types import BACKGROUND_ID, FRAME_PARTS, Frame, FrameInstance, Intrinsics, Sequence

SCHEMA = "mvrope-sequence/1"
DEPTH_SCALE = 1000.0
"""Depth PNG units per metre (uint16 millimetres)."""
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB]
"""zlib level 1 with the SUB filter only: measured 5x faster to encode than OpenCV's default
(level 3, adaptive filters: ~100 ms for the four images of a 640x480 frame, against ~19 ms) for
files about 10 % larger."""
MAX_PENDING_FRAMES = 6
MODEL_SUBSET = "test"
"""The NOCS loader's subset a sequence's models are filed under (obj_models/real_test/...): a
sequence is a REAL275-style test scene, read with ``NOCSDataset(..., "test")`` from a folder
``DIR/test/SEQ`` with ``OBJ_MODEL_DIR = SEQ/obj_models``."""


def frame_stem(index: int) -> str:
    return f"{index:04d}"


def depth_to_png_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) depth (m, 0 = none) -> uint16 millimetres, rounded; beyond 65.535 m becomes 0."""
    mm = np.round(np.nan_to_num(depth_m, nan=0.0) * DEPTH_SCALE)
    mm[(mm < 0) | (mm > 65535)] = 0
    return mm.astype(np.uint16)


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an (H, W) or (H, W, 3) RGB image with the project's fast settings (PNG_PARAMS)."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", image, PNG_PARAMS)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


@dataclass(frozen=True)
class FrameRecord:
    """What the writer stores for one frame (all arrays in the contract's on-disk form).

    color_rgb (H, W, 3) uint8; depth_mm, depth_gt_mm (H, W) uint16; mask (H, W) uint8;
    coord_rgb (H, W, 3) uint8 NOCS image; meta_lines ("<inst_id> <class_id> <model_name>", one per
    instance of the scene, ids 1..n in order); gt: the frame's ground-truth dict in the official
    NOCS results format (the instances in the mask); right_rgb optional.
    """

    color_rgb: np.ndarray
    depth_mm: np.ndarray
    depth_gt_mm: np.ndarray
    mask: np.ndarray
    coord_rgb: np.ndarray
    meta_lines: tuple[str, ...]
    gt: dict
    right_rgb: np.ndarray | None = None


class SequenceWriter:
    """Writes one sequence folder. Use as a context manager; call :meth:`finish` to commit.

    An exception inside the ``with`` block (or a missing :meth:`finish`) leaves nothing at ``out_dir``.
    """

    def __init__(self, out_dir: str | Path, overwrite: bool = False, workers: int = 2):
        self._dir = AtomicDirectory(out_dir, overwrite=overwrite)
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sequence-writer")
        self._pending: list[Future] = []
        self.n_frames = 0

    @property
    def out_dir(self) -> Path:
        return self._dir.final

    def _write(self, name: str, data: bytes) -> None:
        """``name``: a path relative to the folder ("obj_models/real_test/x.txt" makes its folders)."""
        path = self._dir.path / name
        try:
            if "/" in name:
                path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        except OSError as exc:  # ENOSPC, EACCES, EROFS ...: the one-line error, the folder removed on exit
            raise write_failure(self.out_dir, exc, name) from None

    def _submit(self, name: str, make_bytes) -> None:
        self._pending.append(self._pool.submit(lambda: self._write(name, make_bytes())))

    def _drain(self, keep: int) -> None:
        while len(self._pending) > keep:
            self._pending.pop(0).result()  # re-raises a worker's exception here

    def add_file(self, name: str, make_bytes) -> None:
        """One more file of the folder (``make_bytes() -> bytes``, run on the writer's threads),
        e.g. a frame's optional ground truth."""
        self._submit(name, make_bytes)

    def add_frame(self, index: int, record: FrameRecord) -> None:
        stem = frame_stem(index)
        self._submit(f"{stem}_color.png", lambda: encode_png(record.color_rgb))
        self._submit(f"{stem}_depth.png", lambda: encode_png(record.depth_mm))
        self._submit(f"{stem}_depth_gt.png", lambda: encode_png(record.depth_gt_mm))
        self._submit(f"{stem}_mask.png", lambda: encode_png(record.mask))
        self._submit(f"{stem}_coord.png", lambda: encode_png(record.coord_rgb))
        if record.right_rgb is not None:
            self._submit(f"{stem}_right.png", lambda: encode_png(record.right_rgb))
        self._write(f"{stem}_meta.txt", "".join(f"{line}\n" for line in record.meta_lines).encode())
        self._write(f"{stem}_gt.pkl", pickle.dumps(record.gt, protocol=4))
        self.n_frames += 1
        self._drain(keep=MAX_PENDING_FRAMES * 6)

    def finish(self, sequence_json: dict, timestamps_s: np.ndarray, T_world_cam: np.ndarray,
               objects: list[dict], extra_files: dict[str, bytes] | None = None) -> Path:
        """Write the sequence-level files (``extra_files``: {path relative to the folder: bytes}, e.g.
        the object models) and commit the folder. Returns its final path."""
        self._drain(keep=0)
        self._write("sequence.json", (json.dumps(sequence_json, indent=2) + "\n").encode())
        try:
            write_tum(self._dir.path / "groundtruth.txt", TumTrajectory.from_poses(timestamps_s, T_world_cam))
        except OSError as exc:
            raise write_failure(self.out_dir, exc, "groundtruth.txt") from None
        self._write("objects.json", (json.dumps(objects, indent=2) + "\n").encode())
        for name, data in (extra_files or {}).items():
            self._write(name, data)
        self._pool.shutdown(wait=True)
        return self._dir.commit()

    def __enter__(self) -> "SequenceWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            for f in self._pending:
                f.cancel()
            self._pool.shutdown(wait=True)
            self._dir.abort()
            if isinstance(exc, OSError):
                raise write_failure(self.out_dir, exc) from None
        elif not self._dir._committed:
            self._pool.shutdown(wait=True)
            self._dir.abort()


# --------------------------------------------------------------------------------------------
# Reading


def _read_png(path: Path, flags: int) -> np.ndarray:
    if not path.is_file():
        raise InputFileError(path, "file not found")
    image = cv2.imread(str(path), flags)
    if image is None:
        raise InputFileError(path, "not a readable PNG image")
    return image


def read_color_png(path: Path) -> np.ndarray:
    image = _read_png(path, cv2.IMREAD_COLOR)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth_png_m(path: Path, depth_scale: float = DEPTH_SCALE) -> np.ndarray:
    """(H, W) float32 metres of a uint16 depth PNG holding ``depth_scale`` units per metre."""
    image = _read_png(path, cv2.IMREAD_UNCHANGED)
    if image.dtype != np.uint16 or image.ndim != 2:
        raise InputFileError(path, f"depth must be a single-channel uint16 PNG, got {image.dtype} {image.shape}")
    return image.astype(np.float32) / np.float32(depth_scale)


def read_mask_png(path: Path) -> np.ndarray:
    image = _read_png(path, cv2.IMREAD_UNCHANGED)
    if image.dtype != np.uint8 or image.ndim != 2:
        raise InputFileError(path, f"mask must be a single-channel uint8 PNG, got {image.dtype} {image.shape}")
    return image


def read_meta(path: Path) -> list[tuple[int, int, str]]:
    if not path.is_file():
        raise InputFileError(path, "file not found")
    text = _read_utf8(path)
    rows = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        try:
            row = (int(parts[0]), int(parts[1]), parts[2] if len(parts) > 2 else "")
        except (ValueError, IndexError):
            raise InputFileError(path, f"line {n}: expected '<inst_id> <class_id> <model_name>', got {line!r}") from None
        if not 0 <= row[0] < BACKGROUND_ID:
            raise InputFileError(path, f"line {n}: instance id {row[0]} is not in 0..{BACKGROUND_ID - 1}")
        rows.append(row)
    return rows


def _read_utf8(path: Path) -> str:
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(path, f"not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise InputFileError(path, f"cannot read: {exc.strerror or exc}") from None


def _read_json(path: Path):
    try:
        return json.loads(_read_utf8(path))
    except ValueError as exc:  # JSONDecodeError, or an integer of more than 4300 digits
        raise InputFileError(path, f"not valid JSON: {' '.join(str(exc).split())[:160]}") from None
    except RecursionError:
        raise InputFileError(path, "not valid JSON: nested too deeply") from None


_GT_SHAPES = {"gt_class_ids": (), "gt_RTs": (4, 4), "gt_scales": (3,), "gt_handle_visibility": (), "inst_ids": ()}
"""Per-instance shape of each array of a frame's ground-truth pickle (inst_ids optional)."""


def read_gt_pickle(path: Path) -> dict:
    """A frame's ground-truth pickle: gt_class_ids (G,), gt_RTs (G, 4, 4), gt_scales (G, 3),
    gt_handle_visibility (G,) and optionally inst_ids (G,), finite numbers; else InputFileError."""
    gt = read_pickle_dict(path)
    n = None
    for key, shape in _GT_SHAPES.items():
        if key not in gt:
            if key == "inst_ids":
                continue
            raise InputFileError(path, f"missing key {key!r}")
        try:
            arr = np.asarray(gt[key])
            ok = arr.dtype == bool or np.issubdtype(arr.dtype, np.number)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise InputFileError(path, f"{key}: not a numeric array")
        if arr.size == 0 and key != "gt_class_ids" and n == 0:
            arr = np.zeros((0, *shape), dtype=arr.dtype)
        if arr.ndim != 1 + len(shape) or arr.shape[1:] != shape or (n is not None and arr.shape[0] != n):
            want = ("G" if n is None else str(n),) + tuple(str(d) for d in shape)
            raise InputFileError(path, f"{key}: expected shape ({', '.join(want)}{',' if not shape else ''}), "
                                       f"got {arr.shape}")
        if np.issubdtype(arr.dtype, np.complexfloating) or not np.all(np.isfinite(arr.astype(np.float64))):
            raise InputFileError(path, f"{key}: values must be finite real numbers")
        n = arr.shape[0]
        gt[key] = arr
    return gt


def _finite_array(meta_path: Path, key: str, value, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` (a sequence.json entry) as a float64 array of finite numbers (of ``shape`` if given)."""
    what = "a list of numbers" if shape is None else f"a {'x'.join(map(str, shape))} list of numbers"
    if isinstance(value, (str, bytes, dict)) or value is None:
        raise InputFileError(meta_path, f"{key}: expected {what}, got {type(value).__name__}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputFileError(meta_path, f"{key}: expected {what} (ragged or not numbers)") from None
    if shape is None and arr.ndim != 1:
        raise InputFileError(meta_path, f"{key}: expected {what}, got shape {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise InputFileError(meta_path, f"{key}: expected {what}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputFileError(meta_path, f"{key}: values must be finite")
    return arr


def _depth_scale(meta_path: Path, value) -> float:
    """sequence.json's depth_scale (depth PNG units per metre): a positive finite number."""
    scale = 0.0
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        scale = float(value) if abs(value) < 1e300 else float("inf")  # float() of a huge int overflows
    if not 0 < scale < float("inf"):
        raise InputFileError(meta_path, f"depth_scale: expected a positive number (PNG units per metre), "
                                        f"got {value!r:.40}")
    return scale


class SequenceFolder:
    """A sequence folder opened for reading; frames load lazily with :meth:`frame`.

    intrinsics, timestamps_s (N,), T_world_cam (N, 4, 4) ground truth, meta (sequence.json dict),
    objects (objects.json list), depth_scale (depth PNG units per metre, sequence.json's; the
    project writes 1000), extrinsics ({"T_cam_imu", "T_left_right"}: (4, 4) float64, where given).
    Every malformed file is an InputFileError naming it; so is a frame file missing where the other
    frames have one, one of a frame beyond the timestamps, or a PNG whose size is not the intrinsics'
    (mvrope.io.frame_files; PNG headers only, so opening stays fast).

    A camera with a lens (sequence.json "intrinsics" with "distortion_model" and
    "distortion_coeffs", :mod:`mvrope.geometry.lens_distortion`): with ``undistort`` (default) every
    image of a frame is resampled onto the pinhole camera of the same K and size as it loads (colour
    bilinear; depth, mask and NOCS nearest), its focal lengths scaled up just enough that every
    pixel has a source where the lens pulls the corners in
    (:func:`mvrope.geometry.lens_distortion.covering_zoom`, 1 for a barrel lens), so ``intrinsics``
    describes them exactly; ``lens`` is the distortion (None for a pinhole camera) and the
    Sequence's ``meta["distortion"]`` says what was done.
    """

    def __init__(self, path: str | Path, undistort: bool = True):
        self.path = Path(path)
        meta_path = self.path / "sequence.json"
        if not meta_path.is_file():
            raise InputFileError(self.path, "not a sequence folder (no sequence.json)")
        self.meta = _read_json(meta_path)
        if not isinstance(self.meta, dict):
            raise InputFileError(meta_path, f"expected a JSON object, got {type(self.meta).__name__}")
        for key in ("intrinsics", "timestamps", "depth_scale"):
            if key not in self.meta:
                raise InputFileError(meta_path, f"missing key {key!r}")
        try:
            self.intrinsics = Intrinsics.from_dict(self.meta["intrinsics"])
            self.lens = LensDistortion.from_dict(self.meta["intrinsics"])
        except (KeyError, TypeError, ValueError, OverflowError, AttributeError) as exc:
            raise InputFileError(meta_path, f"bad intrinsics: {exc}") from None
        self._undistorter, self.undistort_zoom = None, 1.0
        if undistort and self.lens is not None:
            I = self.intrinsics
            try:
                self.undistort_zoom = covering_zoom(self.lens, I.K, I.width, I.height)
            except ValueError as exc:
                raise InputFileError(meta_path, f"bad intrinsics: {exc}") from None
            # pincushion corners: zoom in so that every pinhole pixel has a source (a black rim
            # would be static texture to the flow)
            self.intrinsics = dataclasses.replace(I, fx=I.fx * self.undistort_zoom, fy=I.fy * self.undistort_zoom)
            self._undistorter = Undistorter(self.lens, I.K, I.width, I.height, new_K=self.intrinsics.K)
        self.timestamps_s = _finite_array(meta_path, "timestamps", self.meta["timestamps"])
        if self.timestamps_s.size == 0:
            raise InputFileError(meta_path, "timestamps: no frames")
        check_frame_files(self.path, len(self.timestamps_s), "sequence.json's timestamps", required=("color.png",))
        check_png_sizes(self.path, self.intrinsics.width, self.intrinsics.height, "the intrinsics'")
        self.depth_scale = _depth_scale(meta_path, self.meta["depth_scale"])
        self.extrinsics = {key: _finite_array(meta_path, key, self.meta[key], (4, 4))
                           for key in ("T_cam_imu", "T_left_right") if key in self.meta}
        gt_path = self.path / "groundtruth.txt"
        self.T_world_cam = read_tum(gt_path).T_world_body if gt_path.is_file() else None
        if self.T_world_cam is not None and len(self.T_world_cam) != len(self.timestamps_s):
            raise InputFileError(gt_path, f"{len(self.T_world_cam)} poses for {len(self.timestamps_s)} frames")
        objects_path = self.path / "objects.json"
        self.objects = _read_json(objects_path) if objects_path.is_file() else []
        if not isinstance(self.objects, list) or not all(isinstance(o, dict) for o in self.objects):
            raise InputFileError(objects_path, "expected a JSON list of objects (one per instance)")

    def __len__(self) -> int:
        return len(self.timestamps_s)

    def to_sequence(self) -> Sequence:
        """The folder as the readers' common in-memory :class:`mvrope.types.Sequence`."""
        meta = self.meta
        if self.lens is not None:
            if self._undistorter is None:
                applied = "none: images as recorded"
            elif self.undistort_zoom == 1.0:
                applied = "undistorted on load onto the same K"
            else:
                applied = (f"undistorted on load onto K with fx and fy times {self.undistort_zoom:.6f}, so that "
                           f"every pixel has a source in the recorded image")
            meta = {**meta, "distortion": {"model": self.lens.model, "coefficients": list(self.lens.coeffs),
                                           "applied": applied}}
        return Sequence(name=str(self.path), intrinsics=self.intrinsics, timestamps_s=self.timestamps_s,
                        load_frame=self.frame, T_world_cam=self.T_world_cam,
                        T_cam_imu=self.extrinsics.get("T_cam_imu"), T_left_right=self.extrinsics.get("T_left_right"),
                        meta=meta)

    def frame(self, index: int, parts: frozenset[str] | None = None) -> Frame:
        """Frame ``index``; parts : the optional fields to read (mvrope.types.FRAME_PARTS), None = all."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame {index} out of range 0..{len(self) - 1}")
        want = set(FRAME_PARTS) if parts is None else set(parts)
        stem = self.path / frame_stem(index)
        I = self.intrinsics
        color = read_color_png(Path(f"{stem}_color.png"))
        if color.shape[:2] != (I.height, I.width):
            raise InputFileError(f"{stem}_color.png", f"size {color.shape[1]}x{color.shape[0]} does not match "
                                                      f"the intrinsics' {I.width}x{I.height}")
        optional = {}
        depth = functools.partial(read_depth_png_m, depth_scale=self.depth_scale)
        for key, suffix, reader in (("depth_m", "depth", depth), ("depth_gt_m", "depth_gt", depth),
                                    ("mask", "mask", read_mask_png), ("right_rgb", "right", read_color_png)):
            path = Path(f"{stem}_{suffix}.png")
            if (key in want or (key == "mask" and "nocs" in want)) and path.is_file():
                optional[key] = reader(path)
                if optional[key].shape[:2] != color.shape[:2]:
                    raise InputFileError(path, f"size {optional[key].shape[1]}x{optional[key].shape[0]} "
                                               f"does not match the colour image")
        coord_path = Path(f"{stem}_coord.png")
        if "nocs" in want and coord_path.is_file() and "mask" in optional:
            coord = read_color_png(coord_path)
            if coord.shape[:2] != color.shape[:2]:
                raise InputFileError(coord_path, f"size {coord.shape[1]}x{coord.shape[0]} does not match "
                                                 f"the colour image")
            if self._undistorter is not None:
                coord = self._undistorter.nearest(coord)
        recorded_mask = optional.get("mask")  # before undistortion: the ids as written
        if self._undistorter is not None:
            self._undistort(optional)
            color = self._undistorter.color(color)
        if "nocs" in want and coord_path.is_file() and "mask" in optional:
            optional["nocs"] = coord_png_to_nocs(coord, optional["mask"] != BACKGROUND_ID).astype(np.float32)
        if "mask" not in want:
            optional.pop("mask", None)
        instances = self._instances(stem, recorded_mask) if "instances" in want else ()
        T = self.T_world_cam[index] if self.T_world_cam is not None and "T_world_cam" in want else None
        return Frame(index=index, timestamp_s=float(self.timestamps_s[index]), color_rgb=color,
                     T_world_cam=T, instances=instances, **optional)

    def _undistort(self, images: dict) -> None:
        """The frame's optional images, in place, onto the pinhole camera (see the class docstring)."""
        u = self._undistorter
        for key in ("depth_m", "depth_gt_m"):
            if key in images:
                images[key] = u.nearest(images[key])
        if "mask" in images:
            images["mask"] = u.nearest(images["mask"], BACKGROUND_ID)
        if "right_rgb" in images:
            images["right_rgb"] = u.color(images["right_rgb"])

    def _instances(self, stem: Path, mask: np.ndarray | None) -> tuple[FrameInstance, ...]:
        """The frame's instances: its meta lines of a NOCS class (1..6) whose id is in view, in
        the meta file's order. In view: listed in ``_gt.pkl``'s inst_ids (the generator's: the ids
        of the mask as written), else present in the frame's ``mask`` as recorded (read here when
        not given), else every line (no mask). Folders written before meta files listed every
        instance of the scene read as they did."""
        meta_path = Path(f"{stem}_meta.txt")
        if not meta_path.is_file():
            return ()
        rows = read_meta(meta_path)
        gt_path = Path(f"{stem}_gt.pkl")
        gt = read_gt_pickle(gt_path) if gt_path.is_file() else None
        by_id = {}
        if gt is not None and "inst_ids" in gt:
            for k, inst_id in enumerate(np.asarray(gt["inst_ids"]).tolist()):
                by_id[int(inst_id)] = k
            in_view = set(by_id)
        else:
            mask_path = Path(f"{stem}_mask.png")
            if mask is None and mask_path.is_file():
                mask = read_mask_png(mask_path)
            in_view = None if mask is None else set(np.unique(mask).tolist())
        out = []
        for inst_id, class_id, model_name in rows:
            if class_id == 0 or (in_view is not None and inst_id not in in_view):
                continue  # a NOCS distractor line, or an instance out of view
            k = by_id.get(inst_id)
            out.append(FrameInstance(
                inst_id=inst_id, class_id=class_id, model_name=model_name,
                T_cam_obj_sim3=None if k is None else np.asarray(gt["gt_RTs"][k], dtype=np.float64),
                nocs_extents=None if k is None else np.asarray(gt["gt_scales"][k], dtype=np.float64),
                handle_visible=True if k is None else bool(gt["gt_handle_visibility"][k])))
        return tuple(out)
