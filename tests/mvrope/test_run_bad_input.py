"""Issue 13's bad input for ``mvrope run``: missing frames, depth of the wrong size, no intrinsics,
an empty scene and a mask folder that does not match the frames. Each is one line on stderr naming
the file, exit 2, and no OUT (nor a temporary folder) left behind; the check comes before the SLAM
or any keyframe, so a recording that would fail at its last keyframe fails at once."""

import json
import os
import sys
from pathlib import Path

import cv2
import pytest

from mvrope.cli import main as mvrope_main
from mvrope.errors import InputFileError
from mvrope.io.frame_files import check_frame_files
from mvrope.io.mask_folder import MaskFolder

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fuzz"))
from fuzz_folders import write_euroc, write_mask_folder, write_project_sequence, write_tum_rgbd  # noqa: E402

N_FRAMES = 4
ORACLES = ["--oracle", "poses", "--oracle", "depth", "--oracle", "nocs", "--keyframe-every", "3", "--no-progress"]
"""Every stage from the ground truth and keyframes 0 and 3 only: frames 1 and 2 are read by no
stage, so a fault there shows that the folder is checked as a whole, not keyframe by keyframe."""


@pytest.fixture
def seq(tmp_path):
    return write_project_sequence(tmp_path / "seq", n_frames=N_FRAMES)


