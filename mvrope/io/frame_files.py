"""Checks that a folder of per-frame files (``NNNN_<part>``, e.g. ``0007_depth.png``) is whole:
every part that one frame has, every frame has, and no file belongs to a frame the folder does not
hold. A frame lost from the middle of a recording or a mask folder from another recording is then
one error at open time, naming the file, instead of a failure minutes later at the keyframe that
needs it (or none, where no keyframe does)."""

from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path

from mvrope.errors import InputFileError

FRAME_FILE = re.compile(r"^(\d{4,})_(.+)$")
"""A per-frame file name: the frame index (4 or more digits, as frame_stem writes it), then the part."""


def frame_parts(folder: Path) -> dict[str, dict[int, str]]:
    """{part (e.g. "depth.png"): {frame index: file name}} of the per-frame files in ``folder``."""
    parts: dict[str, dict[int, str]] = defaultdict(dict)
    for entry in folder.iterdir():
        match = FRAME_FILE.match(entry.name)
        if match:
            parts[match.group(2)][int(match.group(1))] = entry.name
    return dict(parts)


def check_frame_files(folder: Path, n_frames: int, counted_by: str, required: tuple[str, ...] = ()) -> None:
    """Raise InputFileError unless every part in ``folder`` exists for frames 0..n_frames-1 and for
    no other frame; ``required`` parts must exist even where no frame has them. ``counted_by`` says
    where n_frames comes from (for the message), e.g. "sequence.json's timestamps"."""
    parts = frame_parts(folder)
    for part in required:
        parts.setdefault(part, {})
    for part in sorted(parts):
        have = parts[part]
        beyond = sorted(i for i in have if i >= n_frames)
        if beyond:
            raise InputFileError(folder / have[beyond[0]], f"frame {beyond[0]} is beyond the {n_frames} frames "
                                                           f"of {counted_by}")
        missing = sorted(set(range(n_frames)) - set(have))
        if missing:
            others = f"{len(have)} of the {n_frames} frames have one" if have else "every frame needs one"
            more = f", {len(missing)} frames lack it" if len(missing) > 1 else ""
            raise InputFileError(folder / f"{missing[0]:04d}_{part}", f"missing ({others}{more})")


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk, without decoding the image."""
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError as exc:
        raise InputFileError(path, f"cannot read: {exc.strerror or exc}") from None
    if len(head) < 24 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise InputFileError(path, "not a PNG file")
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def check_png_sizes(folder: Path, width: int, height: int, what: str) -> None:
    """Raise InputFileError unless every per-frame PNG in ``folder`` is width x height pixels
    (``what`` names where that size comes from, for the message)."""
    for part, files in sorted(frame_parts(folder).items()):
        if not part.endswith(".png"):
            continue
        for index in sorted(files):
            w, h = png_size(folder / files[index])
            if (w, h) != (width, height):
                raise InputFileError(folder / files[index], f"size {w}x{h} does not match {what} {width}x{height}")
