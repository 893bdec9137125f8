"""Issue 14's list of malformed inputs: each gives the one-line error naming the file and exit
status 2 (through the command line where one reads it), never a traceback, and no partial output;
a failed write (disk full, no permission) leaves no partial folder."""

import errno
import json
import pickle
import struct
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from mvrope.cli import main as mvrope_main
from mvrope.errors import InputFileError
from mvrope.io.readers import read_sequence
from mvrope.io.nocs_results import load_results
from mvrope.io.sequence_folder import read_gt_pickle, read_meta
from mvrope.io.tum import read_tum

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fuzz"))
from fuzz_folders import (H, W, gt_dict, result_dict, tum_trajectory_text, write_euroc, write_mask_folder,  # noqa: E402
                          write_project_sequence)

ORACLES = ["--oracle", "poses", "--oracle", "depth", "--oracle", "nocs", "--keyframe-every", "1", "--no-progress"]
"""`mvrope run` with every stage from the ground truth: reads every part of every frame, in seconds."""


def one_line_error(argv, capsys, *named):
    """Run the CLI; assert exit 2 and exactly one line on stderr naming each of ``named``."""
    code = mvrope_main([str(a) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1, err
    for name in named:
        assert str(name) in err[0], err[0]
    return err[0]


def no_partial_output(out: Path) -> None:
    assert not out.exists()
    assert not list(out.parent.glob(f".{out.name}.*")), "a temporary folder was left behind"


@pytest.fixture
def seq(tmp_path):
    return write_project_sequence(tmp_path / "seq")


def edit_json(path: Path, **changes):
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


def test_the_valid_sequence_runs_so_the_failures_below_are_the_damage(seq, tmp_path, capsys):
    assert mvrope_main(["run", str(seq), "--out", str(tmp_path / "out"), *ORACLES]) == 0
    assert (tmp_path / "out" / "results" / "0001.pkl").is_file()


def test_a_non_utf8_meta_file_is_one_line_through_run(seq, tmp_path, capsys):
    (seq / "0001_meta.txt").write_bytes(b"1 6 mug_\xff\xfe\n")
    out = tmp_path / "out"
    line = one_line_error(["run", seq, "--out", out, *ORACLES], capsys, seq / "0001_meta.txt")
    assert "UTF-8" in line
    no_partial_output(out)


def test_a_non_utf8_meta_file_in_a_mask_folder_is_one_line_through_run_masks(seq, tmp_path, capsys):
    masks = write_mask_folder(tmp_path / "masks")
    (masks / "0000_meta.txt").write_bytes(b"\x80\x81 6\n")
    out = tmp_path / "out"
    one_line_error(["run", seq, "--out", out, "--masks", masks, *ORACLES], capsys, masks / "0000_meta.txt", "UTF-8")
    no_partial_output(out)
    with pytest.raises(InputFileError, match="UTF-8"):
        read_meta(masks / "0000_meta.txt")


@pytest.mark.parametrize("timestamps, problem", [
    ("0.0 0.1", "timestamps: expected a list of numbers, got str"),
    (0.5, "timestamps: expected a list of numbers, got shape ()"),
    ([0.0, [0.1, 0.2]], "ragged or not numbers"),
    ([[0.0], [0.1]], "got shape (2, 1)"),
    ([0.0, "x"], "ragged or not numbers"),
    ([0.0, None], "values must be finite"),
    ([], "no frames"),
])
def test_timestamps_that_are_not_a_flat_list_of_numbers_are_one_line_through_run(seq, tmp_path, capsys,
                                                                                timestamps, problem):
    edit_json(seq / "sequence.json", timestamps=timestamps)
    out = tmp_path / "out"
    one_line_error(["run", seq, "--out", out, *ORACLES], capsys, seq / "sequence.json", problem)
    no_partial_output(out)


@pytest.mark.parametrize("key", ["T_cam_imu", "T_left_right"])
@pytest.mark.parametrize("value, problem", [
    (np.eye(3).tolist(), "got shape (3, 3)"),
    (np.eye(4).ravel().tolist(), "got shape (16,)"),
    ([[1, 0, 0, 0], [0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1]], "ragged"),
    ("identity", "got str"),
])
def test_extrinsics_of_the_wrong_shape_are_one_line_through_run(seq, tmp_path, capsys, key, value, problem):
    edit_json(seq / "sequence.json", **{key: value})
    out = tmp_path / "out"
    one_line_error(["run", seq, "--out", out, *ORACLES], capsys, seq / "sequence.json", key, problem)
    no_partial_output(out)


@pytest.mark.parametrize("content, problem", [
    (b'[{"inst_id": 1, ', "not valid JSON"),
    (b"\xff\xfe[]", "not UTF-8"),
    (b'{"inst_id": 1}', "expected a JSON list"),
    (b"[" * 100_000 + b"]" * 100_000, "not valid JSON"),
])
def test_a_broken_objects_json_is_one_line_through_run(seq, tmp_path, capsys, content, problem):
    (seq / "objects.json").write_bytes(content)
    out = tmp_path / "out"
    one_line_error(["run", seq, "--out", out, *ORACLES], capsys, seq / "objects.json", problem)
    no_partial_output(out)


def test_a_coord_png_of_another_size_than_the_frame_is_one_line_through_run(seq, tmp_path, capsys):
    assert cv2.imwrite(str(seq / "0001_coord.png"), np.zeros((H - 2, W + 3, 3), np.uint8))
    out = tmp_path / "out"
    one_line_error(["run", seq, "--out", out, *ORACLES], capsys, seq / "0001_coord.png",
                   f"size {W + 3}x{H - 2} does not match")
    no_partial_output(out)


@pytest.mark.parametrize("key, value, problem", [
    ("gt_RTs", np.eye(4)[None, :3], "gt_RTs: expected shape (1, 4, 4), got (1, 3, 4)"),
    ("gt_RTs", np.eye(4), "gt_RTs: expected shape (1, 4, 4), got (4, 4)"),
    ("gt_scales", np.ones(3), "gt_scales: expected shape (1, 3), got (3,)"),
    ("gt_handle_visibility", np.array([True, False]), "gt_handle_visibility: expected shape (1,), got (2,)"),
    ("gt_class_ids", np.array([[6]]), "gt_class_ids: expected shape (G,), got (1, 1)"),
    ("inst_ids", np.array([1, 2]), "inst_ids: expected shape (1,), got (2,)"),
    ("gt_scales", np.array([["a", "b", "c"]]), "gt_scales: not a numeric array"),
    ("gt_RTs", np.full((1, 4, 4), np.nan), "gt_RTs: values must be finite"),
    ("gt_RTs", [np.eye(4), np.eye(3)], "gt_RTs: not a numeric array"),
])
def test_a_gt_pickle_with_arrays_of_the_wrong_shape_is_one_line_through_run(seq, tmp_path, capsys, key, value,
                                                                           problem):
    gt = gt_dict()
    gt[key] = value
    (seq / "0001_gt.pkl").write_bytes(pickle.dumps(gt))
    out = tmp_path / "out"
    one_line_error(["run", seq, "--out", out, *ORACLES], capsys, seq / "0001_gt.pkl", problem)
    no_partial_output(out)


def test_an_empty_gt_pickle_with_flat_empty_arrays_still_reads(tmp_path):
    path = tmp_path / "0000_gt.pkl"
    path.write_bytes(pickle.dumps({"gt_class_ids": np.zeros(0), "gt_RTs": np.zeros(0), "gt_scales": np.zeros(0),
                                   "gt_handle_visibility": np.zeros(0)}))
    gt = read_gt_pickle(path)
    assert gt["gt_RTs"].shape == (0, 4, 4) and gt["gt_scales"].shape == (0, 3)


class _Exploit:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (exec, (f"open({self.path!r}, 'w').close()",))


def test_a_hostile_gt_pickle_runs_nothing_and_is_one_line_through_run(seq, tmp_path, capsys):
    marker = tmp_path / "PWNED"
    gt = gt_dict()
    gt["x"] = _Exploit(str(marker))
    (seq / "0000_gt.pkl").write_bytes(pickle.dumps(gt))
    out = tmp_path / "out"
    one_line_error(["run", seq, "--out", out, *ORACLES], capsys, seq / "0000_gt.pkl", "builtins.exec")
    assert not marker.exists()
    no_partial_output(out)


def test_a_hostile_result_pickle_runs_nothing_and_is_one_line_through_eval_pose(tmp_path, capsys):
    marker = tmp_path / "PWNED"
    results = tmp_path / "results"
    results.mkdir()
    (results / "0000.pkl").write_bytes(pickle.dumps(result_dict()))
    hostile = result_dict()
    hostile["pred_scores"] = _Exploit(str(marker))
    (results / "0001.pkl").write_bytes(pickle.dumps(hostile))
    one_line_error(["eval-pose", results, "--json", tmp_path / "m.json"], capsys, results / "0001.pkl", "builtins.exec")
    assert not marker.exists() and not (tmp_path / "m.json").exists()


def test_a_hostile_pickle_in_a_nocs_gt_folder_runs_nothing(tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fuzz"))
    from fuzz_folders import write_nocs_real

    scene, gts = write_nocs_real(tmp_path / "scene_1", tmp_path / "gts")
    marker = tmp_path / "PWNED"
    (gts / "results_test_scene_1_0001.pkl").write_bytes(pickle.dumps({"gt_RTs": _Exploit(str(marker))}))
    sequence = read_sequence(scene, gt_dir=gts)
    with pytest.raises(InputFileError, match="builtins.exec") as info:
        sequence.frame(1)
    assert "results_test_scene_1_0001.pkl" in str(info.value) and not marker.exists()


@pytest.mark.parametrize("quaternion", ["1e200 0 0 1e200", "1e308 1e308 1e308 1e308", "3 0 0 0", "0 0 0 0.1"])
def test_tum_quaternions_far_from_unit_are_one_line_through_eval_traj(tmp_path, capsys, quaternion):
    est, gt = tmp_path / "est.txt", tmp_path / "gt.txt"
    gt.write_text(tum_trajectory_text())
    lines = tum_trajectory_text().splitlines()
    fields = lines[2].split()
    lines[2] = " ".join(fields[:4]) + " " + quaternion
    est.write_text("\n".join(lines) + "\n")
    line = one_line_error(["eval-traj", est, gt, "--json", tmp_path / "m.json"], capsys, est, "line 3")
    assert "not a unit quaternion" in line
    assert not (tmp_path / "m.json").exists()


def test_a_slightly_unnormalised_tum_quaternion_reads_as_the_unit_quaternion(tmp_path):
    """Printed to 4 decimals, as TUM's ground truth is: the norm is off by ~1e-4."""
    path = tmp_path / "gt.txt"
    path.write_text("0.0 0 0 0 0.7071 0 0 0.7071\n0.1 0 0 0 0.7072 0 0 0.7071\n")
    q = read_tum(path).q_xyzw
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(q[0], [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], rtol=0, atol=1e-15)


def test_tum_rgbd_groundtruth_with_huge_quaternions_is_one_line_through_run(tmp_path, capsys):
    from fuzz_folders import write_tum_rgbd

    folder = write_tum_rgbd(tmp_path / "rgbd_dataset_freiburg1_xyz")
    lines = (folder / "groundtruth.txt").read_text().splitlines()
    lines[3] = lines[3].rsplit(" ", 4)[0] + " 1e300 1e300 0 0"
    (folder / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    one_line_error(["run", folder, "--out", out, *ORACLES], capsys, folder / "groundtruth.txt",
                   "line 4", "not a unit quaternion")
    no_partial_output(out)


def test_euroc_groundtruth_with_huge_quaternions_is_one_line_through_run(tmp_path, capsys):
    root = write_euroc(tmp_path / "MH_01_easy")
    csv = root / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    lines = csv.read_text().splitlines()
    fields = lines[5].split(",")
    fields[4:8] = ["1e300", "-1e300", "1e300", "1e300"]
    lines[5] = ",".join(fields)
    csv.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    one_line_error(["run", root, "--out", out, *ORACLES], capsys, csv, "line 6", "not a unit quaternion")
    no_partial_output(out)


def test_euroc_cam1_at_another_resolution_than_cam0_is_one_line_through_run(tmp_path, capsys):
    root = write_euroc(tmp_path / "MH_01_easy", cam1_resolution=(W * 2, H * 2))
    out = tmp_path / "out"
    one_line_error(["run", root, "--out", out, *ORACLES], capsys, root / "mav0" / "cam1" / "sensor.yaml",
                   f"resolution {2 * W}x{2 * H} differs from cam0's {W}x{H}")
    no_partial_output(out)


@pytest.mark.parametrize("depth_scale", [1000.0, 5000.0, 250.0])
def test_depth_png_values_are_divided_by_the_sequences_depth_scale(tmp_path, depth_scale):
    folder = write_project_sequence(tmp_path / "seq", depth_scale=depth_scale)
    raw = cv2.imread(str(folder / "0000_depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw[0, 0] == round(0.5 * depth_scale)  # the file holds depth_scale units per metre
    frame = read_sequence(folder).frame(0)
    assert np.all(frame.depth_m == np.float32(0.5)) and np.all(frame.depth_gt_m == np.float32(0.5))


@pytest.mark.parametrize("depth_scale", [0, -1000, "1000", "1\n2", None, True, 1e400, 10 ** 400, [1000]])
def test_a_depth_scale_that_is_not_a_positive_number_is_one_line_through_run(seq, tmp_path, capsys, depth_scale):
    edit_json(seq / "sequence.json", depth_scale=depth_scale)
    out = tmp_path / "out"
    one_line_error(["run", seq, "--out", out, *ORACLES], capsys, seq / "sequence.json", "depth_scale")
    no_partial_output(out)


# ---------------------------------------------------------------------------------------------
# Failed writes: disk full, no permission

def _fail_when(monkeypatch, method: str, suffix: str, err: int = errno.ENOSPC):
    """Make pathlib.Path.<method> raise OSError(err) for paths ending in ``suffix``."""
    original = getattr(Path, method)

    def failing(self, *args, **kwargs):
        if str(self).endswith(suffix):
            raise OSError(err, f"simulated: {errno.errorcode[err]}", str(self))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Path, method, failing)


@pytest.mark.parametrize("suffix, err", [("0001_gt.pkl", errno.ENOSPC), ("0000_color.png", errno.EACCES),
                                         ("sequence.json", errno.ENOSPC)])
def test_a_failed_write_while_generating_leaves_no_sequence_and_is_one_line(tmp_path, capsys, monkeypatch,
                                                                          suffix, err):
    scene = tmp_path / "tiny.toml"
    scene.write_text("frames = 2\n[objects]\ncount = 1\n[camera]\nwidth = 32\nheight = 24\n")
    _fail_when(monkeypatch, "write_bytes", suffix, err)
    out = tmp_path / "seq"
    line = one_line_error(["generate", "--out", out, "--scene", scene, "--no-progress"], capsys, out)
    assert f"simulated: {errno.errorcode[err]}" in line and "cannot write" in line
    no_partial_output(out)


def test_a_failed_write_of_groundtruth_while_generating_leaves_no_sequence(tmp_path, capsys, monkeypatch):
    import mvrope.io.atomic as atomic

    original = atomic.os.replace

    def failing(src, dst):
        if str(dst).endswith("groundtruth.txt"):
            raise OSError(errno.ENOSPC, "simulated: ENOSPC", str(dst))
        return original(src, dst)

    monkeypatch.setattr(atomic.os, "replace", failing)
    scene = tmp_path / "tiny.toml"
    scene.write_text("frames = 2\n[objects]\ncount = 1\n[camera]\nwidth = 32\nheight = 24\n")
    out = tmp_path / "seq"
    one_line_error(["generate", "--out", out, "--scene", scene, "--no-progress"], capsys, out, "groundtruth.txt")
    no_partial_output(out)


@pytest.mark.parametrize("method, suffix", [("write_text", "objects.json"), ("write_text", "metrics.json"),
                                            ("write_bytes", "report.png")])
def test_a_failed_write_of_a_run_leaves_no_output_folder_and_is_one_line(seq, tmp_path, capsys, monkeypatch,
                                                                         method, suffix):
    _fail_when(monkeypatch, method, suffix)
    out = tmp_path / "out"
    line = one_line_error(["run", seq, "--out", out, *ORACLES], capsys, out, "simulated: ENOSPC")
    assert suffix in line
    no_partial_output(out)


def test_a_run_into_a_folder_it_may_not_create_is_one_line(seq, tmp_path, capsys, monkeypatch):
    import mvrope.io.atomic as atomic

    original = atomic.tempfile.mkdtemp
    out = tmp_path / "out"

    def refused(*args, dir=None, **kwargs):
        if dir is not None and Path(dir) == out.parent:
            raise PermissionError(errno.EACCES, "Permission denied", str(dir))
        return original(*args, dir=dir, **kwargs)

    monkeypatch.setattr(atomic.tempfile, "mkdtemp", refused)
    one_line_error(["run", seq, "--out", out, *ORACLES], capsys, out, "Permission denied")
    no_partial_output(out)


def test_a_failed_commit_rename_keeps_the_old_run_and_leaves_no_temporary_folder(seq, tmp_path, capsys, monkeypatch):
    import mvrope.io.atomic as atomic

    out = tmp_path / "out"
    assert mvrope_main(["run", str(seq), "--out", str(out), *ORACLES]) == 0
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    original = atomic.os.replace

    def failing(src, dst):
        if Path(dst) == out and str(src).endswith(".partial"):  # the new run's rename, not the restore
            raise OSError(errno.EROFS, "Read-only file system", str(dst))
        return original(src, dst)

    monkeypatch.setattr(atomic.os, "replace", failing)
    one_line_error(["run", seq, "--out", out, "--overwrite", *ORACLES], capsys, out, "Read-only file system")
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before  # the old run is back in place
    assert not list(tmp_path.glob(".out.*"))


def test_a_failed_write_while_making_a_data_set_leaves_no_partial_scene_folder(tmp_path, capsys, monkeypatch):
    _fail_when(monkeypatch, "write_bytes", "0000_meta.txt")
    out = tmp_path / "data"
    scene = out / "train" / "00000"
    one_line_error(["dataset", "make", "--kind", "camera", "--out", out, "--images", "1", "--views-per-scene", "1",
                    "--no-progress"], capsys, scene, "simulated: ENOSPC")
    assert not scene.exists()
    assert not [p for p in out.rglob("*") if ".partial" in p.name]


def test_an_input_error_survives_pickling_so_worker_processes_report_it():
    err = InputFileError("/data/train/00003", "cannot write 0000_meta.txt: No space left on device")
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is InputFileError and (back.path, back.problem, str(back)) == (err.path, err.problem, str(err))


def test_an_input_error_in_a_spawned_worker_reaches_the_parent_instead_of_hanging_the_pool(tmp_path):
    import multiprocessing

    from mvrope.io.tum import read_tum

    missing = tmp_path / "missing.txt"
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        with pytest.raises(InputFileError, match="file not found") as info:
            pool.apply_async(read_tum, (missing,)).get(timeout=120)
    assert info.value.path == str(missing)


def test_a_pickle_with_a_huge_memo_index_is_refused_before_the_unpickler_grows_its_memo(tmp_path):
    """Found by the long fuzz run: LONG_BINPUT 795631973 made the C unpickler allocate gigabytes
    (10-20 s) before failing."""
    path = tmp_path / "results_test_scene_1_0000.pkl"
    path.write_bytes(b"\x80\x02}q\x00(X\x01\x00\x00\x00ar" + struct.pack("<I", 795631973) + b"tu.")
    with pytest.raises(InputFileError, match="memo index 795631973 .* beyond") as info:
        load_results(path)
    assert str(path) in str(info.value)


def _fail_replace(monkeypatch, suffix: str, err: int = errno.ENOSPC):
    """Make the atomic rename of any output ending in ``suffix`` fail with OSError(err)."""
    import mvrope.io.atomic as atomic

    original = atomic.os.replace

    def failing(src, dst):
        if str(dst).endswith(suffix):
            raise OSError(err, f"simulated: {errno.errorcode[err]}", str(dst))
        return original(src, dst)

    monkeypatch.setattr(atomic.os, "replace", failing)


@pytest.mark.parametrize("option, name", [("--json", "m.json"), ("--plot", "ap.png")])
def test_a_failed_write_of_an_eval_pose_report_is_one_line_and_leaves_nothing(tmp_path, capsys, monkeypatch,
                                                                               option, name):
    results = tmp_path / "results"
    results.mkdir()
    (results / "0000.pkl").write_bytes(pickle.dumps(result_dict()))
    _fail_replace(monkeypatch, name)
    line = one_line_error(["eval-pose", results, option, tmp_path / name], capsys, tmp_path / name, "simulated: ENOSPC")
    assert "cannot write" in line
    assert not (tmp_path / name).exists() and not list(tmp_path.glob(f".{name}.*"))


def test_a_failed_write_of_an_eval_traj_report_is_one_line_and_leaves_nothing(tmp_path, capsys, monkeypatch):
    est, gt = tmp_path / "est.txt", tmp_path / "gt.txt"
    gt.write_text(tum_trajectory_text())
    est.write_text(tum_trajectory_text())
    _fail_replace(monkeypatch, "m.json", errno.EACCES)
    one_line_error(["eval-traj", est, gt, "--align", "none", "--json", tmp_path / "m.json"], capsys, tmp_path / "m.json",
                   "simulated: EACCES")
    assert not (tmp_path / "m.json").exists() and not list(tmp_path.glob(".m.json.*"))


def test_a_failed_checkpoint_write_is_an_input_error_naming_the_file(tmp_path, monkeypatch):
    from mvrope.objects.nocs_checkpoint import load_checkpoint, save_checkpoint, shipped_checkpoint_path

    checkpoint = load_checkpoint(shipped_checkpoint_path())
    _fail_replace(monkeypatch, "ckpt.pt")
    with pytest.raises(InputFileError, match="simulated: ENOSPC") as info:
        save_checkpoint(tmp_path / "ckpt.pt", checkpoint)
    assert "ckpt.pt" in str(info.value) and "\n" not in str(info.value)
    assert list(tmp_path.iterdir()) == []
