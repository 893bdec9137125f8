"""Hand a generated sequence to other SLAM and VIO systems: ``export_sequence(SEQ, format, OUT)``.

Formats, one module each (its docstring says what maps to what):

- ``"tum"``: a TUM RGB-D folder, :mod:`.tum_rgbd` (ORB-SLAM3, DROID-SLAM, DPVO, evo)
- ``"euroc"``: a EuRoC MAV folder in the ASL layout, :mod:`.euroc` (ORB-SLAM3, Kimera, OpenVINS's
  and VINS-Fusion's EuRoC settings, evo)
- ``"rosbag2"``: a ROS 2 bag, :mod:`.rosbag2` (VINS-Fusion, OpenVINS, any ROS 2 node)

What every format reads from the sequence is :mod:`.source`. An export is written into a hidden
temporary folder and renamed into place (:class:`mvrope.io.atomic.AtomicDirectory`): it appears
whole or not at all. A sequence that cannot fill a format (EuRoC without an IMU, TUM RGB-D
without depth) is an InputFileError naming the sequence, before anything is written.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from mvrope.errors import ConfigError, InputFileError
from mvrope.export import euroc, rosbag2, tum_rgbd
from mvrope.export.source import EXPORT_INFO_FILE, ExportSource
from mvrope.io.atomic import AtomicDirectory

log = logging.getLogger(__name__)

_WRITERS = {module.FORMAT: module for module in (tum_rgbd, euroc, rosbag2)}
FORMATS: tuple[str, ...] = tuple(_WRITERS)


@dataclass(frozen=True)
class ExportSummary:
    """What :func:`export_sequence` wrote: out (its folder), format, frames, streams (what maps to
    what, as in export.json)."""

    out: Path
    format: str
    frames: int
    streams: dict

    def describe(self) -> str:
        written = ", ".join(k for k in self.streams if k != "left_out")
        return f"{self.out}: {self.format} export of {self.frames} frames ({written})"


def _check_out(sequence: Path, out: Path) -> None:
    seq, dest = sequence.resolve(), out.resolve()
    if dest == seq or dest in seq.parents:
        raise InputFileError(out, f"would replace the sequence it exports ({sequence}); choose another --out")
    if seq in dest.parents:
        raise InputFileError(out, f"is inside the sequence folder {sequence}; choose a folder outside it")


def export_sequence(sequence: str | Path, format: str, out: str | Path, *, overwrite: bool = False,
                    progress=None) -> ExportSummary:
    """Export the sequence folder ``sequence`` to ``out`` in ``format`` (one of FORMATS).

    progress : optional callable(done, total) over the frames. Raises ConfigError for an unknown
    format, InputFileError for a missing or unfit sequence or an existing ``out`` without
    ``overwrite``; nothing is left at ``out`` then.
    """
    if format not in _WRITERS:
        raise ConfigError(f"format: expected one of {', '.join(FORMATS)}, got {format!r}")
    sequence, out = Path(sequence), Path(out)
    writer = _WRITERS[format]
    source = ExportSource(sequence)
    _check_out(sequence, out)
    writer.check(source)
    with AtomicDirectory(out, overwrite=overwrite) as folder:
        streams = writer.write(source, folder.path, out.name, progress)
        info = {**source.provenance(), "format": format, "streams": streams}
        (folder.path / EXPORT_INFO_FILE).write_text(json.dumps(info, indent=2) + "\n")
        final = folder.commit()
    summary = ExportSummary(final, format, len(source), streams)
    log.debug("%s", summary.describe())
    return summary


__all__ = ["FORMATS", "ExportSource", "ExportSummary", "export_sequence"]
