"""The body's surface: one capsule per body part, sampled into the point clouds the editor projects.

A capsule is a segment between two body points (the 24 joints, 24 = the head top) and a radius. Radii are fractions
of the stature, taken as circumference / 2π of a median adult (the values ``polypose.sim.occlusion`` uses for its
skeleton capsules; the trunk here is two wide capsules instead of side bands). The hand and foot capsules reach past
their joint to the finger and toe tips (``reach``: the segment's end is ``a + reach (b - a)``).

A capsule's projection under a weak-perspective or pinhole camera is convex, so a part's silhouette is the convex
hull of its projected samples (:func:`part_silhouette`), which is what snapping aligns to the person mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..conventions import FloatArray
from .model import JOINTS

HEAD_TOP = 24


@dataclass(frozen=True)
class Part:
    """A capsule from body point ``a`` to ``a + reach (b - a)``, radius ``radius_per_height`` x stature."""

    name: str
    a: int
    b: int
    radius_per_height: float
    reach: float = 1.0


def _j(name: str) -> int:
    return HEAD_TOP if name == "head_top" else JOINTS.index(name)


PARTS: tuple[Part, ...] = (
    Part("abdomen", _j("pelvis"), _j("spine3"), 0.085),
    Part("chest", _j("spine3"), _j("neck"), 0.085),
    Part("head", _j("head"), _j("head_top"), 0.053),
    *(p for side in ("left", "right") for p in (
        Part(f"{side}_upper_arm", _j(f"{side}_shoulder"), _j(f"{side}_elbow"), 0.028),
        Part(f"{side}_forearm", _j(f"{side}_elbow"), _j(f"{side}_wrist"), 0.023),
        Part(f"{side}_hand", _j(f"{side}_wrist"), _j(f"{side}_hand"), 0.018, reach=2.0),
        Part(f"{side}_thigh", _j(f"{side}_hip"), _j(f"{side}_knee"), 0.049),
        Part(f"{side}_shin", _j(f"{side}_knee"), _j(f"{side}_ankle"), 0.034),
        Part(f"{side}_foot", _j(f"{side}_ankle"), _j(f"{side}_foot"), 0.025, reach=1.3),
    )),
)
PART_NAMES = tuple(p.name for p in PARTS)


def part_index(name: str) -> int:
    """Index of a part in :data:`PARTS` by name."""
    if name not in PART_NAMES:
        raise ValueError(f"unknown body part {name!r}; known: {PART_NAMES}")
    return PART_NAMES.index(name)


def part_segments(positions: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Capsule axes of every part: start and end points (..., K, 3) from body points (..., 25, 3)."""
    a = positions[..., [p.a for p in PARTS], :]
    b = positions[..., [p.b for p in PARTS], :]
    reach = np.array([p.reach for p in PARTS])[:, None]
    return a, a + reach * (b - a)


def part_radii(height_m: float) -> FloatArray:
    """(K,) m capsule radius of every part for a person of this stature."""
    return np.array([p.radius_per_height for p in PARTS]) * height_m


def _unit_sphere(n: int) -> FloatArray:
    """(n, 3) points spread evenly on the unit sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5 ** 0.5) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def sample_surface(positions: FloatArray, height_m: float, per_part: int = 64
                   ) -> tuple[FloatArray, np.ndarray]:
    """Points on every part's capsule surface.

    Parameters
    ----------
    positions : (..., 25, 3) m, body points (24 joints + head top, as ``forward_kinematics`` returns)
    per_part : samples per capsule (half on the cylinder, half on the two end caps)

    Returns
    -------
    points : (..., K * per_part, 3) m
    part_id : (K * per_part,) index into :data:`PARTS`
    """
    a, b = part_segments(np.asarray(positions, float))  # (..., K, 3)
    r = part_radii(height_m)[:, None]  # (K, 1)
    axis = b - a
    length = np.linalg.norm(axis, axis=-1, keepdims=True)
    u = axis / np.maximum(length, 1e-9)
    ref = np.where(np.abs(u[..., 2:3]) < 0.9, np.array([0, 0, 1.0]), np.array([1.0, 0, 0]))
    e1 = np.cross(u, ref)
    e1 /= np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(u, e1)
    n_cyl = per_part // 2
    k = np.arange(n_cyl)
    ang = k * 2.399963  # golden angle: rings that do not line up
    along = (k + 0.5) / n_cyl
    ring = np.cos(ang)[:, None] * e1[..., None, :] + np.sin(ang)[:, None] * e2[..., None, :]  # (..., K, n, 3)
    cyl = a[..., None, :] + along[:, None] * axis[..., None, :] + r[:, :, None] * ring
    sph = _unit_sphere(per_part - n_cyl)  # (m, 3): upper half to b's cap, lower to a's (along the local axis)
    frame = np.stack([e1, e2, u], axis=-1)  # (..., K, 3, 3) columns
    d = np.einsum("...kij,mj->...kmi", frame, sph)
    centre = np.where((sph[:, 2] >= 0)[:, None], b[..., None, :], a[..., None, :])
    caps = centre + r[:, :, None] * d
    pts = np.concatenate([cyl, caps], axis=-2)  # (..., K, per_part, 3)
    part_id = np.repeat(np.arange(len(PARTS)), per_part)
    return pts.reshape(*pts.shape[:-3], -1, 3), part_id


def part_silhouette(points_px: FloatArray) -> FloatArray:
    """(M, 2) px convex hull (counter-clockwise polygon) of one part's projected samples (N, 2)."""
    pts = np.asarray(points_px, np.float32)
    pts = pts[np.isfinite(pts).all(-1)]
    if len(pts) < 3:
        return np.zeros((0, 2))
    return np.asarray(cv2.convexHull(pts)[:, 0, :], float)
