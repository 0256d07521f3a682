"""The matched people's joints as the bundle adjustment's observations.

One column per (frame, person, joint) point (:func:`observation_grid`), the points seen by two cameras or more
(:func:`shared_observations`), left/right and outlier refinement (:func:`refine_observations`), and the
body-length terms of the bundle adjustment (:func:`body_terms`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..camera import Rig
from ..conventions import FloatArray
from ..detections import Detections2D
from ..skeleton import Skeleton


def observation_grid(dets: Detections2D, person_of_track: dict[tuple[int, int], int], min_conf: float,
                      confidence: bool = False) -> FloatArray:
    """(C, T, people, J, 2) each matched person's confident joints, NaN elsewhere (``confidence``: their scores)."""
    C, T, _, J = dets.confidence.shape
    n_people = max(person_of_track.values()) + 1 if person_of_track else 0
    obs = np.full((C, T, max(n_people, 1), J, 2), np.nan)
    for c in range(C):
        for t in range(T):
            for p in np.nonzero(dets.track_id[c, t] >= 0)[0]:
                person = person_of_track.get((c, int(dets.track_id[c, t, p])))
                if person is None:
                    continue
                ok = dets.confidence[c, t, p] >= min_conf
                obs[c, t, person, ok] = (dets.confidence[c, t, p, ok, None] if confidence
                                         else dets.keypoints[c, t, p, ok])
    return obs


def frame_stride(grid: FloatArray, max_observations: int) -> int:
    """Every how many frames to keep for ``grid``'s (C, T, K, J, 2) shared observations to fit the budget.

    A shared observation is a joint seen by >= 2 cameras; 1 while they fit ``max_observations`` (a crowd in many
    cameras: evenly spaced frames).
    """
    seen = np.isfinite(grid).all(-1)  # (C, T, P, J)
    n = int((seen * (seen.sum(0, keepdims=True) >= 2)).sum())
    return max(1, int(np.ceil(n / max_observations)))


def shared_observations(grid: FloatArray) -> tuple[FloatArray, NDArray[np.int64]]:
    """(C, N, 2) the grid's (frame, person, joint) points seen by two or more cameras, and their flat keys."""
    flat = grid.reshape(grid.shape[0], -1, 2)
    shared = np.isfinite(flat).all(-1).sum(0) >= 2
    return flat[:, shared], np.nonzero(shared)[0]


def refine_observations(grid: FloatArray, rig: Rig, cams: list[int], X: FloatArray, keys: NDArray[np.int64],
                         flip: NDArray[np.intp], outlier_px: float, confidence: FloatArray | None = None
                         ) -> tuple[FloatArray, FloatArray | None]:
    """Left/right exchanges and outliers out of ``grid`` (C, T, P, J, 2).

    Judged against the points ``X`` (N, 3) at ``keys`` seen by ``rig`` (the cameras ``cams`` of the grid).
    Returns the cleaned grid and ``confidence`` (C, T, P, J; the detector's scores of the grid's joints, or None)
    with the same exchanges, so that a joint keeps its own score when its side changes.
    """
    T, P, J = grid.shape[1:4]
    pts = np.full((T * P * J, 3), np.nan)
    pts[keys] = X
    pts = pts.reshape(T, P, J, 3)
    out = grid.copy()
    scores = confidence.copy() if confidence is not None else None
    lr = flip != np.arange(J)
    for i, c in enumerate(cams):
        cam = rig[i]
        with np.errstate(invalid="ignore"):
            proj = cam.project(np.nan_to_num(pts)).reshape(T, P, J, 2)
            proj[~np.isfinite(pts).all(-1) | (cam.world_to_cam(np.nan_to_num(pts))[..., 2] <= 0)] = np.nan
            e_keep = np.linalg.norm(proj - out[c], axis=-1)  # (T, P, J)
            e_flip = np.linalg.norm(proj - out[c][:, :, flip], axis=-1)
        both = np.isfinite(e_keep) & np.isfinite(e_flip) & lr
        n = both.sum(-1)
        keep = np.where(both, e_keep, 0.0).sum(-1)
        swap = np.where(both, e_flip, 0.0).sum(-1)
        do = (n >= 4) & (swap < 0.5 * keep)
        out[c][do] = out[c][do][:, flip]
        if scores is not None:
            scores[c][do] = scores[c][do][:, flip]
        with np.errstate(invalid="ignore"):
            err = np.linalg.norm(proj - out[c], axis=-1)
            limit = max(outlier_px, 3.0 * float(np.nanmedian(err))) if np.isfinite(err).any() else outlier_px
            bad = err > limit
        out[c][bad] = np.nan
    return out, scores


def body_terms(keys: NDArray[np.int64], shape: tuple[int, int, int], skeleton: Skeleton, frames: ArrayLike
               ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The bundle adjustment's body terms over the points ``keys`` (flat indices) of a (T, people, J) grid.

    Returns the bones (M, 2) as indices into ``keys``, each one's group (the same bone of the same person: one length),
    and the smoothness triples (S, 3): one joint of one person in three consecutive frames (frame numbers one
    apart, so a gap in the video breaks a triple).
    """
    T, P, J = shape
    index = np.full(T * P * J, -1, np.int64)
    index[keys] = np.arange(len(keys))
    grid = index.reshape(T, P, J)
    bone_idx = skeleton.bone_indices
    pairs = np.stack([grid[:, :, bone_idx[:, 0]], grid[:, :, bone_idx[:, 1]]], -1)  # (T, P, nb, 2)
    groups = np.broadcast_to(np.arange(P)[:, None] * len(bone_idx) + np.arange(len(bone_idx)), pairs.shape[:3])
    ok = (pairs >= 0).all(-1)
    step = np.diff(np.asarray(frames)) == 1
    consecutive = step[:-1] & step[1:]  # (T-2,) frames t, t+1, t+2 follow one another
    triples = np.stack([grid[:-2], grid[1:-1], grid[2:]], -1)[consecutive]  # (S', P, J, 3)
    triples = triples.reshape(-1, 3)
    return pairs[ok], groups[ok], triples[(triples >= 0).all(-1)]
