"""Test helpers shipped with the library: synthetic rigs and scenes with known truth, and assertions."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .camera import Camera, Rig, look_at
from .conventions import FloatArray
from .geometry.epipolar import rotation_angles_deg
from .sim.rigs import synthetic_dome as dome_rig  # noqa: F401 (one dome for tests, benches and the simulator)

if TYPE_CHECKING:
    from .calibrate.board import Board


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
    angle = float(np.max(rotation_angles_deg(R_a, R_b)))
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


# --- synthetic people ------------------------------------------------------------------------------------
#: A person standing, facing +y, in COCO-17 order (m; x to the person's left is -x, z up).
_COCO17_STANDING = np.array([
    [0.0, 0.08, 1.62], [-0.03, 0.06, 1.66], [0.03, 0.06, 1.66], [-0.07, 0.0, 1.64], [0.07, 0.0, 1.64],
    [-0.19, 0.0, 1.42], [0.19, 0.0, 1.42], [-0.24, 0.02, 1.14], [0.24, 0.02, 1.14], [-0.26, 0.08, 0.88],
    [0.26, 0.08, 0.88], [-0.11, 0.0, 0.95], [0.11, 0.0, 0.95], [-0.12, 0.03, 0.52], [0.12, 0.03, 0.52],
    [-0.12, -0.02, 0.08], [0.12, -0.02, 0.08],
])


def random_people(rng: np.random.Generator, n: int, half_extent_m: float = 1.5, min_separation_m: float = 0.7
                  ) -> FloatArray:
    """(n, 17, 3) COCO-17 people standing at random places, at least ``min_separation_m`` apart.

    Random headings, heights and forearm poses, inside a square of half side ``half_extent_m`` around the origin.
    """
    centres: list[FloatArray] = []
    for _ in range(100_000):  # random sequential placement can leave no room: then say so instead of looping
        if len(centres) == n:
            break
        c = rng.uniform(-half_extent_m, half_extent_m, 2)
        if all(np.linalg.norm(c - o) >= min_separation_m for o in centres):
            centres.append(c)
    else:
        raise ValueError(f"no room for {n} people {min_separation_m} m apart within ±{half_extent_m} m")
    out = np.empty((n, 17, 3))
    for k, c in enumerate(centres):
        body = _COCO17_STANDING * np.array([1, 1, rng.uniform(0.9, 1.12)])
        for wrist, elbow in ((9, 7), (10, 8)):  # swing each forearm
            body[wrist] = body[elbow] + rng.uniform(-0.25, 0.25, 3) * np.array([1, 1, 0.5]) + [0, 0, -0.1]
        yaw = rng.uniform(-np.pi, np.pi)
        Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        out[k] = body @ Rz.T + [c[0], c[1], 0.0]
    return out


def observe_people(rng: np.random.Generator, rig: Rig, people: FloatArray, noise_px: float = 2.0,
                   miss_rate: float = 0.1, false_positives: int = 0, swap_rate: float = 0.0
                   ) -> tuple[FloatArray, FloatArray, NDArray[np.int64], NDArray[np.bool_]]:
    """Per-view 2D detections of ``people`` (K, J, 3) as a detector would give them, with the truth.

    Each view lists its visible people in random order; joints get Gaussian noise and go missing at
    ``miss_rate``; a detection is left/right swapped with probability ``swap_rate``; ``false_positives``
    one-view ghosts (a person placed where nobody is) are added to random views.

    Returns
    -------
    keypoints (C, P, J, 2) px, confidence (C, P, J), truth (C, P) person index (-1 = false positive or empty),
    swapped (C, P) bool.
    """
    from .skeleton import COCO17

    C, (K, J) = len(rig), people.shape[:2]
    fakes = random_people(rng, false_positives, half_extent_m=2.5, min_separation_m=0.0) if false_positives else \
        np.zeros((0, J, 3))
    fake_views = rng.integers(0, C, len(fakes))
    P = K + false_positives
    kp, conf = np.full((C, P, J, 2), np.nan), np.zeros((C, P, J))
    truth, swapped = np.full((C, P), -1, np.int64), np.zeros((C, P), bool)
    for c, cam in enumerate(rig):
        entries = [(k, people[k]) for k in range(K)] + [(-1, f) for f, v in zip(fakes, fake_views, strict=True)
                                                         if v == c]
        order = rng.permutation(len(entries))
        for slot, e in enumerate(order):
            k, X = entries[e]
            x = cam.project(X) + rng.normal(0, noise_px, (J, 2))
            ok = cam.in_image(x) & (rng.random(J) >= miss_rate) & (cam.world_to_cam(X)[:, 2] > 0)
            if ok.sum() < 5:
                continue
            sw = rng.random() < swap_rate
            perm = COCO17.flip_permutation if sw else np.arange(J)
            kp[c, slot] = np.where(ok[:, None], x, np.nan)[perm]
            conf[c, slot] = np.where(ok, rng.uniform(0.6, 1.0, J), 0.0)[perm]
            truth[c, slot], swapped[c, slot] = k, sw
    return kp, conf, truth, swapped


def render_board(board: Board, camera: Camera, R_cam_from_board: ArrayLike, t_cam_from_board_m: ArrayLike,
                 px_per_square: int = 100) -> NDArray[np.uint8]:
    """The grey image ``camera`` (with its distortion) takes of ``board`` at the given pose, for lens-calibration tests.

    Every pixel's ray (the lens undone) is cut with the board's plane and the board image sampled there; outside the
    board (and its one-square white margin) the image is mid grey.
    """
    import cv2

    w, h = camera.image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pixels = np.stack([u.ravel(), v.ravel()], 1)[:, None]  # the lens undone to 1e-10 (5 iterations leave ~0.1 px)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    rays = cv2.undistortPoints(pixels, camera.K, camera.dist, None, None, None, criteria).reshape(-1, 2)
    d = np.concatenate([rays, np.ones((len(rays), 1))], 1) @ np.asarray(R_cam_from_board)  # (N, 3) in board axes
    o = -np.asarray(R_cam_from_board).T @ np.asarray(t_cam_from_board_m)  # the camera centre, board axes
    s = -o[2] / d[:, 2]  # where the ray meets z = 0
    X = o[None, :2] + s[:, None] * d[:, :2]  # (N, 2) m on the board
    scale = px_per_square / board.square_m
    # the board image's origin: the first corner sits one square of margin plus one square in (checkerboards) or
    # at the margin (ChArUco, whose corners_m count from the board's edge)
    offset = px_per_square * (2 if board.kind == "checkerboard" else 1)
    mx = (X[:, 0] * scale + offset - 0.5).reshape(h, w).astype(np.float32)
    my = (X[:, 1] * scale + offset - 0.5).reshape(h, w).astype(np.float32)
    behind = (s <= 0).reshape(h, w)
    img = cv2.remap(board.image(px_per_square), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=128)
    return np.asarray(np.where(behind, 128, img), np.uint8)


def trimmed_session(session: Path, root: Path, trim: dict[str, int], half_rate: tuple[str, ...] = ()) -> Path:
    """A copy of ``session`` at ``root`` whose videos start ``trim[camera]`` frames later, re-encoded by OpenCV.

    For synchronisation tests: a moment then appears ``trim[reference] - trim[camera]`` frames later in a camera
    than in the reference. Cameras in ``half_rate`` keep every other frame, at half the frame rate. The session's
    ``calibration.toml`` is copied when it has one.
    """
    import shutil

    import cv2

    (root / "videos").mkdir(parents=True)
    for cam, cut in trim.items():
        cap = cv2.VideoCapture(str(session / "videos" / f"{cam}.mp4"))
        fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        frames = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(frame)
        cap.release()
        frames = frames[cut::2] if cam in half_rate else frames[cut:]
        h, w = frames[0].shape[:2]
        out = cv2.VideoWriter(str(root / "videos" / f"{cam}.mp4"), cv2.VideoWriter.fourcc(*"mp4v"),
                              fps / 2 if cam in half_rate else fps, (w, h))
        for frame in frames:
            out.write(frame)
        out.release()
    if (session / "calibration.toml").is_file():
        shutil.copy(session / "calibration.toml", root / "calibration.toml")
    return root
