"""training.ship takes bench_segmenter.py's JSON as the checkpoint's scores, and refuses others."""

import json

import pytest

from training.ship import main, scores_from_segmenter_bench

BENCH = {"checkpoint": "c.pt", "test": "build/x/test", "n_views": 400,
         "mask_ap": {"ap50": 47.6, "ap": 34.4, "per_class": {"bottle": 59.0}},
         "nocs_gt_masks": {"mean": {"iou50": 58.9}, "per_class": {"bottle": {"iou50": 71.2}}},
         "nocs_predicted_masks": {"mean": {"iou50": 34.2}, "per_class": {}}}


def test_the_benchmarks_figures_keep_the_shipped_names():
    scores = scores_from_segmenter_bench(BENCH)
    assert scores["single_view"] == {"iou50": 58.9}
    assert scores["single_view_per_class"]["bottle"] == {"iou50": 71.2}
    assert scores["single_view_predicted_masks"] == {"iou50": 34.2}
    assert scores["mask_ap"]["ap50"] == 47.6 and scores["n_views"] == 400
    assert scores["test"] == "build/x/test (400 views)"


def test_another_json_is_a_one_line_error(tmp_path, capsys):
    bench = tmp_path / "bench.json"
    bench.write_text(json.dumps({"n_views": 3}))
    with pytest.raises(ValueError, match="not a bench_segmenter.py --json output"):
        scores_from_segmenter_bench(json.loads(bench.read_text()))
    assert main([str(tmp_path / "c.pt"), "--segmenter-bench", str(bench), "--dest", str(tmp_path / "out.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not a bench_segmenter.py --json output" in err
    assert not (tmp_path / "out.pt").exists()
