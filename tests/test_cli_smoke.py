"""Command-line smoke tests: every preset generates; the demo generates, runs and scores, and its
run and sequence open as rerun recordings."""

import json

import pytest

from mvrope.cli import main as mvrope_main
from mvrope.objects.nocs_predictor import NocsPredictor
from sim.config import list_presets


@pytest.mark.parametrize("preset", list_presets())
def test_every_preset_generates_a_sequence(tmp_path, capsys, preset):
    out = tmp_path / preset
    assert mvrope_main(["generate", "--out", str(out), "--scene", preset, "--frames", "2", "--no-progress"]) == 0
    assert "2 frames" in capsys.readouterr().out
    assert len(json.loads((out / "sequence.json").read_text())["timestamps"]) == 2
    assert len(json.loads((out / "objects.json").read_text())) >= 1


DEMO_ATE_M = 0.005
"""The depth-scale SLAM reaches ~0.2 mm ATE on this preset (issue 6); 5 mm fails a broken SLAM or
a run scored in the wrong frame, not a noisy one."""


def test_demo_runs_the_whole_pipeline_without_oracles_and_prints_the_paper_table(tmp_path, capsys):
    assert mvrope_main(["demo", "--out", str(tmp_path), "--frames", "12", "--scale", "depth", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "ground truth check" in printed and "NOCS mAP" in printed
    table = printed[printed.index("IoU25"):].splitlines()
    assert [line.split(",")[0] for line in table[1:3]] == ["fused", "single view"]
    run = tmp_path / "run-depth"
    for name in ("trajectory.txt", "objects.json", "metrics.json", "report.png"):
        assert (run / name).stat().st_size > 0
    metrics = json.loads((run / "metrics.json").read_text())
    config = metrics["config"]
    assert not (config["oracle_poses"] or config["oracle_nocs"] or config["oracle_depth"])
    # the demo runs on the shipped head's masks when it has one, on the sequence's otherwise, and says so
    masks = "predicted" if NocsPredictor.load(device="cpu").can_segment else "gt"
    assert config["masks"] == config["masks_used"] == masks
    assert ("predicted masks" if masks == "predicted" else "ground-truth masks") in printed
    assert metrics["timings_s"]["slam"] > 0 and metrics["timings_s"]["nocs"] > 0
    assert metrics["trajectory"]["ate_rmse_m"] < DEMO_ATE_M
    # the single-view rows score the same keyframes' registrations against the same instances
    assert metrics["nocs_map_single_view"]["present_classes"] == metrics["nocs_map"]["present_classes"]
    assert metrics["nocs_map_single_view"]["n_images"] == metrics["nocs_map"]["n_images"] == metrics["n_keyframes"]
    assert len(list((run / "results").glob("*.pkl"))) == metrics["n_keyframes"]
    # the demo's run and sequence as saved rerun recordings, read back with rerun's own loader
    # (issue 18): the documented entities, and the stored layout's views all over logged data
    from rrd_reading import assert_every_view_shows_logged_data, read_rrd

    objects = json.loads((run / "objects.json").read_text())
    for path, expected in ((run, {"/world/estimate/trajectory", "/world/gt/trajectory", "/world/camera/image/rgb",
                                  "/world/points", *(f"/world/estimate/objects/{o['id']}" for o in objects)}),
                           (tmp_path / "sequence", {"/world/camera/image/rgb", "/world/camera/image/nocs",
                                                    "/world/points", "/imu/gyro/x", "/world/gt/trajectory"})):
        rrd = tmp_path / f"{path.name}.rrd"
        assert mvrope_main(["view", str(path), "--save", str(rrd), "--no-progress"]) == 0
        entities = read_rrd(rrd)
        assert expected <= set(entities), expected - set(entities)
        assert_every_view_shows_logged_data(rrd, entities, {"3D", "2D", "TimeSeries"})
