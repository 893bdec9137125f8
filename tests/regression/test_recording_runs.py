"""`mvrope run` on a recording in another format with no ground-truth masks or NOCS: a generated
sequence written out as a TUM RGB-D folder (rgb/, depth/ at 5000 units per metre, rgb.txt,
depth.txt, groundtruth.txt), with the instance masks in a separate folder as a user's own
segmenter would write them (``--masks DIR``). The whole pipeline runs: the SLAM on the colour and
depth, the shipped NOCS predictor, registration and the pose graph; the trajectory is scored
against groundtruth.txt and the objects against the generated truth."""

import json
import shutil
import tomllib

import cv2
import numpy as np
import pytest

from fused_objects import nearest_fused_objects
from mvrope.cli import main as mvrope_main
from mvrope.io.readers import read_sequence
from mvrope.io.tum import TumTrajectory, read_tum, write_tum
from sim.config import PRESET_DIR, scene_config_from_dict
from sim.generator import generate_sequence

FR3 = {"fx": 535.4, "fy": 539.2, "cx": 320.1, "cy": 247.6}
"""TUM's freiburg3 colour calibration (no distortion), which the reader picks from the folder name."""
FRAMES = 30
ATE_M = 0.005
"""5 mm: the depth-scale SLAM reaches ~0.2 mm on this preset (issue 6); TUM's 16-bit depth at
5000 units per metre quantises to 0.2 mm, far below that."""
CENTRE_ERROR_M = 0.10
"""Every generated object is found, of its class, within 10 cm of its true centre: a missed, swapped
or misplaced object fails. Measured with the shipped predictor: the camera 7.9 cm (8.0 and 7.5 cm
with the ones before; the camera's NOCS map is still poor), bowl, bottle and can 2-6 mm; tighten as
the predictor improves."""


def write_tum_rgbd(sequence_dir, out):
    """The generated sequence as a TUM RGB-D folder; frame k is at 1.5e9 + t_k seconds."""
    seq = read_sequence(sequence_dir)
    (out / "rgb").mkdir(parents=True)
    (out / "depth").mkdir()
    stamps = 1.5e9 + seq.timestamps_s
    rgb_lines, depth_lines = ["# color images", "# timestamp filename"], ["# depth maps", "# timestamp filename"]
    for k, t in enumerate(stamps):
        frame = seq.frame(k)
        name = f"{t:.6f}.png"
        cv2.imwrite(str(out / "rgb" / name), cv2.cvtColor(frame.color_rgb, cv2.COLOR_RGB2BGR))
        depth = np.round(np.nan_to_num(frame.depth_m) * 5000.0)
        cv2.imwrite(str(out / "depth" / name), np.clip(depth, 0, 65535).astype(np.uint16))
        rgb_lines.append(f"{t:.6f} rgb/{name}")
        depth_lines.append(f"{t:.6f} depth/{name}")
    (out / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (out / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    write_tum(out / "groundtruth.txt", TumTrajectory.from_poses(stamps, seq.T_world_cam))
    return seq


def copy_masks(sequence_dir, out):
    """A user's segmenter output: NNNN_mask.png and NNNN_meta.txt per frame, nothing else."""
    out.mkdir()
    for path in sorted(sequence_dir.glob("*_mask.png")) + sorted(sequence_dir.glob("*_meta.txt")):
        shutil.copy(path, out / path.name)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("tum")
    d = tomllib.loads((PRESET_DIR / "small.toml").read_text())
    d.update(frames=FRAMES, seed=5)
    d["camera"].update(sweep_deg=1.0 * FRAMES, **FR3)
    d["sensors"] = {"depth": "structure"}
    generate_sequence(scene_config_from_dict(d), root / "generated")
    tum = root / "rgbd_dataset_freiburg3_mvrope"
    seq = write_tum_rgbd(root / "generated", tum)
    copy_masks(root / "generated", root / "masks")
    return root, tum, seq


def test_tum_recording_with_a_mask_folder_runs_the_whole_pipeline(recording, capsys):
    root, tum, generated = recording
    out = root / "out"
    assert mvrope_main(["run", str(tum), "--out", str(out), "--masks", str(root / "masks"), "--no-progress"]) == 0
    assert "keyframes" in capsys.readouterr().out
    for name in ("trajectory.txt", "objects.json", "metrics.json", "report.png"):
        assert (out / name).stat().st_size > 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["oracle_poses"] is False and metrics["config"]["oracle_nocs"] is False
    assert metrics["timings_s"]["slam"] > 0 and metrics["timings_s"]["nocs"] > 0
    assert metrics["trajectory"]["ate_rmse_m"] < ATE_M
    trajectory = read_tum(out / "trajectory.txt")
    assert len(trajectory.timestamps_s) == metrics["n_keyframes"] == len(list((out / "results").glob("*.pkl")))
    # objects: every generated instance found, of its class, near its true centre
    nearest = nearest_fused_objects(out, root / "generated")
    print("nearest fused object per generated one (m, class, true class):", nearest)
    assert all(d < CENTRE_ERROR_M and found == true for d, found, true in nearest), nearest



PREDICTED_CENTRE_ERROR_M = CENTRE_ERROR_M
"""With no masks at all the shipped segmentation head finds the objects: every generated one within
the same 10 cm of a fused object. Measured: bowl 3.3 mm, bottle 3.9 mm, can 5.0 mm, camera 14 mm (the
checkpoints before: 3.8, 3.4, 11, 15 mm and 2.3, 4.9, 11, 29 mm)."""
@pytest.fixture(scope="module")
def predicted_run(recording):
    root, tum, _ = recording
    out = root / "out-predicted"
    assert mvrope_main(["run", str(tum), "--out", str(out), "--no-progress"]) == 0
    return out, nearest_fused_objects(out, root / "generated")


def test_tum_recording_without_masks_runs_on_the_shipped_segmenter(predicted_run):
    out, nearest = predicted_run
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["masks"] == "auto" and metrics["config"]["masks_used"] == "predicted"
    assert metrics["trajectory"]["ate_rmse_m"] < ATE_M
    print("predicted masks: nearest fused object per generated one (m, class, true class):", nearest)
    assert all(d < PREDICTED_CENTRE_ERROR_M for d, _, _ in nearest), nearest


def test_the_shipped_segmenter_names_every_object_of_the_recording_rightly(predicted_run):
    """The shipped head names the bowl, bottle, can and camera rightly (earlier checkpoints read the
    can as a bottle, can mask AP50 14.4 on 400 held-out views; this one 21.1, bench_segmenter.py)."""
    _, nearest = predicted_run
    assert all(found == true for _, found, true in nearest), nearest
