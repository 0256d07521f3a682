"""Which joints each camera sees: inside the image, in front of the camera, not hidden behind a body.

Each person is a set of capsules along the bones (``BODY_CAPSULES``: limbs, the two sides of the trunk, the
shoulder and hip girdles, the head), radii proportional to the person's stature. The radii are segment
circumferences / 2π of a median adult (ANSUR II-like proportions for a 1.70 m stature: upper arm 0.30 m, forearm
0.25 m, thigh 0.52 m, calf 0.36 m, head 0.57 m; the trunk as two 0.11 m capsules along its sides, which gives a
0.22 m chest depth). A joint is hidden when the segment from the camera centre to the joint passes through a
capsule that does not contain the joint itself (every joint lies inside its own limbs' capsules).

The test is exact for capsules (segment–segment distance against the radius), vectorised over cameras, people
and joints in one compiled kernel, with a bounding-sphere cull per person.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numba
import numpy as np
from numpy.typing import NDArray

from ..camera import Rig
from ..conventions import FloatArray
from ..skeleton import Skeleton

#: (joint a, joint b, radius / stature). Alternatives for the head: the first pair the skeleton has.
BODY_CAPSULES: tuple[tuple[str, str, float], ...] = (
    ("left_shoulder", "left_elbow", 0.028), ("left_elbow", "left_wrist", 0.023),
    ("right_shoulder", "right_elbow", 0.028), ("right_elbow", "right_wrist", 0.023),
    ("left_hip", "left_knee", 0.049), ("left_knee", "left_ankle", 0.034),
    ("right_hip", "right_knee", 0.049), ("right_knee", "right_ankle", 0.034),
    ("left_shoulder", "left_hip", 0.065), ("right_shoulder", "right_hip", 0.065),
    ("left_shoulder", "right_shoulder", 0.05), ("left_hip", "right_hip", 0.06),
)
#: Fast-math without "nnan"/"ninf": NaN marks missing joints, and fast-math would fold the isfinite tests away.
_FLAGS = {"contract", "arcp", "nsz"}
_HEADS = (("head_bottom", "head_top", 0.053), ("neck", "nose", 0.053), ("left_ear", "right_ear", 0.053))


class Visibility(IntEnum):
    """Why a camera does or does not see a joint (the first reason that applies, in this order)."""

    VISIBLE = 0
    BEHIND = 1  # behind the camera (or closer than 0.1 m)
    OUTSIDE = 2  # projects outside the image
    OCCLUDED = 3  # hidden by another person
    SELF_OCCLUDED = 4  # hidden by the person's own body
    MISSING = 5  # the joint has no position


@dataclass(frozen=True)
class CapsuleModel:
    """Capsules of a skeleton: joint index pairs and radius / stature."""

    pairs: NDArray[np.intp]  # (B, 2)
    radius_per_height: FloatArray  # (B,)

    @classmethod
    def for_skeleton(cls, skeleton: Skeleton) -> CapsuleModel:
        """The capsules whose joints the skeleton has (one head capsule)."""
        spec = [c for c in BODY_CAPSULES if c[0] in skeleton and c[1] in skeleton]
        spec += [h for h in _HEADS if h[0] in skeleton and h[1] in skeleton][:1]
        if not spec:
            raise ValueError(f"{skeleton.name} has none of the joints the body capsules need")
        pairs = np.array([[skeleton.index(a), skeleton.index(b)] for a, b, _ in spec], dtype=np.intp)
        return cls(pairs, np.array([r for _, _, r in spec]))


def stature(points: FloatArray, floor_z_m: float = 0.0) -> FloatArray:
    """(..., P) m: highest joint above the floor, a stature proxy for the capsule radii (≥ 1 m)."""
    with np.errstate(invalid="ignore"):
        top = np.nanmax(np.where(np.isfinite(points[..., 2]), points[..., 2], -np.inf), axis=-1)
    return np.clip(top - floor_z_m, 1.0, 2.3)


def joint_visibility(rig: Rig, points: FloatArray, skeleton: Skeleton, heights_m: FloatArray | None = None,
                     model: CapsuleModel | None = None) -> tuple[NDArray[np.int8], FloatArray]:
    """Visibility of every joint of every person in every camera, and the projections.

    Parameters
    ----------
    rig : Rig
        C cameras (projection with their distortion).
    points : (..., P, J, 3) m
        People (world z up), NaN = missing joint or absent person. Leading dims (e.g. frames) are batched.
    skeleton : Skeleton
    heights_m : (..., P) m, optional
        Statures for the capsule radii (default: ``stature(points)``).

    Returns
    -------
    visibility : (C, ..., P, J) int8
        ``Visibility`` codes.
    pixels : (C, ..., P, J, 2) px
        Projections (distorted), NaN where missing or behind.
    """
    model = model or CapsuleModel.for_skeleton(skeleton)
    X = np.asarray(points, float)
    batch = X.shape[:-3]
    P, J = X.shape[-3:-1]
    flat = X.reshape(-1, P, J, 3)
    h = stature(flat) if heights_m is None else \
        np.broadcast_to(np.asarray(heights_m, float), batch + (P,)).reshape(-1, P)
    arr = _rig_arrays(rig)
    vis = np.empty((len(rig), flat.shape[0], P, J), np.int8)
    px = np.empty((len(rig), flat.shape[0], P, J, 2))
    _visibility_kernel(*arr, flat, h, model.pairs, model.radius_per_height, vis, px)  # type: ignore[call-arg, arg-type]
    return vis.reshape((len(rig),) + batch + (P, J)), px.reshape((len(rig),) + batch + (P, J, 2))


def _rig_arrays(rig: Rig) -> tuple[FloatArray, ...]:
    K = np.stack([c.K for c in rig])
    R = np.stack([c.R_cam_from_world for c in rig])
    t = np.stack([c.t_cam_from_world for c in rig])
    dist = np.stack([c.dist for c in rig])
    size = np.array([c.image_size for c in rig], float)
    return K, R, t, dist, size


@numba.njit(cache=True, fastmath=_FLAGS, boundscheck=False, inline="always")
def _segment_distance_sq(d1x: float, d1y: float, d1z: float, rx: float, ry: float, rz: float,
                         d2x: float, d2y: float, d2z: float) -> float:
    """Squared distance between the segments s d1 (s in [0, 1], from the camera) and q0 + t d2, with r = -q0.

    Ericson, Real-Time Collision Detection §5.1.9.
    """
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    c = d1x * rx + d1y * ry + d1z * rz
    b = d1x * d2x + d1y * d2y + d1z * d2z
    denom = a * e - b * b
    s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 1e-12 else 0.0
    t = (b * s + f) / e if e > 1e-12 else 0.0
    if t < 0.0:
        t = 0.0
        s = min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t = 1.0
        s = min(max((b - c) / a, 0.0), 1.0)
    dx = rx + s * d1x - t * d2x
    dy = ry + s * d1y - t * d2y
    dz = rz + s * d1z - t * d2z
    return dx * dx + dy * dy + dz * dz


@numba.njit(cache=True, fastmath=_FLAGS, boundscheck=False, inline="always")
def _point_segment_distance_sq(wx: float, wy: float, wz: float, dx: float, dy: float, dz: float) -> float:
    """Squared distance of the point q0 + w from the segment q0 + t d, t in [0, 1]."""
    e = dx * dx + dy * dy + dz * dz
    t = min(max((wx * dx + wy * dy + wz * dz) / e, 0.0), 1.0) if e > 1e-12 else 0.0
    ex, ey, ez = wx - t * dx, wy - t * dy, wz - t * dz
    return ex * ex + ey * ey + ez * ez


@numba.njit(cache=True, boundscheck=False)
def _project(K: FloatArray, R: FloatArray, t: FloatArray, dist: FloatArray, X: FloatArray,
             out: FloatArray) -> float:
    """Distorted pixel of X (3,) into ``out`` (2,); returns the depth z_cam."""
    xc0 = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + t[0]
    xc1 = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + t[1]
    z = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + t[2]
    if z <= 1e-9:
        return z
    x, y = xc0 / z, xc1 / z
    r2 = x * x + y * y
    radial = 1.0 + dist[0] * r2 + dist[1] * r2 * r2 + dist[4] * r2 * r2 * r2
    xd = x * radial + 2 * dist[2] * x * y + dist[3] * (r2 + 2 * x * x)
    yd = y * radial + dist[2] * (r2 + 2 * y * y) + 2 * dist[3] * x * y
    out[0] = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    out[1] = K[1, 1] * yd + K[1, 2]
    return z


@numba.njit(cache=True, parallel=True, boundscheck=False)
def _visibility_kernel(K: FloatArray, R: FloatArray, t: FloatArray, dist: FloatArray, size: FloatArray,
                       X: FloatArray, heights: FloatArray, pairs: NDArray[np.intp], radius_per_height: FloatArray,
                       vis: NDArray[np.int8], px: FloatArray) -> None:
    C = K.shape[0]
    F, P, J = X.shape[0], X.shape[1], X.shape[2]
    centre, bound = _bounding_spheres(X, heights, radius_per_height.max())
    rmax = radius_per_height.max()
    for cf in numba.prange(C * F):
        c, f = cf // F, cf % F
        o = -R[c].T @ t[c]
        # per person: image box of its joints grown by its thickest capsule at its nearest depth (px); a person
        # with a joint behind the camera gets no box (always tested)
        box = np.empty((P, 4))
        zmin = np.full(P, np.inf)
        boxed = np.ones(P, np.bool_)
        box[:, 0], box[:, 1], box[:, 2], box[:, 3] = np.inf, -np.inf, np.inf, -np.inf
        for p in range(P):
            for j in range(J):
                x = X[f, p, j]
                px[c, f, p, j, 0] = np.nan
                px[c, f, p, j, 1] = np.nan
                if not np.isfinite(x[0]):
                    vis[c, f, p, j] = 5
                    continue
                z = _project(K[c], R[c], t[c], dist[c], x, px[c, f, p, j])
                if z < 0.1:
                    vis[c, f, p, j] = 1
                    px[c, f, p, j, 0] = np.nan
                    px[c, f, p, j, 1] = np.nan
                    boxed[p] = False
                    continue
                u, v = px[c, f, p, j, 0], px[c, f, p, j, 1]
                box[p, 0], box[p, 1] = min(box[p, 0], u), max(box[p, 1], u)
                box[p, 2], box[p, 3] = min(box[p, 2], v), max(box[p, 3], v)
                zmin[p] = min(zmin[p], z)
                inside = -0.5 <= u <= size[c, 0] - 0.5 and -0.5 <= v <= size[c, 1] - 0.5
                vis[c, f, p, j] = 0 if inside else 2
        grow = np.empty(P)
        for p in range(P):
            grow[p] = rmax * heights[f, p] * max(K[c, 0, 0], K[c, 1, 1]) / max(zmin[p], 0.1) + 2.0
        for p in range(P):
            for j in range(J):
                if vis[c, f, p, j] != 0:
                    continue
                x = X[f, p, j]
                vis[c, f, p, j] = _hidden(o[0], o[1], o[2], x[0], x[1], x[2], px[c, f, p, j, 0], px[c, f, p, j, 1],
                                          X[f], centre[f], bound[f], heights[f], pairs, radius_per_height, p, box,
                                          grow, boxed)


@numba.njit(cache=True, boundscheck=False)
def _bounding_spheres(X: FloatArray, heights: FloatArray, max_radius_per_height: float
                      ) -> tuple[FloatArray, FloatArray]:
    """(F, P, 3) centres and (F, P) radii (-1 for an absent person) of spheres holding each person's capsules."""
    F, P, J = X.shape[0], X.shape[1], X.shape[2]
    centre = np.zeros((F, P, 3))
    bound = np.full((F, P), -1.0)
    for f in range(F):
        for p in range(P):
            n = 0
            for j in range(J):
                if np.isfinite(X[f, p, j, 0]):
                    centre[f, p] += X[f, p, j]
                    n += 1
            if n == 0:
                continue
            centre[f, p] /= n
            rmax = 0.0
            for j in range(J):
                if np.isfinite(X[f, p, j, 0]):
                    rmax = max(rmax, np.sqrt(((X[f, p, j] - centre[f, p]) ** 2).sum()))
            bound[f, p] = rmax + max_radius_per_height * heights[f, p]
    return centre, bound


