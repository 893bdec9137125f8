"""The frame graph: which keyframe pairs get flow edges (DROID-SLAM factor_graph.py).

A new keyframe is linked both ways to its ``radius`` predecessors and, among the older keyframes
of the window, to those whose frame distance (mean induced flow, grid px) is below ``thresh``
(co-visible ones, up to ``max_proximity``), DROID's add_proximity_factors without NMS.

Before the global BA, :func:`loop_edges` adds the pairs the window never saw together: keyframes
far apart in time whose views overlap again (a camera back where it was: a loop), taken by
distance with DROID's non-maximum suppression, as DROID-SLAM's backend rebuilds its graph over all
keyframes at the end (droid_backend.py: proximity factors with rad 2, nms 3, thresh 22).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mvrope.slam.grid import Grid

INVALID_DISTANCE = 1000.0
"""DROID's distance for pairs that barely overlap."""
MIN_VALID_FRACTION = 0.5
"""Below this fraction of cells landing in front of and inside the other view, a pair does not overlap."""


@dataclass(frozen=True)
class FrameGraphConfig:
    """radius : predecessors a new keyframe links to; thresh / max_proximity : frame distance
    (grid px) under which, and how many, older keyframes of the window it links to as well;
    loop_thresh : frame distance (grid px) under which the global BA links keyframes the window
    never linked (None: no loop edges). DROID's backend uses 22 on its 1/8 grid of 640x480
    images; distances scale with the image, and 11 on a 320x240 image's is the same overlap;
    loop_nms : an edge (i, j) suppresses candidates (i + di, j + dj) with |di| + |dj| up to
    min(|i - j| - 2, loop_nms) (DROID's nms); loop_max_per_keyframe : at most this many loop
    edges per keyframe in all (DROID caps all edges at 16 per keyframe)."""

    radius: int = 2
    thresh: float = 6.0
    max_proximity: int = 2
    loop_thresh: float | None = 11.0
    loop_nms: int = 3
    loop_max_per_keyframe: float = 2.0


def frame_distance(grid: Grid, inv_depth_i: np.ndarray, T_cam_world_i: np.ndarray,
                   T_cam_world_j: np.ndarray) -> float:
    """Mean induced flow (grid px) of the cells of i in j; INVALID_DISTANCE without overlap."""
    return float(frame_distances(grid, inv_depth_i, T_cam_world_i, T_cam_world_j[None])[0])


COARSE_STRIDE = 4
"""The loop search's first pass uses every 4th cell of every 4th grid row (1/16 of the cells)."""
COARSE_MARGIN = 1.5
"""Pairs whose coarse distance is under this multiple of loop_thresh get the exact distance; a
cell subsample's mean flow is within a few % of the full mean on a smooth depth map."""
COARSE_MIN_VALID_FRACTION = 0.4
"""The coarse pass's overlap test, looser than MIN_VALID_FRACTION so that no pair the exact test
keeps is lost to the subsample."""


def frame_distances(grid: Grid, inv_depth_i: np.ndarray, T_cam_world_i: np.ndarray,
                    T_cam_world_js: np.ndarray, cells: np.ndarray | None = None,
                    min_valid_fraction: float = MIN_VALID_FRACTION) -> np.ndarray:
    """(J,) :func:`frame_distance` of keyframe i (inverse depth (M,) 1/m, pose) to J poses (J, 4, 4),
    over the given cell indices only (None: all)."""
    rays, uv0, d = grid.rays(), grid.uv().reshape(-1, 2), inv_depth_i.reshape(-1)
    if cells is not None:
        rays, uv0, d = rays[cells], uv0[cells], d[cells]
    G = T_cam_world_js @ np.linalg.inv(T_cam_world_i)
    X = rays[None] @ G[:, :3, :3].transpose(0, 2, 1) + G[:, None, :3, 3] * d.reshape(1, -1, 1)
    ok = X[..., 2] > 1e-6
    Z = np.where(ok, X[..., 2], 1.0)
    u = grid.fx * X[..., 0] / Z + grid.cx
    v = grid.fy * X[..., 1] / Z + grid.cy
    ok &= (u >= 0) & (u <= grid.w - 1) & (v >= 0) & (v <= grid.h - 1)
    flow = np.hypot(u - uv0[:, 0], v - uv0[:, 1])
    n_ok = ok.sum(axis=1)
    mean = np.where(ok, flow, 0.0).sum(axis=1) / np.maximum(n_ok, 1)
    return np.where(n_ok / ok.shape[1] < min_valid_fraction, INVALID_DISTANCE, mean)


