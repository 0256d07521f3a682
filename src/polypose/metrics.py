"""Accuracy metrics: 3D joint, PCP, reprojection, camera pose and clustering scores.

MPJPE, PA-MPJPE, ACTOR's hip-aligned error, Shelf/Campus PCP, reprojection and camera pose errors, purity and
adjusted Rand index of a grouping of detections into people.
Inputs in metres / pixels; NaN marks missing joints and is left out of every mean.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .camera import Rig
from .conventions import FloatArray, check_shape
from .geometry.epipolar import rotation_angle_deg
from .geometry.similarity import align_similarity
from .skeleton import Skeleton

if TYPE_CHECKING:
    from .reconstruction import Reconstruction


def joint_errors(pred: ArrayLike, gt: ArrayLike) -> FloatArray:
    """Euclidean error per joint, (..., J), NaN where either is missing."""
    p = check_shape("pred", pred, ("...", 3))
    g = check_shape("gt", gt, p.shape)
    return np.linalg.norm(p - g, axis=-1)


def mpjpe(pred: ArrayLike, gt: ArrayLike) -> float:
    """Mean per-joint position error over the joints present in both (..., J, 3) → m."""
    e = joint_errors(pred, gt)
    return float(np.nanmean(e)) if np.isfinite(e).any() else float("nan")


def pa_mpjpe(pred: ArrayLike, gt: ArrayLike) -> float:
    """MPJPE after aligning each predicted pose (..., J, 3) to its ground truth by a similarity."""
    p = check_shape("pred", pred, ("...", None, 3))
    g = check_shape("gt", gt, p.shape)
    p2, g2 = p.reshape(-1, *p.shape[-2:]), g.reshape(-1, *g.shape[-2:])
    aligned = np.stack([align_similarity(a, b).apply(a) for a, b in zip(p2, g2, strict=True)])
    return mpjpe(aligned, g2)


def hip_aligned_error(pred: ArrayLike, gt: ArrayLike, skeleton: Skeleton, root: str = "pelvis") -> float:
    """ACTOR Table 1 (bottom): MPJPE after subtracting each pose's root joint (pelvis) from both."""
    p = check_shape("pred", pred, ("...", len(skeleton), 3))
    g = check_shape("gt", gt, p.shape)
    r = skeleton.index(root)
    return mpjpe(p - p[..., r : r + 1, :], g - g[..., r : r + 1, :])


# --- PCP, Shelf / Campus protocol ----------------------------------------------------------------------
#: The 9 limbs of the Shelf-14 order; the 10th part is the torso (hip midpoint → bottom-head, joint 12).
PCP_LIMBS = ((0, 1), (1, 2), (3, 4), (4, 5), (6, 7), (7, 8), (9, 10), (10, 11), (12, 13))
PCP_PARTS = ("r-lower-leg", "r-upper-leg", "l-upper-leg", "l-lower-leg", "r-lower-arm", "r-upper-arm",
             "l-upper-arm", "l-lower-arm", "head", "torso")


@dataclass(frozen=True)
class PCPResult:
    """Percentage of correct parts.

    Attributes
    ----------
    per_actor : (A,) percent, NaN for actors never present
    per_part : (A, 10) percent per actor and part (PCP_PARTS order)
    mean : float
        Mean over the actors present (the headline).
    """

    per_actor: FloatArray
    per_part: FloatArray
    mean: float