@numba.njit(cache=True, fastmath=_FLAGS, boundscheck=False)
def _hidden(ox: float, oy: float, oz: float, xx: float, xy: float, xz: float, u: float, v: float, Xf: FloatArray,
            centre: FloatArray, bound: FloatArray, heights: FloatArray, pairs: NDArray[np.intp],
            radius_per_height: FloatArray, p: int, box: FloatArray, grow: FloatArray, boxed: NDArray[np.bool_]) -> int:
    """Visibility code of joint x (pixel u, v) of person p seen from camera centre o."""
    dx, dy, dz = xx - ox, xy - oy, xz - oz
    length_sq = dx * dx + dy * dy + dz * dz
    own = 0
    for q in range(Xf.shape[0]):
        if bound[q] < 0:
            continue
        if q != p and boxed[q] and (u < box[q, 0] - grow[q] or u > box[q, 1] + grow[q] or v < box[q, 2] - grow[q]
                                    or v > box[q, 3] + grow[q]):
            continue  # cull: the joint is outside the other person's image box
        cx, cy, cz = centre[q, 0] - ox, centre[q, 1] - oy, centre[q, 2] - oz
        s = min(max((cx * dx + cy * dy + cz * dz) / length_sq, 0.0), 1.0)  # cull: ray far from the person
        ex, ey, ez = s * dx - cx, s * dy - cy, s * dz - cz
        if ex * ex + ey * ey + ez * ez > bound[q] * bound[q]:
            continue
        for b in range(pairs.shape[0]):
            ia, ib = pairs[b, 0], pairs[b, 1]
            ax, ay, az = Xf[q, ia, 0], Xf[q, ia, 1], Xf[q, ia, 2]
            d2x, d2y, d2z = Xf[q, ib, 0] - ax, Xf[q, ib, 1] - ay, Xf[q, ib, 2] - az
            if not (np.isfinite(ax) and np.isfinite(d2x)):
                continue
            r = radius_per_height[b] * heights[q]
            if q == p and _point_segment_distance_sq(xx - ax, xy - ay, xz - az, d2x, d2y, d2z) <= r * r:
                continue  # the joint's own limb
            if _segment_distance_sq(dx, dy, dz, ox - ax, oy - ay, oz - az, d2x, d2y, d2z) < r * r:
                if q != p:
                    return 3
                own = 4
    return own
