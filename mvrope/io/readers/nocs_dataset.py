"""NOCS REAL275 / CAMERA scene folders (Wang et al., CVPR 2019; github.com/hughw19/NOCS_CVPR2019).

A scene folder (``Real/test/scene_1``, ``camera/val/00000``) holds per image::

    0000_color.png   8-bit RGB
    0000_depth.png   REAL: uint16 millimetres. CAMERA: 8-bit 3-channel encoding of the rendered
                     objects' depth, mm = 256 * G + R (the release's load_depth reads OpenCV's BGR
                     channels 1 and 2); 32001 where nothing was rendered, read as 0 (no depth)
                     as later loaders do. The CAMERA "composed" depth (rendered objects over the
                     real background, camera_full_depths/.../0000_composed.png, same encodings)
                     replaces it with ``composed_depth_dir``.
    0000_mask.png    instance id per pixel, 255 = background; a 3-channel mask is read from its
                     red channel, as the release's loader does (``cv2.imread(...)[:, :, 2]``)
    0000_coord.png   NOCS map, R = x, G = y, B = 1 - z (times 255)
    0000_meta.txt    one line per instance: REAL "inst_id class_id model_name",
                     CAMERA "inst_id class_id synset model_id"; class 0 marks CAMERA's distractor
                     objects, which the release ignores

As in the release's ``process_data``, a frame's instances are the meta lines with a class id 1..6
whose id occurs in the mask, in increasing id order; this is also the order of the arrays in the
release's ground-truth pickles. Mask pixels of other ids (distractors, unlisted ids) become 255.

Ground truth (``gt_dir``): a folder of the release's pickles named ``results_<...>_<scene>_<image>.pkl``
(``gts/real_test/results_real_test_scene_1_0000.pkl`` with ``gt_RTs`` only, ``gts/val/...`` also
with ``gt_class_ids``, ``gt_scales``, ``handle_visibility``; or results pickles such as
``nocs_results/real_test/results_test_scene_1_0000.pkl`` with ``gt_class_ids``, ``gt_RTs``,
``gt_scales``, ``gt_handle_visibility``). ``gt_RTs[k]`` is the sRT mapping NOCS - 0.5 coordinates
to the camera (m). Box extents missing from the pickle come from ``models_dir`` when given
(REAL: ``obj_models/real_test/<model>.txt``, normalised to unit diagonal as the release does;
CAMERA: ``obj_models/val/<synset>/<model>/bbox.txt``, first row minus second).

The release has no timestamps (frame number / ``fps`` is used) and no camera poses
(``T_world_cam`` is None). Intrinsics are the release's (detect_eval.py).
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mvrope.errors import ConfigError, InputFileError
from mvrope.io.nocs_coord import coord_png_to_nocs
from mvrope.io.nocs_results import read_pickle_dict
from mvrope.io.readers._images import check_size, read_image, read_rgb8, to_rgb8
from mvrope.types import BACKGROUND_ID, CATEGORIES, FRAME_PARTS, Frame, FrameInstance, Intrinsics, Sequence

log = logging.getLogger(__name__)

REAL_INTRINSICS = (591.0125, 590.16775, 322.525, 244.11084)
"""fx, fy, cx, cy (px) of REAL275 (NOCS release, detect_eval.py)."""
CAMERA_INTRINSICS = (577.5, 577.5, 319.5, 239.5)
"""fx, fy, cx, cy (px) of the CAMERA renderings (NOCS release, detect_eval.py)."""
DEPTH_SCALE = 1000.0
"""Depth PNG units per metre (millimetres) in both data sets."""
CAMERA_NO_DEPTH_MM = 32001
"""Value of CAMERA's encoded depth where nothing was rendered (read as 0 by later loaders,
e.g. object-deformnet's load_depth)."""
DEFAULT_FPS = 30.0
"""Frame rate assumed for timestamps (the release gives none)."""
VARIANTS = ("real", "camera")


@dataclass(frozen=True)
class NocsMetaRow:
    """One line of ``NNNN_meta.txt``; ``synset`` is None for REAL (3-column) lines."""

    inst_id: int
    class_id: int
    model_id: str
    synset: str | None = None

    @property
    def model_name(self) -> str:
        """REAL: the model name; CAMERA: ``synset/model_id`` (its folder under obj_models)."""
        return self.model_id if self.synset is None else f"{self.synset}/{self.model_id}"


