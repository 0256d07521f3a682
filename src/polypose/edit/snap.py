"""Snapping a body part to the image (iPose §5.3), with the detector's person mask in place of Segment Anything.

1. The part's projected capsule samples give its silhouette (their convex hull).
2. Its image region: the person-mask pixels (mask ≥ 0.5) near the projected part (a window ``margin`` x the part's
   projected length around it) that are closer to this part than to any other projected part (distance to the
   part's 2D axis minus its 2D radius) — the mask split between the body parts the model projects there.
3. Both outlines become contours resampled to ``contour_points`` points by arc length (Fig. 6(b)(d)).
4. A robust 2D rigid alignment of the silhouette contour onto the region contour: closest-point correspondences,
   RANSAC over 2-point rigid hypotheses (inliers within ``inlier_px``), least squares on the inliers, repeated
   (ICP-style) until the update is below 0.1 px.
5. The rigid transform moves the projections of the part's two joints; the parent's displacement is applied first
   through the pose-mode solver (:func:`polypose.edit.pose.drag_joint`), then the child's, recomputed after the
   parent moved (Fig. 6(f)(g)). A fixed-based parent (a shoulder, a hip) is not moved; a joint for which snapping
   is disabled is not moved.

A snap whose alignment has too few inliers (``min_inlier_fraction``) or moves the part by more than
``max_shift`` x its projected length is declined (``SnapResult.applied`` False, with the reason).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..body.model import JOINTS, BodyModel
from ..body.surface import HEAD_TOP, PARTS, part_index, part_silhouette, sample_surface
from ..conventions import FloatArray
from ..options import check_options
from .pose import HANDLES, Pose, drag_joint
from .views import View

#: Handle joint → the body part snapped when it is released.
SNAP_PART = {JOINTS.index("head"): "head", JOINTS.index("neck"): "chest", JOINTS.index("spine3"): "abdomen",
             **{JOINTS.index(f"{s}_{j}"): f"{s}_{p}" for s in ("left", "right") for j, p in
                (("elbow", "upper_arm"), ("wrist", "forearm"), ("hand", "hand"), ("knee", "thigh"),
                 ("ankle", "shin"), ("foot", "foot"))}}


@dataclass(frozen=True)
class SnapOptions:
    """Snapping parameters.

    Attributes
    ----------
    contour_points : resampled points per contour
    inlier_px : RANSAC inlier distance
    ransac_trials : 2-point hypotheses per round
    rounds : correspondence / RANSAC rounds at most
    margin : search window around the part, in projected part lengths
    max_shift : largest accepted motion of a part end, in projected part lengths
    min_inlier_fraction : fewest inliers (of the silhouette contour) for an accepted snap
    samples_per_part : capsule surface samples per part
    seed : RANSAC's random generator
    """

    contour_points: int = 100
    inlier_px: float = 4.0
    ransac_trials: int = 100
    rounds: int = 10
    margin: float = 0.5
    max_shift: float = 0.5
    min_inlier_fraction: float = 0.3
    samples_per_part: int = 96
    seed: int = 0

    def __post_init__(self) -> None:
        check_options(self, positive=("inlier_px",), non_negative=("margin", "max_shift"),
                      fractions=("min_inlier_fraction",),
                      at_least={"contour_points": 3, "ransac_trials": 1, "rounds": 1, "samples_per_part": 1})


@dataclass(frozen=True, eq=False)
class SnapResult:
    """What a snap did.

    Attributes
    ----------
    pose : the snapped pose (the input pose when not applied)
    applied : bool
    message : why not, or a summary
    rotation_rad, translation_px : the 2D rigid alignment (silhouette → region)
    inlier_fraction : of the silhouette contour
    silhouette_px, region_px : (N, 2) the two contours (for drawing)
    """

    pose: Pose
    applied: bool
    message: str
    rotation_rad: float = 0.0
    translation_px: FloatArray = field(default_factory=lambda: np.zeros(2))
    inlier_fraction: float = 0.0
    silhouette_px: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    region_px: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))


def resample_contour(polygon: FloatArray, n: int) -> FloatArray:
    """(n, 2) points evenly spaced by arc length along a closed polygon (M, 2)."""
    p = np.asarray(polygon, float)
    if len(p) < 2:
        return p.copy()
    closed = np.vstack([p, p[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.linspace(0, s[-1], n, endpoint=False)
    return np.stack([np.interp(at, s, closed[:, 0]), np.interp(at, s, closed[:, 1])], axis=-1)


def rigid_2d(src: FloatArray, dst: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least-squares rotation (2, 2) and translation (2,) taking points src (N, 2) onto dst (N, 2)."""
    ms, md = src.mean(0), dst.mean(0)
    H = (src - ms).T @ (dst - md)
    ang = np.arctan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1])
    R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    return R, md - R @ ms