def _parts(x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Endpoints (..., 10, 3) x 2 of the 10 PCP parts of SHELF14 poses (..., 14, 3)."""
    a = np.stack([x[..., i, :] for i, _ in PCP_LIMBS] + [0.5 * (x[..., 2, :] + x[..., 3, :])], axis=-2)
    b = np.stack([x[..., j, :] for _, j in PCP_LIMBS] + [x[..., 12, :]], axis=-2)
    return a, b


def pcp(pred: ArrayLike, gt: ArrayLike, actors: tuple[int, ...] = (0, 1, 2)) -> PCPResult:
    """PCP as VoxelPose's Shelf/Campus evaluation computes it.

    Parameters
    ----------
    pred : (T, P, 14, 3) m
        Predicted SHELF14 people per frame; NaN rows are absent slots.
    gt : (T, A, 14, 3) m
        Ground truth per actor; an actor is present in a frame when all its joints are finite.
    actors : indices of the actors scored (actors 1-3 by default)

    For each present actor, the predicted person with the smallest mean joint error (over its
    non-missing joints) is matched (no prediction: every part wrong); a part is correct when the mean of
    its two endpoint errors is <= 0.5 x its ground-truth length; a part with a missing endpoint is wrong.
    """
    P = check_shape("pred", pred, (None, None, 14, 3))
    G = check_shape("gt", gt, (P.shape[0], None, 14, 3))
    gt_a, gt_b = _parts(G)  # (T, A, 10, 3)
    pr_a, pr_b = _parts(P)  # (T, P, 10, 3)
    correct = np.zeros((G.shape[1], 10))
    total = np.zeros(G.shape[1])
    for t in range(G.shape[0]):
        for a in actors:
            if not np.isfinite(G[t, a]).all():
                continue
            total[a] += 1
            d = np.linalg.norm(P[t] - G[t, a][None], axis=-1)  # (P, 14)
            n_seen = np.isfinite(d).sum(-1)
            if not n_seen.any():
                continue
            mean_err = np.where(n_seen > 0, np.where(np.isfinite(d), d, 0.0).sum(-1) / np.maximum(n_seen, 1), np.inf)
            p = int(np.argmin(mean_err))
            length = np.linalg.norm(gt_a[t, a] - gt_b[t, a], axis=-1)
            e_a = np.linalg.norm(pr_a[t, p] - gt_a[t, a], axis=-1)
            e = 0.5 * (e_a + np.linalg.norm(pr_b[t, p] - gt_b[t, a], axis=-1))
            correct[a] += e <= 0.5 * length
    with np.errstate(invalid="ignore", divide="ignore"):
        per_part = 100.0 * correct / total[:, None]
    per_actor = per_part.mean(-1)
    scored = [a for a in actors if total[a] > 0]
    mean = float(np.mean(per_actor[scored])) if scored else float("nan")
    return PCPResult(per_actor, per_part, mean)


# --- image and camera errors ---------------------------------------------------------------------------
def reprojection_errors(rig: Rig, points_3d: ArrayLike, points_2d: ArrayLike) -> FloatArray:
    """Pixel distance (C, ...) between observations (C, ..., 2) and the projections of points (..., 3)."""
    proj = rig.project(check_shape("points_3d", points_3d, ("...", 3)))
    obs = check_shape("points_2d", points_2d, proj.shape)
    return np.linalg.norm(proj - obs, axis=-1)


@dataclass(frozen=True)
class CameraPoseErrors:
    """Per-camera errors of an estimated rig against a reference, after a similarity alignment.

    Attributes
    ----------
    rotation_deg : (C,)
    center_m : (C,)
    scale : float
        Scale of the aligning similarity (estimated → reference).
    """

    rotation_deg: FloatArray
    center_m: FloatArray
    scale: float


@dataclass(frozen=True)
class ClusteringScores:
    """How well a grouping of detections into people matches the true one (:func:`clustering_scores`).

    Attributes
    ----------
    purity : float
        Share of the grouped detections whose group's most common true person is their own (1 = no group mixes
        people).
    ari : float
        Adjusted Rand index over the grouped detections (1 = the same partition, ~0 = chance; Hubert & Arabie 1985).
    coverage : float
        Share of the detections with a true person that were grouped at all.
    n : int
        Detections scored (grouped and with a true person).
    """

    purity: float
    ari: float
    coverage: float
    n: int


def clustering_scores(predicted: ArrayLike, true: ArrayLike) -> ClusteringScores:
    """Purity and adjusted Rand index of ``predicted`` group labels against ``true`` person labels.

    Both are integer arrays of one shape; a negative label means ungrouped (``predicted``) or unknown (``true``).
    Detections with an unknown true person are left out; ungrouped ones lower ``coverage`` only.
    """
    pred = np.asarray(predicted).ravel()
    truth = np.asarray(true).ravel()
    if pred.shape != truth.shape:
        raise ValueError(f"predicted and true labels differ in size: {pred.shape} vs {truth.shape}")
    known = truth >= 0
    sel = known & (pred >= 0)
    n = int(sel.sum())
    coverage = n / int(known.sum()) if known.any() else float("nan")
    if n == 0:
        return ClusteringScores(float("nan"), float("nan"), coverage, 0)
    _, p = np.unique(pred[sel], return_inverse=True)
    _, t = np.unique(truth[sel], return_inverse=True)
    table = np.zeros((p.max() + 1, t.max() + 1), np.int64)
    np.add.at(table, (p, t), 1)
    purity = float(table.max(1).sum() / n)

    def pairs(x: FloatArray) -> float:
        return float((x * (x - 1) / 2).sum())

    together, rows, cols = pairs(table), pairs(table.sum(1)), pairs(table.sum(0))
    expected = rows * cols / (n * (n - 1) / 2) if n > 1 else 0.0
    top = 0.5 * (rows + cols)
    ari = 1.0 if top == expected else (together - expected) / (top - expected)
    return ClusteringScores(purity, float(ari), coverage, n)


def camera_pose_errors(estimate: Rig, reference: Rig, with_scale: bool = True) -> CameraPoseErrors:
    """Rotation (degrees) and centre (m) errors per camera, matched by position.

    Computed after aligning the estimated camera centres to the reference ones by a similarity (needs >= 3 cameras).
    """
    if len(estimate) != len(reference):
        raise ValueError(f"rigs differ in size: {len(estimate)} vs {len(reference)}")
    sim = align_similarity(estimate.centers_world, reference.centers_world, with_scale)
    centers = sim.apply(estimate.centers_world)
    rot = [rotation_angle_deg(est.R_cam_from_world @ sim.R.T, ref.R_cam_from_world)
           for est, ref in zip(estimate, reference, strict=True)]
    return CameraPoseErrors(np.asarray(rot), np.linalg.norm(centers - reference.centers_world, axis=-1), sim.scale)


def placed_camera_errors(estimate: Rig, reference: Rig, placed: ArrayLike) -> CameraPoseErrors:
    """:func:`camera_pose_errors` of the ``placed`` cameras only (NaN for the others), aligned on them alone.

    A camera a calibration did not place keeps its starting pose (the identity): in the alignment it pulled the
    simulated dome's 29 placed cameras 3.1-3.4° and 6-41 cm off where they were within 0.30° and 2.2 cm.
    """
    placed = np.asarray(placed, bool)
    rot, centre = np.full(len(estimate), np.nan), np.full(len(estimate), np.nan)
    if placed.sum() < 3:
        return CameraPoseErrors(rot, centre, float("nan"))
    names = [n for n, p in zip(estimate.names, placed, strict=True) if p]
    err = camera_pose_errors(estimate.subset(names), reference.subset(names))
    rot[placed], centre[placed] = err.rotation_deg, err.center_m
    return CameraPoseErrors(rot, centre, err.scale)


def nearest_people(pred: ArrayLike, gt: ArrayLike, person_ids: ArrayLike, actors: tuple[int, ...] | None = None
                   ) -> tuple[FloatArray, int]:
    """Per frame and true person, the predicted person with the smallest mean joint error, and the identity switches.

    Parameters
    ----------
    pred : (T, P, J, 3) m, NaN rows are absent slots; gt : (T, A, J, 3) m (an actor counts where it is all finite)
    person_ids : (P,) ids of the predicted slots (switches count changes of the matched id)
    actors : which true persons to match (default all)

    Returns
    -------
    nearest : (T, A, J, 3) m, the matched prediction (NaN where none)
    switches : int, summed over the actors
    """
    from .match.tracking import identity_switches

    P = check_shape("pred", pred, (None, None, None, 3))
    G = check_shape("gt", gt, (P.shape[0], None, P.shape[2], 3))
    ids = np.asarray(person_ids)
    nearest = np.full_like(G, np.nan)
    switches = 0
    for a in actors if actors is not None else range(G.shape[1]):
        matched = np.full(G.shape[0], -1, np.int64)
        for t in range(G.shape[0]):
            if not np.isfinite(G[t, a]).all() or P.shape[1] == 0:
                continue
            e = np.linalg.norm(P[t] - G[t, a][None], axis=-1)  # (P, J)
            n = np.isfinite(e).sum(-1)
            d = np.where(n > 0, np.nansum(e, -1) / np.maximum(n, 1), np.nan)
            if np.isfinite(d).any():
                k = int(np.nanargmin(d))
                matched[t], nearest[t, a] = ids[k], P[t, k]
        switches += identity_switches(matched)
    return nearest, switches


#: Two reconstructions' people closer than this (mean joint distance, m) can be the same person.
SAME_PERSON_M = 0.25


@dataclass(frozen=True)
class Agreement:
    """How closely two reconstructions of the same frames agree (:func:`reconstruction_agreement`).

    Attributes
    ----------
    median_joint_mm : float
        Median distance of the matched people's joints after one similarity (``b`` onto ``a``), mm.
    identity_agreement : float
        Fraction of the (frame, person of ``a``) pairs, where both have the person, in which ``a``'s person is
        nearest to the ``b`` person matched to it over the whole sequence: 1.0 = the same identities throughout.
    identity_switches : int
        Changes, summed over ``a``'s people, of the ``b`` person nearest to each (within a mean joint distance of
        :data:`SAME_PERSON_M`, after the similarity): the switches ``b`` adds to ``a``'s (0 = none).
    people_per_frame_a, people_per_frame_b : float
        Mean number of people present per common frame.
    people_a, people_b : int
        People (slots with any joint) in each.
    matched : dict
        ``a``'s person id → ``b``'s.
    scale : float
        Scale of the aligning similarity.
    """

    median_joint_mm: float
    identity_agreement: float
    identity_switches: int
    people_per_frame_a: float
    people_per_frame_b: float
    people_a: int
    people_b: int
    matched: dict[int, int]
    scale: float


def reconstruction_agreement(a: Reconstruction, b: Reconstruction) -> Agreement:
    """Compare ``b`` (e.g. from a self-calibrated rig) with ``a`` (e.g. from the true rig) over their common frames.

    The worlds may differ by a similarity: a first one from the two rigs' camera centres (both rigs with >= 3
    cameras of the same names), else from the best pairing of the people; the people are then paired by the
    Hungarian method on their mean joint distance, and one similarity is refit on all the paired joints.
    """
    from itertools import permutations

    from scipy.optimize import linear_sum_assignment

    frames, ia, ib = np.intersect1d(a.frames, b.frames, return_indices=True)
    if len(frames) == 0:
        raise ValueError("the reconstructions share no frame")
    if a.skeleton.joints != b.skeleton.joints:
        raise ValueError(f"skeletons differ: {a.skeleton.name} vs {b.skeleton.name}")
    A, B = a.points_3d[ia], b.points_3d[ib]  # (T, P, J, 3)
    present_a = np.asarray(np.isfinite(A).all(-1).any(-1))  # (T, P)
    present_b = np.asarray(np.isfinite(B).all(-1).any(-1))
    slots_a, slots_b = np.flatnonzero(present_a.any(0)), np.flatnonzero(present_b.any(0))

    def paired(sim: Any) -> tuple[list[tuple[int, int]], float]:
        Bs = sim.apply(B)
        cost = np.full((len(slots_a), len(slots_b)), 1e9)
        for i, p in enumerate(slots_a):
            for j, q in enumerate(slots_b):
                d = np.linalg.norm(A[:, p] - Bs[:, q], axis=-1)
                if np.isfinite(d).any():
                    cost[i, j] = float(np.nanmean(d))
        rows, cols = linear_sum_assignment(cost)
        pairs = [(int(slots_a[r]), int(slots_b[c])) for r, c in zip(rows, cols, strict=True) if cost[r, c] < 1e9]
        return pairs, float(sum(cost[r, c] for r, c in zip(rows, cols, strict=True)))

    def fit(pairs: list[tuple[int, int]]) -> Any:
        src = np.concatenate([B[:, q].reshape(-1, 3) for _, q in pairs]) if pairs else np.zeros((0, 3))
        dst = np.concatenate([A[:, p].reshape(-1, 3) for p, _ in pairs]) if pairs else np.zeros((0, 3))
        return align_similarity(src, dst)

    common = [n for n in (a.rig.names if a.rig is not None else []) if b.rig is not None and n in b.rig.names]
    if len(common) >= 3:
        assert a.rig is not None and b.rig is not None
        sim = align_similarity(b.rig.subset(common).centers_world, a.rig.subset(common).centers_world)
        pairs, _ = paired(sim)
    else:  # no rigs to align: try every pairing of the people
        if min(len(slots_a), len(slots_b)) > 6:
            raise ValueError("more than 6 people and no common cameras: cannot align the reconstructions")
        best: tuple[float, list[tuple[int, int]]] | None = None
        n = min(len(slots_a), len(slots_b))
        for perm in permutations(slots_b.tolist(), n):
            trial = fit(list(zip(slots_a[:n].tolist(), perm, strict=True)))
            if np.isfinite(trial.scale):
                got, cost = paired(trial)
                if best is None or cost < best[0]:
                    best = (cost, got)
        pairs = best[1] if best is not None else []
    sim = fit(pairs)
    for _ in range(2):  # refit on the pairs the better similarity gives
        pairs = paired(sim)[0]
        sim = fit(pairs)
    Bs = sim.apply(B)
    dist = np.concatenate([np.linalg.norm(A[:, p] - Bs[:, q], axis=-1).ravel() for p, q in pairs]) if pairs else \
        np.zeros(0)
    from .match.tracking import identity_switches

    agree = total = switches = 0
    for p, q in pairs:
        nearest = np.full(len(frames), -1, np.int64)  # b's person nearest to a's p, per frame a has p
        for t in np.flatnonzero(present_a[:, p]):
            e = np.linalg.norm(Bs[t] - A[t, p][None], axis=-1)  # (Pb, J)
            n = np.isfinite(e).sum(-1)
            d = np.where(n > 0, np.nansum(e, -1) / np.maximum(n, 1), np.inf)
            if d.min() < SAME_PERSON_M:  # (a person b misses is no switch)
                nearest[t] = int(b.person_ids[int(np.argmin(d))])
            if present_b[t, q]:
                total += 1
                agree += int(np.argmin(d) == q)
        switches += identity_switches(nearest)
    return Agreement(
        median_joint_mm=float(np.nanmedian(dist) * 1000) if np.isfinite(dist).any() else float("nan"),
        identity_agreement=agree / total if total else float("nan"), identity_switches=int(switches),
        people_per_frame_a=float(present_a.sum(1).mean()), people_per_frame_b=float(present_b.sum(1).mean()),
        people_a=len(slots_a), people_b=len(slots_b),
        matched={int(a.person_ids[p]): int(b.person_ids[q]) for p, q in pairs}, scale=float(sim.scale))
