"""Identities over time: 3D people of consecutive frames linked by an optimal assignment on predicted positions.

Each track predicts where its person is (last position plus its velocity, damped); the cost of a person in a
track is their median joint distance (robust to a few badly triangulated joints). The assignment is solved
exactly (Hungarian) under a gate that grows with the time since each joint was last seen (the median over the
shared joints of their distance less ``max_speed_m_s * age`` within ``max_distance_m``), so a person who leaves
the views and comes back near where they were is re-identified; a person further away starts a new track.
Tracks unseen for more than ``max_gap_s`` are closed. Over a whole sequence, :func:`fragment_link_cost` judges
whether a track that started after another ended continues it (``reconstruct`` joins such fragments).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from ..conventions import FloatArray
from ..options import check_options


@dataclass(frozen=True)
class TrackingOptions:
    """Tracking settings.

    Attributes
    ----------
    max_distance_m : float
        Gate for a track seen in the previous frame (mean joint distance to its prediction).
    max_speed_m_s : float
        How far a person may have moved per second while unseen (widens the gate).
    max_gap_s : float
        A track unseen for longer is closed.
    velocity_damping : float
        Fraction of the last velocity kept per frame of prediction.
    per_joint_gates : bool
        Widen the gate by each joint's own time unseen (False: by the track's, as before 2026-12-24; the shipped
        simulator model was fitted with that, ``polypose.sim.fit``).
    """

    max_distance_m: float = 0.4
    max_speed_m_s: float = 2.0
    max_gap_s: float = 2.0
    velocity_damping: float = 0.5
    per_joint_gates: bool = True

    def __post_init__(self) -> None:
        check_options(self, positive=("max_distance_m",), non_negative=("max_speed_m_s", "max_gap_s"),
                      fractions=("velocity_damping",))


@dataclass
class _Track:
    track_id: int
    last: FloatArray  # (J, 3)
    velocity: FloatArray  # (J, 3) per frame
    last_frame: int
    joint_frame: NDArray[np.int64]  # (J,) the frame each joint was last seen in


@dataclass
class PersonTracker:
    """Assigns stable ids to the people of consecutive frames; call :meth:`update` once per frame, in order."""

    fps: float
    options: TrackingOptions = field(default_factory=TrackingOptions)
    _tracks: list[_Track] = field(default_factory=list)
    _next_id: int = 0

    def predict(self, frame: int) -> tuple[NDArray[np.int64], FloatArray]:
        """Ids (K,) and predicted skeletons (K, J, 3) of the open tracks at ``frame``."""
        if not self._tracks:
            return np.zeros(0, np.int64), np.zeros((0, 0, 3))
        preds = []
        for tr in self._tracks:
            gap = frame - tr.last_frame
            d = self.options.velocity_damping
            steps = d * (1 - d**gap) / (1 - d) if d < 1 else gap  # damped velocity summed over the gap
            preds.append(tr.last + np.nan_to_num(tr.velocity) * steps)
        return np.array([t.track_id for t in self._tracks]), np.array(preds)

    def recent(self, frame: int, max_age_s: float) -> FloatArray:
        """Predicted skeletons (K, J, 3) of the tracks seen within ``max_age_s`` before ``frame``."""
        ids, pred = self.predict(frame)
        keep = np.array([(frame - t.last_frame) / self.fps <= max_age_s for t in self._tracks], bool)
        return pred[keep] if len(ids) else pred

    def update(self, frame: int, people: FloatArray) -> NDArray[np.int64]:
        """Ids (K,) of this frame's people (K, J, 3) m; new people get new ids."""
        people = np.asarray(people, float)
        self._tracks = [t for t in self._tracks if (frame - t.last_frame) / self.fps <= self.options.max_gap_s]
        ids = np.full(len(people), -1, np.int64)
        if self._tracks and len(people):
            _, pred = self.predict(frame)
            # each joint's gate widens with the time since that joint was seen (a track kept alive by a few
            # joints still predicts its other joints from where they were last seen)
            ages = np.array([(frame - (t.joint_frame if self.options.per_joint_gates else
                                       np.full_like(t.joint_frame, t.last_frame))) / self.fps
                             for t in self._tracks])  # (tracks, J)
            allowance = self.options.max_speed_m_s * np.maximum(ages - 1 / self.fps, 0)
            within = _median_distance(pred, people, allowance) <= self.options.max_distance_m  # (tracks, people)
            big = 1e6
            c = np.where(within, _median_distance(pred, people), big)
            rows, cols = linear_sum_assignment(c)
            for r, k in zip(rows, cols, strict=True):
                if c[r, k] < big:
                    ids[k] = self._tracks[r].track_id
                    self._advance(self._tracks[r], people[k], frame)
        for k in np.nonzero(ids < 0)[0]:
            if not np.isfinite(people[k]).any():
                continue
            seen = np.isfinite(people[k]).all(-1)
            self._tracks.append(_Track(self._next_id, people[k].copy(), np.zeros_like(people[k]), frame,
                                       np.where(seen, frame, -(10**9))))
            ids[k] = self._next_id
            self._next_id += 1
        return ids

    def _advance(self, tr: _Track, person: FloatArray, frame: int) -> None:
        gap = max(frame - tr.last_frame, 1)
        seen: NDArray[np.bool_] = np.asarray(np.isfinite(person).all(-1))
        known = np.asarray(np.isfinite(tr.last).all(-1))
        vel = np.where((seen & known)[:, None], (person - tr.last) / gap, tr.velocity)
        tr.velocity = np.where(np.isfinite(vel), vel, 0.0)
        tr.last = np.where(seen[:, None], person, tr.last)
        tr.joint_frame = np.where(seen, frame, tr.joint_frame)
        tr.last_frame = frame


