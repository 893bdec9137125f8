"""Motion filter, tracking-loss decision and frame-graph neighbour selection."""

import numpy as np

from mvrope.slam.frame_graph import (INVALID_DISTANCE, FrameGraphConfig, distance_matrix, frame_distance,
                                     loop_distance_matrix, loop_edges, new_keyframe_neighbours)
from mvrope.slam.grid import Grid
from mvrope.slam.keyframes import MotionFilterConfig, motion_decision
from mvrope.types import Intrinsics

INTR = Intrinsics(262.0, 258.0, 163.5, 117.25, 320, 240)


def test_motion_filter_makes_a_keyframe_only_above_the_mean_grid_flow_threshold():
    cfg = MotionFilterConfig(thresh_grid_px=1.0, min_match_fraction=0.2)
    conf = np.ones((240, 320))
    slow = motion_decision(np.full((240, 320, 2), [4.0, 3.0]), conf, 8, cfg)   # 5 px = 0.625 grid px
    fast = motion_decision(np.full((240, 320, 2), [8.0, 6.0]), conf, 8, cfg)   # 10 px = 1.25 grid px
    assert not slow.is_keyframe and np.isclose(slow.mean_flow_grid_px, 0.625)
    assert fast.is_keyframe and not fast.lost


def test_a_frame_past_the_longest_keyframe_interval_is_a_keyframe_whatever_its_flow():
    cfg = MotionFilterConfig(thresh_grid_px=1.0, min_match_fraction=0.2, max_interval_s=0.3)
    conf, still = np.ones((240, 320)), np.zeros((240, 320, 2))
    assert not motion_decision(still, conf, 8, cfg, since_keyframe_s=0.29).is_keyframe
    assert motion_decision(still, conf, 8, cfg, since_keyframe_s=0.3).is_keyframe
    lost = np.zeros((240, 320))
    assert motion_decision(still, lost, 8, cfg, since_keyframe_s=1.0).lost  # but never an unmatched frame
    assert not motion_decision(still, conf, 8, MotionFilterConfig(), since_keyframe_s=100.0).is_keyframe


def test_too_few_matched_pixels_is_tracking_loss_not_a_keyframe():
    cfg = MotionFilterConfig(thresh_grid_px=1.0, min_match_fraction=0.2)
    conf = np.zeros((240, 320))
    conf[:20] = 1.0  # 8 % matched
    d = motion_decision(np.full((240, 320, 2), 20.0), conf, 8, cfg)
    assert d.lost and not d.is_keyframe


def test_frame_distance_is_zero_for_the_same_pose_grows_with_translation_and_flags_no_overlap():
    g = Grid.from_intrinsics(INTR)
    d = np.full(g.n, 1.0)  # a wall 1 m away
    T = np.eye(4)
    assert frame_distance(g, d, T, T) == 0.0
    T1 = np.eye(4); T1[0, 3] = -0.01   # camera 1 cm to the right: points shift fx' * 0.01 / 1 grid px
    assert np.isclose(frame_distance(g, d, T, T1), g.fx * 0.01)
    T2 = np.eye(4); T2[2, 3] = -5.0    # the wall behind camera j
    assert frame_distance(g, d, T, T2) == INVALID_DISTANCE


def test_new_keyframe_links_its_predecessors_and_the_nearest_coviewing_older_keyframes():
    cfg = FrameGraphConfig(radius=2, thresh=6.0, max_proximity=2)
    distances = {0: 3.0, 1: 7.0, 2: 5.0, 3: 1.0, 4: 1.0}
    assert new_keyframe_neighbours(5, [0, 1, 2, 3, 4], distances, cfg) == [3, 4, 0, 2]


def test_distance_matrix_is_the_symmetric_mean_flow_of_shifted_views_of_a_wall():
    g = Grid.from_intrinsics(INTR)
    n = 5
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = -0.01 * np.arange(n)  # camera k sits k cm to the right: a 1 m wall shifts fx' * 0.01 per cm
    D = distance_matrix(g, np.ones((n, g.n)), T)
    k = np.arange(n)
    assert np.allclose(D, g.fx * 0.01 * np.abs(k[:, None] - k[None, :]))
    T[4, 2, 3] = -5.0  # the wall behind camera 4: no overlap, in both directions
    D = distance_matrix(g, np.ones((n, g.n)), T)
    assert np.all(D[4, :4] == INVALID_DISTANCE) and np.all(D[:4, 4] == INVALID_DISTANCE)


