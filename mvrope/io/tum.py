"""TUM trajectory files ("t tx ty tz qx qy qz qw" per line) and timestamp association.

Format of the TUM RGB-D benchmark (Sturm et al., IROS 2012): one pose per line, timestamp in
seconds, position in metres and the unit quaternion (x, y, z, w) of the body-to-world rotation,
i.e. the pose ``T_world_body`` (``T_world_cam`` for a camera trajectory); ``#`` starts a
comment, commas are accepted as separators. Written quaternions have w >= 0. The association follows evo
(``evo.core.sync.associate_trajectories``, nearest time, default 0.01 s) so that results agree.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mvrope.errors import InputFileError
from mvrope.io.atomic import write_text_atomic

DEFAULT_MAX_DIFF_S = 0.01
"""Largest time difference of an associated pair (s); evo's default."""
FILE_QUATERNION_NORM_RANGE = (0.5, 2.0)
"""Norms a quaternion read from a file may have: the formats store unit quaternions, printed to a
few digits (TUM's ground truth has 4 decimals, a norm error ~1e-4), so anything outside this wide
band is not a rotation as written (e.g. huge components, swapped columns) and is bad input."""


def _scaled_by_peak(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) quaternions -> (N,) largest |component| and the quaternions divided by it (0 where
    that is 0): their norms stay finite for components near the float limit (1e200 squared is inf)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    peak = np.max(np.abs(q), axis=1) if len(q) else np.zeros(0)
    return peak, q / np.where(peak > 0, peak, 1.0)[:, None]


def normalize_quaternions(q: np.ndarray) -> np.ndarray:
    """(N, 4) finite, non-zero quaternions -> unit quaternions, exact for any magnitude."""
    _, scaled = _scaled_by_peak(q)
    return scaled / np.linalg.norm(scaled, axis=1, keepdims=True)


def file_quaternion_problem(q) -> str | None:
    """Why a quaternion (4 finite numbers) read from a file is not a unit quaternion, or None."""
    peak, scaled = _scaled_by_peak(q)
    with np.errstate(over="ignore"):
        norm = float(peak[0] * np.linalg.norm(scaled[0]))
    lo, hi = FILE_QUATERNION_NORM_RANGE
    if norm == 0.0:
        return "zero quaternion"
    if not lo <= norm <= hi:
        return f"the quaternion has norm {norm:.3g}, not a unit quaternion (norm {lo}..{hi} accepted)"
    return None


@dataclass(frozen=True)
class TumTrajectory:
    """Timestamped poses T_world_body (T_world_cam for a camera trajectory).

    timestamps_s : (N,) float64, seconds.
    positions_m : (N, 3) float64, body origin in the world frame, metres.
    q_xyzw : (N, 4) float64, unit quaternions (x, y, z, w) of the body-to-world rotation
        (normalised at construction).
    """

    timestamps_s: np.ndarray
    positions_m: np.ndarray
    q_xyzw: np.ndarray

    def __post_init__(self):
        t = np.array(self.timestamps_s, dtype=np.float64).reshape(-1)
        p = np.array(self.positions_m, dtype=np.float64).reshape(-1, 3)
        q = np.array(self.q_xyzw, dtype=np.float64).reshape(-1, 4)
        if not (t.size == p.shape[0] == q.shape[0]):
            raise ValueError(f"lengths differ: {t.size} timestamps, {p.shape[0]} positions, "
                             f"{q.shape[0]} quaternions")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise ValueError("non-finite timestamp, position or quaternion")
        zero = ~np.any(q != 0, axis=1)
        if np.any(zero):
            raise ValueError(f"zero quaternion at pose {int(np.flatnonzero(zero)[0])}")
        for name, value in (("timestamps_s", t), ("positions_m", p), ("q_xyzw", normalize_quaternions(q))):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return self.timestamps_s.size

    @property
    def T_world_body(self) -> np.ndarray:
        """(N, 4, 4) float64 poses T_world_body."""
        T = np.tile(np.eye(4), (len(self), 1, 1))
        if len(self):
            T[:, :3, :3] = Rotation.from_quat(self.q_xyzw).as_matrix()
        T[:, :3, 3] = self.positions_m
        return T

    @classmethod
    def from_poses(cls, timestamps_s: np.ndarray, T_world_body: np.ndarray) -> "TumTrajectory":
        """From (N,) timestamps (s) and (N, 4, 4) rigid poses T_world_body (m)."""
        T = np.asarray(T_world_body, dtype=np.float64).reshape(-1, 4, 4)
        q = Rotation.from_matrix(T[:, :3, :3]).as_quat(canonical=True) if len(T) else np.zeros((0, 4))
        return cls(timestamps_s, T[:, :3, 3], q)

    def subset(self, index: np.ndarray) -> "TumTrajectory":
        """The poses at ``index`` (int array or mask), in that order."""
        return TumTrajectory(self.timestamps_s[index], self.positions_m[index], self.q_xyzw[index])


