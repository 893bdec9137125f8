"""Dense bundle adjustment over keyframe poses and per-cell inverse depth (paper Sec. III-A, eq. 1).

Minimises, by Levenberg-Marquardt-damped Gauss-Newton,

    E = sum_{(i,j)} sum_p c_ij(p) rho(|P_ij(p) - Pi(G_ij Pi^-1(p, d_i(p)))| / sigma)        (eq. 1)
      + sum_k sum_p alpha_k(p) (d_k(p) - dbar_k(p))^2                                   (depth factor)

over poses T_k (world -> camera, left retraction T <- Exp(xi) T, xi = (v, w)) and inverse depths
d_k on the 1/8 grid; rho is Huber (IRLS). The reduced camera system is formed with the Schur
complement over the depths (DROID-SLAM, Teed & Deng 2021, Sec. 3.3): the depth block is diagonal,
so S = H_pp - E Q E^T, Q = 1 / C, is built per depth map from the few poses that touch it, solved
by Cholesky, and the depths are back-substituted exactly: dd = Q (b - E^T dxi). Jacobians follow
the DROID-SLAM CUDA kernel (projective_transform), re-derived for this parametrisation.
:func:`solve_full` is the same step without the Schur complement (one sparse solve of the whole
system): the baseline of the benchmark and the reference of the tests.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from mvrope.slam.grid import Grid
from mvrope.slam.lie import adjoint, se3_exp

logger = logging.getLogger(__name__)

MIN_INV_DEPTH = 1e-3
"""Inverse depths are clamped here (1/m): points beyond 1 km carry no parallax anyway (DROID's clamp)."""
MIN_DEPTH_M = 0.05
"""Reprojections closer than 5 cm to camera j are dropped (DROID's MIN_DEPTH, metric here)."""


@dataclass(frozen=True)
class BAConfig:
    """sigma_px : flow noise (grid px) that turns confidence into information c / sigma^2;
    huber : Huber threshold on the whitened residual |r| / sigma; eta : depth damping (1/m^-2 info)
    so cells without measurements stay defined; lm_init : initial LM damping (relative to diag S);
    ep : absolute pose damping; iterations : GN steps per call, at most; pose_tol : stop early
    once an accepted step moves no pose by more than this (largest component of the step, m and
    rad; 0: always take ``iterations`` steps); edge_chunk : edges evaluated at once
    (:data:`EDGE_CHUNK`)."""

    sigma_px: float = 0.05
    huber: float = 2.0
    eta: float = 1e-2
    lm_init: float = 1e-4
    ep: float = 1e-6
    iterations: int = 4
    pose_tol: float = 0.0
    edge_chunk: int = 96


@dataclass(frozen=True)
class BAProblem:
    """A bundle-adjustment problem on a window of N keyframes and E edges over M = h*w cells.

    T_cam_world : (N, 4, 4) poses; inv_depth : (N, M) 1/m; ii, jj : (E,) edge source/target
    positions; target_uv : (E, M, 2) grid px where cell p of ii lands in jj; weight : (E, M)
    confidence in [0, 1]; prior_inv_depth, prior_info : (N, M) depth factor (1/m, info in m^2;
    0 = none); pose_free : (N,) bool; depth_free : (N,) bool; stereo_target_uv (N, M, 2) /
    stereo_weight (N, M) : where each cell lands in its keyframe's right image, and confidence, with
    T_right_left (4, 4) the fixed extrinsic (paper eq. 2: these terms touch only the depths); None
    without stereo.
    """

    grid: Grid
    T_cam_world: np.ndarray
    inv_depth: np.ndarray
    ii: np.ndarray
    jj: np.ndarray
    target_uv: np.ndarray
    weight: np.ndarray
    prior_inv_depth: np.ndarray
    prior_info: np.ndarray
    pose_free: np.ndarray
    depth_free: np.ndarray
    stereo_target_uv: np.ndarray | None = None
    stereo_weight: np.ndarray | None = None
    T_right_left: np.ndarray | None = None


@dataclass(frozen=True)
class Linearization:
    """Normal equations of one GN step (pose blocks over the free poses, depths diagonal)."""

    Hpp: np.ndarray          # (6F, 6F)
    gp: np.ndarray           # (6F,)
    C: np.ndarray            # (N, M) depth diagonal (with damping and prior)
    bd: np.ndarray           # (N, M)
    E_src: np.ndarray        # (E, 6, M) coupling of pose ii[e] with d_ii[e], a row of cells per pose dof
    E_dst: np.ndarray        # (E, 6, M) coupling of pose jj[e] with d_ii[e]
    cost: float
    free_index: np.ndarray   # (N,) position among free poses, -1 if fixed


def reproject(problem: BAProblem, T_cam_world: np.ndarray, inv_depth: np.ndarray):
    """Project every cell of every edge source into its target: (uv (E,M,2), Xh (E,M,3), G (E,4,4),
    in_front (E,M)). Xh = R x_bar + t d is the homogeneous point in j (divide by d for metres)."""
    rays = problem.grid.rays()
    G = T_cam_world[problem.jj] @ np.linalg.inv(T_cam_world[problem.ii])
    d = inv_depth[problem.ii]
    X = rays[None] @ G[:, :3, :3].transpose(0, 2, 1) + G[:, None, :3, 3] * d[..., None]
    Z = X[..., 2]
    in_front = Z > MIN_DEPTH_M * d
    Zs = np.where(in_front, Z, 1.0)
    g = problem.grid
    uv = np.stack([g.fx * X[..., 0] / Zs + g.cx, g.fy * X[..., 1] / Zs + g.cy], axis=-1)
    return uv, X, G, in_front


def _project_rays(grid: Grid, G: np.ndarray, inv_depth: np.ndarray):
    """Cells of one or more maps (..., M) through the fixed transform G: (uv, x, y, rho, valid)."""
    X = grid.rays() @ G[:3, :3].T + G[:3, 3] * inv_depth[..., None]
    valid = X[..., 2] > MIN_DEPTH_M * inv_depth
    Z = np.where(valid, X[..., 2], 1.0)
    x, y = X[..., 0] / Z, X[..., 1] / Z
    uv = np.stack([grid.fx * x + grid.cx, grid.fy * y + grid.cy], axis=-1)
    return uv, x, y, 1.0 / Z, valid


def stereo_terms(problem: BAProblem, inv_depth: np.ndarray, config: BAConfig):
    """Depth-only left-right terms: (C (N, M), b (N, M), cost); zeros without stereo."""
    if problem.stereo_target_uv is None:
        return 0.0, 0.0, 0.0
    G = problem.T_right_left
    uv, x, y, rho, valid = _project_rays(problem.grid, G, inv_depth)
    r = problem.stereo_target_uv - uv
    w, cost = _robust_weights(problem, r, valid, config, problem.stereo_weight)
    t = G[:3, 3]
    Jd = np.stack([problem.grid.fx * (t[0] - x * t[2]) * rho, problem.grid.fy * (t[1] - y * t[2]) * rho], -1)
    return w * np.sum(Jd * Jd, -1), w * np.sum(Jd * r, -1), cost


def _robust_weights(problem: BAProblem, r: np.ndarray, valid: np.ndarray, config: BAConfig, weight=None):
    """Information per residual (E, M): confidence / sigma^2 times the Huber IRLS weight; and the
    robust cost."""
    s = np.sqrt(r[..., 0] ** 2 + r[..., 1] ** 2) / config.sigma_px
    k = config.huber
    huber_w = np.where(s <= k, 1.0, k / np.maximum(s, 1e-12))
    c = np.where(valid, problem.weight if weight is None else weight, 0.0)
    rho = np.where(s <= k, 0.5 * s ** 2, k * s - 0.5 * k ** 2)
    return c * huber_w / config.sigma_px ** 2, float(np.sum(c * rho))


EDGE_CHUNK = BAConfig.edge_chunk
"""Edges evaluated at once (robust cost, linearisation): a BA holds ~0.75 MB of arrays per edge in
flight (M = 1200 cells), so a global BA over hundreds of keyframes (thousands of edges) works
through them in chunks of whole source keyframes; a local BA's ~30 edges are one chunk."""


def _edge_chunks(problem: BAProblem, max_edges: int) -> list[np.ndarray]:
    """Edge index arrays, each holding every edge of its source keyframes and, where a source
    has fewer, at most ``max_edges`` edges."""
    counts = np.bincount(problem.ii, minlength=len(problem.inv_depth))
    groups, current, n = [], [], 0
    for k in np.flatnonzero(counts):
        if current and n + counts[k] > max_edges:
            groups.append(current)
            current, n = [], 0
        current.append(k)
        n += counts[k]
    if current:
        groups.append(current)
    return [np.flatnonzero(np.isin(problem.ii, g)) for g in groups]


def _edge_subproblems(problem: BAProblem, max_edges: int) -> list[BAProblem]:
    """The problem itself when it has at most ``max_edges`` edges, else one copy per edge chunk
    (:func:`_edge_chunks`) with the same keyframes."""
    if len(problem.ii) <= max_edges:
        return [problem]
    return [replace(problem, ii=problem.ii[e], jj=problem.jj[e], target_uv=problem.target_uv[e],
                    weight=problem.weight[e]) for e in _edge_chunks(problem, max_edges)]


def _unary_cost(problem: BAProblem, inv_depth: np.ndarray, config: BAConfig) -> float:
    """The depth prior's and the stereo terms' cost (no flow edges)."""
    dp = inv_depth - problem.prior_inv_depth
    return stereo_terms(problem, inv_depth, config)[2] + 0.5 * float(np.sum(problem.prior_info * dp ** 2))


def total_cost(problem: BAProblem, T_cam_world: np.ndarray, inv_depth: np.ndarray, config: BAConfig,
               max_edges: int = EDGE_CHUNK) -> float:
    cost = 0.0
    for sub in _edge_subproblems(problem, max_edges):
        uv, _, _, valid = reproject(sub, T_cam_world, inv_depth)
        cost += _robust_weights(sub, sub.target_uv - uv, valid, config)[1]
    return cost + _unary_cost(problem, inv_depth, config)


def linearize(problem: BAProblem, config: BAConfig) -> Linearization:
    """Residuals, Jacobians and the normal-equation blocks at the problem's current state."""
    g = problem.grid
    N, M = problem.inv_depth.shape
    uv, X, G, valid = reproject(problem, problem.T_cam_world, problem.inv_depth)
    r = problem.target_uv - uv
    w, cost = _robust_weights(problem, r, valid, config)
    d = problem.inv_depth[problem.ii]
    Zs = np.where(valid, X[..., 2], 1.0)
    x, y = X[..., 0] / Zs, X[..., 1] / Zs
    rho = 1.0 / Zs
    # dXh/dxi_j = [d I, -[Xh]x] (left perturbation of T_j) through the projection, written out
    # (DROID-SLAM projective_transform_kernel). Perturbing T_i gives
    # Ji = -Jj Ad(G_ij), so the i-blocks follow from the j-blocks per edge (6x6 products only):
    # Hii = Ad^T Hjj Ad, Hij = -Ad^T Hjj, gi = -Ad^T gj, E_src = -Ad^T E_dst.
    dr = d * rho
    n_e = len(G)
    # Jj stored as (E, 6, 2, M): each entry a contiguous row of cells, (E, 6, 2M) for the sums
    Jj = np.zeros((n_e, 6, 2, M))
    Jj[:, 0, 0] = g.fx * dr
    Jj[:, 2, 0] = -g.fx * x * dr
    Jj[:, 3, 0] = -g.fx * x * y
    Jj[:, 4, 0] = g.fx * (1 + x * x)
    Jj[:, 5, 0] = -g.fx * y
    Jj[:, 1, 1] = g.fy * dr
    Jj[:, 2, 1] = -g.fy * y * dr
    Jj[:, 3, 1] = -g.fy * (1 + y * y)
    Jj[:, 4, 1] = g.fy * x * y
    Jj[:, 5, 1] = g.fy * x
    Ad = adjoint(G)                                                     # (E, 6, 6)
    t = G[:, None, :3, 3]
    Jd = np.stack([g.fx * (t[..., 0] - x * t[..., 2]) * rho, g.fy * (t[..., 1] - y * t[..., 2]) * rho], -1)

    free_index = np.cumsum(problem.pose_free) - 1
    free_index[~problem.pose_free] = -1
    F = int(problem.pose_free.sum())
    Hpp = np.zeros((6 * F, 6 * F))
    gp = np.zeros(6 * F)
    wJj = Jj * w[:, None, None, :]                                      # (E, 6, 2, M)
    Jj2, wJj2 = Jj.reshape(n_e, 6, 2 * M), wJj.reshape(n_e, 6, 2 * M)   # columns = (u/v, cell)
    AdT = Ad.transpose(0, 2, 1)
    Hjj = wJj2 @ Jj2.transpose(0, 2, 1)
    Hij = -(AdT @ Hjj)
    Hii = -(Hij @ Ad)
    gj = (wJj2 @ r.transpose(0, 2, 1).reshape(n_e, 2 * M, 1))[..., 0]
    gi = -(AdT @ gj[..., None])[..., 0]
    for e, (a, b) in enumerate(zip(free_index[problem.ii], free_index[problem.jj])):
        if a >= 0:
            Hpp[6 * a:6 * a + 6, 6 * a:6 * a + 6] += Hii[e]
            gp[6 * a:6 * a + 6] += gi[e]
        if b >= 0:
            Hpp[6 * b:6 * b + 6, 6 * b:6 * b + 6] += Hjj[e]
            gp[6 * b:6 * b + 6] += gj[e]
        if a >= 0 and b >= 0:
            Hpp[6 * a:6 * a + 6, 6 * b:6 * b + 6] += Hij[e]
            Hpp[6 * b:6 * b + 6, 6 * a:6 * a + 6] += Hij[e].T
    wJd = w[..., None] * Jd                                             # (E, M, 2)
    source = np.zeros((N, n_e))
    source[problem.ii, np.arange(n_e)] = 1.0                            # sums each map's edges (BLAS, not add.at)
    C = source @ (wJd[..., 0] * Jd[..., 0] + wJd[..., 1] * Jd[..., 1])
    bd = source @ (wJd[..., 0] * r[..., 0] + wJd[..., 1] * r[..., 1])
    C_s, b_s, cost_s = stereo_terms(problem, problem.inv_depth, config)
    C += problem.prior_info + config.eta + C_s
    bd += problem.prior_info * (problem.prior_inv_depth - problem.inv_depth) + b_s
    cost += cost_s
    dp = problem.inv_depth - problem.prior_inv_depth
    cost += 0.5 * float(np.sum(problem.prior_info * dp ** 2))
    E_dst = wJj[:, :, 0] * Jd[:, None, :, 0] + wJj[:, :, 1] * Jd[:, None, :, 1]   # (E, 6, M)
    E_src = -(AdT @ E_dst)
    return Linearization(Hpp, gp, C, bd, E_src, E_dst, cost, free_index)


def _damped(S: np.ndarray, lm: float, ep: float) -> np.ndarray:
    return S + np.diag(ep + lm * np.diag(S))


def _cholesky_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve A x = b by Cholesky; on failure add growing diagonal damping and retry."""
    scale = max(float(np.mean(np.diag(A))), 1e-12) if len(A) else 1.0
    for k in range(6):
        try:
            return scipy.linalg.cho_solve(scipy.linalg.cho_factor(A + np.eye(len(A)) * (scale * 1e-9 * 100 ** k if k else 0)), b)
        except np.linalg.LinAlgError:
            continue
    raise np.linalg.LinAlgError("reduced camera system is not positive definite, even damped")


def schur_system(problem: BAProblem, lin: Linearization) -> tuple[np.ndarray, np.ndarray, list]:
    """Reduced camera system S dxi = g~ after eliminating the free depths, and per depth map k the
    (free pose positions, coupling (A, 6, M)) needed for back-substitution."""
    S = lin.Hpp.copy()
    g = lin.gp.copy()
    Q = 1.0 / lin.C
    couplings = []
    for k in np.flatnonzero(problem.depth_free):
        out = np.flatnonzero(problem.ii == k)
        idx, blocks = [], []                      # free pose positions and their (6, M) couplings with d_k
        if len(out) and lin.free_index[k] >= 0:
            idx.append(int(lin.free_index[k]))
            blocks.append(lin.E_src[out].sum(axis=0))
        for e in out:                             # one edge per (k, j): no pose twice
            if lin.free_index[problem.jj[e]] >= 0:
                idx.append(int(lin.free_index[problem.jj[e]]))
                blocks.append(lin.E_dst[e])
        if not idx:
            couplings.append((k, [], None))
            continue
        Ek = np.stack(blocks)                                             # (A, 6, M)
        Em = Ek.reshape(6 * len(idx), -1)                                 # (6A, M)
        EQ = Em * Q[k][None, :]
        rows = (6 * np.array(idx)[:, None] + np.arange(6)).ravel()
        S[np.ix_(rows, rows)] -= EQ @ Em.T
        g[rows] -= EQ @ lin.bd[k]
        couplings.append((k, idx, Ek))
    return S, g, couplings


def reduced_system(problem: BAProblem, config: BAConfig, max_edges: int = EDGE_CHUNK):
    """(Linearization, S, g, couplings): :func:`linearize` then :func:`schur_system`, the edges
    taken in chunks of whole source keyframes (:data:`EDGE_CHUNK`). A depth map's information
    and coupling come only from its own keyframe's edges (and its unary terms), so each chunk's
    Schur complement is exact and they add up; the returned Linearization then holds no per-edge
    couplings (E_src / E_dst / Hpp / gp None), which only the full solve needs."""
    subs = _edge_subproblems(problem, max_edges)
    if len(subs) == 1:
        lin = linearize(problem, config)
        return (lin, *schur_system(problem, lin))
    unary = _unary_cost(problem, problem.inv_depth, config)  # in every chunk's cost: counted once
    S = g = C = bd = free_index = None
    cost, couplings = 0.0, {}
    for n, sub in enumerate(subs):
        lin = linearize(sub, config)
        S_c, g_c, coup_c = schur_system(sub, lin)
        if n == 0:  # unary terms are the same in every chunk: keyframes without edges take them from here
            S, g, C, bd, free_index = S_c, g_c, lin.C.copy(), lin.bd.copy(), lin.free_index
            couplings = {k: c for k, *c in coup_c}
            cost = lin.cost
            continue
        sources = sorted(set(int(k) for k in sub.ii))
        S, g = S + S_c, g + g_c
        C[sources], bd[sources] = lin.C[sources], lin.bd[sources]
        couplings.update({k: c for k, *c in coup_c if k in sources})
        cost += lin.cost - unary
    light = Linearization(None, None, C, bd, None, None, cost, free_index)
    return light, S, g, [(k, *couplings[k]) for k in np.flatnonzero(problem.depth_free)]


def back_substitute(problem: BAProblem, lin: Linearization, couplings: list, dxi: np.ndarray) -> np.ndarray:
    """dd = Q (b - E^T dxi) for the free depth maps; (N, M)."""
    dd = np.zeros_like(problem.inv_depth)
    Q = 1.0 / lin.C
    for k, idx, Ek in couplings:
        rhs = lin.bd[k]
        if idx:
            rows = (6 * np.array(idx)[:, None] + np.arange(6)).ravel()
            rhs = rhs - dxi[rows] @ Ek.reshape(6 * len(idx), -1)
        dd[k] = Q[k] * rhs
    return dd


def apply_step(problem: BAProblem, dxi: np.ndarray, dd: np.ndarray) -> BAProblem:
    T = problem.T_cam_world.copy()
    free = np.flatnonzero(problem.pose_free)
    if len(free):
        T[free] = se3_exp(dxi.reshape(-1, 6)) @ T[free]
    d = np.maximum(problem.inv_depth + np.where(problem.depth_free[:, None], dd, 0.0), MIN_INV_DEPTH)
    return replace(problem, T_cam_world=T, inv_depth=d)


def solve_full(problem: BAProblem, lin: Linearization, lm: float, ep: float) -> tuple[np.ndarray, np.ndarray]:
    """The same damped GN step without the Schur complement: one sparse LU solve of the full
    (6F + N_free M) system. Returns (dxi (6F,), dd (N, M))."""
    N, M = problem.inv_depth.shape
    F6 = lin.Hpp.shape[0]
    dfree = np.flatnonzero(problem.depth_free)
    col = {int(k): F6 + n * M for n, k in enumerate(dfree)}
    rows, cols, vals = [], [], []
    H = _damped(lin.Hpp, lm, ep)
    ii, jj = np.nonzero(H)
    rows.append(ii); cols.append(jj); vals.append(H[ii, jj])
    for k, c0 in col.items():
        rows.append(c0 + np.arange(M)); cols.append(c0 + np.arange(M)); vals.append(lin.C[k])
    m = np.arange(M)
    for e in range(len(problem.ii)):
        k = int(problem.ii[e])
        if k not in col:
            continue
        for p, Ep in ((k, lin.E_src[e]), (int(problem.jj[e]), lin.E_dst[e])):
            f = lin.free_index[p]
            if f < 0:
                continue
            r = (6 * f + np.arange(6))[:, None].repeat(M, 1).ravel()
            c = np.tile(col[k] + m, 6)
            v = Ep.ravel()
            rows += [r, c]; cols += [c, r]; vals += [v, v]
    n = F6 + len(dfree) * M
    A = scipy.sparse.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    rhs = np.concatenate([lin.gp] + [lin.bd[k] for k in dfree])
    x = scipy.sparse.linalg.spsolve(A, rhs)
    dd = np.zeros((N, M))
    for n_, k in enumerate(dfree):
        dd[k] = x[F6 + n_ * M:F6 + (n_ + 1) * M]
    return x[:F6], dd


@dataclass(frozen=True)
class BAResult:
    """problem : at the solution; cost_initial / cost_final : robust cost;
    pose_covariance : (6F, 6F) inverse of the reduced camera system at the solution (free poses,
    (v, w) left-perturbation coordinates of T_cam_world), None when not asked for;
    iterations : accepted steps; timings_s : seconds spent building the reduced system
    ("linearize": Jacobians, normal equations and the Schur complement), solving it ("solve": the
    Cholesky solve and back-substitution, or the full sparse solve) and evaluating candidate
    steps ("cost")."""

    problem: BAProblem
    cost_initial: float
    cost_final: float
    pose_covariance: np.ndarray | None
    iterations: int
    extra: object = None
    timings_s: dict = field(default_factory=dict)


def _with_extra(S: np.ndarray, g: np.ndarray, cost: float, problem: BAProblem, lin: Linearization, extra):
    """The reduced camera system extended by extra terms over the poses and their own variables
    (see :func:`bundle_adjust`)."""
    if extra is None:
        return S, g, cost
    H_x, g_x, cost_x = extra.linearize(problem.T_cam_world, lin.free_index)
    F6 = len(g)
    H_x = H_x.copy()
    H_x[:F6, :F6] += S
    g_x = g_x.copy()
    g_x[:F6] += g
    return H_x, g_x, cost + cost_x


def bundle_adjust(problem: BAProblem, config: BAConfig = BAConfig(), use_schur: bool = True,
                  covariance: bool = True, extra=None) -> BAResult:
    """Levenberg-Marquardt on the problem: each iteration linearises once and retries the solve
    with more damping until the cost drops (at most 4 tries). ``use_schur=False`` solves the
    full system instead (same steps, slower). ``covariance=False`` skips the final
    linearisation that only the covariance needs (pose_covariance is then None; cost_final is
    the accepted step's cost, the same number).

    ``extra`` adds terms over the poses and variables of their own (the IMU's,
    :class:`mvrope.slam.scale_imu.ImuTerms`): an object with ``n_extra``,
    ``linearize(T_cam_world, free_index) -> (H, g, cost)`` over (free pose xi, own variables),
    ``retract(dz) -> extra`` and ``error(T_cam_world) -> cost``; they join the reduced camera
    system (Schur path only) and the returned ``extra`` is at the solution. The covariance is
    then the poses' marginal."""
    if extra is not None and not use_schur:
        raise ValueError("extra terms need the Schur-complement solver")
    lm = config.lm_init
    cost0 = None
    accepted = 0
    S = np.zeros((0, 0))
    cost_last = None
    timings = {"linearize": 0.0, "solve": 0.0, "cost": 0.0}
    for _ in range(config.iterations):
        t0 = time.perf_counter()
        if use_schur:
            lin, S, g, couplings = reduced_system(problem, config, config.edge_chunk)
            S, g, lin_cost = _with_extra(S, g, lin.cost, problem, lin, extra)
        else:
            lin = linearize(problem, config)
            lin_cost = lin.cost
        cost0 = lin_cost if cost0 is None else cost0
        cost_last = lin_cost if cost_last is None else cost_last
        F6 = 6 * int(problem.pose_free.sum())
        timings["linearize"] += time.perf_counter() - t0
        for _try in range(4):
            t0 = time.perf_counter()
            if use_schur:
                step = _cholesky_solve(_damped(S, lm, config.ep), g) if len(g) else g
                dxi = step[:F6]
                dd = back_substitute(problem, lin, couplings, dxi)
            else:
                dxi, dd = solve_full(problem, lin, lm, config.ep)
            candidate = apply_step(problem, dxi, dd)
            t1 = time.perf_counter()
            timings["solve"] += t1 - t0
            new_cost = total_cost(candidate, candidate.T_cam_world, candidate.inv_depth, config, config.edge_chunk)
            extra_candidate = None
            if extra is not None:
                extra_candidate = extra.retract(step[F6:])
                new_cost += extra_candidate.error(candidate.T_cam_world)
            timings["cost"] += time.perf_counter() - t1
            if new_cost <= lin_cost:
                problem = candidate
                extra = extra_candidate if extra is not None else None
                cost_last = new_cost
                lm = max(lm / 3, 1e-7)
                accepted += 1
                break
            lm *= 10
        else:
            break
        largest = float(np.abs(dxi).max()) if len(dxi) else 0.0
        logger.debug("BA step %d: cost %.6g -> %.6g, largest pose step %.3g", accepted, lin_cost, cost_last, largest)
        if largest < config.pose_tol:
            break
    if not covariance:
        if cost_last is None:
            cost_last = cost0 = total_cost(problem, problem.T_cam_world, problem.inv_depth, config) + (
                extra.error(problem.T_cam_world) if extra is not None else 0.0)
        return BAResult(problem, float(cost0), float(cost_last), None, accepted, extra, timings)
    lin, S, g, _ = reduced_system(problem, config, config.edge_chunk)
    S, _, cost_final = _with_extra(S, g, lin.cost, problem, lin, extra)
    F6 = 6 * int(problem.pose_free.sum())
    cov = np.linalg.inv(_damped(S, 0.0, config.ep))[:F6, :F6] if len(S) else S
    return BAResult(problem, float(cost0 if cost0 is not None else cost_final), float(cost_final), cov, accepted,
                    extra, timings)