def _median_distance(A: FloatArray, B: FloatArray, allowance: FloatArray | None = None) -> FloatArray:
    """(K, M) median joint distance (robust to a few wrongly triangulated joints); inf when nothing is shared.

    ``allowance`` (K, J) is taken off each of ``A``'s joints' distances first (how far it may have moved).
    """
    d = np.linalg.norm(A[:, None] - B[None], axis=-1)
    if allowance is not None:
        d = d - allowance[:, None]
    with warnings.catch_warnings():  # all-NaN rows (nothing shared) are expected: they become inf below
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(d, axis=-1) if d.size else np.zeros(d.shape[:2])
    return np.where(np.isfinite(med), med, np.inf)


def fragment_link_cost(end_x: FloatArray, end_t: NDArray[np.int64], start_x: FloatArray, start_t: NDArray[np.int64],
                       fps: float, options: TrackingOptions, min_joints: int = 3) -> float:
    """How far a track's start lies beyond what its person could have moved since another track's end (m).

    ``end_x`` (J, 3) / ``end_t`` (J,) are each joint's last triangulated position and frame in the ending track,
    ``start_x`` / ``start_t`` each joint's first in the starting one (NaN / any frame where never seen). Per
    shared joint: its distance less ``max_speed_m_s`` times the time between the two sightings; the median over
    the shared joints. Positions only, no velocity: a person who leaves the views often turns back (seen on Shelf:
    someone walking out at the edge and in again 4 frames later, 0.75 m from the damped prediction, 0.45 m from
    where they were). inf with fewer than ``min_joints`` shared joints.
    """
    shared = np.isfinite(end_x).all(-1) & np.isfinite(start_x).all(-1)
    if shared.sum() < min_joints:
        return float("inf")
    d = np.linalg.norm(start_x[shared] - end_x[shared], axis=-1)
    dt = (start_t[shared] - end_t[shared]) / fps
    return float(np.median(d - options.max_speed_m_s * np.maximum(dt, 0.0)))


def identity_switches(track_ids: NDArray[np.int64]) -> int:
    """Changes of id along (T,) matched track ids of one true person (-1 = unmatched frames are skipped)."""
    seen = track_ids[track_ids >= 0]
    return int((seen[1:] != seen[:-1]).sum())


def track_2d(keypoints: FloatArray, confidence: FloatArray, max_gap: int = 5, gate: float = 0.3
             ) -> NDArray[np.int64]:
    """Per-camera 2D track ids for detections without them: frame-to-frame Hungarian on mean joint distance.

    Parameters
    ----------
    keypoints : (T, P, J, 2) px of one camera
    confidence : (T, P, J)
    max_gap : frames a track may go unseen and still continue
    gate : largest mean joint distance to continue a track, as a fraction of the track's size (bounding-box
        diagonal)

    Returns
    -------
    (T, P) int track ids, -1 for empty slots.
    """
    T, P = confidence.shape[:2]
    ids = np.full((T, P), -1, np.int64)
    tracks: list[tuple[int, FloatArray, int]] = []  # (id, last keypoints (J, 2), last frame)
    next_id = 0
    for t in range(T):
        slots = [p for p in range(P) if (confidence[t, p] > 0).sum() >= 3]
        tracks = [tr for tr in tracks if t - tr[2] <= max_gap]
        if tracks and slots:
            cost = np.full((len(tracks), len(slots)), np.inf)
            for i, (_, last, _) in enumerate(tracks):
                ok = np.isfinite(last).all(-1)
                size = np.linalg.norm(np.ptp(last[ok], axis=0)) if ok.sum() >= 2 else np.inf
                for j, p in enumerate(slots):
                    both = ok & (confidence[t, p] > 0)
                    if both.sum() >= 3:
                        d = np.linalg.norm(keypoints[t, p, both] - last[both], axis=-1).mean()
                        cost[i, j] = d / size if d <= gate * size else np.inf
            big = 1e9
            rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, big))
            for r, c in zip(rows, cols, strict=True):
                if cost[r, c] < big:
                    p = slots[c]
                    ids[t, p] = tracks[r][0]
                    seen = confidence[t, p] > 0
                    last = np.where(seen[:, None], keypoints[t, p], tracks[r][1])
                    tracks[r] = (tracks[r][0], last, t)
        for p in slots:
            if ids[t, p] < 0:
                ids[t, p] = next_id
                tracks.append((next_id, np.where((confidence[t, p] > 0)[:, None], keypoints[t, p], np.nan), t))
                next_id += 1
    return ids
