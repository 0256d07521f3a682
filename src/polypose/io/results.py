"""Writing triangulated points: JSON (readable anywhere) or NPZ (numpy), chosen by the file suffix.

JSON layout: ``{"skeleton": name, "joints": [...], "frames": [...], "points_3d": T x J x [x, y, z] (m,
world z up, null = missing), "reproj_error_px": T x J, "n_views": T x J}``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from ..geometry.triangulation import TriangulationResult
from ..skeleton import Skeleton
from .atomic import atomic_write, atomic_write_bytes


def _nullable(a: np.ndarray) -> list:
    """Nested lists with NaN as None (JSON null)."""
    out = np.round(a, 6).astype(object)
    out[~np.isfinite(a)] = None
    return out.tolist()


def write_points(path: str | Path, frames: ArrayLike, skeleton: Skeleton, result: TriangulationResult) -> Path:
    """Write (T, J) triangulated points atomically (a temporary file renamed into place)."""
    path = Path(path)
    frames_arr = np.asarray(frames, dtype=np.int64)
    if path.suffix not in (".json", ".npz"):
        raise ValueError(f"output must end in .json or .npz, got {path.name!r}")
    if path.suffix == ".npz":
        return atomic_write(path, lambda f: np.savez_compressed(
            f, frames=frames_arr, joints=np.array(skeleton.joints), points_3d=result.points_3d,
            reproj_error_px=result.reproj_error_px, n_views=result.n_views, status=result.status))
    doc = {
        "skeleton": skeleton.name, "joints": list(skeleton.joints), "frames": frames_arr.tolist(),
        "points_3d": _nullable(result.points_3d), "reproj_error_px": _nullable(result.reproj_error_px),
        "n_views": result.n_views.tolist(), "units": "m, world z up",
    }
    return atomic_write_bytes(path, json.dumps(doc, allow_nan=False).encode())


def read_points(path: str | Path) -> tuple[np.ndarray, list[str], np.ndarray]:
    """Read back what :func:`write_points` wrote: frames (T,), joint names, points (T, J, 3) m."""
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path) as z:
            return z["frames"], [str(j) for j in z["joints"]], z["points_3d"]
    doc = json.loads(path.read_text())
    pts = np.array([[[np.nan if v is None else v for v in p] for p in frame] for frame in doc["points_3d"]], float)
    return np.asarray(doc["frames"]), list(doc["joints"]), pts.reshape(len(doc["frames"]), len(doc["joints"]), 3)
