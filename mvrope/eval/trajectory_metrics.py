"""Trajectory accuracy: ATE after Umeyama alignment and RPE, computed as evo computes them.

Inputs are associated pose pairs T_world_ref_i and T_world_est_i (4x4, metres). Definitions
follow the TUM RGB-D benchmark (Sturm et al., IROS 2012) as implemented by evo
(github.com/MichaelGrupp/evo, ``evo_ape -a [-s]`` and ``evo_rpe -a [-s]``), so numbers agree:

* alignment: Umeyama (1991) of the estimated positions onto the reference ones, SE(3)
  (``se3``), Sim(3) (``sim3``, when the estimate's scale is unknown) or none; the aligned
  estimate is ``T_align @ T_est`` with the estimate's positions scaled by s first;
* ATE: RMSE of ``|t_ref_i - t_est_i|`` over all pairs after alignment;
* RPE: ``E_ij = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` (Q reference, P aligned estimate) over
  consecutive pairs: per frame step (j = i + 1) and per metre (evo's delta unit "m": the next
  pose after at least 1 m of path along the *estimate*, as evo's default); the reported values
  are RMSEs of ``|trans(E)|`` (m) and of the rotation angle of E (deg).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mvrope.geometry.umeyama import umeyama

ALIGN_MODES: tuple[str, ...] = ("se3", "sim3", "none")
RPE_DELTA_FRAMES = 1
RPE_DELTA_M = 1.0


@dataclass(frozen=True)
class TrajectoryMetrics:
    """ATE/RPE of an estimate against a reference (metres, degrees).

    rpe_*_per_m are None when the estimate travels less than RPE_DELTA_M in total.
    scale : Sim(3) scale applied to the estimate (1 for se3/none).
    """

    ate_rmse_m: float
    ate_mean_m: float
    ate_median_m: float
    ate_max_m: float
    rpe_trans_m: float
    rpe_rot_deg: float
    rpe_trans_m_per_m: float | None
    rpe_rot_deg_per_m: float | None
    scale: float
    n_poses: int
    align: str

    def to_dict(self) -> dict:
        return asdict(self)


def align_poses(T_world_est: np.ndarray, T_world_ref: np.ndarray,
                mode: str) -> tuple[np.ndarray, float]:
    """Estimated poses (N, 4, 4) aligned onto the reference by Umeyama; returns them and s.

    Raises ValueError for an unknown mode or positions Umeyama cannot align (N < 3, collinear).
    """
    if mode not in ALIGN_MODES:
        raise ValueError(f"unknown alignment {mode!r}; expected one of {ALIGN_MODES}")
    T_est = np.array(T_world_est, dtype=np.float64)
    if mode == "none":
        return T_est, 1.0
    s, R, t = umeyama(T_est[:, :3, 3], np.asarray(T_world_ref)[:, :3, 3], with_scale=mode == "sim3")
    aligned = T_est.copy()
    aligned[:, :3, :3] = R @ T_est[:, :3, :3]
    aligned[:, :3, 3] = s * T_est[:, :3, 3] @ R.T + t
    return aligned, float(s)


def ate_errors_m(T_world_ref: np.ndarray, T_world_est: np.ndarray) -> np.ndarray:
    """(N,) position errors |t_ref - t_est| (m) of already aligned poses."""
    return np.linalg.norm(np.asarray(T_world_ref)[:, :3, 3] - np.asarray(T_world_est)[:, :3, 3], axis=1)


def pairs_by_frames(n: int, delta: int = RPE_DELTA_FRAMES) -> np.ndarray:
    """Consecutive index pairs (K, 2) ``(i, i + delta)`` for i = 0, delta, 2 delta, ... (evo)."""
    ids = np.arange(0, n, delta)
    return np.stack([ids[:-1], ids[1:]], axis=1)


def pairs_by_path(positions_m: np.ndarray, delta_m: float = RPE_DELTA_M) -> np.ndarray:
    """Consecutive index pairs (K, 2) whose path length reaches ``delta_m`` (evo, delta unit m).

    From pose i, the pair ends at the first pose where the accumulated path since i is at
    least ``delta_m``; that pose starts the next pair.
    """
    step = np.linalg.norm(np.diff(np.asarray(positions_m, dtype=np.float64), axis=0), axis=1)
    ids = [0]
    path = 0.0
    for i, d in enumerate(step, start=1):
        path += float(d)
        if path >= delta_m:
            ids.append(i)
            path = 0.0
    ids = np.asarray(ids)
    return np.stack([ids[:-1], ids[1:]], axis=1)


def rpe_errors(T_world_ref: np.ndarray, T_world_est: np.ndarray,
               pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relative pose errors over index ``pairs`` (K, 2): translation (m) and angle (rad), (K,)."""
    Q = np.asarray(T_world_ref, dtype=np.float64)
    P = np.asarray(T_world_est, dtype=np.float64)
    i, j = pairs[:, 0], pairs[:, 1]
    Q_rel = np.linalg.inv(Q[i]) @ Q[j]
    P_rel = np.linalg.inv(P[i]) @ P[j]
    E = np.linalg.inv(Q_rel) @ P_rel
    trans = np.linalg.norm(E[:, :3, 3], axis=1)
    rot = np.linalg.norm(Rotation.from_matrix(E[:, :3, :3]).as_rotvec(), axis=1) if len(E) else np.zeros(0)
    return trans, rot


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def rigid_pose_alignment(T_world_est: np.ndarray, T_world_ref: np.ndarray) -> np.ndarray:
    """(4, 4) rigid T_ref_est that best maps estimated poses (N, 4, 4) onto the reference ones,
    orientations included: the chordal mean rotation of R_ref_k R_est_k^T, then the mean
    translation. Unlike the ATE's Umeyama on positions alone it is well conditioned on short or
    straight paths (one pose fixes it), so objects far from the path are compared in the right
    frame. Raises ValueError without poses."""
    T_est = np.asarray(T_world_est, dtype=np.float64)
    T_ref = np.asarray(T_world_ref, dtype=np.float64)
    if T_est.ndim != 3 or T_est.shape[0] == 0 or T_est.shape != T_ref.shape:
        raise ValueError(f"need matching non-empty pose stacks, got {T_est.shape} and {T_ref.shape}")
    M = np.einsum("nij,nkj->ik", T_ref[:, :3, :3], T_est[:, :3, :3])  # sum of R_ref R_est^T
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.mean(T_ref[:, :3, 3] - T_est[:, :3, 3] @ R.T, axis=0)
    return T


