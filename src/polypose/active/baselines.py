"""The paper's baselines (§4 "Baselines"), with the same detections, matching, triangulation and fusion.

- ``RandomSelector``: a random camera never visited in this active-view.
- ``MaxAzimSelector``: relative to the active-view's initial camera, the azimuths 90°, 180°, 270°, then 45°, 135°,
  225°, 315° (so the first four views are 90° apart and the next four too, offset by 45°), each at a random
  elevation within the rig's; then random cameras; always a camera not visited yet.
- ``OracleSelector``: the camera whose addition lowers the fused 3D error the most, computed with the ground truth
  over every candidate (slow by design, a gold standard).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from .env import ActiveView, fuse, triangulate_view
from .episode import Truth

MAX_AZIM_OFFSETS_DEG = (90.0, 180.0, 270.0, 45.0, 135.0, 225.0, 315.0)


def _unvisited(view: ActiveView) -> list[int]:
    return [c for c in range(view.episode.n_cameras) if c not in view.path]


class RandomSelector:
    """Random cameras, never the same twice in an active-view."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def next_camera(self, view: ActiveView) -> int:
        """A random unvisited camera."""
        return int(self.rng.choice(_unvisited(view)))


class MaxAzimSelector:
    """Wide azimuth coverage without knowing how many cameras will be used."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def next_camera(self, view: ActiveView) -> int:
        """The unvisited camera nearest to the next Max-Azim direction (random after the seventh)."""
        k = view.steps - 1  # directions already used after the initial camera
        free = _unvisited(view)
        if k >= len(MAX_AZIM_OFFSETS_DEG):
            return int(self.rng.choice(free))
        g = view.episode.geometry
        first = view.path[0]
        az = g.azimuth[first] + np.deg2rad(MAX_AZIM_OFFSETS_DEG[k])
        el = self.rng.uniform(g.elevation.min(), g.elevation.max())
        cos = np.sin(el) * np.sin(g.elevation[free]) + np.cos(el) * np.cos(g.elevation[free]) * np.cos(
            g.azimuth[free] - az)
        return free[int(np.argmax(cos))]


class OracleSelector:
    """Greedy best error reduction, using the ground truth."""

    def __init__(self, truth: Truth, method: Literal["pairwise", "robust"] = "pairwise",
                 temporal_fusion: bool = True) -> None:
        self.truth, self.method, self.temporal_fusion = truth, method, temporal_fusion

    def next_camera(self, view: ActiveView) -> int:
        """The unvisited camera that makes the fused estimate of this time-freeze closest to the truth."""
        gt = self.truth.points_3d[view.t]
        ok_gt = np.isfinite(gt).all(-1)
        best, best_err = -1, np.inf
        for c in _unvisited(view):
            pts, ok = triangulate_view(view.episode, view.t, [*view.visited, c], self.method)
            est = fuse(pts, ok, view.previous, view.episode.geometry.centre_m, self.temporal_fusion)
            err = float(np.mean(np.linalg.norm(est - gt, axis=-1)[ok_gt])) if ok_gt.any() else 0.0
            if err < best_err:
                best, best_err = c, err
        return best
