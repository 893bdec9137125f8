"""read_sequence: format detection, options, and the project's own folder with its IMU files."""

import numpy as np
import pytest

from mvrope.errors import ConfigError, InputFileError
from mvrope.io.imu_csv import format_imu_csv
from mvrope.io.readers import detect_kind, read_sequence
from mvrope.io.sequence_folder import FrameRecord, SequenceWriter
from mvrope.types import ImuSamples, Intrinsics

W, H = 12, 8


def write_project_folder(out, rng):
    intrinsics = Intrinsics(20.0, 21.0, 5.5, 3.5, W, H)
    t = np.array([0.0, 0.1])
    T = np.tile(np.eye(4), (2, 1, 1))
    T[1, :3, 3] = [0.1, 0.0, 0.0]
    imu = ImuSamples(np.arange(5) * 0.05, rng.standard_normal((5, 3)), rng.standard_normal((5, 3)) + [0, 0, 9.81])
    imu_gt = ImuSamples(imu.timestamps_s, np.zeros((5, 3)), np.tile([0.0, 0.0, 9.81], (5, 1)))
    empty_gt = {"gt_class_ids": np.zeros(0), "gt_RTs": np.zeros((0, 4, 4)), "gt_scales": np.zeros((0, 3)),
                "gt_handle_visibility": np.zeros(0)}
    with SequenceWriter(out) as writer:
        for k in range(2):
            depth = np.full((H, W), 800 + k, np.uint16)
            writer.add_frame(k, FrameRecord(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), depth, depth,
                                            np.full((H, W), 255, np.uint8), np.zeros((H, W, 3), np.uint8), (), empty_gt))
        writer.finish({"schema": "mvrope-sequence/1", "intrinsics": intrinsics.to_dict(), "depth_scale": 1000,
                       "timestamps": t.tolist(), "T_cam_imu": np.eye(4).tolist()}, t, T, [],
                      extra_files={"imu.csv": format_imu_csv(imu).encode(), "imu_gt.csv": format_imu_csv(imu_gt).encode()})
    return imu, imu_gt, T


def test_project_folder_reads_its_imu_files_into_the_sequence(tmp_path):
    imu, imu_gt, T = write_project_folder(tmp_path / "seq", np.random.default_rng(0))
    seq = read_sequence(tmp_path / "seq")
    assert detect_kind(tmp_path / "seq") == "mvrope" and len(seq) == 2
    assert np.array_equal(seq.imu.gyro_rad_s, imu.gyro_rad_s) and np.array_equal(seq.imu.accel_m_s2, imu.accel_m_s2)
    assert np.array_equal(seq.meta["imu_gt"].accel_m_s2, imu_gt.accel_m_s2)
    assert np.allclose(seq.T_world_cam, T) and np.array_equal(seq.T_cam_imu, np.eye(4))
    assert np.allclose(seq.frame(1).depth_m, 0.801)


def test_each_format_is_detected_from_its_files(tmp_path):
    layouts = {"tum": ["rgb.txt", "depth.txt"], "euroc": ["mav0/cam0/data.csv"], "nocs": ["0000_color.png"],
               "mvrope": ["sequence.json", "0000_color.png"]}
    for kind, files in layouts.items():
        for name in files:
            (tmp_path / kind / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / kind / name).write_text("")
        assert detect_kind(tmp_path / kind) == kind
    (tmp_path / "mav0_only" / "cam0").mkdir(parents=True)
    (tmp_path / "mav0_only" / "cam0" / "data.csv").write_text("")
    assert detect_kind(tmp_path / "mav0_only") == "euroc"


def test_unknown_folders_kinds_and_options_are_errors(tmp_path):
    (tmp_path / "photos").mkdir()
    (tmp_path / "photos" / "a.jpg").write_text("")
    with pytest.raises(InputFileError, match="not a recognised recording folder") as info:
        read_sequence(tmp_path / "photos")
    assert str(tmp_path / "photos") in str(info.value)
    with pytest.raises(InputFileError, match="not found"):
        read_sequence(tmp_path / "missing")
    with pytest.raises(InputFileError, match="not a folder"):
        read_sequence(tmp_path / "photos" / "a.jpg")
    with pytest.raises(ConfigError, match="kind"):
        read_sequence(tmp_path / "photos", kind="kitti")
    write_project_folder(tmp_path / "seq", np.random.default_rng(1))
    with pytest.raises(ConfigError, match="unknown option.*stereo"):
        read_sequence(tmp_path / "seq", stereo=True)  # the EuRoC reader's
    with pytest.raises(ConfigError, match="undistort: expected true or false"):
        read_sequence(tmp_path / "seq", undistort="yes")


def test_a_frame_read_for_some_parts_equals_the_full_read_there_and_skips_the_rest(tmp_path):
    write_project_folder(tmp_path / "seq", np.random.default_rng(1))
    seq = read_sequence(tmp_path / "seq")
    full, some = seq.frame(1), seq.frame(1, {"depth_m"})
    assert np.array_equal(some.color_rgb, full.color_rgb) and np.array_equal(some.depth_m, full.depth_m)
    assert full.depth_gt_m is not None and full.mask is not None and full.nocs is not None
    assert some.depth_gt_m is None and some.mask is None and some.nocs is None and some.T_world_cam is None
    nocs_only = seq.frame(1, {"nocs"})  # the NOCS map is decoded with the mask, which stays unreturned
    assert np.array_equal(nocs_only.nocs, full.nocs, equal_nan=True) and nocs_only.mask is None
    assert np.array_equal(seq.frame(1, {"T_world_cam"}).T_world_cam, full.T_world_cam)
    with pytest.raises(ValueError, match="unknown frame parts \\['colour'\\]"):
        seq.frame(1, {"colour"})