def run_fails_cleanly(seq_path: Path, tmp_path: Path, capsys, *extra) -> str:
    """Run the CLI; assert exit 2, one stderr line, no OUT and no temporary folder; return the line."""
    out = tmp_path / "out"
    capsys.readouterr()
    code = mvrope_main(["run", str(seq_path), "--out", str(out), *ORACLES, *map(str, extra)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1, err
    assert not out.exists()
    assert not list(tmp_path.glob(".out.*")), "a temporary folder was left behind"
    return err[0]


def test_the_undamaged_sequence_and_mask_folder_run(seq, tmp_path, capsys):
    masks = write_mask_folder(tmp_path / "masks", n_frames=N_FRAMES)
    assert mvrope_main(["run", str(seq), "--out", str(tmp_path / "out"), *ORACLES, "--masks", str(masks)]) == 0


@pytest.mark.parametrize("part", ["color.png", "depth.png", "depth_gt.png", "mask.png", "coord.png", "meta.txt",
                                  "right.png"])
def test_a_frame_file_missing_from_a_frame_no_keyframe_reads_is_one_line(seq, tmp_path, capsys, part):
    os.remove(seq / f"0002_{part}")
    line = run_fails_cleanly(seq, tmp_path, capsys)
    assert f"{seq / f'0002_{part}'}: missing (3 of the 4 frames have one)" in line


def test_a_whole_frame_missing_names_its_colour_image(seq, tmp_path, capsys):
    for f in seq.glob("0001_*"):
        f.unlink()
    assert f"{seq / '0001_color.png'}: missing" in run_fails_cleanly(seq, tmp_path, capsys)


def test_frames_beyond_the_timestamps_are_one_line(seq, tmp_path, capsys):
    meta = json.loads((seq / "sequence.json").read_text())
    meta["timestamps"] = meta["timestamps"][:3]
    (seq / "sequence.json").write_text(json.dumps(meta))
    (seq / "groundtruth.txt").write_text("".join((seq / "groundtruth.txt").read_text().splitlines(True)[:4]))
    line = run_fails_cleanly(seq, tmp_path, capsys)
    assert "0003_" in line and "frame 3 is beyond the 3 frames of sequence.json's timestamps" in line


def test_depth_of_the_wrong_size_is_one_line(seq, tmp_path, capsys):
    path = seq / "0002_depth.png"
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert cv2.imwrite(str(path), depth[:-1])
    line = run_fails_cleanly(seq, tmp_path, capsys)
    height, width = depth.shape
    assert f"{path}: size {width}x{height - 1} does not match the intrinsics' {width}x{height}" in line


def test_no_intrinsics_is_one_line(seq, tmp_path, capsys):
    meta = json.loads((seq / "sequence.json").read_text())
    del meta["intrinsics"]
    (seq / "sequence.json").write_text(json.dumps(meta))
    assert f"{seq / 'sequence.json'}: missing key 'intrinsics'" in run_fails_cleanly(seq, tmp_path, capsys)


def test_a_sequence_with_no_frames_is_one_line(seq, tmp_path, capsys):
    for f in seq.glob("000*"):
        f.unlink()
    meta = json.loads((seq / "sequence.json").read_text())
    meta["timestamps"] = []
    (seq / "sequence.json").write_text(json.dumps(meta))
    (seq / "groundtruth.txt").unlink()
    assert f"{seq / 'sequence.json'}: timestamps: no frames" in run_fails_cleanly(seq, tmp_path, capsys)


def test_an_empty_folder_is_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert "not a recognised recording folder" in run_fails_cleanly(tmp_path / "empty", tmp_path, capsys)


def test_recordings_in_other_formats_with_no_frames_are_one_line(tmp_path, capsys):
    tum = write_tum_rgbd(tmp_path / "tum")
    (tum / "rgb.txt").write_text("# timestamp filename\n")
    assert f"{tum / 'rgb.txt'}: no entries" in run_fails_cleanly(tum, tmp_path, capsys, "--masks", "gt")
    euroc = write_euroc(tmp_path / "euroc")
    (euroc / "mav0" / "cam0" / "data.csv").write_text("#timestamp [ns],filename\n")
    assert "data.csv: no images listed" in run_fails_cleanly(euroc, tmp_path, capsys)


def test_a_scene_with_no_objects_runs_and_says_it_found_none(seq, tmp_path, capsys):
    """No object in view is a valid recording (the trajectory is still the answer), so it is not an
    error; the summary says plainly that nothing was found, and objects.json is an empty list."""
    for k in range(N_FRAMES):
        mask = cv2.imread(str(seq / f"{k:04d}_mask.png"), cv2.IMREAD_UNCHANGED)
        mask[:] = 255
        assert cv2.imwrite(str(seq / f"{k:04d}_mask.png"), mask)
        (seq / f"{k:04d}_meta.txt").write_text("")
    (seq / "objects.json").write_text("[]")
    capsys.readouterr()
    assert mvrope_main(["run", str(seq), "--out", str(tmp_path / "out"), *ORACLES]) == 0
    assert "0 objects (no object was found" in capsys.readouterr().out
    assert json.loads((tmp_path / "out" / "objects.json").read_text()) == []
    assert (tmp_path / "out" / "trajectory.txt").is_file()


def test_a_mask_folder_for_fewer_frames_is_one_line(seq, tmp_path, capsys):
    masks = write_mask_folder(tmp_path / "masks", n_frames=N_FRAMES - 1)
    line = run_fails_cleanly(seq, tmp_path, capsys, "--masks", masks)
    assert f"{masks / '0003_mask.png'}: missing (3 of the 4 frames have one)" in line


def test_a_mask_folder_for_more_frames_is_one_line(seq, tmp_path, capsys):
    masks = write_mask_folder(tmp_path / "masks", n_frames=N_FRAMES + 2)
    line = run_fails_cleanly(seq, tmp_path, capsys, "--masks", masks)
    assert f"{masks / '0004_mask.png'}: frame 4 is beyond the 4 frames of the sequence" in line


def test_a_mask_folder_missing_a_meta_file_no_keyframe_reads_is_one_line(seq, tmp_path, capsys):
    masks = write_mask_folder(tmp_path / "masks", n_frames=N_FRAMES)
    (masks / "0001_meta.txt").unlink()
    assert f"{masks / '0001_meta.txt'}: missing" in run_fails_cleanly(seq, tmp_path, capsys, "--masks", masks)


def test_a_mask_folder_at_another_resolution_is_one_line(seq, tmp_path, capsys):
    masks = write_mask_folder(tmp_path / "masks", n_frames=N_FRAMES)
    for k in range(N_FRAMES):
        path = masks / f"{k:04d}_mask.png"
        mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert cv2.imwrite(str(path), cv2.resize(mask, (2 * mask.shape[1], 2 * mask.shape[0]),
                                                 interpolation=cv2.INTER_NEAREST))
    line = run_fails_cleanly(seq, tmp_path, capsys, "--masks", masks)
    assert f"{masks / '0000_mask.png'}: size" in line and "does not match the sequence's" in line


def test_check_frame_files_ignores_folder_level_files_and_reads_five_digit_frames(tmp_path):
    """Files without a frame prefix (sequence.json, imu.csv) are not frames; frame 10000 and on
    are written with five digits (frame_stem) and counted as such."""
    for name in ("sequence.json", "imu.csv", "0000_color.png", "0001_color.png"):
        (tmp_path / name).write_bytes(b"")
    check_frame_files(tmp_path, 2, "test", required=("color.png",))
    with pytest.raises(InputFileError, match="0002_color.png: missing"):
        check_frame_files(tmp_path, 3, "test", required=("color.png",))
    with pytest.raises(InputFileError, match="0000_depth.png: missing .every frame needs one"):
        check_frame_files(tmp_path, 2, "test", required=("depth.png",))
    (tmp_path / "10000_color.png").write_bytes(b"")
    with pytest.raises(InputFileError, match="10000_color.png: frame 10000 is beyond the 2 frames of test"):
        check_frame_files(tmp_path, 2, "test")


def test_a_mask_folder_opened_without_the_sequence_checks_nothing_up_front(tmp_path):
    """The library's own use (a folder read frame by frame, as before) stays possible."""
    masks = write_mask_folder(tmp_path / "masks", n_frames=2)
    (masks / "0001_mask.png").unlink()
    folder = MaskFolder(masks)
    assert folder.load(0, (12, 16))[1] == [(1, 6)]
    with pytest.raises(InputFileError, match="0001_mask.png"):
        folder.load(1, (12, 16))
