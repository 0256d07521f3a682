"""Frames, units and array shapes used everywhere in polypose: the single source of truth.

CONVENTIONS.md at the repository root says the same in prose; ``tests/test_conventions.py`` pins it.

Units
    metres, pixels, radians, seconds. Readers convert at the edge (Panoptic is cm, VoxelPose files mm).
Camera frame
    OpenCV: x right, y down, z forward (optical axis). ``x_cam = R_cam_from_world @ X_world + t_cam_from_world``.
Pixels
    (0, 0) is the centre of the top-left pixel; the image spans [-0.5, w - 0.5] x [-0.5, h - 0.5].
World frame
    z up, metres (Pose2Sim/Qualisys style). Dataset loaders rotate their worlds into it.
Arrays
    Leading batch dimensions first. 2D keypoints ``(..., J, 2)`` px with confidence ``(..., J)`` in [0, 1];
    3D poses ``(T, P, J, 3)`` m. A missing joint is NaN (confidence 0).
Rotations
    ``scipy.spatial.transform.Rotation`` at the API edge; 3x3 matrices or rotation vectors inside.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Unit vector pointing up in the polypose world frame.
WORLD_UP = np.array([0.0, 0.0, 1.0])
#: Optical axis of a camera in its own frame (OpenCV: z forward).
CAMERA_FORWARD = np.array([0.0, 0.0, 1.0])
#: Image right / down in the camera frame.
CAMERA_RIGHT = np.array([1.0, 0.0, 0.0])
CAMERA_DOWN = np.array([0.0, 1.0, 0.0])

#: Multiply to convert these units to metres.
METRES_PER = {"m": 1.0, "cm": 0.01, "mm": 0.001}

#: Panoptic's world (y down, cm) to polypose's (z up): X_zup = PANOPTIC_TO_ZUP @ X_panoptic.
#: Same axes as VoxelPose uses for the Panoptic data (x, z, -y of Panoptic's world).
PANOPTIC_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

FloatArray = NDArray[np.float64]


def check_shape(name: str, array: ArrayLike, expected: Sequence[int | str | None]) -> FloatArray:
    """Return ``array`` as float64 after checking its trailing dimensions.

    Parameters
    ----------
    name : str
        Argument name used in the error message.
    array : array_like
        The value to check.
    expected : sequence of int, str or None
        Trailing shape. An int must match exactly; a str names a dimension that must agree wherever the
        same name appears; None matches anything. A leading ``"..."`` allows any number of
        batch dims.

    Raises
    ------
    ValueError
        With the expected and the actual shape.
    """
    arr = np.asarray(array, dtype=np.float64)
    spec = list(expected)
    batch = bool(spec) and spec[0] == "..."
    if batch:
        spec = spec[1:]
    shape_ok = arr.ndim >= len(spec) if batch else arr.ndim == len(spec)
    named: dict[str, int] = {}
    if shape_ok:
        tail = arr.shape[arr.ndim - len(spec):]
        for want, got in zip(spec, tail, strict=True):
            fixed_bad = isinstance(want, int) and want != got
            named_bad = isinstance(want, str) and named.setdefault(want, got) != got
            if fixed_bad or named_bad:
                shape_ok = False
    if not shape_ok:
        want_txt = "(" + ", ".join("*" if w is None else str(w) for w in expected) + ")"
        raise ValueError(f"{name}: expected shape {want_txt}, got {arr.shape}")
    return arr


def check_rotation_matrix(name: str, R: ArrayLike, atol: float = 1e-6) -> FloatArray:
    """Return ``R`` (..., 3, 3) as float64 after checking it is a proper rotation (orthonormal, det +1).

    Raises
    ------
    ValueError
        Quoting the determinant and the orthonormality error found.
    """
    mat = check_shape(name, R, ("...", 3, 3))
    if not np.all(np.isfinite(mat)):
        raise ValueError(f"{name}: rotation has non-finite entries")
    ortho_err = float(np.max(np.abs(mat @ np.swapaxes(mat, -1, -2) - np.eye(3)), initial=0.0))
    det = np.linalg.det(mat)
    if ortho_err > atol or np.any(np.abs(det - 1.0) > atol):
        raise ValueError(
            f"{name}: not a rotation matrix (max |R R^T - I| = {ortho_err:.3g}, "
            f"det = {np.ravel(det)[0]:.6g}; expected orthonormal with det +1)"
        )
    return mat


def missing_mask(points: ArrayLike, confidence: ArrayLike | None = None) -> NDArray[np.bool_]:
    """Missing-joint rule: a joint is missing when any coordinate is NaN or its confidence is <= 0.

    Parameters
    ----------
    points : (..., J, D)
        Coordinates, NaN = missing.
    confidence : (..., J), optional
        Confidences in [0, 1].

    Returns
    -------
    (..., J) bool, True where the joint is missing.
    """
    pts = np.asarray(points, dtype=np.float64)
    missing = ~np.all(np.isfinite(pts), axis=-1)
    if confidence is not None:
        conf = np.asarray(confidence, dtype=np.float64)
        missing = missing | ~(conf > 0)
    return missing
