"""Bundle adjustment of camera poses (and optionally focal lengths) with 3D points, from 2D observations.

Minimises the robust (Huber by default) reprojection error in pixels over every observation (the per-joint
visibility of the uncalibrated paper's Eq. 6 is the observation mask), with ``scipy.optimize.least_squares``
(trust-region reflective; plain least squares first, then the robust loss by reweighting) and an analytic sparse
Jacobian (RESEARCH.md §2: ~1 s on a 5-camera, 47k-observation problem where aniposelib takes 11-16 s, with the
Jacobian's sparsity given to finite differences, which cost ~6 residual evaluations per camera; analytic, the
time of ~6 evaluations whatever the number of cameras: 30 ms against 5 ms an evaluation, profiled on the
31-camera dome). The gauge: the
first camera's pose is held fixed; the overall scale stays free (callers fix it afterwards from a metric prior),
except with the optional body terms (bone lengths, temporal smoothness), which would shrink the scene: then the
rig's spread is held at the start's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from ..camera import Rig, distort_normalized, distortion_jacobian
from ..conventions import FloatArray, check_shape
from ..options import check_options

LOSSES = ("linear", "huber", "soft_l1", "cauchy")
"""The robust losses :func:`bundle_adjust` implements (IRLS weights), as scipy names them."""


@dataclass(frozen=True)
class BundleAdjustOptions:
    """Settings of :func:`bundle_adjust`.

    Attributes
    ----------
    loss : str
        scipy robust loss ("huber", "soft_l1", "cauchy", "linear").
    f_scale_px : float
        Residual (px) where the robust loss starts to down-weight.
    max_nfev : int
        Cap on residual evaluations (each Jacobian costs ~6 per camera + 3).
    refine_focal : bool
        Also refine one focal-length scale per camera (the first camera's too: only its pose is the gauge).
    fix_first_camera : bool
        Hold camera 0's pose (the gauge).
    irls_rounds : int
        Reweighting rounds of the robust loss after the plain least-squares solve.
    bone_weight_px_per_m : float
        Weight of the bone-length consistency residuals (0 = off): a bone 1 cm off its length costs as much as
        ``bone_weight_px_per_m / 100`` px of reprojection error.
    smooth_weight_px_per_m : float
        Weight of the temporal smoothness residuals (0 = off): each ``smooth`` triple (the same joint of the same
        person in three consecutive frames) adds ``w (X_prev - 2 X + X_next)``, its acceleration per frame²; a
        1 cm second difference costs ``smooth_weight_px_per_m / 100`` px.
    """

    loss: Literal["linear", "huber", "soft_l1", "cauchy"] = "huber"
    f_scale_px: float = 2.0
    max_nfev: int = 200
    refine_focal: bool = False
    fix_first_camera: bool = True
    irls_rounds: int = 3
    bone_weight_px_per_m: float = 0.0
    smooth_weight_px_per_m: float = 0.0

    def __post_init__(self) -> None:
        check_options(self, choices={"loss": LOSSES}, positive=("f_scale_px",),
                      non_negative=("bone_weight_px_per_m", "smooth_weight_px_per_m"),
                      at_least={"max_nfev": 1, "irls_rounds": 0})


@dataclass(frozen=True, eq=False)
class BundleAdjustResult:
    """Refined cameras and points.

    Attributes
    ----------
    rig : Rig
    points_3d : (N, 3)
    initial_cost, final_cost : float
        Half the sum of robust squared residuals (px²), before and after.
    n_evaluations : int
    median_error_px : (C,) median reprojection error per camera after refinement
    success : bool
    message : str
    """

    rig: Rig
    points_3d: FloatArray
    initial_cost: float
    final_cost: float
    n_evaluations: int
    median_error_px: FloatArray
    success: bool
    message: str


def _project(rvec: FloatArray, t: FloatArray, K: FloatArray, dist: FloatArray, focal_scale: float,
             X: FloatArray) -> FloatArray:
    x_cam = Rotation.from_rotvec(rvec).apply(X) + t
    xy = x_cam[:, :2] / x_cam[:, 2:3]
    if np.any(dist):
        xy = distort_normalized(xy, dist)
    return np.stack([focal_scale * K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2],
                     focal_scale * K[1, 1] * xy[:, 1] + K[1, 2]], -1)


class _Problem:
    """One bundle adjustment's unknowns and residuals.

    The layout of the parameter vector (the free cameras' rotation vectors, translations and log focal scales, the
    held cameras' focal scales, then the points), the reprojection, bone and smoothness residuals, the gauge
    term, and their Jacobian.
    """

    def __init__(self, rig: Rig, X0: FloatArray, obs: FloatArray, opts: BundleAdjustOptions,
                 bones: ArrayLike | None, bone_groups: ArrayLike | None, smooth: ArrayLike | None):
        self.rig, self.X0, self.obs, self.opts = rig, X0, obs, opts
        seen = np.isfinite(obs).all(-1)
        # An observation of a point that starts at or behind its camera has no finite reprojection: leave it out
        # (the point is then adjusted from its other views, or dropped with fewer than two).
        with np.errstate(invalid="ignore"):
            depth = np.stack([cam.world_to_cam(np.nan_to_num(X0))[:, 2] for cam in rig]) if len(X0) else seen * 0.0
        seen &= depth > 1e-6
        use_pt = np.isfinite(X0).all(-1) & (seen.sum(0) >= 2)
        self.cam_idx, self.pt_idx = np.nonzero(seen & use_pt[None])
        self.pts = np.nonzero(use_pt)[0]
        remap = np.full(len(X0), -1)
        remap[self.pts] = np.arange(len(self.pts))
        self.pt_local = remap[self.pt_idx]
        self.C, self.N = len(rig), len(self.pts)
        self.per_cam = 7 if opts.refine_focal else 6
        self.free = [c for c in range(self.C) if not (opts.fix_first_camera and c == 0)]
        self.slot = {c: i for i, c in enumerate(self.free)}
        # cameras whose pose is held keep a focal scale of their own when focal lengths are refined
        self.held = ({c: i for i, c in enumerate(c for c in range(self.C) if c not in self.slot)}
                     if opts.refine_focal else {})
        self.n_cam = len(self.free) * self.per_cam + len(self.held)
        self.B = np.zeros((0, 2), np.int64)
        self.G = np.zeros(0, np.int64)
        if bones is not None and opts.bone_weight_px_per_m > 0:
            b = np.asarray(bones, np.int64).reshape(-1, 2)
            g = np.asarray(bone_groups if bone_groups is not None else np.zeros(len(b)), np.int64)
            keep = use_pt[b].all(-1)
            self.B, self.G = remap[b[keep]], g[keep]
        self.lengths = np.zeros(self.G.max() + 1 if len(self.G) else 0)
        self.S = np.zeros((0, 3), np.int64)
        if smooth is not None and opts.smooth_weight_px_per_m > 0:
            s3 = np.asarray(smooth, np.int64).reshape(-1, 3)
            self.S = remap[s3[use_pt[s3].all(-1)]]
        # Shrinking the whole scene towards the fixed camera costs no reprojection error but shrinks every bone
        # and acceleration: with body terms the scale is no longer a free gauge the solver leaves alone, it
        # collapses it (a smoothed synthetic path: 200 evaluations, not converged). So with them, one more
        # residual holds the rig's spread (RMS distance of the camera centres from their mean) at the start's.
        gauge = bool(len(self.B) or len(self.S)) and self.C >= 2
        self.spread0 = self.spread(self.unpack(self.pack())[0]) if gauge else 1.0
        self.gauge = gauge and self.spread0 > 1e-9  # cameras at one point: no scale to hold
        self.gauge_weight = 1e3 * np.sqrt(len(self.cam_idx))  # px: 1% of the spread costs 10 px on every observation

    @property
    def body_terms(self) -> bool:
        return bool(len(self.B) or len(self.S))

    def pack(self) -> FloatArray:
        cams = []
        for c in self.free:
            cam = self.rig[c]
            p = [*Rotation.from_matrix(cam.R_cam_from_world).as_rotvec(), *cam.t_cam_from_world]
            cams += p + ([0.0] if self.opts.refine_focal else [])  # log focal scale: the focal stays > 0
        return np.concatenate([np.asarray(cams, float), np.zeros(len(self.held)), self.X0[self.pts].ravel()])

    def unpack(self, x: FloatArray) -> tuple[list[tuple[FloatArray, FloatArray, float]], FloatArray]:
        params = []
        per_cam, refine = self.per_cam, self.opts.refine_focal
        for c in range(self.C):
            if c in self.slot:
                q = x[self.slot[c] * per_cam:(self.slot[c] + 1) * per_cam]
                params.append((q[:3], q[3:6], float(np.exp(np.clip(q[6], -5, 5))) if refine else 1.0))
            else:
                cam = self.rig[c]
                s = (float(np.exp(np.clip(x[len(self.free) * per_cam + self.held[c]], -5, 5)))
                     if c in self.held else 1.0)
                params.append((Rotation.from_matrix(cam.R_cam_from_world).as_rotvec(), cam.t_cam_from_world, s))
        return params, x[self.n_cam:].reshape(self.N, 3)

    def smooth_residuals(self, X: FloatArray) -> FloatArray:
        S = self.S
        return self.opts.smooth_weight_px_per_m * (X[S[:, 0]] - 2 * X[S[:, 1]] + X[S[:, 2]]).ravel()

    def bone_residuals(self, X: FloatArray) -> FloatArray:
        d = np.linalg.norm(X[self.B[:, 0]] - X[self.B[:, 1]], axis=-1)
        return self.opts.bone_weight_px_per_m * (d - self.lengths[self.G])

    def group_medians(self, X: FloatArray) -> FloatArray:
        d = np.linalg.norm(X[self.B[:, 0]] - X[self.B[:, 1]], axis=-1)
        out = np.zeros(len(self.lengths))
        for k in np.unique(self.G):
            out[k] = np.median(d[k == self.G])
        return out

    @staticmethod
    def spread(params: list[tuple[FloatArray, FloatArray, float]]) -> float:
        centres = np.stack([-Rotation.from_rotvec(r).as_matrix().T @ t for r, t, _ in params])
        return float(np.sqrt(np.mean(np.sum((centres - centres.mean(0)) ** 2, -1))))

    def residuals(self, x: FloatArray) -> FloatArray:
        if not self.body_terms:
            return self.reprojection(x)
        params, X = self.unpack(x)
        held_scale = [self.gauge_weight * (self.spread(params) / self.spread0 - 1.0)] if self.gauge else []
        return np.concatenate([self.reprojection(x), self.bone_residuals(X), self.smooth_residuals(X), held_scale])

    def reprojection(self, x: FloatArray) -> FloatArray:
        params, X = self.unpack(x)
        out = np.empty((len(self.cam_idx), 2))
        for c in range(self.C):
            sel = self.cam_idx == c
            if sel.any():
                r, t, s = params[c]
                cam = self.rig[c]
                out[sel] = _project(r, t, cam.K, cam.dist, s, X[self.pt_local[sel]]) - self.obs[c, self.pt_idx[sel]]
        return out.ravel()

    def jacobian(self, x: FloatArray, w: FloatArray) -> csr_matrix:
        """The Jacobian of ``residuals * w`` at ``x``, analytic and sparse.

        An observation's pixel depends on its camera (rotation vector ω, translation t, log focal scale) and its
        point X: with Xc = R(ω) X + t, dpx/dXc from the pinhole, the lens distortion's 2x2 Jacobian and K;
        d(RX)/dω = -[RX]x J_l(ω) (J_l: SO(3)'s left Jacobian). The rig-spread gauge row, a function of the cameras
        only, is differenced numerically. Finite differences cost ~6 residual evaluations per camera and 3 for
        the points (a 31-camera dome: ~190 per Jacobian); this one takes the time of ~6 whatever the number of cameras
        (profiled on that dome: 30 ms a Jacobian, 5 ms an evaluation).
        """
        params, X = self.unpack(x)
        n_obs, per_cam, n_free = len(self.cam_idx), self.per_cam, len(self.free)
        rot = np.stack([Rotation.from_rotvec(r).as_matrix() for r, _, _ in params])
        trans = np.stack([np.asarray(t, float) for _, t, _ in params])
        scale = np.array([s for _, _, s in params])
        ci, pts = self.cam_idx, X[self.pt_local]
        Rw = np.einsum("nij,nj->ni", rot[ci], pts)  # R X
        Xc = Rw + trans[ci]
        z = Xc[:, 2]
        xy = Xc[:, :2] / z[:, None]
        d_proj = np.zeros((n_obs, 2, 3))
        d_proj[:, 0, 0] = d_proj[:, 1, 1] = 1.0 / z
        d_proj[:, :, 2] = -xy / z[:, None]
        d_lens = np.broadcast_to(np.eye(2), (n_obs, 2, 2)).copy()
        xd = xy.copy()
        for c in range(self.C):
            cam = self.rig[c]
            sel = ci == c
            if np.any(cam.dist) and sel.any():
                d_lens[sel] = distortion_jacobian(xy[sel], cam.dist)
                xd[sel] = distort_normalized(xy[sel], cam.dist)
        K = np.stack([cam.K for cam in self.rig])[ci]
        s = scale[ci]
        d_pix = np.zeros((n_obs, 2, 2))
        d_pix[:, 0, 0], d_pix[:, 0, 1], d_pix[:, 1, 1] = s * K[:, 0, 0], K[:, 0, 1], s * K[:, 1, 1]
        A = d_pix @ d_lens @ d_proj  # (n, 2, 3): dpx / dXc
        rows2 = np.stack([2 * np.arange(n_obs), 2 * np.arange(n_obs) + 1], -1)  # (n, 2)
        blocks_r, blocks_c, blocks_v = [], [], []

        def put(cols: NDArray[np.int64], vals: FloatArray, sel: NDArray[np.bool_] | slice = slice(None)) -> None:
            """Put ``vals`` (m, 2, k) at the rows of the observations ``sel`` and the columns ``cols`` (m, k)."""
            r = np.broadcast_to(rows2[sel][:, :, None], vals.shape)
            c = np.broadcast_to(cols[:, None, :], vals.shape)
            blocks_r.append(r.ravel())
            blocks_c.append(c.ravel())
            blocks_v.append(vals.ravel())

        put(self.n_cam + 3 * self.pt_local[:, None] + np.arange(3), A @ rot[ci])
        jl = np.stack([_left_jacobian(r) for r, _, _ in params])
        d_rot = -A @ _skew(Rw) @ jl[ci]
        refine = self.opts.refine_focal
        log_s = np.log(np.maximum(s, 1e-300))
        d_logs = (xd * np.stack([s * K[:, 0, 0], s * K[:, 1, 1]], -1)) * (np.abs(log_s) < 5)[:, None]
        for c in range(self.C):
            sel = ci == c
            if not sel.any():
                continue
            if c in self.slot:
                base = self.slot[c] * per_cam
                cols = np.broadcast_to(base + np.arange(6), (int(sel.sum()), 6))
                put(cols, np.concatenate([d_rot[sel], A[sel]], -1), sel)
                if refine:
                    put(np.full((int(sel.sum()), 1), base + 6), d_logs[sel][:, :, None], sel)
            elif c in self.held:
                put(np.full((int(sel.sum()), 1), n_free * per_cam + self.held[c]), d_logs[sel][:, :, None], sel)
        r_all, c_all, v_all = (np.concatenate(b) for b in (blocks_r, blocks_c, blocks_v))
        v_all = v_all * w[r_all]
        n_rows = 2 * n_obs
        extra_r, extra_c, extra_v = [], [], []
        if len(self.B):
            wb = self.opts.bone_weight_px_per_m
            diff = X[self.B[:, 0]] - X[self.B[:, 1]]
            unit = diff / np.maximum(np.linalg.norm(diff, axis=-1, keepdims=True), 1e-12)
            rows = n_rows + np.arange(len(self.B))
            for end, sign in ((0, 1.0), (1, -1.0)):
                extra_r.append(np.repeat(rows, 3))
                extra_c.append((self.n_cam + 3 * self.B[:, end][:, None] + np.arange(3)).ravel())
                extra_v.append((sign * wb * unit).ravel())
            n_rows += len(self.B)
        if len(self.S):
            ws = self.opts.smooth_weight_px_per_m
            rows = n_rows + 3 * np.arange(len(self.S))[:, None] + np.arange(3)  # (M, 3): x, y, z rows
            for end, coeff in ((0, 1.0), (1, -2.0), (2, 1.0)):
                extra_r.append(rows.ravel())
                extra_c.append((self.n_cam + 3 * self.S[:, end][:, None] + np.arange(3)).ravel())
                extra_v.append(np.full(rows.size, coeff * ws))
            n_rows += 3 * len(self.S)
        if self.gauge:
            cams = x[:n_free * per_cam]
            f0 = self.spread(self.unpack(x)[0])
            for k in range(n_free * per_cam):
                h = 1e-7 * max(1.0, abs(cams[k]))
                xk = x.copy()
                xk[k] += h
                extra_r.append(np.array([n_rows]))
                extra_c.append(np.array([k]))
                extra_v.append(np.array([self.gauge_weight / self.spread0 * (self.spread(self.unpack(xk)[0]) - f0)
                                         / h]))
            n_rows += 1
        if extra_r:
            er = np.concatenate(extra_r)
            r_all = np.concatenate([r_all, er])
            c_all = np.concatenate([c_all, np.concatenate(extra_c)])
            v_all = np.concatenate([v_all, np.concatenate(extra_v) * w[er]])
        return csr_matrix((v_all, (r_all, c_all)), shape=(n_rows, self.n_cam + 3 * self.N))

    def result(self, x: FloatArray, reprojection: FloatArray, initial: float, cost: float, nfev: int, success: bool,
               message: str) -> BundleAdjustResult:
        """The adjusted rig and points; ``reprojection``: :meth:`reprojection` of ``x`` (the per-camera medians)."""
        params, X = self.unpack(x)
        cams = []
        for c, (r, t, s) in enumerate(params):
            cam = self.rig[c]
            K = cam.K.copy()
            K[0, 0] *= s
            K[1, 1] *= s
            cams.append(replace(cam, K=K, R_cam_from_world=Rotation.from_rotvec(r).as_matrix(),
                                t_cam_from_world=np.asarray(t, float)))
        out_pts = np.full_like(self.X0, np.nan)
        out_pts[self.pts] = X
        err = np.linalg.norm(reprojection.reshape(-1, 2), axis=-1)
        med = np.array([np.median(err[self.cam_idx == c]) if (self.cam_idx == c).any() else np.nan
                        for c in range(self.C)])
        return BundleAdjustResult(Rig(tuple(cams)), out_pts, initial, cost, nfev, med, success, message)


def _skew(v: FloatArray) -> FloatArray:
    """(..., 3, 3) the cross-product matrices [v]x of v (..., 3)."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def _left_jacobian(rvec: FloatArray) -> FloatArray:
    """SO(3)'s left Jacobian J_l(ω): exp(ω + δ) ≈ exp(J_l(ω) δ) exp(ω) (series below 1e-4 rad)."""
    theta = float(np.linalg.norm(rvec))
    W = _skew(np.asarray(rvec, float))
    if theta < 1e-4:
        a, b = 0.5 - theta**2 / 24, 1 / 6 - theta**2 / 120
    else:
        a, b = (1 - np.cos(theta)) / theta**2, (theta - np.sin(theta)) / theta**3
    return np.eye(3) + a * W + b * (W @ W)


def bundle_adjust(rig: Rig, points_3d: ArrayLike, observations: ArrayLike, options: BundleAdjustOptions | None = None,
                  bones: ArrayLike | None = None, bone_groups: ArrayLike | None = None,
                  weights: ArrayLike | None = None, smooth: ArrayLike | None = None) -> BundleAdjustResult:
    """Refine ``rig``'s extrinsics (and focal lengths) and the points from their observations.

    Parameters
    ----------
    rig : Rig
        Initial cameras; intrinsics (and distortion) are kept unless ``refine_focal``.
    points_3d : (N, 3)
        Initial points (NaN rows are dropped from the problem and come back NaN).
    observations : (C, N, 2) px, distorted; NaN = not observed
    bones : (M, 2) int, optional
        Point index pairs that are one bone of one person in one frame; with ``options.bone_weight_px_per_m`` > 0
        each adds the residual ``w (|X_i - X_j| - L_g)``, L_g the median length of its group (the same bone of
        the same person over time, ``bone_groups`` (M,)), re-estimated each reweighting round.
    weights : (C, N), optional
        A weight per observation (e.g. the detector's confidence), multiplying its squared reprojection error.
    smooth : (M, 3) int, optional
        Point index triples (previous, current, next frame of one joint) for ``options.smooth_weight_px_per_m``.
    """
    opts = options or BundleAdjustOptions()
    X0 = check_shape("points_3d", points_3d, (None, 3))
    obs = check_shape("observations", observations, (len(rig), X0.shape[0], 2))
    pb = _Problem(rig, X0, obs, opts, bones, bone_groups, smooth)
    x0 = pb.pack()
    if not len(pb.cam_idx):
        return BundleAdjustResult(rig, np.full_like(X0, np.nan), 0.0, 0.0, 0, np.full(len(rig), np.nan), False,
                                  "nothing to adjust: no point is seen in front of two or more cameras")
    r0 = pb.reprojection(x0)
    # Plain least squares converges in a few steps from far; scipy's robust losses flatten the large initial
    # residuals into a tiny gradient and stall (200 evaluations on Shelf). So the robust loss is applied by
    # iteratively reweighted least squares: each round fixes per-observation weights sqrt(rho'(r²)) from the
    # current residuals and solves the weighted problem with the fast linear trust region.
    prior = np.ones(len(pb.cam_idx)) if weights is None else np.sqrt(np.clip(
        check_shape("weights", weights, obs.shape[:2])[pb.cam_idx, pb.pt_idx], 0.0, None))
    weight = np.ones(len(pb.cam_idx))
    # The body terms couple the points (a joint over time, a bone's two ends): the trust-region steps solved by
    # LSMR at its default tolerance (1e-6) then stall (Shelf with smoothness: 200 evaluations, not converged);
    # at 1e-10 the same problem converges in 27. The reprojection-only problem keeps the default (faster there).
    tr_options = {"atol": 1e-10, "btol": 1e-10} if pb.body_terms else {}
    nfev = 0
    rounds = 1 if opts.loss == "linear" else opts.irls_rounds + 1
    for _ in range(max(rounds, 3 if len(pb.B) else 1)):  # bone lengths are re-estimated between rounds
        if len(pb.B):
            pb.lengths[:] = pb.group_medians(pb.unpack(x0)[1])
        w = np.concatenate([np.repeat(weight * prior, 2), np.ones(len(pb.B) + 3 * len(pb.S) + pb.gauge)])
        res = least_squares(_weighted(pb.residuals, w), x0, jac=_weighted_jacobian(pb, w), method="trf",
                            x_scale="jac", max_nfev=opts.max_nfev, tr_options=tr_options)
        nfev += res.nfev
        x0 = res.x
        if opts.loss != "linear":
            weight = np.sqrt(_robust_weight(np.linalg.norm(pb.reprojection(x0).reshape(-1, 2), axis=-1), opts))
    final = pb.reprojection(res.x)
    cost = 0.5 * float(np.sum(_robust(final, opts)))
    return pb.result(res.x, final, float(0.5 * np.sum(_robust(r0, opts))), cost, int(nfev), bool(res.success),
                     str(res.message))


def robust_weights(result: BundleAdjustResult, observations: ArrayLike, options: BundleAdjustOptions | None = None
                   ) -> FloatArray:
    """(C, N) the robust loss's weights of ``observations`` at a solution (0 where unobserved).

    The bundle adjustment of a subset of the observations with these weights and ``loss="linear"`` is the last
    reweighted round of the robust adjustment: one solve, for resampling a solution (a jackknife) from where it is.
    """
    opts = options or BundleAdjustOptions()
    obs = check_shape("observations", observations, (len(result.rig), result.points_3d.shape[0], 2))
    with np.errstate(invalid="ignore"):
        r = np.linalg.norm(result.rig.project(result.points_3d) - obs, axis=-1)
    return np.where(np.isfinite(r), _robust_weight(np.nan_to_num(r), opts), 0.0)


def _weighted_jacobian(pb: _Problem, w: FloatArray) -> Callable[[FloatArray], csr_matrix]:
    return lambda x: pb.jacobian(x, w)


def _weighted(f: Callable[[FloatArray], FloatArray], w: FloatArray) -> Callable[[FloatArray], FloatArray]:
    return lambda x: f(x) * w


def _robust_weight(r: FloatArray, opts: BundleAdjustOptions) -> FloatArray:
    """IRLS weight rho'(z) of residual norms r (px) for the chosen loss, z = (r / f_scale)²."""
    z = (r / opts.f_scale_px) ** 2
    if opts.loss == "huber":
        return np.where(z <= 1, 1.0, 1.0 / np.sqrt(np.maximum(z, 1e-12)))
    if opts.loss == "soft_l1":
        return 1.0 / np.sqrt(1 + z)
    if opts.loss == "cauchy":
        return 1.0 / (1 + z)
    return np.ones_like(r)


def _robust(r: FloatArray, opts: BundleAdjustOptions) -> FloatArray:
    """The robust cost rho(r²) of scipy's least_squares, scaled as it reports it (for the initial cost)."""
    z = (r / opts.f_scale_px) ** 2
    if opts.loss == "huber":
        rho = np.where(z <= 1, z, 2 * np.sqrt(z) - 1)
    elif opts.loss == "soft_l1":
        rho = 2 * (np.sqrt(1 + z) - 1)
    elif opts.loss == "cauchy":
        rho = np.log1p(z)
    else:  # linear
        rho = z
    return opts.f_scale_px**2 * rho


__all__ = ["BundleAdjustOptions", "BundleAdjustResult", "bundle_adjust", "robust_weights"]
