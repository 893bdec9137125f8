"""``mvrope export`` on bad input: a one-line error naming the problem, exit status 2, and no
folder (not even a partial or hidden one) at --out; --overwrite replaces an export whole."""

import json
import shutil

import pytest

from mvrope.cli import main as mvrope_main


def without_imu(seq, dst):
    """A copy of ``seq`` as `mvrope generate` writes it without --imu."""
    shutil.copytree(seq, dst)
    for name in ("imu.csv", "imu_gt.csv"):
        (dst / name).unlink()
    meta = json.loads((dst / "sequence.json").read_text())
    del meta["T_cam_imu"], meta["sensors"]["imu"]
    (dst / "sequence.json").write_text(json.dumps(meta))
    return dst


def without_depth(seq, dst):
    shutil.copytree(seq, dst)
    for path in dst.glob("*_depth*.png"):
        path.unlink()
    return dst


def run_export(capsys, *args):
    code = mvrope_main(["export", *map(str, args), "--no-progress"])
    return code, capsys.readouterr().err.strip()


def leftovers(parent, name):
    """Anything at or beside ``name`` in ``parent`` that an export would have written."""
    return sorted(p.name for p in parent.iterdir() if p.name == name or p.name.startswith(f".{name}."))


@pytest.mark.parametrize("fmt, damage, problem", [
    ("euroc", without_imu, "has no IMU (imu.csv and T_cam_imu), and EuRoC's body frame is the IMU"),
    ("tum", without_depth, "has no depth images (NNNN_depth.png), which TUM RGB-D needs"),
])
def test_a_format_the_sequence_cannot_fill_is_a_one_line_error_and_writes_nothing(
        generated, tmp_path, capsys, fmt, damage, problem):
    seq = damage(generated("pinhole"), tmp_path / "seq")
    code, err = run_export(capsys, seq, "--format", fmt, "--out", tmp_path / "out")
    assert code == 2 and "\n" not in err
    assert err.startswith(f"mvrope export: error: {seq}: {problem}")
    assert leftovers(tmp_path, "out") == []


def test_a_missing_sequence_is_a_one_line_error_naming_it(tmp_path, capsys):
    code, err = run_export(capsys, tmp_path / "nope", "--format", "tum", "--out", tmp_path / "out")
    assert code == 2 and err == f"mvrope export: error: {tmp_path / 'nope'}: not found"
    (tmp_path / "empty").mkdir()
    code, err = run_export(capsys, tmp_path / "empty", "--format", "rosbag2", "--out", tmp_path / "out")
    assert code == 2 and err == f"mvrope export: error: {tmp_path / 'empty'}: not a sequence folder (no sequence.json)"
    assert leftovers(tmp_path, "out") == []


def test_an_existing_out_needs_overwrite_and_is_then_replaced_whole(generated, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code, err = run_export(capsys, generated("pinhole"), "--format", "tum", "--out", out)
    assert code == 2 and "\n" not in err and "folder exists and is not empty (pass --overwrite to replace it)" in err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"] and leftovers(tmp_path, "out") == ["out"]
    code, _ = run_export(capsys, generated("pinhole"), "--format", "tum", "--out", out, "--overwrite")
    assert code == 0 and not (out / "keep.txt").exists() and (out / "rgb.txt").is_file()
    assert json.loads((out / "export.json").read_text())["seed"] == 23
    assert leftovers(tmp_path, "out") == ["out"]


def test_an_out_that_would_replace_the_sequence_is_refused(generated, tmp_path, capsys):
    seq = tmp_path / "seq"
    shutil.copytree(generated("pinhole"), seq)
    before = sorted(p.name for p in seq.iterdir())
    code, err = run_export(capsys, seq, "--format", "euroc", "--out", seq, "--overwrite")
    assert code == 2 and err == f"mvrope export: error: {seq}: would replace the sequence it exports ({seq}); choose another --out"
    code, err = run_export(capsys, seq, "--format", "euroc", "--out", seq / "euroc")
    assert code == 2 and "is inside the sequence folder" in err
    assert sorted(p.name for p in seq.iterdir()) == before


def test_an_unknown_format_is_a_config_error_of_the_library():
    from mvrope.errors import ConfigError
    from mvrope.export import export_sequence

    with pytest.raises(ConfigError, match="format: expected one of tum, euroc, rosbag2, got 'kitti'"):
        export_sequence("seq", "kitti", "out")


def test_the_command_line_offers_the_formats_the_library_writes():
    from mvrope.cli.export import FORMATS as CLI_FORMATS
    from mvrope.export import FORMATS

    assert CLI_FORMATS == FORMATS