def read_tum(path: str | os.PathLike) -> TumTrajectory:
    """Read a TUM trajectory. A malformed line, a non-finite value, a zero quaternion or a file
    without poses raises InputFileError naming the file (and the line)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise InputFileError(path, "file not found") from None
    except OSError as exc:
        raise InputFileError(path, f"cannot read: {exc.strerror or exc}") from None
    rows = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        fields = line.split()
        if len(fields) != 8:
            raise InputFileError(path, f"line {line_no}: expected 8 numbers "
                                       f"'t tx ty tz qx qy qz qw', got {len(fields)}")
        try:
            row = [float(x) for x in fields]
        except ValueError:
            raise InputFileError(path, f"line {line_no}: not a number in {line!r}") from None
        if not np.all(np.isfinite(row)):
            raise InputFileError(path, f"line {line_no}: non-finite value")
        problem = file_quaternion_problem(row[4:])
        if problem:
            raise InputFileError(path, f"line {line_no}: {problem}")
        rows.append(row)
    if not rows:
        raise InputFileError(path, "no poses")
    data = np.array(rows)
    try:
        return TumTrajectory(data[:, 0], data[:, 1:4], data[:, 4:8])
    except ValueError as exc:
        raise InputFileError(path, str(exc)) from None


def write_tum(path: str | os.PathLike, trajectory: TumTrajectory) -> None:
    """Write a TUM trajectory atomically at full float64 precision (shortest round-trip repr)."""
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for t, p, q in zip(trajectory.timestamps_s, trajectory.positions_m, trajectory.q_xyzw):
        lines.append(" ".join(repr(float(v)) for v in (t, *p, *q)))
    write_text_atomic(path, "\n".join(lines) + "\n")


def _nearest_in_sorted(stamps: np.ndarray, sorted_stamps: np.ndarray, max_diff: float):
    """evo's binary-search matching of ``stamps`` into non-decreasing ``sorted_stamps``."""
    n = sorted_stamps.size
    inside = (stamps >= sorted_stamps[0] - max_diff) & (stamps <= sorted_stamps[-1] + max_diff)
    upper = np.minimum(np.searchsorted(sorted_stamps, stamps, side="right"), n - 1)
    diff_ub = sorted_stamps[upper] - stamps
    diff_lb = np.where(upper > 0, stamps - sorted_stamps[np.maximum(upper - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    ok = inside & (take_ub | take_lb)
    best = np.where(take_ub, upper, upper - 1)
    return np.flatnonzero(ok), best[ok]


def _nearest_linear(stamps: np.ndarray, other: np.ndarray, max_diff: float):
    """evo's fallback for unsorted stamps: the first index of the smallest difference."""
    idx_1, idx_2 = [], []
    for start in range(0, stamps.size, 4096):
        chunk = stamps[start:start + 4096]
        diffs = np.abs(other[None, :] - chunk[:, None])
        best = np.argmin(diffs, axis=1)
        ok = diffs[np.arange(chunk.size), best] <= max_diff
        idx_1.append(start + np.flatnonzero(ok))
        idx_2.append(best[ok])
    return np.concatenate(idx_1), np.concatenate(idx_2)


def associate_timestamps(stamps_1: np.ndarray, stamps_2: np.ndarray,
                         max_diff_s: float = DEFAULT_MAX_DIFF_S) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (idx_1, idx_2) of associated timestamps, as evo's ``associate_trajectories``.

    Each stamp of the list with fewer entries (the second one on a tie) takes the nearest stamp
    of the other within ``max_diff_s``; stamps of the longer list may be used more than once.
    Returns two int arrays of equal length (empty when nothing matches).
    """
    s1 = np.asarray(stamps_1, dtype=np.float64).reshape(-1)
    s2 = np.asarray(stamps_2, dtype=np.float64).reshape(-1)
    if s1.size == 0 or s2.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    second_longer = s2.size > s1.size
    short, long_ = (s1, s2) if second_longer else (s2, s1)
    if np.all(np.diff(long_) >= 0):
        i_short, i_long = _nearest_in_sorted(short, long_, max_diff_s)
    else:
        i_short, i_long = _nearest_linear(short, long_, max_diff_s)
    i_short, i_long = i_short.astype(np.int64), i_long.astype(np.int64)
    return (i_short, i_long) if second_longer else (i_long, i_short)