def loop_distances(n: int, step_px: float = 2.0) -> np.ndarray:
    """Keyframes around a circle: distance step_px per keyframe apart, the long way or the short way."""
    k = np.arange(n)
    gap = np.abs(k[:, None] - k[None, :])
    return step_px * np.minimum(gap, n - gap)


def test_loop_edges_close_the_circle_with_the_nearest_pair_and_suppress_its_neighbours():
    D = loop_distances(20)
    window = {(i, i - d) for i in range(20) for d in (1, 2) if i - d >= 0}  # the front-end's edges
    cfg = FrameGraphConfig(radius=2, loop_thresh=5.0, loop_nms=3)
    # candidates under 5 px beyond the radius: (18, 0) and (19, 1) at 4 px, (19, 0) at 2 px
    assert loop_edges(D, window, cfg) == [(19, 0)]  # its NMS radius min(19 - 2, 3) covers the other two
    assert loop_edges(D, window, FrameGraphConfig(radius=2, loop_thresh=5.0, loop_nms=0)) == [(19, 0), (18, 0), (19, 1)]
    assert loop_edges(D, window | {(0, 19)}, cfg) == []  # an existing edge, in either order, suppresses too
    assert loop_edges(D, window, FrameGraphConfig(loop_thresh=None)) == []
    capped = FrameGraphConfig(radius=2, loop_thresh=5.0, loop_nms=0, loop_max_per_keyframe=0.1)
    assert loop_edges(D, window, capped) == [(19, 0), (18, 0)]  # at most 0.1 * 20


def test_loop_edges_skip_pairs_within_the_radius_and_those_that_do_not_overlap():
    D = np.full((6, 6), INVALID_DISTANCE)
    np.fill_diagonal(D, 0.0)
    D[2, 0] = D[0, 2] = 1.0   # within radius 2: the front-end's business
    D[5, 1] = D[1, 5] = 3.0
    cfg = FrameGraphConfig(radius=2, loop_thresh=11.0)
    assert loop_edges(D, set(), cfg) == [(5, 1)]


def cameras_around(n: int, radius_m: float = 0.7, turns: float = 1.0):
    """n cameras on a horizontal circle looking at its centre (OpenCV frames), inverse depth of a
    sphere of 0.15 m radius about the centre seen by each (background at 2 m)."""
    g = Grid.from_intrinsics(INTR)
    T_cam_world = np.zeros((n, 4, 4))
    inv = np.zeros((n, g.n))
    for k, a in enumerate(np.linspace(0, 2 * np.pi * turns, n, endpoint=False)):
        c = radius_m * np.array([np.cos(a), np.sin(a), 0.2])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0, 0, 1.0]); x /= np.linalg.norm(x)
        R_world_cam = np.stack([x, np.cross(z, x), z], axis=1)
        T_cam_world[k] = np.eye(4)
        T_cam_world[k, :3, :3] = R_world_cam.T
        T_cam_world[k, :3, 3] = -R_world_cam.T @ c
        rays = g.rays() / np.linalg.norm(g.rays(), axis=1, keepdims=True)
        b = rays @ (R_world_cam.T @ -c)  # ray . (centre in camera frame)
        disc = b ** 2 - (np.sum(c ** 2) - 0.15 ** 2)
        t = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), 2.0)
        inv[k] = 1.0 / (t * rays[:, 2])  # inverse z-depth
    return g, inv, T_cam_world


def test_the_coarse_loop_search_finds_the_same_loop_edges_as_the_exact_one():
    g, inv, T = cameras_around(60)
    cfg = FrameGraphConfig()
    window = {(i, i - d) for i in range(60) for d in (1, 2) if i - d >= 0}
    exact = loop_edges(distance_matrix(g, inv, T), window, cfg)
    fast = loop_edges(loop_distance_matrix(g, inv, T, cfg), window, cfg)
    assert len(exact) > 10 and any(a - b > 50 for a, b in exact)  # the circle closes across the start
    assert fast == exact
