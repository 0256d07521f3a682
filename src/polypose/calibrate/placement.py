"""One rig from relative poses (step 3 of :mod:`polypose.calibrate.from_people`).

Pairs checked against chains through a third camera (:func:`chain_consistency`), then incremental placement
(:func:`place_cameras`): a seed pair, its correspondences triangulated, the other cameras added best-connected
first by PnP (RANSAC) on the triangulated joints.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
from numpy.typing import NDArray

from ..camera import Camera, Rig
from ..conventions import FloatArray
from ..geometry import TriangulationOptions, triangulate_rig
from ..geometry.epipolar import RelativePose, rotation_angle_deg
from .types import SelfCalibrationOptions

# Triangulation of the matched joints while the rig is being found: a joint's worst views (over 15 px) are dropped.
ROBUST = TriangulationOptions(method="robust", max_reproj_error_px=15.0)


def chain_consistency(pairs: dict[tuple[int, int], RelativePose], n_cameras: int) -> dict[tuple[int, int], float]:
    """The paper's self-validation of relative poses: each pair's rotation against the chains through third cameras.

    For each pair (a, b): the smallest angle between R_ba and R_bc R_ca over every third camera c with both pairs
    estimated (NaN: none). A wrong pair disagrees with every chain; a right one agrees with at least one chain
    whose pairs are right too.
    """
    def rot(i: int, j: int) -> FloatArray | None:  # R_j_from_i
        if (i, j) in pairs:
            return pairs[(i, j)].R_b_from_a
        if (j, i) in pairs:
            return pairs[(j, i)].R_b_from_a.T
        return None

    out = {}
    for (a, b), rp in pairs.items():
        errs = []
        for c in range(n_cameras):
            r_ac, r_cb = (rot(a, c), rot(c, b)) if c not in (a, b) else (None, None)
            if r_ac is not None and r_cb is not None:
                errs.append(rotation_angle_deg(rp.R_b_from_a, r_cb @ r_ac))
        out[(a, b)] = min(errs) if errs else float("nan")
    return out


def intrinsics_only(rig: Rig) -> Rig:
    """The same cameras with their poses reset to the identity: what a calibration from people starts from."""
    return Rig(tuple(replace(c, R_cam_from_world=np.eye(3), t_cam_from_world=np.zeros(3)) for c in rig))


def triangulate_placed(rig: Rig, obs: FloatArray, placed: NDArray[np.bool_]) -> FloatArray:
    """The points of ``obs`` (C, N, 2) triangulated (robustly) from the placed cameras only."""
    o = np.where(placed[:, None, None], obs, np.nan)
    return triangulate_rig(rig, o, None, ROBUST).points_3d


def place_cameras(rig: Rig, good: dict[tuple[int, int], RelativePose], obs: FloatArray, opts: SelfCalibrationOptions
           ) -> tuple[Rig, NDArray[np.bool_], tuple[int, int]]:
    """Step 3 from the pair with the most inliers; from the next pairs while some camera cannot be placed.

    On Shelf frames 400-449 the pair with the most inliers was 20° off, cameras 1 and 4 could not be placed on
    its points, and the rig that came out of it was 20-49° off; the second pair places all five (0.9-2.2° after the
    bundle adjustment). The first seed that places every camera is kept, else the one that places the most.
    """
    best: tuple[Rig, NDArray[np.bool_], tuple[int, int]] | None = None
    for pair in sorted(good, key=lambda k: -int(good[k].inliers.sum()))[:max(opts.seed_pairs, 1)]:
        found = _incremental(rig, pair, good[pair], obs, opts)
        if best is None or found[1].sum() > best[1].sum():
            best = found
        if best[1].all():
            break
    assert best is not None  # ``good`` is not empty
    return best


def _incremental(rig: Rig, seed: tuple[int, int], best: RelativePose, obs: FloatArray, opts: SelfCalibrationOptions
                 ) -> tuple[Rig, NDArray[np.bool_], tuple[int, int]]:
    """Place the ``seed`` pair by its relative pose, then every other camera by PnP on the points triangulated so far.

    Returns the rig, which cameras were placed, and the seed pair.
    """
    C = len(rig)
    a, b = seed
    cams = list(intrinsics_only(rig))
    cams[b] = replace(cams[b], R_cam_from_world=best.R_b_from_a, t_cam_from_world=best.t_b_from_a)
    placed = np.zeros(C, bool)
    placed[[a, b]] = True
    while not placed.all():
        X = triangulate_placed(Rig(tuple(cams)), obs, placed)
        known = np.isfinite(X).all(-1)
        counts = [(np.isfinite(obs[c]).all(-1) & known).sum() if not placed[c] else -1 for c in range(C)]
        c = int(np.argmax(counts))
        if counts[c] < 12:
            break
        sel = np.isfinite(obs[c]).all(-1) & known
        pose = pnp(rig[c], X[sel], obs[c, sel], opts.max_error_px)
        if pose is None:
            placed[c] = False
            break
        cams[c] = replace(cams[c], R_cam_from_world=pose[0], t_cam_from_world=pose[1])
        placed[c] = True
    return Rig(tuple(cams)), placed, (a, b)


def pnp_ransac(cam: Camera, X: FloatArray, x: FloatArray, max_error_px: float, iterations: int
                ) -> tuple[FloatArray, FloatArray, NDArray[np.intp]] | None:
    """OpenCV's PnP RANSAC (SQPnP): rotation vector, translation and the inlier indices, or None.

    SQPnP raises on point sets it finds degenerate (an assertion on the points' variance; met on Shelf frames
    400-449, 189 triangulated joints); EPnP then takes over.
    """
    for flag in (cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_EPNP):
        try:
            ok, rvec, tvec, inliers = cv2.solvePnPRansac(X.astype(np.float64), x.astype(np.float64), cam.K,
                                                         cam.dist, reprojectionError=max_error_px,
                                                         iterationsCount=iterations, flags=flag)
            break
        except cv2.error:
            continue
    else:
        return None
    if not ok or inliers is None:
        return None
    return np.asarray(rvec, float), np.asarray(tvec, float), np.asarray(inliers, np.intp).ravel()


def pnp(cam: Camera, X: FloatArray, x: FloatArray, max_error_px: float) -> tuple[FloatArray, FloatArray] | None:
    """A camera pose (R, t) from 3D points and their pixels: :func:`pnp_ransac` refined on its inliers.

    None when fewer than 12 points agree.
    """
    found = pnp_ransac(cam, X, x, max_error_px, iterations=2000)
    if found is None or len(found[2]) < 12:
        return None
    r0, t0, idx = found
    rvec, tvec = cv2.solvePnPRefineLM(X[idx], x[idx], cam.K, cam.dist, r0, t0)
    return np.asarray(cv2.Rodrigues(rvec)[0], float), np.asarray(tvec, float).ravel()
