"""Pinhole cameras with OpenCV distortion, rigs of them, and iPose's weak-perspective camera.

Calling convention (see conventions.py): ``x_cam = R_cam_from_world @ X_world + t_cam_from_world``, then
``x_px = K @ distort(x_cam / z_cam)``; distortion is OpenCV's (k1, k2, p1, p2, k3).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .conventions import FloatArray, check_rotation_matrix, check_shape

_UNDISTORT_ITERATIONS = 20
#: Calibration files store rotations to 6-8 digits (Shelf's are orthonormal to ~1e-6); a matrix within this
#: of orthonormal is kept exactly as stored, so projections match the file; anything worse is rejected.
ROTATION_TOLERANCE = 1e-4


def _frozen(a: FloatArray) -> FloatArray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def distort_normalized(xy: ArrayLike, dist: ArrayLike) -> FloatArray:
    """Apply OpenCV distortion to normalized image coordinates.

    Parameters
    ----------
    xy : (..., 2)
        Undistorted normalized coordinates (x_cam / z_cam, y_cam / z_cam).
    dist : (5,)
        k1, k2, p1, p2, k3.

    Returns
    -------
    (..., 2) distorted normalized coordinates.
    """
    xy = check_shape("xy", xy, ("...", 2))
    k1, k2, p1, p2, k3 = check_shape("dist", dist, (5,))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def distortion_jacobian(xy: ArrayLike, dist: ArrayLike) -> FloatArray:
    """(..., 2, 2) the derivatives of :func:`distort_normalized` at ``xy`` (..., 2): d(xd, yd) / d(x, y)."""
    xy = check_shape("xy", xy, ("...", 2))
    j_xx, j_xy, j_yy = _distortion_jacobian(xy[..., 0], xy[..., 1], tuple(check_shape("dist", dist, (5,))))
    return np.stack([np.stack([j_xx, j_xy], -1), np.stack([j_xy, j_yy], -1)], -2)


def _distortion_jacobian(x: FloatArray, y: FloatArray, dist: tuple[float, ...]
                         ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The derivatives d xd/dx, d xd/dy (= d yd/dx: symmetric) and d yd/dy of OpenCV's 5-parameter model."""
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    g = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
    j_xx = radial + 2.0 * g * x * x + 2.0 * p1 * y + 6.0 * p2 * x
    j_xy = 2.0 * g * x * y + 2.0 * p1 * x + 2.0 * p2 * y
    j_yy = radial + 2.0 * g * y * y + 6.0 * p1 * y + 2.0 * p2 * x
    return j_xx, j_xy, j_yy


def undistort_normalized(xy_distorted: ArrayLike, dist: ArrayLike) -> FloatArray:
    """Invert :func:`distort_normalized` by Newton's method (analytic 2x2 Jacobian).

    Converges to ~1e-15 within a few iterations for the distortions of real lenses; points where the
    distortion model is not invertible (far outside the calibrated field of view) may come back NaN.

    Parameters
    ----------
    xy_distorted : (..., 2)
        Distorted normalized coordinates.
    dist : (5,)
        k1, k2, p1, p2, k3.

    Returns
    -------
    (..., 2) undistorted normalized coordinates.
    """
    target = check_shape("xy_distorted", xy_distorted, ("...", 2))
    k1, k2, p1, p2, k3 = check_shape("dist", dist, (5,))
    if k1 == k2 == p1 == p2 == k3 == 0.0:
        return target.copy()
    x, y = target[..., 0].copy(), target[..., 1].copy()
    for _ in range(_UNDISTORT_ITERATIONS):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - target[..., 0]
        fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - target[..., 1]
        j_xx, j_xy, j_yy = _distortion_jacobian(x, y, (k1, k2, p1, p2, k3))
        det = j_xx * j_yy - j_xy * j_xy
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = (j_yy * fx - j_xy * fy) / det
            dy = (j_xx * fy - j_xy * fx) / det
        x, y = x - dx, y - dy
        step = np.abs(dx) + np.abs(dy)
        if not np.any(step > 1e-15):
            break
    out = np.stack([x, y], axis=-1)
    residual = distort_normalized(out, (k1, k2, p1, p2, k3)) - target
    out[np.linalg.norm(residual, axis=-1) > 1e-9] = np.nan
    return out