def align_contours(src: FloatArray, dst: FloatArray, options: SnapOptions) -> tuple[FloatArray, FloatArray, float]:
    """Robust rigid alignment of contour src onto contour dst: rotation (2, 2), translation (2,), inlier fraction."""
    rng = np.random.default_rng(options.seed)
    tree = cKDTree(dst)
    R, t = np.eye(2), np.zeros(2)
    frac = 0.0
    for _ in range(options.rounds):
        cur = src @ R.T + t
        _, nn = tree.query(cur)
        pairs_dst = dst[nn]
        best, best_in = None, -1
        for _ in range(options.ransac_trials):
            i, j = rng.choice(len(cur), 2, replace=False)
            if np.linalg.norm(cur[i] - cur[j]) < 1e-6:
                continue
            Rh, th = rigid_2d(cur[[i, j]], pairs_dst[[i, j]])
            n_in = int((np.linalg.norm(cur @ Rh.T + th - pairs_dst, axis=1) < options.inlier_px).sum())
            if n_in > best_in:
                best, best_in = (Rh, th), n_in
        if best is None or best_in < 2:
            break
        inl = np.linalg.norm(cur @ best[0].T + best[1] - pairs_dst, axis=1) < options.inlier_px
        Rs, ts = rigid_2d(cur[inl], pairs_dst[inl])
        R, t = Rs @ R, Rs @ t + ts
        frac = float(inl.mean())
        if np.linalg.norm(ts) < 0.1 and abs(np.arctan2(Rs[1, 0], Rs[0, 0])) < 1e-4:
            break
    return R, t, frac


def _segment_distance(px: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """(N, K) distance of pixels (N, 2) to 2D segments a, b (K, 2)."""
    ab = b - a
    t = np.clip(np.einsum("nkd,kd->nk", px[:, None] - a, ab) / np.maximum((ab * ab).sum(-1), 1e-9), 0, 1)
    return np.linalg.norm(px[:, None] - (a + t[..., None] * ab), axis=-1)


def part_region(mask: np.ndarray, samples_px: FloatArray, part_id: np.ndarray, k: int, margin: float
                ) -> tuple[np.ndarray, tuple[int, int]]:
    """The part's share of the person mask in a window around it: a boolean crop and its (x0, y0) offset."""
    h, w = mask.shape
    own = samples_px[part_id == k]
    lo, hi = own.min(0), own.max(0)
    pad = margin * float(np.linalg.norm(hi - lo))
    x0, y0 = (int(max(np.floor(v - pad), 0)) for v in lo)
    x1, y1 = int(min(np.ceil(hi[0] + pad), w - 1)), int(min(np.ceil(hi[1] + pad), h - 1))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0), bool), (x0, y0)
    crop = mask[y0:y1 + 1, x0:x1 + 1] >= 128
    ys, xs = np.nonzero(crop)
    if len(xs) == 0:
        return crop, (x0, y0)
    K = len(PARTS)
    a2, b2, r2 = np.zeros((K, 2)), np.zeros((K, 2)), np.zeros(K)
    for i in range(K):  # each part's 2D axis (principal direction of its samples) and radius
        p = samples_px[part_id == i]
        c = p.mean(0)
        vt = np.linalg.svd(p - c, full_matrices=False)[2]
        d = vt[0]
        proj = (p - c) @ d
        perp = np.abs((p - c) @ np.array([-d[1], d[0]]))
        r2[i] = float(np.percentile(perp, 90))
        a2[i], b2[i] = c + (proj.min() + r2[i]) * d, c + (proj.max() - r2[i]) * d
    pix = np.stack([xs + x0, ys + y0], axis=-1).astype(float)
    dist = _segment_distance(pix, a2, b2) - r2
    mine = dist.argmin(1) == k
    region = np.zeros_like(crop)
    region[ys[mine], xs[mine]] = True
    return region, (x0, y0)


