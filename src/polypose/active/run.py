"""A trained agent on a recorded (simulated) session: the views it picks per time step and the fused 3D people.

What ``polypose active run`` does, as a library function.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..reconstruction import Reconstruction

__all__ = ["ActiveRun", "run_on_sim_session"]


@dataclass(frozen=True)
class ActiveRun:
    """The agent's reconstruction of a session and what it looked at."""

    reconstruction: Reconstruction
    cameras: list[list[str]]  # per time-freeze, the cameras chosen (names), in the order chosen
    completed: list[bool]  # per time-freeze, whether the agent stopped before the budget
    mean_cameras: float
    error_mm: float  # MPJPE against the session's ground truth
    hip_aligned_mm: float


def run_on_sim_session(session: Path, policy: Path, budget: int = 10, seed: int = 0) -> ActiveRun:
    """The agent ``policy`` (a ``policy.pt``) on a session written by ``polypose sim``, scored on its ground truth.

    ``budget``: the most cameras per time-freeze; ``seed``: the initial camera and the simulated appearance.
    """
    from ..reconstruction import JointStatus
    from ..sim.session import read_sim_session
    from ..skeleton import convert_joints
    from .env import errors_mm, run_sequence
    from .episode import SKELETON, Truth, episode_from_detections
    from .policy import PolicySelector
    from .train import load_policy

    dets, rig, truth, meta = read_sim_session(session)
    person = np.load(session / "ground_truth" / "truth.npz")["person"]
    D = dets.keypoints.shape[2]
    person = np.pad(person, ((0, 0), (0, 0), (0, max(D - person.shape[2], 0))), constant_values=-1)[:, :, :D]
    ep = episode_from_detections(np.random.default_rng(seed), dets, rig, person, len(truth.person_ids))
    res = run_sequence(ep, PolicySelector(load_policy(policy)), budget=budget)
    T, M, J = res.estimates.shape[:3]
    written = np.where((res.status == JointStatus.MISSING)[..., None], np.nan, res.estimates)
    recon = Reconstruction(SKELETON, dets.frames, float(meta["fps"]), np.arange(M), written,  # type: ignore[arg-type]
                           res.confidence, res.status, np.full((T, M, J), np.nan), res.n_views, rig,
                           {"session": str(session), "policy": str(policy), "budget": budget})
    gt = convert_joints(truth.points_3d, truth.skeleton, SKELETON)[0]
    err, hip = errors_mm(res.estimates, Truth(gt))
    return ActiveRun(recon, [[rig.names[c] for c in cams] for cams in res.cameras], res.completed.tolist(),
                     float(res.mean_cameras), float(err), float(hip))
