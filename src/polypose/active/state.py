"""The agent's state S = (B, C, u) (ACTOR §3.1).

- **B** (15 x 27 x 48): the current view's 2D evidence as one heatmap per joint — a Gaussian (one cell) at each
  detected joint of each person, weighted by its confidence, on a grid of 1/40 of the 1920 x 1080 image. The paper
  feeds OpenPose's deep feature map; we have no such features (the simulator yields detections, and our BlazePose
  features are per-person crops), and the detections are what the reward is made of, so the heatmaps carry the same
  information the agent is judged on.
- **C** (2 x 5 x 9): the agent-centred camera history — channel 0 counts the visited cameras, channel 1 all the
  rig's cameras, in 9 azimuth bins (40°, relative to the current camera) x 5 elevation bins (relative elevation
  in [-60°, 60°]).
- **u** (17): actions taken / B, people detected in the current view / M, and per joint whether it is covered
  (detected in ≥ 2 visited views) for every person.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from .env import ActiveView
from .episode import SKELETON

GRID = (27, 48)
W_BINS, H_BINS = 9, 5
MAX_RELATIVE_ELEVATION = np.pi / 3
AUX = 2 + len(SKELETON)
F32 = NDArray[np.float32]


def heatmaps(view: ActiveView, camera: int) -> F32:
    """B: (J, 27, 48) float32 joint heatmaps of one camera's detections.

    Each detection is splatted bilinearly onto the grid with its confidence, then blurred by a one-cell Gaussian.
    """
    ep = view.episode
    gh, gw = GRID
    size = ep.geometry.image_size[camera]
    kp = ep.keypoints[camera, view.t]  # (D, J, 2)
    conf = ep.confidence[camera, view.t]
    out = np.zeros((len(SKELETON), gh, gw), np.float32)
    d, j = np.nonzero((conf > 0) & np.isfinite(kp).all(-1))
    if d.size == 0:
        return out
    x = np.clip(kp[d, j, 0] / size[0] * gw - 0.5, 0, gw - 1.001)
    y = np.clip(kp[d, j, 1] / size[1] * gh - 0.5, 0, gh - 1.001)
    x0, y0 = x.astype(int), y.astype(int)
    fx, fy = x - x0, y - y0
    w = conf[d, j]
    for dy, dx, wt in ((0, 0, (1 - fy) * (1 - fx)), (0, 1, (1 - fy) * fx), (1, 0, fy * (1 - fx)), (1, 1, fy * fx)):
        np.add.at(out, (j, y0 + dy, x0 + dx), (w * wt).astype(np.float32))
    for c in np.unique(j):
        out[c] = cv2.GaussianBlur(out[c], (5, 5), 1.0) * (2 * np.pi)  # peak ≈ confidence
    return out


def camera_history(view: ActiveView) -> F32:
    """C: (2, 5, 9) float32 visited cameras and rig cameras in agent-centred bins."""
    g = view.episode.geometry
    cur = view.path[-1]
    rel_az = (g.azimuth - g.azimuth[cur] + np.pi) % (2 * np.pi) - np.pi
    rel_el = np.clip(g.elevation - g.elevation[cur], -MAX_RELATIVE_ELEVATION, MAX_RELATIVE_ELEVATION - 1e-9)
    ia = np.minimum(((rel_az + np.pi) / (2 * np.pi) * W_BINS).astype(int), W_BINS - 1)
    ie = ((rel_el + MAX_RELATIVE_ELEVATION) / (2 * MAX_RELATIVE_ELEVATION) * H_BINS).astype(int)
    out = np.zeros((2, H_BINS, W_BINS), np.float32)
    visited = np.zeros(len(ia), bool)
    visited[view.visited] = True
    np.add.at(out[0], (ie[visited], ia[visited]), 1.0)
    np.add.at(out[1], (ie, ia), 1.0)
    return out


def auxiliary(view: ActiveView) -> F32:
    """u: (17,) float32."""
    ep = view.episode
    seen = int((ep.ids(view.path[-1], view.t) >= 0).sum())
    flags = view.covered.all(axis=0) if ep.n_people else np.ones(len(SKELETON), bool)
    return np.concatenate([[view.steps / view.budget, seen / max(ep.n_people, 1)], flags]).astype(np.float32)


def encode(view: ActiveView) -> tuple[F32, F32, F32]:
    """The state (B, C, u) at the view's current camera."""
    return heatmaps(view, view.path[-1]), camera_history(view), auxiliary(view)
