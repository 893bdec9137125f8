"""`mvrope sweep`: the sensor-noise ablation report on a short sequence, depth factor only (the
IMU and stereo sweeps run the same code with their own knob)."""

import json

from mvrope.cli import main as mvrope_main

SCENE = """
seed = 4
frames = 30
[objects]
count = [3, 3]
categories = ["bottle", "bowl", "can", "mug"]
area_m = [0.6, 0.5]
[camera]
width = 320
height = 240
trajectory = "orbit"
radius_m = 0.65
height_m = 0.45
sweep_deg = 12.0
"""


def test_sweep_writes_one_run_per_value_and_more_depth_noise_gives_worse_objects(tmp_path, capsys):
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE)
    out = tmp_path / "sweep"
    assert mvrope_main(["sweep", "--out", str(out), "--scene", str(scene), "--depth-noise", "1,8",
                        "--imu-noise", "none", "--stereo-baseline", "none", "--oracle-nocs", "--no-progress"]) == 0
    assert "2 runs" in capsys.readouterr().out
    report = json.loads((out / "sweep.json").read_text())
    points = report["points"]
    assert [(p["scale"], p["parameter"], p["value"]) for p in points] == [("depth", "depth.noise_scale", 1.0),
                                                                          ("depth", "depth.noise_scale", 8.0)]
    assert (out / "sweep.png").stat().st_size > 0
    for p in points:
        assert (out / p["run_dir"] / "metrics.json").is_file()
        assert (out / "depth" / "sequences" / p["run_dir"].split("/")[-1] / "sequence.json").is_file()
    low, high = (p["metrics"] for p in points)
    print("noise 1:", low, "\nnoise 8:", high)
    # eight times the structured-light noise moves the registered objects further from the truth
    assert high["median_translation_error_cm"] > low["median_translation_error_cm"]
    assert all(p["metrics"]["ate_mm"] is not None and p["metrics"]["n_keyframes"] >= 3 for p in points)
