"""Temporal propagation (iPose §5.4, Eq. 3): carry an edit at frame t_f into the next τ frames.

What is carried is the *correction* — the change the user made at t_f, not t_f's pose: a person who moves keeps
moving. With ``base`` the track before the user's hand edits:

1. The correction at t_f: per joint the local rotation change ``δ_j = log(L_j(t_f) L_j^base(t_f)ᵀ)``, and the
   change of the root position (multi-view / pinhole) or of the weak camera (monocular).
2. Frames t_f+k, k = 1 … τ, start from their base pose with the correction faded by ``w_k`` (a half cosine from 1 at
   t_f to 0 at t_f+τ+1): ``L_j = exp(w_k δ_j) L_j^base``, so frame t_f+τ+1 joins without a jump.
3. Eq. 3 then refines them on target points x_p: with :class:`DetectionOffsetTracker` (the editor's default when
   the video has detections) each frame's handles where its own fit to its detections puts them, moved by the
   user's 2D change at t_f (and at the window's end) faded the same way (:meth:`DetectionOffsetTracker.between`);
   with any other :class:`PointTracker` (:class:`LucasKanadeTracker` on the video) the edited frame's handles
   tracked into the window. It minimises

   Σ_p Σ_i ‖Π_p(J(θ_p + Δθ_p))_i − x_{p,i}‖² + λ_r Σ_p ‖Δθ_p − Δθ_{p+1}‖² + λ_d Σ_p Σ_i (d_{p,i} − d⁰_{p,i})²
   + λ_s Σ_p ‖Δs_p‖² + λ_t Σ_p ‖Δt_p‖²

   (residuals in px, angles in rad, t in model metres; λ_s = λ_t = 100 as the paper; λ_r = 10⁴,
   ``lambda_refine_smooth``; d the handles' depths relative to the pelvis, d⁰ those of the faded start, √λ_d =
   1000 px per m, ``depth_keep_px_per_m``: the 2D fit may not undo the carried depth). The smoothness acts on the
   refinement Δθ over the faded start, with Δθ = 0 at t_f and at t_f+τ+1: it keeps each frame's own motion where
   the paper's smoothness of θ' itself (``carry=False``, λ = 100, no depth term; kept for comparison) pulls
   every frame towards t_f's pose — a raised arm stayed raised while the person moved on. Monocular: Δs_p, Δt_p
   are the weak camera's (2 + 2); multi-view: Δt_p is the root position (3) and there is no Δs.
4. A frame whose 2D error against its own detections (``detections_px``) is worse after than before is left as it
   was and reported (``PropagateResult.refused``); the handles the user moved at the keyframe are judged against
   their detections shifted by the user's disagreement with the detector there (:func:`_judged_detections`). The
   per-frame errors are in the result.

Gauss–Newton with Levenberg–Marquardt damping on the sparse problem (per-frame Jacobian blocks by batched finite
differences, one batched forward kinematics for all frames and parameters). Tracks lost by the tracker leave their
joint out of that frame's data term.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.linalg import spsolve
from scipy.spatial.transform import Rotation

from ..body.model import forward_kinematics
from ..camera import weak_perspective
from ..conventions import FloatArray
from ..options import check_options
from .pose import HANDLES
from .state import BodyTrack


class PointTracker(Protocol):
    """Tracks points from one frame index into the following ones."""

    def track(self, start: int, points_px: FloatArray, n_frames: int) -> tuple[FloatArray, np.ndarray]:
        """Positions (n_frames, N, 2) px in frame indices start+1 … start+n_frames, and valid (n_frames, N)."""
        ...


@dataclass
class LucasKanadeTracker:
    """Pyramidal Lucas–Kanade from frame to frame with a forward–backward check.

    ``frame_gray(i)`` returns frame index i as a (h, w) uint8 image. A point whose backward track lands more than
    ``fb_max_px`` from where it started is lost from then on.
    """

    frame_gray: Callable[[int], np.ndarray]
    window_px: int = 21
    levels: int = 3
    fb_max_px: float = 1.5

    def track(self, start: int, points_px: FloatArray, n_frames: int) -> tuple[FloatArray, np.ndarray]:
        """See :class:`PointTracker`."""
        n = len(points_px)
        out = np.full((n_frames, n, 2), np.nan)
        valid = np.zeros((n_frames, n), bool)
        cur = np.asarray(points_px, np.float32).reshape(-1, 1, 2)
        alive = np.asarray(np.isfinite(cur[:, 0]).all(axis=-1), bool)
        prev = self.frame_gray(start)
        win = (self.window_px, self.window_px)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        for k in range(n_frames):
            nxt = self.frame_gray(start + 1 + k)
            p0 = np.where(alive[:, None, None], cur, 0).astype(np.float32)
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, nxt, p0, None, winSize=win,  # type: ignore[call-overload]
                                                  maxLevel=self.levels, criteria=crit)
            back, st2, _ = cv2.calcOpticalFlowPyrLK(nxt, prev, p1, None, winSize=win,  # type: ignore[call-overload]
                                                    maxLevel=self.levels, criteria=crit)
            fb = np.linalg.norm(back[:, 0] - p0[:, 0], axis=-1)
            alive &= (st1[:, 0] == 1) & (st2[:, 0] == 1) & (fb < self.fb_max_px)
            out[k, alive] = p1[alive, 0]
            valid[k] = alive
            cur, prev = p1, nxt
        return out, valid


def fade(n_frames: int) -> FloatArray:
    """(n_frames,) weights of the correction in frames t_f+1 … t_f+n: a half cosine from 1 (t_f) to 0 (t_f+n+1)."""
    k = np.arange(1, n_frames + 1)
    return np.asarray(0.5 * (1.0 + np.cos(np.pi * k / (n_frames + 1))), float)


@dataclass
class DetectionOffsetTracker:
    """The user's correction carried along the detector's own 2D joints: ``x_p = d_p + w_p (x_tf − d_tf)``.

    ``detections_px`` (T, N, 2) are the detector's positions of the same N handle joints (NaN where it has none).
    ``faded``: the offset fades with :func:`fade` over the window (the default; propagation fades the correction
    the same way), else it is carried whole. On the Pose2Sim demo this drifts half as much as Lucas–Kanade on
    joint centres (bench/RESULTS_edit.md), which has no texture of its own to follow.
    """

    detections_px: FloatArray
    faded: bool = True

    def track(self, start: int, points_px: FloatArray, n_frames: int) -> tuple[FloatArray, np.ndarray]:
        """The detections of the following frames, shifted by the (faded) correction at ``start``."""
        d = np.asarray(self.detections_px, float)
        offset = np.asarray(points_px, float) - d[start]
        follow = d[start + 1:start + 1 + n_frames]
        w = fade(n_frames)[:len(follow), None, None] if self.faded else np.ones((len(follow), 1, 1))
        p = follow + w * np.where(np.isfinite(offset), offset, 0.0)
        return p, np.asarray(np.isfinite(p).all(-1), bool)

    def between(self, track: BodyTrack, base: BodyTrack, start: int, n_frames: int,
                joints: tuple[int, ...] = HANDLES, camera: int = 0) -> tuple[FloatArray, np.ndarray]:
        """Carrying: each frame's handles where its own fit puts them, moved by the user's 2D change.

        The change of the handles at ``start`` (``track`` against ``base``) weighs w and that of the frame after
        the window 1 − w (:func:`fade`); handles the user did not move stay where the frame's own detections put
        them. Where the detector lost a handle the frame keeps no target for it.
        """
        d = np.asarray(self.detections_px, float)

        def change(t: int) -> FloatArray:
            c = handle_positions(track, t, joints, camera) - handle_positions(base, t, joints, camera)
            return np.where(np.isfinite(c), c, 0.0)

        end = start + n_frames + 1
        w = fade(n_frames)[:, None, None]
        change_end = change(end) if end < track.n_frames else 0.0
        own = np.stack([handle_positions(track, t, joints, camera) for t in range(start + 1, start + 1 + n_frames)])
        p = own + w * change(start) + (1 - w) * change_end
        seen = np.isfinite(d[start + 1:start + 1 + n_frames]).all(-1)
        return p, np.asarray(np.isfinite(p).all(-1) & seen, bool)


@dataclass
class FixedTracks:
    """A tracker that returns known positions (n_frames_total, N, 2) (tests, and the scripted user's checks)."""

    positions_px: FloatArray

    def track(self, start: int, points_px: FloatArray, n_frames: int) -> tuple[FloatArray, np.ndarray]:
        """The stored positions of the frames after ``start``."""
        p = np.asarray(self.positions_px[start + 1:start + 1 + n_frames], float)
        return p, np.asarray(np.isfinite(p).all(-1), bool)


@dataclass(frozen=True)
class PropagateOptions:
    """Eq. 3's weights (the paper's λ = 100) and the solver's limits."""

    lambda_smooth: float = 100.0  # the paper's weight (carry=False)
    lambda_refine_smooth: float = 1e4  # carrying: the smoothness of the refinement Δθ (bench/RESULTS_edit.md)
    lambda_s: float = 100.0
    lambda_t: float = 100.0
    lambda_theta: float = 0.0  # not in the paper: a pull of each Δθ to 0 (see bench/RESULTS_edit.md)
    link_after: bool = False  # carry=False only: the paper's pair (t_f+τ, t_f+τ+1)
    carry: bool = True  # carry the correction (module docstring); False: the paper's smoothness of θ' itself
    depth_keep_px_per_m: float = 1000.0  # carrying: each handle's depth relative to the pelvis kept (px per m)
    iterations: int = 10
    step: float = 1e-6

    def __post_init__(self) -> None:
        check_options(self, positive=("step",),
                      non_negative=("lambda_smooth", "lambda_refine_smooth", "lambda_s", "lambda_t", "lambda_theta",
                                    "depth_keep_px_per_m"), at_least={"iterations": 0})


@dataclass(frozen=True, eq=False)
class PropagateResult:
    """What a propagation did.

    ``track`` after it; ``frames`` the frame indices changed; ``error_before_px`` / ``error_after_px`` the data
    term (mean px against the tracked points); ``tracked_fraction`` of the tracks kept; ``window`` the frame indices
    considered; ``refused`` those left unchanged because their 2D error against their own detections would have
    grown; ``detection_error_before_px`` / ``_after_px`` (len(window),) that error per frame of the window, the
    one the rule judges (mean over the handles detected, a handle the user moved at the keyframe against its
    detection shifted by the user's correction there; NaN without detections), after = as the frame is now.
    """

    track: BodyTrack
    frames: np.ndarray
    error_before_px: float
    error_after_px: float
    tracked_fraction: float
    window: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    refused: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    detection_error_before_px: FloatArray = field(default_factory=lambda: np.zeros(0))
    detection_error_after_px: FloatArray = field(default_factory=lambda: np.zeros(0))


def handle_positions(track: BodyTrack, t: int, joints: tuple[int, ...] = HANDLES, camera: int = 0) -> FloatArray:
    """(N, 2) px projections of the handle joints in frame index t."""
    P = forward_kinematics(track.model, track.local[t:t + 1], track.root[t:t + 1])[0][0]
    return track.view(t, camera).project(P[list(joints)])


def _correction(track: BodyTrack, base: BodyTrack, t: int) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """Frame t's correction: per-joint rotation vectors (24, 3), root change (3,), weak-camera change (4,) or None."""
    delta = Rotation.from_matrix(track.local[t] @ np.swapaxes(base.local[t], -1, -2)).as_rotvec()
    weak = track.weak[t] - base.weak[t] if track.weak is not None and base.weak is not None else None
    return delta, track.root[t] - base.root[t], weak


def carry_correction(track: BodyTrack, base: BodyTrack, t_f: int, idx: NDArray[np.intp], weights: FloatArray
                     ) -> BodyTrack:
    """Frames ``idx`` set to their ``base`` pose with the corrections (``track`` against ``base``) carried.

    The correction of t_f weighs ``w`` and that of the frame after the window (zero when it was never edited)
    ``1 − w``: per joint ``L_j = exp(w δ_j(t_f) + (1 − w) δ_j(end)) L_j^base``; the root position (or the weak
    camera) likewise. A window that ends at a frame edited by hand joins it without a jump.
    """
    w = np.asarray(weights, float)[:, None]
    start = _correction(track, base, t_f)
    end_t = int(idx[-1]) + 1
    end = _correction(track, base, end_t) if end_t < track.n_frames else (
        np.zeros((24, 3)), np.zeros(3), None if start[2] is None else np.zeros(4))
    rot = w[:, None] * start[0][None] + (1 - w[:, None]) * end[0][None]  # (n, 24, 3)
    corr = Rotation.from_rotvec(rot.reshape(-1, 3)).as_matrix().reshape(len(idx), 24, 3, 3)
    local = corr @ base.local[idx]
    root = base.root[idx] + w * start[1] + (1 - w) * end[1]
    weak = None
    if base.weak is not None and start[2] is not None and end[2] is not None:
        weak = base.weak[idx] + w * start[2] + (1 - w) * end[2]
    return track.with_frames(idx, local, root, weak)


def detection_errors(track: BodyTrack, idx: NDArray[np.intp], detections_px: FloatArray | None,
                     joints: tuple[int, ...] = HANDLES, camera: int = 0) -> FloatArray:
    """(len(idx),) mean px distance of the handles' projections to the frames' own detections (NaN: none)."""
    out = np.full(len(idx), np.nan)
    if detections_px is None:
        return out
    for k, t in enumerate(idx):
        e = np.linalg.norm(handle_positions(track, int(t), joints, camera) - detections_px[t], axis=-1)
        if np.isfinite(e).any():
            out[k] = float(np.nanmean(e))
    return out


def _judged_detections(track: BodyTrack, base: BodyTrack, t_f: int, idx: NDArray[np.intp],
                       detections_px: FloatArray | None, joints: tuple[int, ...], camera: int,
                       moved_px: float = 1.0) -> FloatArray | None:
    """The detections the refusal rule judges frames ``idx`` against.

    A handle the user moved at t_f (by ``moved_px`` or more against ``base``) has its detections shifted by the
    user's disagreement with the detector there (faded like the correction; likewise at the frame after the window
    when that one was edited): the user said where that joint is, the detector did not. The other handles keep the
    frame's own detections. On the Pose2Sim demo cam01 the detections lie 8-19 px from the 4-camera reference: a
    user who corrects towards the person moves away from them, and judged against them unshifted 87 of 90
    propagated frames were refused.
    """
    if detections_px is None:
        return None
    d = np.asarray(detections_px, float)
    out = d.copy()
    w = fade(len(idx))[:, None, None]

    def disagreement(t: int) -> FloatArray:
        now = handle_positions(track, t, joints, camera)
        moved = np.linalg.norm(now - handle_positions(base, t, joints, camera), axis=-1) >= moved_px
        off = np.where(moved[:, None], now - d[t], 0.0)
        return np.where(np.isfinite(off), off, 0.0)

    end = int(idx[-1]) + 1
    out[idx] = d[idx] + w * disagreement(t_f) + (1 - w) * (disagreement(end) if end < len(d) else 0.0)
    return out


def propagate(track: BodyTrack, t_f: int, tau: int, tracker: PointTracker, joints: tuple[int, ...] = HANDLES,
              options: PropagateOptions | None = None, camera: int = 0, base: BodyTrack | None = None,
              detections_px: FloatArray | None = None) -> PropagateResult:
    """Eq. 3 over frame indices t_f+1 … t_f+τ (clipped to the sequence) from the edited frame t_f.

    ``base``: the track before the user's hand edits (default ``track``: nothing to carry, Eq. 3 alone);
    ``detections_px`` (T, len(joints), 2): the frames' own detections, for the refusal rule (module docstring).
    """
    opts = options or PropagateOptions()
    tau = min(int(tau), track.n_frames - 1 - t_f)
    if tau <= 0:
        return PropagateResult(track, np.zeros(0, int), float("nan"), float("nan"), 0.0)
    idx = np.arange(t_f + 1, t_f + 1 + tau)
    base = base if base is not None else track
    start = carry_correction(track, base, t_f, idx, fade(tau)) if opts.carry else track
    if isinstance(tracker, DetectionOffsetTracker) and opts.carry and tracker.faded:
        targets, valid = tracker.between(track, base, t_f, tau, joints, camera)
    else:
        targets, valid = tracker.track(t_f, handle_positions(track, t_f, joints, camera), tau)
    problem = _Problem(start, t_f, tau, list(joints), targets, valid, opts, camera)
    x = np.zeros(problem.n)
    r = problem.residual(x)
    before = problem.data_error(x)
    mu = 1e-3
    for _ in range(opts.iterations):
        J = problem.jacobian(x)
        A = (J.T @ J).tocsc()
        g = J.T @ r
        cost = float(r @ r)
        while True:
            dx = spsolve(A + mu * sp.diags(A.diagonal() + 1e-9), -g)
            r_new = problem.residual(x + dx)
            if r_new @ r_new < cost:
                x, r, mu = x + dx, r_new, mu * 0.3
                break
            mu *= 10
            if mu > 1e8:
                break
        if mu > 1e8 or np.linalg.norm(dx) < 1e-8 or cost - float(r @ r) < 1e-4 * cost:
            break
    local, root, weak = problem.unpack(x)
    new = start.with_frames(idx, local, root, weak)
    # the refusal rule: a frame whose 2D error against its own detections would grow stays as it was; the
    # detections of the handles the user moved at the keyframe are taken as the user corrected them there
    judge = _judged_detections(track, base, t_f, idx, detections_px, joints, camera)
    ok_before = detection_errors(track, idx, judge, joints, camera)
    ok_after = detection_errors(new, idx, judge, joints, camera)
    worse = ok_after > ok_before + 1e-9  # NaN (no detections) compares False: kept
    if worse.any():
        keep = idx[worse]
        new = new.with_frames(keep, track.local[keep], track.root[keep],
                              track.weak[keep] if track.weak is not None else None)
    ok_after = np.where(worse, ok_before, ok_after)
    changed = idx[~worse]
    return PropagateResult(new, changed, before, problem.data_error(x), float(valid.mean()), idx, idx[worse],
                           ok_before, ok_after)


class _Problem:
    """Eq. 3 for one window: parameters per frame [Δθ (72), Δcam (4 weak: Δt_x, Δt_y, Δs_x, Δs_y | 3 root)]."""

    def __init__(self, track: BodyTrack, t_f: int, tau: int, joints: list[int], targets: FloatArray,
                 valid: np.ndarray, opts: PropagateOptions, camera: int) -> None:
        self.track, self.t_f, self.tau, self.joints, self.opts, self.camera = track, t_f, tau, joints, opts, camera
        self.model = track.model
        self.valid = valid & np.isfinite(targets).all(-1)
        self.targets = np.where(self.valid[..., None], targets, 0.0)
        idx = np.arange(t_f + 1, t_f + 1 + tau)
        self.theta = Rotation.from_matrix(track.local[idx].reshape(-1, 3, 3)).as_rotvec().reshape(tau, 72)
        self.theta_f = Rotation.from_matrix(track.local[t_f]).as_rotvec().ravel()
        self.theta_after = (Rotation.from_matrix(track.local[t_f + tau + 1]).as_rotvec().ravel()
                            if opts.link_after and not opts.carry and t_f + tau + 1 < track.n_frames else None)
        self.root = track.root[idx]
        self.weak = track.weak[idx] if track.weak is not None else None
        self.nc = 4 if self.weak is not None else 3
        self.k = 72 + self.nc
        self.n = tau * self.k
        self._lambda_smooth = opts.lambda_refine_smooth if opts.carry else opts.lambda_smooth
        self.depth0: FloatArray | None = None
        if opts.carry and opts.depth_keep_px_per_m > 0:
            self.depth0 = self._points(np.zeros((tau, 1, self.k)))[1][:, 0]
        self.J_prior = self._prior_jacobian()  # the smoothness and magnitude terms are linear: built once

    def unpack(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        X = x.reshape(self.tau, self.k)
        local = Rotation.from_rotvec((self.theta + X[:, :72]).reshape(-1, 3)).as_matrix().reshape(self.tau, 24, 3, 3)
        if self.weak is not None:
            return local, self.root, self.weak + X[:, 72:]
        return local, self.root + X[:, 72:], None

    def _points(self, X: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(τ, B, N, 2) projections and (τ, B, N) depths relative to the pelvis, for parameter sets X (τ, B, k)."""
        tau, B = X.shape[:2]
        theta = self.theta[:, None] + X[..., :72]
        L = Rotation.from_rotvec(theta.reshape(-1, 3)).as_matrix().reshape(tau * B, 24, 3, 3)
        if self.weak is not None:
            root = np.repeat(self.root, B, axis=0)
        else:
            root = (self.root[:, None] + X[..., 72:]).reshape(-1, 3)
        allp = forward_kinematics(self.model, L, root)[0]
        P = allp[:, self.joints].reshape(tau, B, len(self.joints), 3)
        pelvis = allp[:, 0].reshape(tau, B, 1, 3)
        if self.weak is not None:
            w = self.weak[:, None] + X[..., 72:]  # (τ, B, 4)
            t, s = w[..., None, :2], w[..., None, 2:]
            return weak_perspective(P[..., :2], t, s, self.track.image_size[0]), P[..., 2] - pelvis[..., 2]
        view = self.track.view(0, self.camera)
        return view.project(P), view.depth(P) - view.depth(pelvis)

    def _project(self, X: FloatArray) -> FloatArray:
        """(τ, B, N, 2) projections for parameter sets X (τ, B, k)."""
        return self._points(X)[0]

    def _block(self, X: FloatArray) -> FloatArray:
        """(τ, B, R) each frame's data residuals: 2D (px) and, carrying, the depth kept (px per m)."""
        proj, depth = self._points(X)
        r2 = ((proj - self.targets[:, None]) * self.valid[:, None, :, None]).reshape(*proj.shape[:2], -1)
        if self.depth0 is None:
            return r2
        rd = self.opts.depth_keep_px_per_m * (depth - self.depth0[:, None])
        return np.concatenate([r2, rd], axis=-1)

    def data_residual(self, x: FloatArray) -> FloatArray:
        return self._block(x.reshape(self.tau, 1, self.k))[:, 0].ravel()

    def data_error(self, x: FloatArray) -> float:
        proj = self._project(x.reshape(self.tau, 1, self.k))[:, 0]
        e = np.linalg.norm(proj - self.targets, axis=-1)[self.valid]
        return float(e.mean()) if e.size else float("nan")

    def _prior(self, x: FloatArray) -> FloatArray:
        X = x.reshape(self.tau, self.k)
        if self.opts.carry:  # the refinement is smooth, 0 at t_f and at t_f+τ+1
            zero = np.zeros((1, 72))
            chain = np.vstack([zero, X[:, :72], zero])
        else:
            th = self.theta + X[:, :72]
            chain = np.vstack([self.theta_f, th] + ([self.theta_after] if self.theta_after is not None else []))
        smooth = np.sqrt(self._lambda_smooth) * np.diff(chain, axis=0).ravel()
        cam = X[:, 72:]
        if self.weak is not None:
            mag = np.concatenate([np.sqrt(self.opts.lambda_t) * cam[:, :2], np.sqrt(self.opts.lambda_s) * cam[:, 2:]],
                                 axis=1).ravel()
        else:
            mag = np.sqrt(self.opts.lambda_t) * cam.ravel()
        keep = np.sqrt(self.opts.lambda_theta) * X[:, :72].ravel()
        return np.concatenate([smooth, mag, keep])

    def residual(self, x: FloatArray) -> FloatArray:
        return np.concatenate([self.data_residual(x), self._prior(x)])

    def jacobian(self, x: FloatArray) -> sp.csr_matrix:
        X = x.reshape(self.tau, 1, self.k)
        h = self.opts.step
        Xs = np.concatenate([X, X + h * np.eye(self.k)[None]], axis=1)  # (τ, 1 + k, k)
        res = self._block(Xs)  # (τ, 1 + k, R)
        d = (res[:, 1:] - res[:, :1]) / h  # (τ, k, R)
        blocks = [d[p].T for p in range(self.tau)]
        J_data = sp.block_diag(blocks, format="csr")
        return sp.vstack([J_data, self.J_prior], format="csr")

    def _prior_jacobian(self) -> sp.csr_matrix:
        tau, k = self.tau, self.k
        n_pairs = tau + (1 if self.theta_after is not None or self.opts.carry else 0)
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        for q in range(n_pairs):  # pair q: θ'_{q} − θ'_{q-1} in window indices (q = 0: against the edited frame)
            r = q * 72 + np.arange(72)
            for frame, sign in ((q, 1.0), (q - 1, -1.0)):
                if 0 <= frame < tau:
                    rows.append(r)
                    cols.append(frame * k + np.arange(72))
                    vals.append(np.full(72, sign))
        D = sp.csr_matrix((np.concatenate(vals) * np.sqrt(self._lambda_smooth),
                           (np.concatenate(rows), np.concatenate(cols))), shape=(n_pairs * 72, self.n))
        if self.weak is not None:
            wts = np.r_[np.full(2, np.sqrt(self.opts.lambda_t)), np.full(2, np.sqrt(self.opts.lambda_s))]
        else:
            wts = np.full(3, np.sqrt(self.opts.lambda_t))
        cam_cols = (np.arange(tau)[:, None] * k + 72 + np.arange(self.nc)).ravel()
        M = sp.csr_matrix((np.tile(wts, tau), (np.arange(tau * self.nc), cam_cols)), shape=(tau * self.nc, self.n))
        cols_t = (np.arange(tau)[:, None] * k + np.arange(72)).ravel()
        K = sp.csr_matrix((np.full(tau * 72, np.sqrt(self.opts.lambda_theta)), (np.arange(tau * 72), cols_t)),
                          shape=(tau * 72, self.n))
        return sp.vstack([D, M, K], format="csr")