def look_at(center_world: ArrayLike, target_world: ArrayLike, up_world: ArrayLike = (0.0, 0.0, 1.0)) -> FloatArray:
    """Rotation ``R_cam_from_world`` (3, 3) of a camera at ``center_world`` looking at ``target_world``.

    The image's up direction (-y_cam) is the projection of ``up_world``; raises ValueError when the
    viewing direction is parallel to it.
    """
    z = check_shape("target_world", target_world, (3,)) - check_shape("center_world", center_world, (3,))
    z = z / np.linalg.norm(z)
    up = check_shape("up_world", up_world, (3,))
    y = -up + np.dot(up, z) * z
    if np.linalg.norm(y) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up_world; pick another up vector")
    y = y / np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z])


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated pinhole camera with OpenCV distortion.

    Attributes
    ----------
    name : str
        Unique within a rig (e.g. "cam01", "00_03").
    K : (3, 3)
        Intrinsic matrix, px.
    dist : (5,)
        Distortion k1, k2, p1, p2, k3 (OpenCV order); zeros for an ideal lens.
    R_cam_from_world : (3, 3)
        Rotation of ``x_cam = R X_world + t``.
    t_cam_from_world : (3,)
        Translation of the same map, metres.
    image_size : (width, height)
        Pixels.
    """

    name: str
    K: FloatArray
    dist: FloatArray
    R_cam_from_world: FloatArray
    t_cam_from_world: FloatArray
    image_size: tuple[int, int]

    def __post_init__(self) -> None:
        K = check_shape("K", self.K, (3, 3))
        if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
            raise ValueError(f"camera {self.name!r}: K must have fx, fy > 0 and last row (0, 0, 1), got {K.tolist()}")
        dist = np.zeros(5) if self.dist is None else np.asarray(self.dist, dtype=np.float64).ravel()
        if dist.size < 5:  # k1 k2 p1 p2 given without k3, or k1 k2 only
            dist = np.concatenate([dist, np.zeros(5 - dist.size)])
        check_shape("dist", dist, (5,))
        R = check_rotation_matrix("R_cam_from_world", self.R_cam_from_world, atol=ROTATION_TOLERANCE)
        t = check_shape("t_cam_from_world", np.ravel(self.t_cam_from_world), (3,))
        w, h = (int(v) for v in self.image_size)
        if w <= 0 or h <= 0 or not np.all(np.isfinite(t)) or not np.all(np.isfinite(dist)):
            raise ValueError(f"camera {self.name!r}: need finite t, dist and a positive image size, got {w}x{h}")
        for attr, value in (("K", K), ("dist", dist), ("R_cam_from_world", R), ("t_cam_from_world", t)):
            object.__setattr__(self, attr, _frozen(value))
        object.__setattr__(self, "image_size", (w, h))

    # --- geometry -------------------------------------------------------------------------------------
    @property
    def center_world(self) -> FloatArray:
        """Camera centre in the world frame, (3,) m: ``-R^T t``."""
        return -self.R_cam_from_world.T @ self.t_cam_from_world

    @property
    def optical_axis_world(self) -> FloatArray:
        """Unit viewing direction of the optical axis in the world frame, (3,)."""
        return self.R_cam_from_world[2].copy()

    @property
    def projection_matrix(self) -> FloatArray:
        """``P = K [R | t]``, (3, 4): maps homogeneous world points to undistorted pixels."""
        return self.K @ np.hstack([self.R_cam_from_world, self.t_cam_from_world[:, None]])

    @property
    def has_distortion(self) -> bool:
        """True when any distortion coefficient is non-zero."""
        return bool(np.any(self.dist != 0))

    def world_to_cam(self, X_world: ArrayLike) -> FloatArray:
        """Map points (..., 3) m from the world frame to the camera frame."""
        X = check_shape("X_world", X_world, ("...", 3))
        return X @ self.R_cam_from_world.T + self.t_cam_from_world

    def project(self, X_world: ArrayLike, distort: bool = True) -> FloatArray:
        """Project world points to pixels.

        Parameters
        ----------
        X_world : (..., 3) m
            NaN propagates.
        distort : bool
            Apply the lens distortion (True) or return ideal pinhole pixels.

        Returns
        -------
        (..., 2) px. Points on or behind the camera plane (z_cam <= 0) are NaN.
        """
        x_cam = self.world_to_cam(X_world)
        z = x_cam[..., 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = np.where(z > 0, x_cam[..., :2] / z, np.nan)
        if distort and self.has_distortion:
            xy = distort_normalized(xy, self.dist)
        return self.normalized_to_pixels(xy)

    def normalized_to_pixels(self, xy: ArrayLike) -> FloatArray:
        """Apply K to normalized coordinates (..., 2) → px (..., 2)."""
        xy = check_shape("xy", xy, ("...", 2))
        K = self.K
        return np.stack([K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2], K[1, 1] * xy[..., 1] + K[1, 2]], -1)

    def pixels_to_normalized(self, px: ArrayLike) -> FloatArray:
        """Apply K^-1 to pixels (..., 2) → normalized coordinates (..., 2) (no undistortion)."""
        px = check_shape("px", px, ("...", 2))
        K = self.K
        y = (px[..., 1] - K[1, 2]) / K[1, 1]
        x = (px[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x, y], axis=-1)

    def undistort_points(self, px: ArrayLike) -> FloatArray:
        """Remove lens distortion from pixels (..., 2): returns the ideal pinhole pixels (same K)."""
        px = check_shape("px", px, ("...", 2))
        if not self.has_distortion:
            return px.copy()
        return self.normalized_to_pixels(undistort_normalized(self.pixels_to_normalized(px), self.dist))

    def rays_world(self, px: ArrayLike) -> FloatArray:
        """Unit viewing directions (..., 3) in the world frame of the (distorted) pixels (..., 2)."""
        xy = undistort_normalized(self.pixels_to_normalized(px), self.dist)
        d_cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        d_world = d_cam @ self.R_cam_from_world
        return d_world / np.linalg.norm(d_world, axis=-1, keepdims=True)

    def in_image(self, px: ArrayLike) -> NDArray[np.bool_]:
        """True where pixels (..., 2) fall inside the image ([-0.5, w - 0.5] x [-0.5, h - 0.5])."""
        px = check_shape("px", px, ("...", 2))
        w, h = self.image_size
        with np.errstate(invalid="ignore"):
            return (px[..., 0] >= -0.5) & (px[..., 0] <= w - 0.5) & (px[..., 1] >= -0.5) & (px[..., 1] <= h - 0.5)

    def with_name(self, name: str) -> Camera:
        """The same camera under another name."""
        return replace(self, name=name)


@dataclass(frozen=True, eq=False)
class Rig:
    """An ordered set of cameras sharing one world frame. Index by position or by name."""

    cameras: tuple[Camera, ...]
    _index: dict[str, int] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if not cams:
            raise ValueError("a Rig needs at least one camera")
        names = [c.name for c in cams]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"camera names must be unique in a rig, repeated: {dupes}")
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            if key not in self._index:
                raise KeyError(f"no camera named {key!r}; the rig has {self.names}")
            return self.cameras[self._index[key]]
        return self.cameras[key]

    @property
    def names(self) -> list[str]:
        """Camera names in rig order."""
        return [c.name for c in self.cameras]

    def index(self, name: str) -> int:
        """Position of the camera called ``name``."""
        return self._index[name]

    def subset(self, keys: Sequence[int | str]) -> Rig:
        """A rig of the chosen cameras, in the order given."""
        return Rig(tuple(self[k] for k in keys))

    @property
    def projection_matrices(self) -> FloatArray:
        """(C, 3, 4) ``K [R | t]`` of every camera."""
        return np.stack([c.projection_matrix for c in self.cameras])

    @property
    def centers_world(self) -> FloatArray:
        """(C, 3) camera centres, m."""
        return np.stack([c.center_world for c in self.cameras])

    def project(self, X_world: ArrayLike, distort: bool = True) -> FloatArray:
        """Project world points (..., 3) into every camera → (C, ..., 2) px."""
        return np.stack([c.project(X_world, distort=distort) for c in self.cameras])

    def undistort_points(self, px: ArrayLike) -> FloatArray:
        """Undistort (C, ..., 2) px, camera c's points with camera c's lens."""
        px = check_shape("px", px, ("...", 2))
        if px.shape[0] != len(self):
            raise ValueError(f"px: expected leading dim {len(self)} (cameras), got shape {px.shape}")
        return np.stack([c.undistort_points(p) for c, p in zip(self.cameras, px, strict=True)])



def weak_perspective(xy: ArrayLike, t: ArrayLike, s: ArrayLike, image_width: float) -> FloatArray:
    """IPose's weak-perspective projection ``((xy + t) s + 1) w / 2`` (Eq. 1-2), broadcast over any leading axes.

    The one definition: :class:`WeakPerspectiveCamera` uses it for one camera, the propagation (``edit.propagate``)
    for a camera per frame and sample.
    """
    xy_, t_, s_ = (np.asarray(a, dtype=np.float64) for a in (xy, t, s))
    return ((xy_ + t_) * s_ + 1.0) * (image_width / 2.0)


@dataclass(frozen=True)
class WeakPerspectiveCamera:
    """iPose's weak-perspective camera: ``x = ((X + t_x) s_x + 1) w / 2`` and likewise for y.

    Both axes use the frame width ``w`` (the model lives in a square frame of side w whose top-left is the
    image's, as in the paper §5.1, Eq. 1-2).

    Attributes
    ----------
    t : (2,)
        Translation (t_x, t_y) in model units.
    s : (2,)
        Scale (s_x, s_y).
    image_width : int
        w, px.
    """

    t: tuple[float, float]
    s: tuple[float, float]
    image_width: int

    def project(self, X: ArrayLike) -> FloatArray:
        """Project model points (..., 3) (z ignored) to pixels (..., 2)."""
        X = check_shape("X", X, ("...", 3))
        return weak_perspective(X[..., :2], np.asarray(self.t, dtype=np.float64), np.asarray(self.s, dtype=np.float64),
                                self.image_width)

    def unproject_xy(self, px: ArrayLike) -> FloatArray:
        """Model (X, Y) (..., 2) that project to the pixels (..., 2)."""
        px = check_shape("px", px, ("...", 2))
        return (px * (2.0 / self.image_width) - 1.0) / np.asarray(self.s) - np.asarray(self.t)
