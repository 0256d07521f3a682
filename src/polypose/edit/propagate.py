"""Temporal propagation (iPose §5.4, Eq. 3): carry an edit at frame t_f into the next τ frames.

1. The handles of the edited frame (the projections of the 15 handle joints, which the user just set) are tracked
   into frames t_f+1 … t_f+τ: :class:`LucasKanadeTracker` (OpenCV pyramidal Lucas–Kanade, frame to frame, with a
   forward–backward check; there is no CoTracker model offline) or any :class:`PointTracker`.
2. For those frames, pose corrections Δθ_p (24 x 3 axis-angle, added to θ_p) and camera corrections minimise

   Σ_p Σ_i ‖Π_p(J(θ_p + Δθ_p))_i − x_{p,i}‖² + λ_smooth Σ_p ‖θ'_p − θ'_{p+1}‖² + λ_s Σ_p ‖Δs_p‖² + λ_t Σ_p ‖Δt_p‖²

   (residuals in px, angles in rad, t in model metres; λ = 100 each, as the paper). Monocular: Δs_p, Δt_p are the
   weak camera's (2 + 2); multi-view: Δt_p is the root position (3) and there is no Δs. The smoothness pairs are
   (t_f, t_f+1) … (t_f+τ−1, t_f+τ): the edited frame is held fixed and anchors the chain. The paper's sum also
   links t_f+τ to the unedited frame after it; we leave that pair out (option ``link_after``), because the frames
   after the window keep the very errors the edit fixes.
3. Gauss–Newton with Levenberg–Marquardt damping on the sparse problem (per-frame Jacobian blocks by batched
   finite differences, one batched forward kinematics for all frames and parameters).

Tracks lost by the forward–backward check leave their joint out of that frame's data term.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve
from scipy.spatial.transform import Rotation

from ..body.model import forward_kinematics
from ..conventions import FloatArray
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


@dataclass
class DetectionOffsetTracker:
    """The user's correction carried along the detector's own 2D joints: ``x_p = d_p + (x_tf − d_tf)``.

    ``detections_px`` (T, N, 2) are the detector's positions of the same N handle joints (NaN where it has none).
    On the Pose2Sim demo this drifts half as much as Lucas–Kanade on joint centres (bench/RESULTS_edit.md), which
    has no texture of its own to follow.
    """

    detections_px: FloatArray

    def track(self, start: int, points_px: FloatArray, n_frames: int) -> tuple[FloatArray, np.ndarray]:
        """The detections of the following frames, shifted by the correction at ``start``."""
        d = np.asarray(self.detections_px, float)
        p = d[start + 1:start + 1 + n_frames] + (np.asarray(points_px, float) - d[start])
        return p, np.isfinite(p).all(-1)


@dataclass
class FixedTracks:
    """A tracker that returns known positions (n_frames_total, N, 2) (tests, and the scripted user's checks)."""

    positions_px: FloatArray

    def track(self, start: int, points_px: FloatArray, n_frames: int) -> tuple[FloatArray, np.ndarray]:
        """The stored positions of the frames after ``start``."""
        p = np.asarray(self.positions_px[start + 1:start + 1 + n_frames], float)
        return p, np.isfinite(p).all(-1)


@dataclass(frozen=True)
class PropagateOptions:
    """Eq. 3's weights (the paper's λ = 100) and the solver's limits."""

    lambda_smooth: float = 100.0
    lambda_s: float = 100.0
    lambda_t: float = 100.0
    lambda_theta: float = 0.0  # not in the paper: a pull of each Δθ to 0 (see bench/RESULTS_edit.md)
    link_after: bool = False
    iterations: int = 10
    step: float = 1e-6


@dataclass(frozen=True, eq=False)
class PropagateResult:
    """The track after propagation, the frame indices changed, the data term before/after (mean px), tracks kept."""

    track: BodyTrack
    frames: np.ndarray
    error_before_px: float
    error_after_px: float
    tracked_fraction: float


def handle_positions(track: BodyTrack, t: int, joints: tuple[int, ...] = HANDLES, camera: int = 0) -> FloatArray:
    """(N, 2) px projections of the handle joints in frame index t."""
    P = forward_kinematics(track.model, track.local[t:t + 1], track.root[t:t + 1])[0][0]
    return track.view(t, camera).project(P[list(joints)])


def propagate(track: BodyTrack, t_f: int, tau: int, tracker: PointTracker, joints: tuple[int, ...] = HANDLES,
              options: PropagateOptions | None = None, camera: int = 0) -> PropagateResult:
    """Eq. 3 over frame indices t_f+1 … t_f+τ (clipped to the sequence) from the edited frame t_f."""
    opts = options or PropagateOptions()
    tau = min(int(tau), track.n_frames - 1 - t_f)
    if tau <= 0:
        return PropagateResult(track, np.zeros(0, int), float("nan"), float("nan"), 0.0)
    targets, valid = tracker.track(t_f, handle_positions(track, t_f, joints, camera), tau)
    problem = _Problem(track, t_f, tau, list(joints), targets, valid, opts, camera)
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
    idx = np.arange(t_f + 1, t_f + 1 + tau)
    local, root, weak = problem.unpack(x)
    new = track.with_frames(idx, local, root, weak)
    return PropagateResult(new, idx, before, problem.data_error(x), float(valid.mean()))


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
                            if opts.link_after and t_f + tau + 1 < track.n_frames else None)
        self.root = track.root[idx]
        self.weak = track.weak[idx] if track.weak is not None else None
        self.nc = 4 if self.weak is not None else 3
        self.k = 72 + self.nc
        self.n = tau * self.k
        self.J_prior = self._prior_jacobian()  # the smoothness and magnitude terms are linear: built once

    def unpack(self, x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        X = x.reshape(self.tau, self.k)
        local = Rotation.from_rotvec((self.theta + X[:, :72]).reshape(-1, 3)).as_matrix().reshape(self.tau, 24, 3, 3)
        if self.weak is not None:
            return local, self.root, self.weak + X[:, 72:]
        return local, self.root + X[:, 72:], None

    def _project(self, X: FloatArray) -> FloatArray:
        """(τ, B, N, 2) projections for parameter sets X (τ, B, k)."""
        tau, B = X.shape[:2]
        theta = self.theta[:, None] + X[..., :72]
        L = Rotation.from_rotvec(theta.reshape(-1, 3)).as_matrix().reshape(tau * B, 24, 3, 3)
        if self.weak is not None:
            root = np.repeat(self.root, B, axis=0)
        else:
            root = (self.root[:, None] + X[..., 72:]).reshape(-1, 3)
        P = forward_kinematics(self.model, L, root)[0][:, self.joints].reshape(tau, B, len(self.joints), 3)
        if self.weak is not None:
            w = self.weak[:, None] + X[..., 72:]  # (τ, B, 4)
            t, s = w[..., None, :2], w[..., None, 2:]
            return ((P[..., :2] + t) * s + 1.0) * (self.track.image_size[0] / 2.0)
        view = self.track.view(0, self.camera)
        return view.project(P)

    def data_residual(self, x: FloatArray) -> FloatArray:
        proj = self._project(x.reshape(self.tau, 1, self.k))[:, 0]
        return ((proj - self.targets) * self.valid[..., None]).ravel()

    def data_error(self, x: FloatArray) -> float:
        proj = self._project(x.reshape(self.tau, 1, self.k))[:, 0]
        e = np.linalg.norm(proj - self.targets, axis=-1)[self.valid]
        return float(e.mean()) if e.size else float("nan")

    def _prior(self, x: FloatArray) -> FloatArray:
        X = x.reshape(self.tau, self.k)
        th = self.theta + X[:, :72]
        chain = np.vstack([self.theta_f, th] + ([self.theta_after] if self.theta_after is not None else []))
        smooth = np.sqrt(self.opts.lambda_smooth) * np.diff(chain, axis=0).ravel()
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
        proj = self._project(Xs)  # (τ, 1 + k, N, 2)
        d = (proj[:, 1:] - proj[:, :1]) / h * self.valid[:, None, :, None]  # (τ, k, N, 2)
        blocks = [d[p].reshape(self.k, -1).T for p in range(self.tau)]
        J_data = sp.block_diag(blocks, format="csr")
        return sp.vstack([J_data, self.J_prior], format="csr")

    def _prior_jacobian(self) -> sp.csr_matrix:
        tau, k = self.tau, self.k
        n_pairs = tau + (1 if self.theta_after is not None else 0)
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
        D = sp.csr_matrix((np.concatenate(vals) * np.sqrt(self.opts.lambda_smooth),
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
