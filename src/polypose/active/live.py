"""ACTOR on recorded sessions: real detections, people matched in the views the agent visits, the full skeleton out.

The simulated episodes know who each detection is (a simulated appearance match, ``polypose.active.episode``).
A recorded session does not, so ``RecordedEpisode`` finds out from what the agent has seen:

- **Time-freeze 0** (the paper's "appearance models given at the sequence start"): every view's detections are
  associated across the calibrated views (``polypose.match.calibrated.associate_frame``); each person seen in at
  least two views becomes one of the M people of the sequence. This is the one time-freeze that uses every view.
- **Later time-freezes**: a detection in a visited view is matched to the person whose fused 3D estimate so far
  (TRIANGULATED or carried joints only) projects closest to it — the median joint distance in pixels over the
  person's projected size, Hungarian per view, gated at ``MATCH_GATE`` (half a body); a person with no 3D joint
  yet is matched by its last detection in that camera. With appearance descriptors (videos:
  ``polypose.match.appearance``), their distance to the person's descriptor of time-freeze 0 is added.

Detections may be revealed lazily (``reveal``: a video session runs its detector on a view only when the agent
looks at it); ``calls`` counts the views detected. ``full_reconstruction`` triangulates the detector's own skeleton
(BODY25, BlazePose ...) from the views visited, with the agent's fusion rule and statuses, for the written output.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from ..camera import Rig
from ..conventions import FloatArray
from ..detections import Detections2D
from ..geometry.temporal import SmoothingOptions
from ..geometry.triangulation import TriangulationOptions, triangulate
from ..reconstruction import JointStatus, Reconstruction
from ..skeleton import Skeleton, convert_joints
from .env import SequenceResult
from .episode import SKELETON, Episode, RigGeometry

MATCH_GATE = 0.5
"""A detection joins a person when its median joint distance to the person's projection is under this fraction
of the projected person's size (the diagonal of its joints' box)."""
APPEARANCE_WEIGHT = 0.5
"""Added to the geometric cost per unit of appearance distance (Hellinger, 0-1) when descriptors exist."""
MIN_SHARED_JOINTS = 3
DEFAULT_SMOOTHING = SmoothingOptions()
"""``full_reconstruction``'s temporal stage: the calibrated pipeline's."""
MIN_CONFIDENCE = 0.1

Reveal = Callable[[int, int], None]
"""(camera, time-freeze) → fills that view's detections in the episode's arrays (a detector run)."""


@dataclass(frozen=True, eq=False)
class RecordedEpisode(Episode):
    """An episode over a recorded session's detections (see the module docstring).

    Attributes (besides ``Episode``'s; ``keypoints`` / ``confidence`` are PANOPTIC15, undistorted)
    ----------
    full_keypoints : (C, T, D, Jf, 2) px, undistorted, in ``full_skeleton``
    full_confidence : (C, T, D, Jf)
    full_skeleton : the detector's skeleton
    appearance : (C, T, D, ...) descriptors or None
    rig : the calibrated cameras
    frames : (T,) frame numbers of the time-freezes
    revealed : (C, T) bool, the views whose detections exist (detector called)
    """

    full_keypoints: FloatArray = field(default_factory=lambda: np.zeros(0))
    full_confidence: FloatArray = field(default_factory=lambda: np.zeros(0))
    full_skeleton: Skeleton = SKELETON
    appearance: FloatArray | None = None
    rig: Rig | None = None
    frames: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    revealed: NDArray[np.bool_] = field(default_factory=lambda: np.zeros((0, 0), bool))
    reveal: Reveal | None = None
    _state: dict[str, Any] = field(default_factory=dict)

    # -- detections -------------------------------------------------------------------------------------------
    def observe(self, camera: int, t: int) -> None:
        """Run the detector on the view if it has not been (recorded detections: nothing to do)."""
        if not self.revealed[camera, t]:
            if self.reveal is None:
                raise RuntimeError(f"view {camera} of time-freeze {t} has no detections and nothing to detect with")
            self.reveal(camera, t)
            self.revealed[camera, t] = True

    @property
    def calls(self) -> int:
        """Views detected so far."""
        return int(self.revealed.sum())

    # -- identities -------------------------------------------------------------------------------------------
    def begin(self, t: int, previous: FloatArray | None) -> None:
        """Forget the matches of time-freeze ``t`` (a new run may have fused differently) and keep ``previous``."""
        cache = self._state.setdefault("ids", {})
        for key in [k for k in cache if k[1] >= t]:
            del cache[key]
        if t == 0:
            self._state["last_2d"] = {}
        self._state["previous"] = (t, previous)

    def ids(self, camera: int, t: int) -> NDArray[np.int64]:
        """The people of one view: the initial association at t = 0, geometric matching after."""
        cache = self._state.setdefault("ids", {})
        if (camera, t) not in cache:
            self.observe(camera, t)
            cache[(camera, t)] = self.identity[camera, 0] if t == 0 else self._match(camera, t)
            last = self._state.setdefault("last_2d", {})
            for d, m in enumerate(cache[(camera, t)]):
                if m >= 0:
                    last[(int(m), camera)] = self.keypoints[camera, t, d]
        return cache[(camera, t)]

    def _match(self, camera: int, t: int) -> NDArray[np.int64]:
        kp, conf = self.keypoints[camera, t], self.confidence[camera, t]  # (D, J, 2), (D, J)
        D, M = kp.shape[0], self.n_people
        out = np.full(D, -1, np.int64)
        present = (conf > MIN_CONFIDENCE).sum(-1) >= MIN_SHARED_JOINTS
        if not present.any() or M == 0:
            return out
        t_prev, previous = self._state.get("previous", (t, None))
        expected = np.full((M, len(SKELETON), 2), np.nan)
        if previous is not None and t_prev == t:
            P = self.geometry.projections[camera]
            h = np.concatenate([previous, np.ones((*previous.shape[:2], 1))], -1) @ P.T
            with np.errstate(invalid="ignore", divide="ignore"):
                expected = np.where(h[..., 2:] > 0, h[..., :2] / h[..., 2:], np.nan)
        last = self._state.get("last_2d", {})
        for m in range(M):  # nobody triangulated yet: where the person was last seen in this camera
            if np.isfinite(expected[m]).all(-1).sum() < MIN_SHARED_JOINTS and (m, camera) in last:
                expected[m] = last[(m, camera)]
        cost = np.full((D, M), np.inf)
        for m in range(M):
            e = expected[m]
            ok_e = np.isfinite(e).all(-1)
            if ok_e.sum() < MIN_SHARED_JOINTS:
                continue
            size = max(float(np.linalg.norm(np.ptp(e[ok_e], axis=0))), 20.0)
            shared = (conf > MIN_CONFIDENCE) & ok_e[None] & np.isfinite(kp).all(-1)  # (D, J)
            dist = np.where(shared, np.linalg.norm(np.nan_to_num(kp - e[None]), axis=-1), np.nan)
            enough = shared.sum(-1) >= MIN_SHARED_JOINTS
            with np.errstate(all="ignore"):
                cost[enough, m] = np.nanmedian(dist[enough], axis=-1) / size
        if self.appearance is not None:
            from ..match.appearance import appearance_distance

            models = self._state.get("models")
            if models is not None:
                d_app = appearance_distance(self.appearance[camera, t][:, None], models[None])
                cost = cost + APPEARANCE_WEIGHT * np.nan_to_num(d_app, nan=0.0)
        cost[~present] = np.inf
        finite = np.where(np.isfinite(cost), cost, 1e6)
        rows, cols = linear_sum_assignment(finite)
        keep = cost[rows, cols] <= MATCH_GATE
        out[rows[keep]] = cols[keep]
        return out

    # -- output -----------------------------------------------------------------------------------------------
    def full_view(self, camera: int, t: int) -> tuple[FloatArray, FloatArray]:
        """(M, Jf, 2) px and (M, Jf) confidence of the matched people in the detector's skeleton."""
        M, Jf = self.n_people, self.full_keypoints.shape[3]
        kp, conf = np.full((M, Jf, 2), np.nan), np.zeros((M, Jf))
        ids = self.ids(camera, t)
        for d in np.nonzero(ids >= 0)[0]:
            kp[ids[d]] = self.full_keypoints[camera, t, d]
            conf[ids[d]] = self.full_confidence[camera, t, d]
        return kp, conf


def recorded_episode(detections: Detections2D, rig: Rig, first_camera: int = 0, reveal: Reveal | None = None,
                     revealed: NDArray[np.bool_] | None = None) -> RecordedEpisode:
    """An episode over recorded detections (distorted px, any skeleton) of a calibrated rig.

    ``reveal`` / ``revealed``: lazy detection (the arrays of ``detections`` are filled in place by ``reveal``);
    by default every view is there. Time-freeze 0 is revealed in every view and associated to find the people.
    """
    from ..match.calibrated import associate_frame

    C, T, D = detections.confidence.shape[:3]
    shown = np.ones((C, T), bool) if revealed is None else revealed
    if reveal is not None:
        for c in np.nonzero(~shown[:, 0])[0]:
            reveal(int(c), 0)
            shown[c, 0] = True
    a = associate_frame(rig, detections.keypoints[:, 0], detections.confidence[:, 0], detections.skeleton,
                        appearance=None if detections.appearance is None else detections.appearance[:, 0])
    n_views = (a.labels[..., None] == np.arange(len(a.points_3d))).any(1).sum(0)  # (K,) views per person
    people = np.nonzero(n_views >= 2)[0]
    relabel = np.full(len(a.points_3d) + 1, -1, np.int64)
    relabel[people] = np.arange(len(people))
    identity = np.full((C, T, D), -1, np.int64)
    identity[:, 0] = relabel[a.labels]
    ep = _build(detections, rig, identity, len(people), first_camera, reveal, shown)
    if detections.appearance is not None:
        from ..match.calibrated import _nanmean0

        app = detections.appearance[:, 0]
        ep._state["models"] = np.stack([_nanmean0(app[identity[:, 0] == m]) for m in range(len(people))]
                                       ) if len(people) else None
    return ep


def _build(detections: Detections2D, rig: Rig, identity: NDArray[np.int64], n_people: int, first_camera: int,
           reveal: Reveal | None, shown: NDArray[np.bool_]) -> RecordedEpisode:
    """The episode's arrays: the revealed views converted now, the others when ``reveal`` fills them."""
    C = len(rig)
    ep_kp = np.full((*detections.confidence.shape[:3], len(SKELETON), 2), np.nan)
    ep_conf = np.zeros((*detections.confidence.shape[:3], len(SKELETON)))
    full_kp = np.full_like(detections.keypoints, np.nan)
    full_conf = np.zeros_like(detections.confidence)

    def convert(c: int, t: int) -> None:
        und = rig[c].undistort_points(detections.keypoints[c, t].reshape(-1, 2)).reshape(
            detections.keypoints[c, t].shape)
        full_kp[c, t], full_conf[c, t] = und, detections.confidence[c, t]
        ep_kp[c, t], ep_conf[c, t] = convert_joints(und, detections.skeleton, SKELETON, detections.confidence[c, t])

    for c, t in zip(*np.nonzero(shown), strict=True):
        convert(int(c), int(t))

    def reveal_and_convert(c: int, t: int) -> None:
        if reveal is not None:
            reveal(c, t)
        convert(c, t)

    return RecordedEpisode(ep_kp, ep_conf, identity, n_people, RigGeometry.of(rig), first_camera % C,
                           full_keypoints=full_kp, full_confidence=full_conf, full_skeleton=detections.skeleton,
                           appearance=detections.appearance, rig=rig, frames=np.asarray(detections.frames),
                           revealed=shown, reveal=reveal_and_convert)


def full_reconstruction(ep: RecordedEpisode, res: SequenceResult, fps: float, provenance: dict[str, Any],
                        triangulation: TriangulationOptions | None = None,
                        smoothing: SmoothingOptions | None = DEFAULT_SMOOTHING) -> Reconstruction:
    """The detector's skeleton triangulated from the views the agent visited, fused over time as the agent's.

    Joints triangulated in a time-freeze are TRIANGULATED; missed ones keep their last triangulation
    (INTERPOLATED, its confidence); never-triangulated ones are MISSING (NaN, confidence 0).

    ``smoothing`` (polypose's, not the paper's; None: the paper's fusion only): the calibrated pipeline's temporal
    stage (``polypose.reconstruct.temporal_stage``: bone outliers out, gaps up to 0.25 s interpolated between the
    triangulations either side, zero-phase low-pass, rigid bones) on the triangulated joints; a joint still missing
    after it keeps its carried-over value (INTERPOLATED). On the Pose2Sim demo's videos at 2 views per frame it
    brings the joints from 57.7 to 51.9 mm (median, after one similarity) of ``polypose reconstruct``'s on every
    view, 3.3% of them MISSING (leaving the unfilled gaps MISSING instead gave 44.8 mm with 16.5% MISSING).
    """
    opts = triangulation or TriangulationOptions(method="robust", max_reproj_error_px=20.0, min_confidence=0.3)
    T, M, Jf = ep.n_steps, ep.n_people, len(ep.full_skeleton)
    pts = np.full((T, M, Jf, 3), np.nan)
    conf = np.zeros((T, M, Jf))
    status = np.full((T, M, Jf), JointStatus.MISSING, np.int8)
    reproj = np.full((T, M, Jf), np.nan)
    n_views = np.zeros((T, M, Jf), np.int32)
    for t in range(T):  # the matches of the run are still cached (ep.ids): the same people as the agent fused
        cams = res.cameras[t]
        if len(cams) >= 2 and M:
            views = [ep.full_view(c, t) for c in cams]
            kp = np.stack([v[0] for v in views])
            cf = np.stack([v[1] for v in views])
            tri = triangulate(kp, ep.geometry.projections[cams], cf, opts)
            ok = tri.ok
            used = tri.views_used
            pts[t] = np.where(ok[..., None], tri.points_3d, np.nan)
            conf[t] = np.where(ok, np.where(used, cf, 0).sum(0) / np.maximum(used.sum(0), 1), 0.0)
            reproj[t] = np.where(ok, tri.reproj_error_px, np.nan)
            n_views[t] = np.where(ok, used.sum(0), 0)
            status[t] = np.where(ok, JointStatus.TRIANGULATED, JointStatus.MISSING)
        if t > 0:
            carry = (status[t] == JointStatus.MISSING) & (status[t - 1] != JointStatus.MISSING)
            pts[t][carry] = pts[t - 1][carry]
            conf[t][carry] = conf[t - 1][carry]
            status[t][carry] = JointStatus.INTERPOLATED
    if smoothing is not None and T > 1:
        from ..reconstruct import temporal_stage

        carried, carried_conf = pts.copy(), conf.copy()
        measured = status == JointStatus.TRIANGULATED
        pts[~measured], conf[~measured] = np.nan, 0.0
        status = np.where(measured, JointStatus.TRIANGULATED, JointStatus.MISSING).astype(np.int8)
        temporal_stage(pts, status, conf, ep.full_skeleton, fps, smoothing)
        back = (status == JointStatus.MISSING) & np.isfinite(carried).all(-1) & ~measured
        pts[back], conf[back], status[back] = carried[back], carried_conf[back], JointStatus.INTERPOLATED
        gone = status == JointStatus.MISSING
        pts[gone], conf[gone] = np.nan, 0.0
        reproj[status != JointStatus.TRIANGULATED] = np.nan
        n_views[status != JointStatus.TRIANGULATED] = 0
    return Reconstruction(ep.full_skeleton, ep.frames, fps, np.arange(M), pts, conf, status, reproj, n_views,
                          ep.rig, provenance)

