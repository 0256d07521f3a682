"""Pictures of a rig."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import ArrayLike

from ..camera import Rig


def plot_rig_top_down(rig: Rig, path: str | Path, title: str = "", points_3d: ArrayLike | None = None) -> Path:
    """Save a top-down (x, y) view of the camera centres and viewing directions, optionally with points (N, 3)."""
    centers = rig.centers_world
    axes = np.stack([c.optical_axis_world for c in rig])
    span = float(np.ptp(centers[:, :2], axis=0).max()) or 1.0
    fig, ax = plt.subplots(figsize=(6, 6))
    if points_3d is not None:
        pts = np.asarray(points_3d, float).reshape(-1, 3)
        ax.scatter(pts[:, 0], pts[:, 1], s=2, c="tab:orange", label="points")
    ax.quiver(centers[:, 0], centers[:, 1], axes[:, 0], axes[:, 1], angles="xy", scale_units="xy",
              scale=1.0 / (0.12 * span), color="tab:blue", width=0.004)
    ax.scatter(centers[:, 0], centers[:, 1], c="tab:blue", s=20, label="cameras")
    for cam, c in zip(rig, centers, strict=True):
        ax.annotate(cam.name, c[:2], textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.scatter([0], [0], marker="+", c="k", s=60, label="world origin")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"{len(rig)} cameras, top-down (z up)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
