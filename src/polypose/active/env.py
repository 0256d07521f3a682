"""The active-triangulation environment (ACTOR §2-3): active-views over the time-freezes of an episode.

In each time-freeze the agent starts at a camera (a random one for the first active-view, then the last camera
of the previous active-view), is shown that view's detections, and picks cameras until every joint of every
person has been detected in at least two visited views (d = 1) or the budget B of camera locations is spent.
People in a view are known by their appearance match (``Episode.identity``). Rewards follow Eq. 4 exactly:

    -β/M            d = 0, t < B, a camera not visited yet
    -β/M - ε        d = 0, t < B, a camera already visited
    +1              d = 1, t ≤ B
    τ_min           d = 0, t = B    (the smallest fraction of joints covered of any person)

with t the number of camera locations so far, the initial one included. Then the visited views are
triangulated per person (pairwise triangulation with per-joint median, the paper's, or polypose's robust DLT)
and fused over time: joints triangulated now replace the previous estimate, missed ones keep it; a joint with no
estimate ever takes the mean of the person's triangulated joints (the paper's rule, so errors can be computed),
or the rig's centre when the person has none.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from ..conventions import FloatArray
from ..geometry.triangulation import TriangulationOptions, triangulate
from ..options import check_options
from ..reconstruction import JointStatus
from .episode import SKELETON, Episode, Truth


@dataclass(frozen=True)
class RewardOptions:
    """Eq. 4's constants (the paper's values)."""

    beta: float = 0.2
    epsilon: float = 2.5

    def __post_init__(self) -> None:
        check_options(self, non_negative=("beta",), positive=("epsilon",))


@dataclass
class ActiveView:
    """One time-freeze being explored.

    Attributes
    ----------
    episode, t : the time-freeze
    budget : B, camera locations allowed, the initial one included
    path : every camera location chosen so far (revisits included), the initial one first
    counts : (M, J) int, in how many distinct visited views each joint of each person was detected
    """

    episode: Episode
    t: int
    budget: int
    path: list[int] = field(default_factory=list)
    counts: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 0), np.int64))
    previous: FloatArray | None = None  # (M, J, 3) fused estimate of the previous active-view

    def __post_init__(self) -> None:
        self.counts = np.zeros((self.episode.n_people, len(SKELETON)), np.int64)

    @property
    def visited(self) -> list[int]:
        """Distinct cameras visited, in order."""
        return list(dict.fromkeys(self.path))

    @property
    def steps(self) -> int:
        """t: camera locations so far."""
        return len(self.path)

    @property
    def covered(self) -> NDArray[np.bool_]:
        """(M, J) joints detected in ≥ 2 visited views."""
        return self.counts >= 2

    @property
    def done(self) -> bool:
        """d: every joint of every person covered."""
        return bool(self.covered.all())

    def tau_min(self) -> float:
        """The smallest fraction of covered joints over the people."""
        return float(self.covered.mean(axis=1).min()) if self.episode.n_people else 1.0

    def visit(self, camera: int, rewards: RewardOptions | None = None) -> float:
        """Go to ``camera``; returns the Eq. 4 reward of this step (0 for the initial camera)."""
        r = rewards or RewardOptions()
        revisit = camera in self.path
        self.path.append(camera)
        if not revisit:
            self.episode.observe(camera, self.t)
            _, conf = self.episode.person_view(camera, self.t)
            self.counts += conf > 0
        if self.steps == 1:
            return 0.0
        M = max(self.episode.n_people, 1)
        if self.done:
            return 1.0
        if self.steps >= self.budget:
            return self.tau_min()
        return -r.beta / M - (r.epsilon if revisit else 0.0)

    @property
    def finished(self) -> bool:
        """The active-view ends: all covered, or the budget spent."""
        return self.done or self.steps >= self.budget


def triangulate_view(episode: Episode, t: int, cameras: list[int],
                     method: Literal["pairwise", "robust"] = "pairwise") -> tuple[FloatArray, NDArray[np.bool_]]:
    """(M, J, 3) m and (M, J) ok: the people triangulated from the given views of time-freeze t."""
    pts, ok, _, _ = _triangulate_view(episode, t, cameras, method)
    return pts, ok


def _triangulate_view(episode: Episode, t: int, cameras: list[int], method: Literal["pairwise", "robust"]
                      ) -> tuple[FloatArray, NDArray[np.bool_], FloatArray, NDArray[np.int32]]:
    """``triangulate_view`` with (M, J) the mean 2D confidence and the number of the views used per joint."""
    M, J = episode.n_people, len(SKELETON)
    if len(cameras) < 2:
        return np.full((M, J, 3), np.nan), np.zeros((M, J), bool), np.zeros((M, J)), np.zeros((M, J), np.int32)
    views = [episode.person_view(c, t) for c in cameras]
    kp = np.stack([v[0] for v in views])  # (k, M, J, 2)
    conf = np.stack([v[1] for v in views])
    res = triangulate(kp, episode.geometry.projections[cameras], conf, TriangulationOptions(method=method))
    used = res.views_used
    mean_conf = np.where(used, conf, 0).sum(0) / np.maximum(used.sum(0), 1)
    n = np.where(res.ok, used.sum(0), 0).astype(np.int32)
    return res.points_3d, res.ok, np.where(res.ok, mean_conf, 0.0), n


def fuse(current: FloatArray, ok: NDArray[np.bool_], previous: FloatArray | None, centre: FloatArray,
         temporal: bool = True) -> FloatArray:
    """Temporal fusion of (M, J, 3) m estimates.

    Triangulated joints replace, missed ones keep the previous estimate, the rest get the mean of the person's
    triangulated joints (the rig centre when it has none).
    """
    out = np.where(ok[..., None], current, previous if (temporal and previous is not None) else np.nan)
    missing = np.asarray(~np.isfinite(out).all(-1))
    if missing.any():
        with np.errstate(invalid="ignore"):
            n = np.isfinite(out).all(-1).sum(1)[:, None]  # (M, 1)
            mean = np.where(n > 0, np.nansum(np.where(np.isfinite(out), out, 0), axis=1) / np.maximum(n, 1), centre)
        out = np.where(missing[..., None], mean[:, None], out)
    return out


class Selector(Protocol):
    """Chooses cameras: an agent or a baseline."""

    def next_camera(self, view: ActiveView) -> int:
        """The next camera location for this active-view."""
        ...


@dataclass
class SequenceResult:
    """One active-sequence.

    Attributes
    ----------
    estimates : (T, M, J, 3) m, fused
    cameras : per time-freeze, the distinct cameras visited
    paths : per time-freeze, every location chosen (revisits included)
    rewards : per time-freeze, the rewards of its steps
    completed : (T,) bool, d = 1 reached
    status : (T, M, J) int8 ``JointStatus`` of each fused joint: TRIANGULATED in this time-freeze, INTERPOLATED
        (carried over from the last time-freeze that triangulated it), MISSING (never triangulated: the estimate is
        the paper's guess, the person's mean joint or the rig centre, kept for the error only)
    confidence : (T, M, J) mean 2D confidence of the views a joint was triangulated from (carried joints: that of
        their last triangulation; MISSING: 0)
    n_views : (T, M, J) int32 views a joint was triangulated from in that time-freeze (0 unless TRIANGULATED)
    """

    estimates: FloatArray
    cameras: list[list[int]]
    paths: list[list[int]]
    rewards: list[list[float]]
    completed: NDArray[np.bool_]
    status: NDArray[np.int8]
    confidence: FloatArray
    n_views: NDArray[np.int32]

    @property
    def mean_cameras(self) -> float:
        """Distinct cameras per active-view."""
        return float(np.mean([len(c) for c in self.cameras]))


def run_sequence(episode: Episode, selector: Selector, budget: int = 10, fixed_cameras: int | None = None,
                 temporal_fusion: bool = True, method: Literal["pairwise", "robust"] = "pairwise",
                 rewards: RewardOptions | None = None,
                 on_view: Callable[[ActiveView], None] | None = None) -> SequenceResult:
    """Run a selector over every time-freeze of an episode.

    ``fixed_cameras`` = k: every active-view visits exactly k distinct cameras, done or not (a selector that keeps
    revisiting gets random unvisited cameras after 3k locations); otherwise auto mode (stop at d = 1 or B).
    """
    M, J = episode.n_people, len(SKELETON)
    estimates = np.full((episode.n_steps, M, J, 3), np.nan)
    status = np.full((episode.n_steps, M, J), JointStatus.MISSING, np.int8)
    confidence = np.zeros((episode.n_steps, M, J))
    n_views = np.zeros((episode.n_steps, M, J), np.int32)
    cams, paths, rews, completed = [], [], [], []
    previous: FloatArray | None = None
    start = episode.first_camera
    filler = np.random.default_rng(0)
    for t in range(episode.n_steps):
        episode.begin(t, None if previous is None else np.where(
            (status[t - 1] == JointStatus.MISSING)[..., None], np.nan, previous))
        view = ActiveView(episode, t, budget if fixed_cameras is None else 3 * fixed_cameras, previous=previous)
        r = [view.visit(start, rewards)]
        while (len(view.visited) < fixed_cameras) if fixed_cameras is not None else not view.finished:
            cam = selector.next_camera(view) if view.steps < view.budget else int(filler.choice(
                [c for c in range(episode.n_cameras) if c not in view.path]))
            r.append(view.visit(cam, rewards))
        if on_view is not None:
            on_view(view)
        pts, ok, conf, n_views[t] = _triangulate_view(episode, t, view.visited, method)
        estimates[t] = fuse(pts, ok, previous, episode.geometry.centre_m, temporal_fusion)
        carried = ~ok & (status[t - 1] != JointStatus.MISSING) if (t > 0 and temporal_fusion) else np.zeros_like(ok)
        status[t] = np.where(ok, JointStatus.TRIANGULATED, np.where(carried, JointStatus.INTERPOLATED,
                                                                     JointStatus.MISSING))
        confidence[t] = np.where(ok, conf, confidence[t - 1] if t > 0 else 0.0) * (status[t] != JointStatus.MISSING)
        previous = estimates[t]
        cams.append(view.visited)
        paths.append(view.path)
        rews.append(r[1:])
        completed.append(view.done)
        start = view.path[-1]
    return SequenceResult(estimates, cams, paths, rews, np.array(completed), status, confidence,
                          n_views)


def errors_mm(estimates: FloatArray, truth: Truth) -> tuple[float, float]:
    """Mean per-joint 3D error (mm) and the same after aligning each person's pelvis (hip-aligned)."""
    gt = truth.points_3d
    ok = np.isfinite(gt).all(-1)
    e = np.linalg.norm(estimates - gt, axis=-1)[ok]
    pelvis = SKELETON.index("pelvis")
    est_c = estimates - estimates[:, :, pelvis:pelvis + 1]
    gt_c = gt - gt[:, :, pelvis:pelvis + 1]
    ok_c = ok & np.isfinite(gt_c).all(-1)
    e_c = np.linalg.norm(est_c - gt_c, axis=-1)[ok_c]
    return float(np.mean(e) * 1000), float(np.mean(e_c) * 1000)
