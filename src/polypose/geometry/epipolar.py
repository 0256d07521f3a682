"""Relative pose of two calibrated cameras from 2D-2D correspondences (essential matrix, known intrinsics).

Convention: the result maps camera a's frame to camera b's, ``x_b = R_b_from_a x_a + t_b_from_a``, with
``|t| = 1`` (the scale is unknown from images alone). Points are undistorted and normalised with each camera's
intrinsics first; the essential matrix comes from OpenCV's USAC with local optimisation (RESEARCH.md §2: plain
RANSAC is never refined and leaves several degrees of error), then ``recoverPose`` picks the solution with the
points in front of both cameras, and a final Levenberg-Marquardt on the Sampson error refines it on the inliers.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from ..camera import Camera
from ..conventions import FloatArray, check_shape


class RelativePoseStatus(IntEnum):
    """Why a relative pose is or is not usable."""

    OK = 0
    TOO_FEW_POINTS = 1
    NO_MODEL = 2  # the robust estimator found no essential matrix
    DEGENERATE = 3  # too few inliers in front of both cameras


@dataclass(frozen=True)
class RelativePose:
    """Result of :func:`relative_pose`.

    Attributes
    ----------
    R_b_from_a : (3, 3)
    t_b_from_a : (3,) unit length
    inliers : (N,) bool
    median_sampson_px : float
        Median Sampson distance of the inliers, in pixels of camera b's focal length.
    status : RelativePoseStatus
    """

    R_b_from_a: FloatArray
    t_b_from_a: FloatArray
    inliers: NDArray[np.bool_]
    median_sampson_px: float
    status: RelativePoseStatus

    @property
    def ok(self) -> bool:
        """True when the pose is usable."""
        return self.status == RelativePoseStatus.OK


def _sampson(E: FloatArray, xa: FloatArray, xb: FloatArray) -> FloatArray:
    """Sampson distances (N,) of normalised correspondences (N, 2) to the essential matrix E."""
    ha = np.hstack([xa, np.ones((len(xa), 1))])
    hb = np.hstack([xb, np.ones((len(xb), 1))])
    Ea, Etb = ha @ E.T, hb @ E
    num = np.einsum("ni,ni->n", hb, Ea)
    den = Ea[:, 0] ** 2 + Ea[:, 1] ** 2 + Etb[:, 0] ** 2 + Etb[:, 1] ** 2
    return num / np.sqrt(np.maximum(den, 1e-18))


def _essential(rvec: FloatArray, tdir: FloatArray) -> FloatArray:
    R = Rotation.from_rotvec(rvec).as_matrix()
    t = tdir / np.linalg.norm(tdir)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return tx @ R


def relative_pose(points_a: ArrayLike, points_b: ArrayLike, camera_a: Camera, camera_b: Camera,
                  max_error_px: float = 3.0, min_points: int = 8, seed: int = 0) -> RelativePose:
    """Relative pose b-from-a from matched pixels (N, 2) in each camera (distorted; NaN rows are ignored).

    ``max_error_px`` is the inlier threshold in pixels of camera b.
    """
    pa = check_shape("points_a", points_a, (None, 2))
    pb = check_shape("points_b", points_b, (pa.shape[0], 2))
    ok = np.isfinite(pa).all(-1) & np.isfinite(pb).all(-1)
    fail = RelativePose(np.eye(3), np.array([1.0, 0, 0]), np.zeros(len(pa), bool), float("nan"),
                        RelativePoseStatus.TOO_FEW_POINTS)
    if ok.sum() < min_points:
        return fail
    xa = camera_a.pixels_to_normalized(camera_a.undistort_points(pa[ok]))
    xb = camera_b.pixels_to_normalized(camera_b.undistort_points(pb[ok]))
    f = float(camera_b.K[0, 0])
    cv2.setRNGSeed(seed)
    E, mask = cv2.findEssentialMat(xa, xb, np.eye(3), method=cv2.USAC_ACCURATE, prob=0.9999,
                                   threshold=max_error_px / f, maxIters=10000)
    if E is None or E.shape != (3, 3):
        return RelativePose(fail.R_b_from_a, fail.t_b_from_a, fail.inliers, float("nan"), RelativePoseStatus.NO_MODEL)
    _, R, t, mask2 = cv2.recoverPose(E, xa, xb, np.eye(3), mask=mask.copy())
    inl = mask2.ravel() > 0
    if inl.sum() < min_points:
        return RelativePose(fail.R_b_from_a, fail.t_b_from_a, fail.inliers, float("nan"),
                            RelativePoseStatus.DEGENERATE)
    R, t = _refine(np.asarray(R, float), np.asarray(t, float).ravel(), xa[inl], xb[inl], max_error_px / f)
    inliers = np.zeros(len(pa), bool)
    idx = np.nonzero(ok)[0]
    inliers[idx[inl]] = True
    med = float(np.median(np.abs(_sampson(_essential(Rotation.from_matrix(R).as_rotvec(), t), xa[inl], xb[inl]))))
    return RelativePose(R, t, inliers, med * f, RelativePoseStatus.OK)


def _refine(R: FloatArray, t: FloatArray, xa: FloatArray, xb: FloatArray, scale: float
            ) -> tuple[FloatArray, FloatArray]:
    """Levenberg-Marquardt (Huber) on the Sampson error over rotation vector and translation direction."""
    x0 = np.concatenate([Rotation.from_matrix(R).as_rotvec(), t / np.linalg.norm(t)])

    def residuals(x: FloatArray) -> FloatArray:
        return _sampson(_essential(x[:3], x[3:]), xa, xb)

    res = least_squares(residuals, x0, loss="huber", f_scale=scale, method="trf", max_nfev=50)
    tdir = res.x[3:] / np.linalg.norm(res.x[3:])
    return Rotation.from_rotvec(res.x[:3]).as_matrix(), tdir


def rotation_angles_deg(R_a: ArrayLike, R_b: ArrayLike) -> FloatArray:
    """Angles (degrees) of the rotations R_a R_bᵀ, for stacks (..., 3, 3) of rotation matrices.

    ``atan2(sin, cos)`` with sin from the skew part and cos from the trace: exact near 0 and near 180°, where
    ``arccos((trace - 1) / 2)`` alone loses half the digits (an exact rig measured 2.4e-6° off from rounding).
    """
    M = np.asarray(R_a, float) @ np.swapaxes(np.asarray(R_b, float), -1, -2)
    skew = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], -1)
    sin = 0.5 * np.linalg.norm(skew, axis=-1)
    cos = 0.5 * (np.trace(M, axis1=-2, axis2=-1) - 1.0)
    return np.degrees(np.arctan2(sin, cos))


def rotation_angle_deg(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle (degrees) of the rotation R_a R_bᵀ (:func:`rotation_angles_deg` of one pair)."""
    return float(rotation_angles_deg(R_a, R_b))