def _symmetric(D: np.ndarray) -> np.ndarray:
    return np.where((D >= INVALID_DISTANCE) | (D.T >= INVALID_DISTANCE), INVALID_DISTANCE, 0.5 * (D + D.T))


def distance_matrix(grid: Grid, inv_depths: np.ndarray, T_cam_world: np.ndarray) -> np.ndarray:
    """(N, N) symmetric frame distance 0.5 (D(i, j) + D(j, i)) of N keyframes (inverse depths
    (N, M), poses (N, 4, 4)), as DROID makes it bidirectional; INVALID_DISTANCE where either
    direction does not overlap."""
    return _symmetric(np.stack([frame_distances(grid, inv_depths[i], T_cam_world[i], T_cam_world)
                                for i in range(len(inv_depths))]))


def loop_distance_matrix(grid: Grid, inv_depths: np.ndarray, T_cam_world: np.ndarray,
                         config: FrameGraphConfig) -> np.ndarray:
    """:func:`distance_matrix` where :func:`loop_edges` can use it, computed in two passes: all
    pairs on a 1/16 subsample of the cells, then the exact distance for the pairs beyond the
    radius whose coarse one is under COARSE_MARGIN * loop_thresh; INVALID_DISTANCE for the rest.
    The loop edges are the same (tests); 400 keyframes circling three times: 2.6 s against 9.8 s."""
    n = len(inv_depths)
    D = np.full((n, n), INVALID_DISTANCE)
    np.fill_diagonal(D, 0.0)
    if config.loop_thresh is None or n == 0:
        return D
    rows, cols = np.divmod(np.arange(grid.n), grid.w)
    cells = np.flatnonzero((rows % COARSE_STRIDE == COARSE_STRIDE // 2) & (cols % COARSE_STRIDE == COARSE_STRIDE // 2))
    coarse = _symmetric(np.stack([frame_distances(grid, inv_depths[i], T_cam_world[i], T_cam_world, cells,
                                                  COARSE_MIN_VALID_FRACTION) for i in range(n)]))
    near = np.tril(coarse <= COARSE_MARGIN * config.loop_thresh, k=-(config.radius + 1))
    near |= near.T
    one_way = np.full((n, n), INVALID_DISTANCE)
    for i in np.flatnonzero(near.any(axis=1)):
        js = np.flatnonzero(near[i])
        one_way[i, js] = frame_distances(grid, inv_depths[i], T_cam_world[i], T_cam_world[js])
    return np.where(near, _symmetric(one_way), D)


def new_keyframe_neighbours(new: int, candidates: list[int], distances: dict[int, float],
                            config: FrameGraphConfig) -> list[int]:
    """Keyframes (positions) to link with keyframe ``new``: the ``radius`` before it, then the
    nearest older candidates under ``thresh``."""
    near = [k for k in range(max(0, new - config.radius), new)]
    older = sorted((distances[k], k) for k in candidates if k not in near and k < new and k in distances)
    near += [k for d, k in older if d <= config.thresh][: config.max_proximity]
    return near


def loop_edges(distances: np.ndarray, existing: set[tuple[int, int]], config: FrameGraphConfig) -> list[tuple[int, int]]:
    """Pairs (i, j), i > j + radius, to link before the global BA (module docstring): by increasing
    distance (N, N) while under ``loop_thresh``, none suppressed by an existing or an already
    chosen edge (DROID's NMS), at most ``loop_max_per_keyframe`` * N of them. ``existing`` holds
    pairs in either order."""
    if config.loop_thresh is None:
        return []
    n = len(distances)
    i, j = np.nonzero(np.tril(distances <= config.loop_thresh, k=-(config.radius + 1)))
    order = np.argsort(distances[i, j], kind="stable")
    blocked = np.zeros((n, n), dtype=bool)

    def suppress(a: int, b: int):
        r = max(min(abs(a - b) - 2, config.loop_nms), 0)
        for da in range(-r, r + 1):
            span = r - abs(da)
            lo, hi = max(b - span, 0), min(b + span + 1, n)
            if 0 <= a + da < n and lo < hi:
                blocked[a + da, lo:hi] = True
                blocked[lo:hi, a + da] = True

    for a, b in existing:
        suppress(max(a, b), min(a, b))
    chosen = []
    cap = int(config.loop_max_per_keyframe * n)
    for a, b in zip(i[order], j[order]):
        if len(chosen) >= cap:
            break
        if not blocked[a, b]:
            chosen.append((int(a), int(b)))
            suppress(int(a), int(b))
    return chosen
