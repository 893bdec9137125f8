"""``mvrope view SEQ_OR_OUT``: a rerun recording of a sequence or of a run, to a viewer or a .rrd file."""

from __future__ import annotations

import os
from pathlib import Path

from mvrope.errors import ConfigError, InputFileError


def register(sub) -> None:
    p = sub.add_parser("view", help="look at a sequence or a run in 3D (rerun; the optional extra 'view')")
    p.add_argument("path", metavar="SEQ_OR_OUT", help="a sequence (any format the readers take) or a run's OUT folder")
    p.add_argument("--save", metavar="FILE.rrd", help="write the recording to this file instead of opening a viewer")
    p.add_argument("--sequence", metavar="SEQ", help="a run's sequence (default: the one its metrics.json names)")
    p.add_argument("--every", type=int, default=1, metavar="N", help="log every N-th frame (1)")
    p.add_argument("--point-stride", type=int, default=4, metavar="N",
                   help="depth points from every N-th pixel in each direction (4)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _run_sequence_path(out_dir: Path, given: str | None, metrics: dict) -> Path | None:
    """The sequence of a run: --sequence, else metrics.json's (as written, or beside the run)."""
    if given is not None:
        if not Path(given).exists():
            raise InputFileError(given, "sequence not found")
        return Path(given)
    named = metrics.get("sequence")
    if not named:
        return None
    for candidate in (Path(named), out_dir.parent / Path(named).name):
        if candidate.exists():
            return candidate
    return None


def run(args) -> int:
    from mvrope.cli.generate import progress_bar
    from mvrope.io.readers import read_sequence
    from mvrope.viewer.layout import run_blueprint, sequence_blueprint
    from mvrope.viewer.recording import open_recording
    from mvrope.viewer.run_view import is_run_folder, log_run, read_run
    from mvrope.viewer.sequence_view import log_sequence, read_objects_json

    path = Path(args.path)
    if not path.exists():
        raise InputFileError(path, "not found")
    if args.every < 1 or args.point_stride < 1:
        raise ConfigError("--every and --point-stride must be >= 1")
    save = Path(args.save) if args.save else None
    partial = None if save is None else save.with_name(f".{save.name}.partial")
    if save is not None and save.suffix != ".rrd":
        raise ConfigError(f"--save {save}: expected a .rrd file")
    is_run = is_run_folder(path)
    rec = open_recording(path.resolve().name, save=partial, spawn=save is None,
                         blueprint=run_blueprint() if is_run else sequence_blueprint())
    try:
        if is_run:
            _, _, _, metrics = read_run(path)
            seq_path = _run_sequence_path(path, args.sequence, metrics)
            sequence = read_sequence(seq_path) if seq_path is not None else None
            n = len(sequence) if sequence is not None else 0
            counts = log_run(rec, path, sequence, args.every, args.point_stride,
                             progress_bar(max(n, 1), "view", args.no_progress))
            what = (f"run {path}: {counts['keyframes']} keyframes, {counts['objects']} objects"
                    + (f", {counts['frames']} frames of {seq_path}" if sequence is not None else ", no sequence found"))
        else:
            sequence = read_sequence(path)
            n = log_sequence(rec, sequence, read_objects_json(path) if path.is_dir() else [], args.every,
                             args.point_stride, progress_bar(len(sequence), "view", args.no_progress))
            what = f"sequence {path}: {n} frames"
        rec.flush()
        rec.disconnect()
        if save is not None:
            os.replace(partial, save)
    except BaseException:
        if partial is not None and partial.exists():
            partial.unlink()
        raise
    print(f"{what}; {'saved to ' + str(save) if save is not None else 'sent to the viewer'}")
    return 0
