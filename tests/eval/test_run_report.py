"""report.png helpers: keyframe choice for the contact sheet, box corners and their projection
(closed form), and the paper-table text layout."""

import numpy as np
import pytest

from mvrope.eval.nocs_eval import TABLE_KEYS
from mvrope.eval.paper_table import paper_table
from mvrope.eval.run_report import BOX_EDGES, box_corners, box_polyline, contact_sheet_positions, project_box


def test_contact_sheet_spreads_keyframes_evenly_and_keeps_both_ends():
    assert contact_sheet_positions(26, 6) == [0, 5, 10, 15, 20, 25]
    assert contact_sheet_positions(3, 6) == [0, 1, 2]
    assert contact_sheet_positions(0) == []


def test_box_edges_join_corners_that_differ_in_exactly_one_axis():
    corners = box_corners(np.array([0.2, 0.4, 0.6]))
    assert corners.shape == (8, 3) and np.allclose(corners.max(axis=0), [0.1, 0.2, 0.3])
    assert len(set(map(frozenset, BOX_EDGES))) == 12
    for a, b in BOX_EDGES:
        assert np.count_nonzero(~np.isclose(corners[a], corners[b])) == 1


def test_projected_box_corners_match_the_pinhole_model():
    K = np.array([[500.0, 0, 320.0], [0, 480.0, 240.0], [0, 0, 1]])  # fx != fy: catches a swapped axis
    T = np.eye(4)
    T[:3, :3] *= 0.5  # Sim(3): scale 0.5
    T[:3, 3] = [0.1, -0.05, 1.0]
    uv = project_box(T, np.array([0.2, 0.2, 0.2]), K)
    # corner 7 is (+0.1, +0.1, +0.1) in NOCS -> (0.15, 0.0, 1.05) in the camera
    assert np.allclose(uv[7], [320 + 500 * 0.15 / 1.05, 240 + 480 * 0.0 / 1.05])
    T[2, 3] = 0.01  # a corner behind the camera: nothing to draw
    assert project_box(T, np.array([0.2, 0.2, 0.2]), K) is None


def test_paper_table_has_the_seven_columns_in_order_and_na_for_missing_rows():
    values = {k: float(i) for i, k in enumerate(TABLE_KEYS)}
    text = paper_table([("fused, depth", values), ("fused, imu", None)], ("ATE (mm)",), [("0.22",), ("n/a",)])
    header, first, second = text.splitlines()
    assert header.split()[:7] == ["IoU25", "IoU50", "IoU75", "5°2cm", "5°5cm", "10°2cm", "10°5cm"]
    assert first.split()[2:] == ["0.0", "1.0", "2.0", "3.0", "4.0", "5.0", "6.0", "0.22"]
    assert second.split()[2:] == ["n/a"] * 8


def test_the_box_polyline_draws_exactly_the_twelve_edges():
    uv = np.random.default_rng(3).uniform(0, 640, size=(8, 2))
    line = box_polyline(uv)
    assert line.shape == (36, 2)
    segments = line.reshape(12, 3, 2)
    assert np.isnan(segments[:, 2]).all()  # each edge ends the line: no stroke from one edge to the next
    for (a, b), seg in zip(BOX_EDGES, segments):
        np.testing.assert_array_equal(seg[:2], uv[[a, b]])
