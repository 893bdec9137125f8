"""Instance association across keyframes: which observations are the same object (a track).

Paper Sec. III-B.1: two instances of the same category whose mask (or box) IoU exceeds a
threshold get the same instance id. Here an observation is compared with the track's
observations of the last ``iou_window`` keyframes (not only the previous one), and the
one-to-one assignment per keyframe is the maximum-IoU matching (Hungarian, scipy).

When the IoU chain breaks (the object left the view and came back, or the camera moved too far
between keyframes) an unmatched observation with a single-view pose is re-identified by 3D
position: its box centre in the world frame against the fused position of each unmatched track
of its category, accepted when the distance is below ``reid_gate_fraction`` of the object's box
diagonal (two distinct rigid objects cannot have their centres that close unless they
interpenetrate), again one-to-one by the Hungarian method on distance. Everything else starts a
new track. The fused position is the pose graph's estimate when the caller supplies it
(:meth:`InstanceAssociator.set_track_estimate`), else the median of the track's view centres.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from mvrope.errors import ConfigError
from mvrope.types import ObjectObservation

logger = logging.getLogger(__name__)

IOU_KINDS: tuple[str, ...] = ("mask", "box")
_FORBIDDEN = 1e9


@dataclass(frozen=True)
class AssociationConfig:
    """iou_threshold : least IoU for the same instance (the paper's threshold; 0.3 keeps
        neighbouring objects apart, whose masks rarely overlap that much, while a 5-10 deg
        camera step keeps an object's IoU well above it);
    iou_kind : mask (pixel IoU) | box (bounding-box IoU, as the paper);
    iou_window : keyframes back whose observations of a track are compared;
    reid_gate_fraction : 3D re-identification gate, a fraction of the box diagonal (m / m);
    iou_ignores_class : the IoU stage matches an observation to a track whatever their labels
        (a predicted label flips between views, a mask overlapping a recent one by 0.3 or more is
        the same object all the same: on the cluttered preset with predicted masks, gating on the
        label split 12 objects into 71 tracks); the 3D re-identification always requires the
        track's class. The track's class is the vote of its views (:attr:`Track.class_id`).
    """

    iou_threshold: float = 0.3
    iou_kind: str = "mask"
    iou_window: int = 3
    reid_gate_fraction: float = 0.5
    iou_ignores_class: bool = True

    def __post_init__(self):
        if not 0 < self.iou_threshold <= 1:
            raise ConfigError(f"association.iou_threshold must be in (0, 1], got {self.iou_threshold}")
        if self.iou_kind not in IOU_KINDS:
            raise ConfigError(f"association.iou_kind must be one of {', '.join(IOU_KINDS)}, "
                              f"got {self.iou_kind!r}")
        if self.iou_window < 1:
            raise ConfigError(f"association.iou_window must be >= 1, got {self.iou_window}")
        if not self.reid_gate_fraction >= 0:
            raise ConfigError(f"association.reid_gate_fraction must be >= 0, got {self.reid_gate_fraction}")


def box_iou(box_a: np.ndarray, box_b: np.ndarray) -> float:
    """IoU of two half-open pixel boxes [x0, y0, x1, y1)."""
    ix = max(0, min(box_a[2], box_b[2]) - max(box_a[0], box_b[0]))
    iy = max(0, min(box_a[3], box_b[3]) - max(box_a[1], box_b[1]))
    inter = ix * iy
    area_a = (box_a[2] - box_a[0]) * (box_a[3] - box_a[1])
    area_b = (box_b[2] - box_b[0]) * (box_b[3] - box_b[1])
    union = area_a + area_b - inter
    return float(inter / union) if union > 0 else 0.0


def mask_iou(box_a: np.ndarray, crop_a: np.ndarray, box_b: np.ndarray, crop_b: np.ndarray) -> float:
    """Pixel IoU of two masks, each given as its box [x0, y0, x1, y1) and the mask inside it."""
    x0, y0 = max(box_a[0], box_b[0]), max(box_a[1], box_b[1])
    x1, y1 = min(box_a[2], box_b[2]), min(box_a[3], box_b[3])
    n_a, n_b = int(crop_a.sum()), int(crop_b.sum())
    inter = 0
    if x1 > x0 and y1 > y0:
        a = crop_a[y0 - box_a[1]:y1 - box_a[1], x0 - box_a[0]:x1 - box_a[0]]
        b = crop_b[y0 - box_b[1]:y1 - box_b[1], x0 - box_b[0]:x1 - box_b[0]]
        inter = int(np.count_nonzero(a & b))
    union = n_a + n_b - inter
    return inter / union if union > 0 else 0.0


def mask_box_and_crop(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(box [x0, y0, x1, y1) int64, crop bool) of a (H, W) bool mask; an empty mask gives a 0x0 box."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return np.zeros(4, dtype=np.int64), np.zeros((0, 0), dtype=bool)
    box = np.array([cols[0], rows[0], cols[-1] + 1, rows[-1] + 1], dtype=np.int64)
    return box, np.array(mask[box[1]:box[3], box[0]:box[2]], dtype=bool)


@dataclass
class Track:
    """One object's association state. recent : its observations, newest last, within the window;
    centres_world : (m) box centres of its posed views of the track's class; diagonals_m : their
    box diagonals; estimate : (centre (3,), diagonal) from the pose graph, or None; votes : summed
    segmentation score per class id over all its views."""

    track_id: int
    last_keyframe: int
    recent: list[ObjectObservation] = field(default_factory=list)
    centres_world: list[np.ndarray] = field(default_factory=list)
    diagonals_m: list[float] = field(default_factory=list)
    estimate: tuple[np.ndarray, float] | None = None
    votes: dict[int, float] = field(default_factory=dict)

    @property
    def class_id(self) -> int:
        """The class of the largest summed score over the views so far (ties: the first seen)."""
        return max(self.votes, key=self.votes.get)

    def position(self) -> tuple[np.ndarray, float] | None:
        """(centre (3,) m, diagonal m) of the fused object, or None when no view had a pose."""
        if self.estimate is not None:
            return self.estimate
        if not self.centres_world:
            return None
        return np.median(np.stack(self.centres_world), axis=0), float(np.median(self.diagonals_m))


def _world_centre(obs: ObjectObservation, T_world_cam: np.ndarray) -> np.ndarray:
    return T_world_cam[:3, :3] @ obs.T_cam_obj_sim3[:3, 3] + T_world_cam[:3, 3]


class InstanceAssociator:
    """Assigns track ids to the observations of each keyframe, keyframe after keyframe."""

    def __init__(self, config: AssociationConfig):
        self.config = config
        self.tracks: dict[int, Track] = {}
        self._next_id = 0

    def set_track_estimate(self, track_id: int, centre_world: np.ndarray, diagonal_m: float) -> None:
        """The pose graph's fused box centre (m, world) and diagonal (m) of a track."""
        self.tracks[track_id].estimate = (np.asarray(centre_world, dtype=np.float64), float(diagonal_m))

    def _iou(self, a: ObjectObservation, b: ObjectObservation) -> float:
        if self.config.iou_kind == "box":
            return box_iou(a.box_xyxy, b.box_xyxy)
        return mask_iou(a.box_xyxy, a.mask_crop, b.box_xyxy, b.mask_crop)

    def associate(self, keyframe: int, T_world_cam: np.ndarray,
                  observations: Sequence[ObjectObservation]) -> list[ObjectObservation]:
        """The observations of ``keyframe`` (camera pose T_world_cam) with ``track_id`` set."""
        cfg = self.config
        for track in self.tracks.values():
            track.recent = [o for o in track.recent if o.keyframe > keyframe - cfg.iou_window]
        live = [t for t in self.tracks.values() if t.recent]
        n_obs = len(observations)
        assigned: list[int | None] = [None] * n_obs

        # 1. IoU against the tracks' recent observations, maximum-IoU one-to-one matching.
        if live and n_obs:
            cost = np.full((n_obs, len(live)), _FORBIDDEN)
            for i, obs in enumerate(observations):
                for j, track in enumerate(live):
                    if not cfg.iou_ignores_class and track.class_id != obs.class_id:
                        continue
                    iou = max(self._iou(obs, old) for old in track.recent)
                    if iou >= cfg.iou_threshold:
                        cost[i, j] = 1.0 - iou
            for i, j in zip(*linear_sum_assignment(cost)):
                if cost[i, j] < _FORBIDDEN:
                    assigned[i] = live[j].track_id

        # 2. 3D re-identification of the rest against tracks not matched in this keyframe.
        taken = {t for t in assigned if t is not None}
        pending = [i for i in range(n_obs) if assigned[i] is None and observations[i].has_pose]
        candidates = [t for t in self.tracks.values() if t.track_id not in taken and t.position() is not None]
        if pending and candidates:
            cost = np.full((len(pending), len(candidates)), _FORBIDDEN)
            for a, i in enumerate(pending):
                obs = observations[i]
                centre = _world_centre(obs, T_world_cam)
                for b, track in enumerate(candidates):
                    if track.class_id != obs.class_id:
                        continue
                    fused_centre, diagonal = track.position()
                    distance = float(np.linalg.norm(centre - fused_centre))
                    if distance < cfg.reid_gate_fraction * max(diagonal, obs.scale_m):
                        cost[a, b] = distance
            for a, b in zip(*linear_sum_assignment(cost)):
                if cost[a, b] < _FORBIDDEN:
                    assigned[pending[a]] = candidates[b].track_id
                    logger.debug("keyframe %d: object %d re-identified by 3D position (%.3f m)",
                                 keyframe, candidates[b].track_id, cost[a, b])

        # 3. New tracks; then update every touched track.
        out = []
        for i, obs in enumerate(observations):
            if assigned[i] is None:
                assigned[i] = self._next_id
                self.tracks[self._next_id] = Track(self._next_id, keyframe)
                self._next_id += 1
            track = self.tracks[assigned[i]]
            obs = replace(obs, track_id=track.track_id)
            track.last_keyframe = keyframe
            track.recent.append(obs)
            track.votes[obs.class_id] = track.votes.get(obs.class_id, 0.0) + obs.score
            if obs.has_pose and obs.class_id == track.class_id:
                track.centres_world.append(_world_centre(obs, T_world_cam))
                track.diagonals_m.append(obs.scale_m)
            out.append(obs)
        return out