def trajectory_metrics(T_world_ref: np.ndarray, T_world_est: np.ndarray,
                       align: str = "se3") -> TrajectoryMetrics:
    """ATE and RPE of associated poses (N, 4, 4) each; see the module docstring.

    Raises ValueError when the poses cannot be aligned or there are fewer than 2.
    """
    T_ref = np.asarray(T_world_ref, dtype=np.float64)
    if T_ref.shape[0] < 2 or T_ref.shape != np.shape(T_world_est):
        raise ValueError(f"need at least 2 associated poses of equal count, got {T_ref.shape[0]} "
                         f"and {np.shape(T_world_est)[0]}")
    T_est, scale = align_poses(T_world_est, T_ref, align)
    ate = ate_errors_m(T_ref, T_est)
    trans, rot = rpe_errors(T_ref, T_est, pairs_by_frames(len(T_ref)))
    pairs_m = pairs_by_path(T_est[:, :3, 3])
    trans_m = rot_m = None
    if len(pairs_m):
        t_m, r_m = rpe_errors(T_ref, T_est, pairs_m)
        trans_m, rot_m = _rmse(t_m), float(np.degrees(_rmse(r_m)))
    return TrajectoryMetrics(
        ate_rmse_m=_rmse(ate), ate_mean_m=float(np.mean(ate)), ate_median_m=float(np.median(ate)),
        ate_max_m=float(np.max(ate)), rpe_trans_m=_rmse(trans), rpe_rot_deg=float(np.degrees(_rmse(rot))),
        rpe_trans_m_per_m=trans_m, rpe_rot_deg_per_m=rot_m, scale=scale, n_poses=int(len(T_ref)),
        align=align,
    )
