"""Appearance of a detected person without any learned model: colour histograms of body parts under the skeleton.

Each part (torso, upper arms, forearms, thighs, shins) is sampled on a strip along its bone (the torso: the
quadrilateral of shoulders and hips), its pixels turned to HSV, and described by a hue x saturation histogram
(dark, unsaturated pixels go to a separate grey-level histogram, where hue means nothing). Parts whose joints are
missing or unconfident are NaN. Two descriptors are compared by the mean Hellinger distance over the parts both
have: 0 = identical colours, 1 = disjoint. Lighting and view change the colours little compared with clothing
differences between people; :func:`describe_people` is the one entry point, so a learned re-ID embedding can
replace it behind the same shapes.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from ..conventions import FloatArray
from ..skeleton import Skeleton

PARTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("torso", ("left_shoulder", "right_shoulder", "right_hip", "left_hip")),
    ("left_upper_arm", ("left_shoulder", "left_elbow")), ("right_upper_arm", ("right_shoulder", "right_elbow")),
    ("left_forearm", ("left_elbow", "left_wrist")), ("right_forearm", ("right_elbow", "right_wrist")),
    ("left_thigh", ("left_hip", "left_knee")), ("right_thigh", ("right_hip", "right_knee")),
    ("left_shin", ("left_knee", "left_ankle")), ("right_shin", ("right_knee", "right_ankle")),
)
HUE_BINS, SAT_BINS, GREY_BINS = 8, 3, 4
N_BINS = HUE_BINS * SAT_BINS + GREY_BINS
_SAMPLES_ALONG, _SAMPLES_ACROSS = 16, 5


def _strip_points(a: FloatArray, b: FloatArray, half_width: float) -> FloatArray:
    """(S, 2) sample points on the strip from a to b, the middle 80% of its length, ``half_width`` each side."""
    d = b - a
    n = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-9)
    s = np.linspace(0.1, 0.9, _SAMPLES_ALONG)[:, None, None]
    w = np.linspace(-half_width, half_width, _SAMPLES_ACROSS)[None, :, None]
    return (a + s * d + w * n).reshape(-1, 2)


def _quad_points(q: FloatArray) -> FloatArray:
    """(S, 2) points on a grid inside the quadrilateral q (4, 2) (bilinear, inset by 15%)."""
    u = np.linspace(0.15, 0.85, _SAMPLES_ACROSS + 2)[:, None, None]
    v = np.linspace(0.15, 0.85, _SAMPLES_ALONG)[None, :, None]
    top = q[0] + u * (q[1] - q[0])
    bottom = q[3] + u * (q[2] - q[3])
    return (top + v * (bottom - top)).reshape(-1, 2)


def _histogram(hsv: NDArray[np.uint8]) -> FloatArray:
    """(N_BINS,) normalised histogram of (S, 3) HSV pixels (OpenCV ranges: H 0-179, S and V 0-255)."""
    h, s, v = hsv[:, 0].astype(float), hsv[:, 1].astype(float), hsv[:, 2].astype(float)
    grey = (s < 40) | (v < 40)
    hist = np.zeros(N_BINS)
    hb = np.minimum((h[~grey] / 180 * HUE_BINS).astype(int), HUE_BINS - 1)
    sb = np.minimum(((s[~grey] - 40) / 216 * SAT_BINS).astype(int), SAT_BINS - 1)
    np.add.at(hist, hb * SAT_BINS + sb, 1.0)
    np.add.at(hist, HUE_BINS * SAT_BINS + np.minimum((v[grey] / 256 * GREY_BINS).astype(int), GREY_BINS - 1), 1.0)
    return hist / max(hist.sum(), 1.0)


def describe_people(rgb: NDArray[np.uint8], keypoints: FloatArray, confidence: FloatArray, skeleton: Skeleton,
                    min_confidence: float = 0.3) -> FloatArray:
    """Part colour histograms of every person in one image.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
    keypoints : (P, J, 2) px
    confidence : (P, J)

    Returns
    -------
    (P, len(PARTS), N_BINS), rows sum to 1; NaN for parts not seen.
    """
    H, W = rgb.shape[:2]
    kp, conf = np.asarray(keypoints, float), np.asarray(confidence, float)
    out = np.full((kp.shape[0], len(PARTS), N_BINS), np.nan)
    idx = [[skeleton.index(n) for n in names] for _, names in PARTS]
    for p in range(kp.shape[0]):
        ok = np.isfinite(kp[p]).all(-1) & (conf[p] >= min_confidence)
        t = idx[0]  # torso height (shoulder to hip, both sides) sets the strip width of the limbs
        scale = float("nan") if not ok[t].all() else float(
            0.5 * (np.linalg.norm(kp[p, t[0]] - kp[p, t[3]]) + np.linalg.norm(kp[p, t[1]] - kp[p, t[2]])))
        for i, joints in enumerate(idx):
            if not ok[joints].all():
                continue
            pts = kp[p, joints]
            if len(joints) == 4:
                samples = _quad_points(pts)
            else:
                width = 0.08 * scale if np.isfinite(scale) else 0.15 * float(np.linalg.norm(pts[1] - pts[0]))
                samples = _strip_points(pts[0], pts[1], width)
            xy = np.round(samples).astype(int)
            inside = (xy[:, 0] >= 0) & (xy[:, 0] < W) & (xy[:, 1] >= 0) & (xy[:, 1] < H)
            if inside.sum() < 0.5 * len(xy):
                continue
            pixels = np.ascontiguousarray(rgb[xy[inside, 1], xy[inside, 0]][:, None, :])  # only the samples
            out[p, i] = _histogram(np.asarray(cv2.cvtColor(pixels, cv2.COLOR_RGB2HSV), np.uint8)[:, 0])
    return out


def appearance_distance(a: FloatArray, b: FloatArray) -> FloatArray:
    """Mean Hellinger distance over shared parts between descriptors a (..., parts, bins) and b (same shape).

    NaN where the two share no part.
    """
    bc = np.sqrt(np.clip(a, 0, None) * np.clip(b, 0, None)).sum(-1)  # Bhattacharyya coefficient per part
    d = np.sqrt(np.clip(1.0 - bc, 0.0, 1.0))
    n = np.isfinite(d).sum(-1)
    return np.where(n > 0, np.nansum(d, -1) / np.maximum(n, 1), np.nan)
