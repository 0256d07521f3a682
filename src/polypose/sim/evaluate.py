"""Score a reconstruction of a simulated session against its ground truth (the Shelf PCP protocol and MPJPE)."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..metrics import mpjpe, nearest_people, pcp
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
    nearest, switches = nearest_people(pred, gt, recon.person_ids)
    return {"pcp": {f"person{a}": round(float(score.per_actor[a]), 2) for a in range(A)} |
            {"average": round(float(score.mean), 2)},
            "mpjpe_mm": round(mpjpe(nearest, gt) * 1000, 1), "identity_switches": int(switches),
            "frames": len(frames), "people_per_frame": round(float(recon.present.sum(1).mean()), 2)}