def _largest_contour(region: np.ndarray, offset: tuple[int, int]) -> FloatArray:
    contours, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    c = max(contours, key=cv2.contourArea)
    return c[:, 0, :].astype(float) + np.asarray(offset, float)


def snap_joint(model: BodyModel, pose: Pose, view: View, joint: int, mask: np.ndarray,
               enabled: frozenset[int] | None = None, options: SnapOptions | None = None) -> SnapResult:
    """Snap the body part of handle ``joint`` to the person ``mask`` (h, w) uint8 (0-255) of the frame."""
    options = options or SnapOptions()
    if joint not in SNAP_PART:
        return SnapResult(pose, False, f"{JOINTS[joint]} has no body part to snap")
    enabled = frozenset(HANDLES) | {HEAD_TOP} if enabled is None else enabled | {HEAD_TOP}
    if joint not in enabled:
        return SnapResult(pose, False, f"snapping is disabled for {JOINTS[joint]}")
    k = part_index(SNAP_PART[joint])
    part = PARTS[k]
    P, _ = pose.fk(model)
    pts, pid = sample_surface(P, model.shape.height_m, options.samples_per_part)
    spx = view.project(pts)
    sil = part_silhouette(spx[pid == k])
    region, off = part_region(mask, spx, pid, k, options.margin)
    target = _largest_contour(region, off) if region.size else np.zeros((0, 2))
    if len(sil) < 3 or len(target) < 8:
        return SnapResult(pose, False, f"no mask region found for the {part.name}", silhouette_px=sil)
    src = resample_contour(sil, options.contour_points)
    dst = resample_contour(target, options.contour_points)
    R, t, frac = align_contours(src, dst, options)
    ang = float(np.arctan2(R[1, 0], R[0, 0]))
    ends = view.project(P[[part.a, part.b]])
    moved = ends @ R.T + t
    length = float(np.linalg.norm(ends[1] - ends[0])) + 1e-9
    def result(p: Pose, applied: bool, message: str) -> SnapResult:
        return SnapResult(p, applied, message, ang, t, frac, src, dst)

    if frac < options.min_inlier_fraction:
        return result(pose, False, f"the {part.name} was left where you put it: its outline matches the person's "
                                   f"mask at {frac:.0%} of its points (needs {options.min_inlier_fraction:.0%})")
    shift = float(np.linalg.norm(moved - ends, axis=1).max())
    if shift > options.max_shift * length:
        return result(pose, False, f"the {part.name} was left where you put it: fitting it to the mask would move "
                                   f"it {shift:.0f} px, more than {options.max_shift:.0%} of its length")
    new = pose
    if part.a in HANDLES and part.a in enabled:
        new = drag_joint(model, new, view, part.a, moved[0])
    new = drag_joint(model, new, view, part.b, moved[1])
    return result(new, True, f"{part.name}: {np.degrees(ang):.1f}°, {np.linalg.norm(t):.1f} px, {frac:.0%} inliers")
