"""Test helpers shipped with the library: synthetic rigs and scenes with known truth, and assertions."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .camera import Camera, Rig, look_at
from .conventions import FloatArray


def random_rig(
    rng: np.random.Generator,
    n_cameras: int = 5,
    radius_m: float = 4.0,
    height_m: float = 2.0,
    image_size: tuple[int, int] = (1920, 1080),
    focal_px: float = 1400.0,
    distortion: bool = False,
) -> Rig:
    """Cameras on a ring around the origin, looking at (0, 0, 1), with jittered positions and intrinsics.

    Parameters
    ----------
    rng : numpy Generator
    n_cameras : int
    radius_m, height_m : float
        Ring radius and mean camera height (world z up).
    image_size : (w, h) px
    focal_px : float
        Mean focal length.
    distortion : bool
        Give each camera a mild real-lens distortion (|k1| <= 0.25).
    """
    cams = []
    for i in range(n_cameras):
        azim = 2 * np.pi * i / n_cameras + rng.uniform(-0.2, 0.2)
        r = radius_m * rng.uniform(0.85, 1.15)
        center = np.array([r * np.cos(azim), r * np.sin(azim), height_m + rng.uniform(-0.5, 0.5)])
        target = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.1, 3)
        f = focal_px * rng.uniform(0.9, 1.1)
        w, h = image_size
        cx = w / 2 - 0.5 + rng.normal(0, 10)
        K = np.array([[f, 0, cx], [0, f * rng.uniform(0.99, 1.01), h / 2 - 0.5], [0, 0, 1]])
        dist = np.zeros(5)
        if distortion:
            dist = np.array([rng.uniform(-0.25, 0.05), rng.uniform(-0.05, 0.1), rng.normal(0, 1e-3),
                             rng.normal(0, 1e-3), rng.uniform(-0.01, 0.01)])
        R = look_at(center, target)
        cams.append(Camera(f"cam{i:02d}", K, dist, R, -R @ center, image_size))
    return Rig(tuple(cams))


def dome_rig(n_cameras: int = 31, radius_m: float = 4.5, image_size: tuple[int, int] = (1920, 1080)) -> Rig:
    """A Panoptic-like dome: cameras spread over a hemisphere band (elevation 5-50°) looking at the centre."""
    golden = np.pi * (3.0 - np.sqrt(5.0))
    cams = []
    for i in range(n_cameras):
        elev = np.deg2rad(5.0 + 45.0 * (i + 0.5) / n_cameras)
        azim = i * golden
        center = radius_m * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
        center[2] += 1.0
        R = look_at(center, np.array([0.0, 0.0, 1.0]))
        w, h = image_size
        K = np.array([[1400.0, 0, w / 2 - 0.5], [0, 1400.0, h / 2 - 0.5], [0, 0, 1]])
        cams.append(Camera(f"{i // 31:02d}_{i % 31:02d}", K, np.zeros(5), R, -R @ center, image_size))
    return Rig(tuple(cams))


def random_points(rng: np.random.Generator, n: int, half_extent_m: float = 1.0) -> FloatArray:
    """(n, 3) points in a box around (0, 0, 1) m, the volume a person occupies in front of a rig."""
    return rng.uniform(-half_extent_m, half_extent_m, (n, 3)) + np.array([0.0, 0.0, 1.0])


def observe(
    rig: Rig,
    X_world: ArrayLike,
    rng: np.random.Generator,
    noise_px: float = 0.0,
    missing_fraction: float = 0.0,
    distort: bool = False,
) -> tuple[FloatArray, FloatArray]:
    """Project points into every camera with Gaussian pixel noise and random misses.

    Returns
    -------
    points_2d : (C, ..., 2) px, NaN where missed or outside the image
    confidence : (C, ...) in (0, 1], 0 where missed
    """
    px = rig.project(X_world, distort=distort)
    px = px + rng.normal(0.0, noise_px, px.shape) if noise_px > 0 else px
    inside = np.stack([cam.in_image(p) for cam, p in zip(rig, px, strict=True)])
    keep = inside & (rng.random(inside.shape) >= missing_fraction)
    conf = np.where(keep, rng.uniform(0.5, 1.0, inside.shape), 0.0)
    px[~keep] = np.nan
    return px, conf


def assert_rotation_close(R_a: ArrayLike, R_b: ArrayLike, atol_deg: float = 1e-6) -> None:
    """Raise AssertionError when two rotation matrices differ by more than ``atol_deg`` degrees."""
    Ra, Rb = np.asarray(R_a, float), np.asarray(R_b, float)
    cos = np.clip((np.trace(Ra.T @ Rb, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.rad2deg(np.max(np.arccos(cos)))
    if angle > atol_deg:
        raise AssertionError(f"rotations differ by {angle:.3g}° (> {atol_deg}°)")


@dataclass(frozen=True)
class CrossViewMatch:
    """One person matched across views by :func:`match_people_exhaustive`.

    Attributes
    ----------
    people : (C,) int
        The person slot used in each view, -1 where the person is not matched in that view.
    points_3d : (J, 3) m
        DLT over the matched views (NaN where fewer than 2 confident views).
    reproj_error_px : (C, J)
        Distance between each matched, confident observation and the projection of its 3D point; NaN elsewhere.
    """

    people: NDArray[np.int64]
    points_3d: FloatArray
    reproj_error_px: FloatArray

    @property
    def median_error_px(self) -> float:
        """Median over the matched observations."""
        return float(np.nanmedian(self.reproj_error_px))


def match_people_exhaustive(rig: Rig, keypoints: ArrayLike, confidence: ArrayLike, min_confidence: float = 0.5,
                            max_median_error_px: float = 50.0, min_joints: int = 8) -> list[CrossViewMatch]:
    """Match the people of one frame across calibrated views by trying every combination (a checking tool).

    Every tuple (one person or nobody per view, at least two views) is triangulated with plain DLT; tuples are
    accepted greedily, most views first and then lowest median reprojection error, while that error stays under
    ``max_median_error_px``. Exhaustive, so only for a few people and views (``(P + 1) ** C`` tuples); the
    reconstruction pipeline has its own association.

    Parameters
    ----------
    keypoints : (C, P, J, 2) px, distorted, NaN = missing
    confidence : (C, P, J)
    """
    from .geometry import TriangulationOptions, triangulate_rig

    kp = np.asarray(keypoints, float)
    conf = np.where(np.isfinite(kp).all(-1), np.asarray(confidence, float), 0.0)
    C, P = kp.shape[:2]
    present = [[p for p in range(P) if (conf[c, p] >= min_confidence).sum() >= min_joints] for c in range(C)]
    tuples = [t for t in itertools.product(*[[-1, *ps] for ps in present]) if sum(v >= 0 for v in t) >= 2]
    if not tuples:
        return []
    T = np.array(tuples)  # (K, C)
    idx = np.where(T >= 0, T, 0).T  # (C, K)
    obs = kp[np.arange(C)[:, None], idx]  # (C, K, J, 2)
    w = np.where((T.T >= 0)[..., None], conf[np.arange(C)[:, None], idx], 0.0)
    w = np.where(w >= min_confidence, w, 0.0)
    res = triangulate_rig(rig, obs, w, TriangulationOptions(method="dlt", min_confidence=min_confidence))
    err = np.linalg.norm(rig.project(np.nan_to_num(res.points_3d)) - obs, axis=-1)
    err = np.where((w > 0) & res.ok[None], err, np.nan)  # (C, K, J)
    n_obs = np.isfinite(err).sum(axis=(0, 2))
    with np.errstate(all="ignore"):
        med = np.array([np.nanmedian(err[:, k]) if n_obs[k] >= min_joints else np.inf for k in range(len(T))])
    n_views = (T >= 0).sum(1)
    used: set[tuple[int, int]] = set()
    out = []
    for k in np.lexsort((med, -n_views)):
        if med[k] > max_median_error_px or any((c, p) in used for c, p in enumerate(T[k]) if p >= 0):
            continue
        used.update((c, int(p)) for c, p in enumerate(T[k]) if p >= 0)
        out.append(CrossViewMatch(T[k].astype(np.int64), res.points_3d[k], err[:, k]))
    return out
