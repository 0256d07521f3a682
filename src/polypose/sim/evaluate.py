"""Score a reconstruction of a simulated session against its ground truth (the Shelf PCP protocol and MPJPE)."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ..match.tracking import identity_switches
from ..metrics import mpjpe, pcp
from ..reconstruction import Reconstruction
from ..skeleton import SHELF14, convert_joints


def evaluate_against_truth(recon: Reconstruction, truth: Reconstruction) -> dict[str, Any]:
    """PCP (SHELF14 parts, every true person an actor), MPJPE of the nearest reconstructed person, switches.

    Both are converted to SHELF14 by joint names (the simulated truth and the reconstruction use the same
    formulas for the head joints, so the comparison is like for like).
    """
    frames = np.intersect1d(recon.frames, truth.frames)
    pred = convert_joints(recon.points_3d[np.isin(recon.frames, frames)], recon.skeleton, SHELF14)[0]
    gt = convert_joints(truth.points_3d[np.isin(truth.frames, frames)], truth.skeleton, SHELF14)[0]
    A = gt.shape[1]
    score = pcp(pred, gt, actors=tuple(range(A)))
    nearest = np.full_like(gt, np.nan)
    switches = 0
    for a in range(A):
        matched = np.full(len(frames), -1, np.int64)
        for t in range(len(frames)):
            if not np.isfinite(gt[t, a]).all() or pred.shape[1] == 0:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                d = np.nanmean(np.linalg.norm(pred[t] - gt[t, a][None], axis=-1), axis=-1)
            if np.isfinite(d).any():
                k = int(np.nanargmin(d))
                matched[t], nearest[t, a] = recon.person_ids[k], pred[t, k]
        switches += identity_switches(matched)
    return {"pcp": {f"person{a}": round(float(score.per_actor[a]), 2) for a in range(A)} |
            {"average": round(float(score.mean), 2)},
            "mpjpe_mm": round(mpjpe(nearest, gt) * 1000, 1), "identity_switches": int(switches),
            "frames": len(frames), "people_per_frame": round(float(recon.present.sum(1).mean()), 2)}
