"""Instance masks written by the user's own segmenter: a folder with ``NNNN_mask.png`` (uint8,
255 = background, else the instance id) and ``NNNN_meta.txt`` ("<inst_id> <class_id> [<name>]")
per frame, as the sequence-folder layout writes them (``mvrope run --masks DIR``).

The masks are pixel-aligned with the frames as the reader loads them, which ``Sequence.intrinsics``
describes: for EuRoC, the undistorted and (with a stereo pair) rectified images, not the files as
recorded (mvrope.io.readers.euroc)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mvrope.errors import InputFileError
from mvrope.io.frame_files import check_frame_files
from mvrope.io.sequence_folder import frame_stem, read_mask_png, read_meta
from mvrope.types import CATEGORIES


class MaskFolder:
    """Reads one frame's mask and labels at a time; every problem is an InputFileError naming the file."""

    def __init__(self, path: str | Path, n_frames: int | None = None, shape: tuple[int, int] | None = None):
        """``n_frames``, ``shape`` (H, W): the sequence's frame count and image size; given, the
        folder must hold a mask and a meta file for exactly those frames, and frame 0's mask must be
        of that size (a folder made for another recording fails here, not at a later keyframe)."""
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputFileError(self.path, "mask folder not found")
        if n_frames is not None:
            check_frame_files(self.path, n_frames, "the sequence", required=("mask.png", "meta.txt"))
        if shape is not None and n_frames:
            self.load(0, shape)

    def load(self, index: int, shape: tuple[int, int]) -> tuple[np.ndarray, list[tuple[int, int]]]:
        """(mask (H, W) uint8, [(inst_id, class_id)]) of frame ``index``; ``shape`` (H, W) is the frame's.
        The labels are the meta lines whose id is in the mask: a meta file may list every instance
        of the scene, in view or not, as the sequence folders' do (the NOCS loader's rule)."""
        stem = self.path / frame_stem(index)
        mask = read_mask_png(Path(f"{stem}_mask.png"))
        if mask.shape != tuple(shape):
            raise InputFileError(f"{stem}_mask.png", f"size {mask.shape[1]}x{mask.shape[0]} does not "
                                                     f"match the sequence's {shape[1]}x{shape[0]}")
        labels = [(inst_id, class_id) for inst_id, class_id, _ in read_meta(Path(f"{stem}_meta.txt"))]
        for inst_id, class_id in labels:
            if not 1 <= class_id <= len(CATEGORIES):
                raise InputFileError(f"{stem}_meta.txt", f"class id {class_id} is not a NOCS class")
        present = set(np.unique(mask).tolist())
        return mask, [(inst_id, class_id) for inst_id, class_id in labels if inst_id in present]