def read_nocs_meta(path: str | Path) -> list[NocsMetaRow]:
    """Parse a meta file; a malformed line, a class id outside 0..6 or a repeated id is an error."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(path, "file not found")
    rows, seen = [], set()
    text = path.read_text(encoding="utf-8", errors="replace")
    for n, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) not in (3, 4):
            raise InputFileError(path, f"line {n}: expected 'inst_id class_id model' (REAL) or "
                                       f"'inst_id class_id synset model_id' (CAMERA), got {line.strip()!r}")
        try:
            inst_id, class_id = int(parts[0]), int(parts[1])
        except ValueError:
            raise InputFileError(path, f"line {n}: instance and class ids must be integers, got {line.strip()!r}") from None
        if not 0 <= class_id <= len(CATEGORIES):
            raise InputFileError(path, f"line {n}: class id {class_id} is not 0 (distractor) or a NOCS class 1..6")
        if not 0 <= inst_id < BACKGROUND_ID:
            raise InputFileError(path, f"line {n}: instance id {inst_id} is not in 0..254")
        if inst_id in seen:
            raise InputFileError(path, f"line {n}: instance id {inst_id} listed twice")
        seen.add(inst_id)
        rows.append(NocsMetaRow(inst_id, class_id, parts[-1], parts[2] if len(parts) == 4 else None))
    return rows


def decode_nocs_depth_mm(image: np.ndarray, path: str | Path) -> np.ndarray:
    """A NOCS depth image as OpenCV decodes it -> (H, W) uint16 millimetres (0 = no depth).

    Single-channel uint16: as is (REAL, composed CAMERA depth). 8-bit 3- or 4-channel (BGR): the
    CAMERA encoding mm = 256 * G + R, with :data:`CAMERA_NO_DEPTH_MM` mapped to 0.
    """
    if image.ndim == 2 and image.dtype == np.uint16:
        return image
    if image.ndim == 3 and image.shape[2] in (3, 4) and image.dtype == np.uint8:
        mm = image[:, :, 1].astype(np.uint16) * np.uint16(256) + image[:, :, 2].astype(np.uint16)
        mm[mm == CAMERA_NO_DEPTH_MM] = 0
        return mm
    raise InputFileError(path, f"unsupported depth image: {image.dtype} {image.shape} "
                               "(expected uint16 mm or the CAMERA 3-channel encoding)")


def read_nocs_mask(path: str | Path) -> np.ndarray:
    """(H, W) uint8 instance ids; a 3/4-channel file gives its red channel (BGR index 2)."""
    image = read_image(path)
    if image.dtype != np.uint8:
        raise InputFileError(path, f"mask must be 8-bit, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] in (3, 4):
        return np.ascontiguousarray(image[:, :, 2])
    if image.ndim == 2:
        return image
    raise InputFileError(path, f"mask must be a grey or 3-channel image, got shape {image.shape}")


def _gt_array(gt: dict, key: str, shape: tuple[int, ...], path: Path) -> np.ndarray | None:
    if key not in gt or gt[key] is None:
        return None
    try:
        arr = np.asarray(gt[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputFileError(path, f"{key}: not a numeric array") from None
    if arr.size == 0 and shape[0] == 0:
        return np.zeros(shape)
    if arr.shape != shape:
        raise InputFileError(path, f"{key}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputFileError(path, f"{key}: values must be finite")
    return arr


class NocsScene:
    """One NOCS scene folder opened for reading; frames load lazily with :meth:`frame`.

    variant : "auto" (from the meta files' column count: 3 REAL, 4 CAMERA), "real" or "camera"
    gt_dir : folder of ground-truth pickles (see the module docstring), or None
    models_dir : obj_models subfolder for box extents the pickles lack, or None
    composed_depth_dir : folder of CAMERA ``NNNN_composed.png`` to use as depth, or None
    intrinsics : override of the release's intrinsics; fps : for timestamps (frame number / fps)
    """

    def __init__(self, path: str | Path, *, variant: str = "auto", gt_dir: str | Path | None = None,
                 models_dir: str | Path | None = None, composed_depth_dir: str | Path | None = None,
                 intrinsics: Intrinsics | None = None, fps: float = DEFAULT_FPS):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputFileError(self.path, "not a folder")
        if variant not in ("auto",) + VARIANTS:
            raise ConfigError(f"variant: expected 'auto', 'real' or 'camera', got {variant!r}")
        if not fps > 0:
            raise ConfigError(f"fps: must be positive, got {fps}")
        stems = sorted({p.name.split("_")[0] for p in self.path.glob("*_color.png")})
        if not stems:
            raise InputFileError(self.path, "not a NOCS scene folder (no NNNN_color.png)")
        if all(s.isdigit() for s in stems):
            stems.sort(key=int)
            numbers = np.array([int(s) for s in stems], dtype=np.float64)
        else:
            numbers = np.arange(len(stems), dtype=np.float64)
        self.stems = stems
        self.scene = self.path.name
        self.timestamps_s = numbers / fps
        self.variant = self._detect_variant() if variant == "auto" else variant
        first_color = self._prefix(0) + "_color.png"
        height, width = read_image(first_color).shape[:2]
        self._intrinsics_given = intrinsics is not None
        if intrinsics is None:
            fx, fy, cx, cy = REAL_INTRINSICS if self.variant == "real" else CAMERA_INTRINSICS
            intrinsics = Intrinsics(fx, fy, cx, cy, width, height)
        elif (intrinsics.width, intrinsics.height) != (width, height):
            raise InputFileError(first_color, f"size {width}x{height} does not match the given intrinsics' "
                                              f"{intrinsics.width}x{intrinsics.height}")
        self.intrinsics = intrinsics
        self.composed_depth_dir = None if composed_depth_dir is None else Path(composed_depth_dir)
        self.models_dir = None if models_dir is None else Path(models_dir)
        self._extents_cache: dict[str, np.ndarray] = {}
        self.gt_dir = None if gt_dir is None else Path(gt_dir)
        self._gt_paths = self._index_gt() if self.gt_dir is not None else {}

    def __len__(self) -> int:
        return len(self.stems)

    def _prefix(self, index: int) -> str:
        return str(self.path / self.stems[index])

    def _detect_variant(self) -> str:
        for index in range(min(len(self.stems), 10)):
            meta_path = Path(self._prefix(index) + "_meta.txt")
            if meta_path.is_file():
                rows = read_nocs_meta(meta_path)
                if rows:
                    return "real" if rows[0].synset is None else "camera"
        depth = read_image(self._prefix(0) + "_depth.png")
        return "camera" if depth.ndim == 3 else "real"

    def _index_gt(self) -> dict[str, Path]:
        if not self.gt_dir.is_dir():
            raise InputFileError(self.gt_dir, "ground-truth folder not found")
        pattern = re.compile(rf"^results_.+_{re.escape(self.scene)}_(\d+)\.pkl$")
        found: dict[str, Path] = {}
        for name in sorted(os.listdir(self.gt_dir)):
            m = pattern.match(name)
            if m:
                if m.group(1) in found:
                    raise InputFileError(self.gt_dir / name, f"a second ground-truth pickle for image "
                                                             f"{m.group(1)} (also {found[m.group(1)].name})")
                found[m.group(1)] = self.gt_dir / name
        if not found:
            raise InputFileError(self.gt_dir, f"no ground-truth pickle results_*_{self.scene}_NNNN.pkl for scene {self.scene!r}")
        return found

    def _extents(self, row: NocsMetaRow) -> np.ndarray | None:
        if self.models_dir is None:
            return None
        if row.model_name not in self._extents_cache:
            if row.synset is None:
                path = self.models_dir / f"{row.model_id}.txt"
            else:
                path = self.models_dir / row.synset / row.model_id / "bbox.txt"
            try:
                values = np.loadtxt(path, dtype=np.float64, ndmin=1)
            except FileNotFoundError:
                raise InputFileError(path, "file not found") from None
            except OSError as exc:  # e.g. a model name from the meta file too long for a file name
                raise InputFileError(path, f"cannot read: {exc.strerror or exc}") from None
            except ValueError as exc:
                raise InputFileError(path, f"not a table of numbers: {' '.join(str(exc).split())}") from None
            if row.synset is None:
                if values.shape != (3,) or not np.linalg.norm(values) > 0:
                    raise InputFileError(path, f"expected 3 positive box extents, got shape {values.shape}")
                extents = values / np.linalg.norm(values)
            else:
                if values.shape != (2, 3):
                    raise InputFileError(path, f"expected 2 rows of 3 numbers (max, min corner), got shape {values.shape}")
                extents = values[0] - values[1]
            if not np.all(extents > 0):
                raise InputFileError(path, "box extents must be positive")
            self._extents_cache[row.model_name] = extents
        return self._extents_cache[row.model_name]

    def _read_depth_m(self, prefix: str) -> np.ndarray:
        if self.composed_depth_dir is not None:
            path = self.composed_depth_dir / f"{Path(prefix).name}_composed.png"
        else:
            path = Path(prefix + "_depth.png")
        mm = decode_nocs_depth_mm(read_image(path), path)
        check_size(mm, self.intrinsics.width, self.intrinsics.height, path, "the colour image's")
        return mm.astype(np.float32) / np.float32(DEPTH_SCALE)

    def frame(self, index: int, parts: frozenset[str] | None = None) -> Frame:
        """Frame ``index``; parts : the optional fields to read (mvrope.types.FRAME_PARTS), None = all."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame {index} out of range 0..{len(self) - 1}")
        want = set(FRAME_PARTS) if parts is None else set(parts)
        prefix = self._prefix(index)
        I = self.intrinsics
        color_path = prefix + "_color.png"
        color = read_rgb8(color_path)
        check_size(color, I.width, I.height, color_path, "the intrinsics'")
        depth_m = self._read_depth_m(prefix) if "depth_m" in want else None
        if not want & {"mask", "nocs", "instances"}:
            return Frame(index=index, timestamp_s=float(self.timestamps_s[index]), color_rgb=color, depth_m=depth_m)
        mask_path = prefix + "_mask.png"
        mask = read_nocs_mask(mask_path)
        check_size(mask, I.width, I.height, mask_path, "the colour image's")
        meta_path = Path(prefix + "_meta.txt")
        rows = read_nocs_meta(meta_path)

        present = set(np.unique(mask).tolist())
        foreground = sorted((r for r in rows if r.class_id > 0 and r.inst_id in present), key=lambda r: r.inst_id)
        fg_ids = np.array([r.inst_id for r in foreground], dtype=np.uint8)
        mask = np.where(np.isin(mask, fg_ids), mask, np.uint8(BACKGROUND_ID)).astype(np.uint8)
        nocs = None
        if "nocs" in want:
            coord_path = prefix + "_coord.png"
            coord = to_rgb8(read_image(coord_path), coord_path)
            check_size(coord, I.width, I.height, coord_path, "the colour image's")
            nocs = coord_png_to_nocs(coord, mask != BACKGROUND_ID).astype(np.float32)
        instances = self._instances(self.stems[index], foreground) if "instances" in want else ()
        return Frame(index=index, timestamp_s=float(self.timestamps_s[index]), color_rgb=color, depth_m=depth_m,
                     mask=mask if "mask" in want else None, nocs=nocs, instances=instances)

    def _instances(self, stem: str, foreground: list[NocsMetaRow]) -> tuple[FrameInstance, ...]:
        n = len(foreground)
        RTs = scales = handles = None
        gt_path = self._gt_paths.get(stem)
        if gt_path is None and self.gt_dir is not None:
            log.debug("%s: no ground-truth pickle for image %s in %s", self.path, stem, self.gt_dir)
        if gt_path is not None:
            gt = read_pickle_dict(gt_path)
            if "gt_RTs" not in gt:
                raise InputFileError(gt_path, "missing key 'gt_RTs'")
            try:
                count = len(gt["gt_RTs"])
            except TypeError:
                raise InputFileError(gt_path, "gt_RTs: not an array") from None
            if count != n:
                raise InputFileError(gt_path, f"{count} ground-truth poses for {n} instances "
                                              f"(meta lines with class 1..6 present in the mask)")
            RTs = _gt_array(gt, "gt_RTs", (n, 4, 4), gt_path)
            class_ids = _gt_array(gt, "gt_class_ids", (n,), gt_path)
            if class_ids is not None and not np.array_equal(class_ids, [r.class_id for r in foreground]):
                raise InputFileError(gt_path, f"gt_class_ids {class_ids.astype(int).tolist()} do not match the "
                                              f"meta file's {[r.class_id for r in foreground]}")
            scales = _gt_array(gt, "gt_scales", (n, 3), gt_path)
            key = "gt_handle_visibility" if "gt_handle_visibility" in gt else "handle_visibility"
            handles = _gt_array(gt, key, (n,), gt_path)
        out = []
        for k, row in enumerate(foreground):
            extents = scales[k] if scales is not None else self._extents(row)
            out.append(FrameInstance(
                inst_id=row.inst_id, class_id=row.class_id, model_name=row.model_name,
                T_cam_obj_sim3=None if RTs is None else RTs[k].copy(),
                nocs_extents=None if extents is None else np.array(extents, dtype=np.float64),
                handle_visible=True if handles is None else bool(handles[k])))
        return tuple(out)

    def to_sequence(self) -> Sequence:
        """The scene as the readers' common :class:`mvrope.types.Sequence` (no camera poses)."""
        meta = {"source": "nocs", "variant": self.variant, "scene": self.scene, "stems": list(self.stems),
                "depth_scale": DEPTH_SCALE,
                "intrinsics_source": "given" if self._intrinsics_given else "NOCS release (detect_eval.py)",
                "timestamps": "frame number / fps (the release has none)",
                "gt_dir": None if self.gt_dir is None else str(self.gt_dir),
                "depth_source": "composed" if self.composed_depth_dir is not None else "depth"}
        return Sequence(name=str(self.path), intrinsics=self.intrinsics, timestamps_s=self.timestamps_s,
                        load_frame=self.frame, meta=meta)


def read_nocs_scene(path: str | Path, **options) -> Sequence:
    """Open a NOCS REAL275/CAMERA scene folder; options as :class:`NocsScene`."""
    return NocsScene(path, **options).to_sequence()
