"""Cross-view association of one frame's 2D people with a calibration: geometric constrained clustering.

The cluster centres of :mod:`polypose.match.constrained` are here 3D skeletons, and the cost of detection d in
person k is geometric: the confidence-weighted mean distance (m) between k's 3D joints and the viewing rays of d's
joints (capped per joint, so a few wrong joints do not dominate). A detection may also match a person with its
left and right exchanged (a limb swap in that view, the peers' most reported failure): the cheaper of the two is
used and the swap is undone before triangulation.

One frame, in order:

1. candidate people: the 3D skeletons predicted by the tracker (``priors``), then every pair of detections in two
   views whose rays meet (closest-point midpoints; cost = mean ray-to-ray distance), best first, dropping a
   candidate within ``merge_distance_m`` of a kept one;
2. E-M: exact constrained assignment (Rules 1-3) of all detections to the candidates, then each person is
   triangulated (robust DLT) from its detections; repeated until the assignment no longer changes;
3. people whose skeletons coincide while their views do not overlap are merged, two-view "ghosts" dissolved, and
   step 2 runs again;
4. detections still unassigned are associated once more among themselves (no priors): a prediction that went
   astray (it suppressed the pair candidate of its own person) must not hide a person.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..camera import Rig
from ..conventions import FloatArray
from ..geometry import TriangulationOptions, triangulate_rig
from ..options import check_options
from ..skeleton import Skeleton
from .appearance import appearance_distance
from .constrained import assign_to_clusters, enforce_min_views


@dataclass(frozen=True)
class AssociationOptions:
    """Cross-view association settings.

    Attributes
    ----------
    min_confidence : float
        Joints below this confidence are ignored.
    min_joints : int
        A detection needs this many confident joints to take part, and a cost needs this many shared joints.
    max_cost_m : float
        Gate: a detection joins a person only when its mean joint-to-ray distance is below this (m).
    pair_max_cost_m : float
        A pair of detections seeds a candidate person when their joints' rays pass this close (mean, m).
    joint_cap_m : float
        Per-joint distance cap inside the costs (m).
    unexplained_joint_m : float
        Cost (m) of a detection's joint the person has no 3D position for; below the gate, so a person seen
        partly still takes a fuller view, but a complete person is preferred to a fragment.
    merge_distance_m : float
        Candidates / people whose skeletons are this close (mean joint distance, m) are the same person.
    min_views : int
        Rule 1: views a person needs.
    fix_swaps : bool
        Try each detection with left and right exchanged.
    seed_partners : int
        With more cameras than this + 1, each camera seeds candidates only with this many partner cameras (the
        cost of seeding grows with cameras²); people missed that way are found among the leftovers.
    appearance_weight_m : float
        When detections carry appearance descriptors, the cost grows by this many metres per unit of
        appearance distance (Hellinger, 0-1) to the person's mean descriptor: a tie-breaker between people the
        geometry leaves close (on the Pose2Sim demo the same person across views is 0.50, two people 0.79).
    max_iterations : int
        E-M iterations per frame.
    triangulation : TriangulationOptions
        How each person is triangulated from its detections (robust by default).
    """

    min_confidence: float = 0.3
    min_joints: int = 5
    max_cost_m: float = 0.2
    pair_max_cost_m: float = 0.10
    joint_cap_m: float = 0.5
    unexplained_joint_m: float = 0.1
    merge_distance_m: float = 0.3
    min_views: int = 2
    fix_swaps: bool = True
    appearance_weight_m: float = 0.05
    seed_partners: int = 6
    max_iterations: int = 6
    triangulation: TriangulationOptions = field(default_factory=lambda: TriangulationOptions(
        method="robust", max_reproj_error_px=20.0, min_confidence=0.3))

    def __post_init__(self) -> None:
        check_options(self, fractions=("min_confidence",),
                      positive=("max_cost_m", "pair_max_cost_m", "joint_cap_m"),
                      non_negative=("unexplained_joint_m", "merge_distance_m", "appearance_weight_m"),
                      at_least={"min_joints": 1, "min_views": 1, "seed_partners": 1, "max_iterations": 1})


@dataclass(frozen=True, eq=False)
class FrameAssociation:
    """One frame's people.

    Attributes
    ----------
    labels : (C, P) int
        Person index (into ``points_3d``) of each detection slot, -1 = unassigned or empty.
    swapped : (C, P) bool
        The detection matched with left and right exchanged.
    points_3d : (K, J, 3) m
        Each person triangulated from its detections; NaN where a joint had too few views.
    reproj_error_px : (K, J)
    n_views : (K, J) int
    confidence : (K, J)
        Mean 2D confidence of the observations each joint was triangulated from (0 where not triangulated).
    """

    labels: NDArray[np.int64]
    swapped: NDArray[np.bool_]
    points_3d: FloatArray
    reproj_error_px: FloatArray
    n_views: NDArray[np.int32]
    confidence: FloatArray


@dataclass(frozen=True, eq=False)
class _Rays:
    appearance: FloatArray | None  # (D, parts, bins)
    view: NDArray[np.int64]  # (D,)
    slot: NDArray[np.int64]  # (D,)
    origin: FloatArray  # (D, 3)
    direction: FloatArray  # (D, J, 3), NaN where not confident
    weight: FloatArray  # (D, J)
    direction_swapped: FloatArray
    weight_swapped: FloatArray


def _rays(rig: Rig, kp: FloatArray, conf: FloatArray, skeleton: Skeleton, opts: AssociationOptions,
          appearance: FloatArray | None = None) -> _Rays:
    w = np.where(np.isfinite(kp).all(-1) & (conf >= opts.min_confidence), conf, 0.0)  # (C, P, J)
    view, slot = np.nonzero((w > 0).sum(-1) >= opts.min_joints)
    dirs = np.zeros((len(view), kp.shape[2], 3))
    for c in np.unique(view):  # one call per camera (the per-call cost dominates at 33 joints)
        mine = view == c
        dirs[mine] = rig[int(c)].rays_world(np.nan_to_num(kp[c, slot[mine]]))
    weight = w[view, slot]
    dirs = np.where(weight[..., None] > 0, dirs, np.nan)
    perm = skeleton.flip_permutation
    app = None if appearance is None else np.asarray(appearance, float)[view, slot]
    return _Rays(app, view.astype(np.int64), slot.astype(np.int64), rig.centers_world[view], dirs, weight,
                 dirs[:, perm], weight[:, perm])


def _point_ray_cost(X: FloatArray, origin: FloatArray, direction: FloatArray, weight: FloatArray,
                    opts: AssociationOptions) -> FloatArray:
    """(D, K) weighted mean capped distance between skeletons X (K, J, 3) and detection rays (D, J, 3)."""
    # |v|² and v·r for v = X - o, without (D, K, J, 3) temporaries: perp² = |v|² - (v·r)²
    v2 = (X**2).sum(-1)[None] - 2 * np.einsum("kjx,dx->dkj", X, origin) + (origin**2).sum(-1)[:, None, None]
    along = np.einsum("kjx,djx->dkj", X, direction) - np.einsum("dx,djx->dj", origin, direction)[:, None, :]
    with np.errstate(invalid="ignore"):
        perp = np.sqrt(np.maximum(v2 - along**2, 0.0))
    seen = weight[:, None, :] > 0
    ok = np.isfinite(perp) & (along > 0) & seen
    # a joint the detection has and the person lacks costs unexplained_joint_m: complete people win over fragments
    d = np.where(ok, np.minimum(perp, opts.joint_cap_m), opts.unexplained_joint_m)
    w = np.where(seen, weight[:, None, :], 0.0)
    cost = (d * w).sum(-1) / np.maximum(w.sum(-1), 1e-12)
    return np.where(ok.sum(-1) >= opts.min_joints, cost, np.inf)


def seed_view_pairs(rig: Rig, partners: int) -> NDArray[np.bool_]:
    """(C, C) which camera pairs seed candidates.

    All pairs when C ≤ partners + 1; else each camera with the ``partners`` cameras whose directions from the
    rig's centre are closest to 60° apart (good triangulation, likely to see the same people).
    """
    C = len(rig)
    if partners + 1 >= C:
        return ~np.eye(C, dtype=bool)
    centres = rig.centers_world
    rays = centres - centres.mean(0)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(rays @ rays.T, -1, 1)))
    score = np.abs(angle - 60.0) + np.where(np.eye(C, dtype=bool), np.inf, 0.0)
    allowed = np.zeros((C, C), bool)
    for c in range(C):
        allowed[c, np.argsort(score[c])[:partners]] = True
    return allowed | allowed.T


def _pair_candidates(r: _Rays, opts: AssociationOptions, allowed: NDArray[np.bool_] | None = None
                     ) -> tuple[FloatArray, FloatArray]:
    """Skeletons (N, J, 3) from ray midpoints of cross-view detection pairs below the gate, and their costs.

    ``allowed`` (C, C) limits which view pairs seed (default: all).
    """
    a, b = np.triu_indices(len(r.view), k=1)
    keep = r.view[a] != r.view[b]
    if allowed is not None:
        keep &= allowed[r.view[a], r.view[b]]
    a, b = a[keep], b[keep]
    if not len(a):
        return np.zeros((0, r.direction.shape[1], 3)), np.zeros(0)
    o1, o2 = r.origin[a][:, None, :], r.origin[b][:, None, :]
    d1, d2 = r.direction[a], r.direction[b]
    w0 = o1 - o2
    bb = np.einsum("njx,njx->nj", d1, d2)
    dd, ee = np.einsum("njx,njx->nj", d1, w0), np.einsum("njx,njx->nj", d2, w0)
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 - bb**2
        s, t = (bb * ee - dd) / denom, (ee - bb * dd) / denom
        p1, p2 = o1 + s[..., None] * d1, o2 + t[..., None] * d2
        gap = np.linalg.norm(p1 - p2, axis=-1)
    ok = np.isfinite(gap) & (s > 0) & (t > 0) & (denom > 1e-6)
    mid = np.where(ok[..., None], 0.5 * (p1 + p2), np.nan)
    w = np.where(ok, r.weight[a] * r.weight[b], 0.0)
    cost = (np.minimum(np.where(ok, gap, 0.0), opts.joint_cap_m) * w).sum(-1) / np.maximum(w.sum(-1), 1e-12)
    cost = np.where(ok.sum(-1) >= opts.min_joints, cost, np.inf)
    sel = cost <= opts.pair_max_cost_m
    order = np.argsort(cost[sel])
    return mid[sel][order], cost[sel][order]


def _mean_distance(A: FloatArray, B: FloatArray) -> FloatArray:
    """(K, M) mean distance over joints finite in both skeleton sets (inf when none)."""
    d = np.linalg.norm(A[:, None] - B[None], axis=-1)
    n = np.isfinite(d).sum(-1)
    return np.where(n > 0, np.nansum(d, -1) / np.maximum(n, 1), np.inf)


def _suppress(cands: FloatArray, merge_m: float) -> FloatArray:
    """Keep candidates in order, dropping any within ``merge_m`` of one already kept.

    Vectorised over candidates: one pass per kept candidate (people + a few ghosts), not per candidate.
    """
    alive = np.ones(len(cands), bool)
    kept = []
    while alive.any():
        i = int(np.argmax(alive))  # the best remaining (candidates come sorted best first)
        kept.append(i)
        alive[i] = False
        rest = np.nonzero(alive)[0]
        if len(rest):
            alive[rest[_mean_distance(cands[rest], cands[i][None])[:, 0] < merge_m]] = False
    return cands[kept].reshape(-1, *cands.shape[1:])


def associate_frame(rig: Rig, keypoints: FloatArray, confidence: FloatArray, skeleton: Skeleton,
                    priors: FloatArray | None = None, options: AssociationOptions | None = None,
                    appearance: FloatArray | None = None) -> FrameAssociation:
    """Group one frame's detections across calibrated views into people and triangulate them.

    Parameters
    ----------
    keypoints : (C, P, J, 2) px, distorted, NaN = missing
    confidence : (C, P, J)
    skeleton : the joint set (for left/right swaps)
    priors : (K0, J, 3) m, optional
        Where known people are expected (the tracker's predictions); tried before pair candidates.
    appearance : (C, P, parts, bins), optional
        Appearance descriptors of the detections (``polypose.match.appearance``).
    """
    opts = options or AssociationOptions()
    kp, conf = np.asarray(keypoints, float), np.asarray(confidence, float)
    result = _associate(rig, kp, conf, skeleton, priors, opts, appearance)
    for _ in range(3):  # bottom-up detectors split a person into fragments; join them and associate again
        joined = _join_fragments(result, kp, conf, skeleton, opts)
        if joined is None:
            break
        kp, conf = joined
        result = _associate(rig, kp, conf, skeleton, priors, opts, appearance)
    if (priors is not None and len(priors)) or len(rig) > opts.seed_partners + 1:
        # people a wrong prediction or the restricted seeding missed, among the detections nobody took
        result = _recover_unassigned(rig, kp, conf, skeleton, result, opts, appearance)
    return result


def _recover_unassigned(rig: Rig, kp: FloatArray, conf: FloatArray, skeleton: Skeleton, a: FrameAssociation,
                        opts: AssociationOptions, appearance: FloatArray | None) -> FrameAssociation:
    """People found among the detections nobody took, appended after the others."""
    free = (a.labels < 0) & (conf >= opts.min_confidence).any(-1)
    if len(set(np.nonzero(free)[0].tolist())) < opts.min_views:
        return a
    extra = _associate(rig, np.where(free[..., None, None], kp, np.nan), np.where(free[..., None], conf, 0.0),
                       skeleton, None, opts, appearance)
    if not len(extra.points_3d):
        return a
    if len(a.points_3d):  # leftovers of a person already found (a second detection of them) are not a new person
        near = _mean_distance(extra.points_3d, a.points_3d).min(1) < 2 * opts.merge_distance_m
        if near.all():
            return a
        keep = np.nonzero(~near)[0]
        remap = np.full(len(near), -1, np.int64)
        remap[keep] = np.arange(len(keep))
        extra = FrameAssociation(np.where(extra.labels >= 0, remap[np.maximum(extra.labels, 0)], -1),
                                 extra.swapped, extra.points_3d[keep], extra.reproj_error_px[keep],
                                 extra.n_views[keep], extra.confidence[keep])
    K = len(a.points_3d)
    labels = np.where(extra.labels >= 0, extra.labels + K, a.labels)
    return FrameAssociation(labels, a.swapped | extra.swapped, np.concatenate([a.points_3d, extra.points_3d]),
                            np.concatenate([a.reproj_error_px, extra.reproj_error_px]),
                            np.concatenate([a.n_views, extra.n_views]),
                            np.concatenate([a.confidence, extra.confidence]))


def _associate(rig: Rig, kp: FloatArray, conf: FloatArray, skeleton: Skeleton, priors: FloatArray | None,
               opts: AssociationOptions, appearance: FloatArray | None = None) -> FrameAssociation:
    C, P = conf.shape[:2]
    r = _rays(rig, kp, conf, skeleton, opts, appearance)
    pairs, _ = _pair_candidates(r, opts, seed_view_pairs(rig, opts.seed_partners))
    cands = pairs if priors is None or not len(priors) else np.concatenate([priors, pairs])
    centres = _suppress(cands, opts.merge_distance_m)
    labels, swapped = np.full(len(r.view), -1, np.int64), np.zeros(len(r.view), bool)
    for _ in range(3):  # E-M, then merge coinciding people / dissolve ghosts and run E-M again
        for _ in range(opts.max_iterations):
            new, swapped = _assign(r, centres, opts, labels)
            centres, new = _triangulate(rig, kp, conf, skeleton, r, new, swapped, len(centres), opts)
            if np.array_equal(new, labels):
                break
            labels = new
        fixed = _merge_people(centres, labels, r.view, opts.merge_distance_m)
        if fixed is None:
            fixed = _dissolve_ghosts(r, centres, labels, opts)
        if fixed is None:
            break
        centres = fixed
    return _result(rig, kp, conf, skeleton, r, labels, swapped, (C, P), opts)


def _assign(r: _Rays, centres: FloatArray, opts: AssociationOptions, previous: NDArray[np.int64]
            ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """E-step: geometric cost (+ appearance against the members of the previous step), exact assignment."""
    cost = _point_ray_cost(centres, r.origin, r.direction, r.weight, opts)
    if r.appearance is not None and opts.appearance_weight_m > 0 and (previous >= 0).any():
        mean = np.full((len(centres), *r.appearance.shape[1:]), np.nan)
        for k in range(len(centres)):
            members = r.appearance[previous == k]
            if len(members):
                mean[k] = _nanmean0(members)
        d_app = appearance_distance(r.appearance[:, None], mean[None])  # (D, K)
        cost = cost + opts.appearance_weight_m * np.nan_to_num(d_app, nan=0.0)
    swapped = np.zeros(cost.shape, bool)
    if opts.fix_swaps:
        cost_sw = _point_ray_cost(centres, r.origin, r.direction_swapped, r.weight_swapped, opts)
        swapped = cost_sw < 0.8 * cost  # a clear gain only: symmetric poses stay as detected
        cost = np.where(swapped, cost_sw, cost)
    labels = enforce_min_views(assign_to_clusters(cost, r.view, opts.max_cost_m), opts.min_views)
    sw = np.zeros(len(labels), bool)
    has = labels >= 0
    sw[has] = swapped[np.nonzero(has)[0], labels[has]]
    return labels, sw


def _observations(kp: FloatArray, conf: FloatArray, skeleton: Skeleton, r: _Rays, labels: NDArray[np.int64],
                  swapped: NDArray[np.bool_], K: int) -> tuple[FloatArray, FloatArray]:
    """(C, K, J, 2) and (C, K, J): each person's detection per view (left/right undone where swapped)."""
    C, _, J = conf.shape
    obs, w = np.full((C, K, J, 2), np.nan), np.zeros((C, K, J))
    perm = skeleton.flip_permutation
    for d in np.nonzero(labels >= 0)[0]:
        c, p, k = r.view[d], r.slot[d], labels[d]
        idx = perm if swapped[d] else np.arange(J)
        obs[c, k], w[c, k] = kp[c, p, idx], conf[c, p, idx]
    return obs, w


def _triangulate(rig: Rig, kp: FloatArray, conf: FloatArray, skeleton: Skeleton, r: _Rays,
                 labels: NDArray[np.int64], swapped: NDArray[np.bool_], K: int, opts: AssociationOptions
                 ) -> tuple[FloatArray, NDArray[np.int64]]:
    """M-step: every person with members triangulated; people without members dropped (labels renumbered)."""
    used = np.unique(labels[labels >= 0])
    remap = np.full(max(K, 1), -1, np.int64)
    remap[used] = np.arange(len(used))
    labels = np.where(labels >= 0, remap[np.maximum(labels, 0)], -1)
    obs, w = _observations(kp, conf, skeleton, r, labels, swapped, len(used))
    res = triangulate_rig(rig, obs, w, opts.triangulation)
    return res.points_3d, labels


def _dissolve_ghosts(r: _Rays, centres: FloatArray, labels: NDArray[np.int64], opts: AssociationOptions
                     ) -> FloatArray | None:
    """Centres without the two-view people that a bigger person could take a member of; None when there are none.

    Two wrong detections in two views can meet in space by chance (a "ghost"). A real person seen in two views
    only has detections no one else explains; a ghost steals a detection that a person seen in more views
    explains within the gate. Dissolving it gives the detection back (Rule 1 then removes the rest).
    """
    sizes = np.bincount(labels[labels >= 0], minlength=len(centres))
    cost = _point_ray_cost(centres, r.origin, r.direction, r.weight, opts)  # (D, K)
    ghosts = []
    for k in np.nonzero(sizes == opts.min_views)[0]:
        members = np.nonzero(labels == k)[0]
        bigger = np.nonzero(sizes > sizes[k])[0]
        for d in members:
            for m in bigger:
                taken = (labels == m) & (r.view == r.view[d])
                if cost[d, m] <= opts.max_cost_m and not taken.any():
                    ghosts.append(k)
                    break
            else:
                continue
            break
    if not ghosts:
        return None
    return np.delete(centres, ghosts, axis=0)


def _nanmean0(x: FloatArray) -> FloatArray:
    """Mean over axis 0 ignoring NaN; NaN where nothing is finite (without numpy's empty-slice warning)."""
    n = np.isfinite(x).sum(0)
    return np.where(n > 0, np.nansum(x, 0) / np.maximum(n, 1), np.nan)


def _merge_people(centres: FloatArray, labels: NDArray[np.int64], view: NDArray[np.int64], merge_m: float
                  ) -> FloatArray | None:
    """Centres with coinciding people (close skeletons, disjoint views) merged; None when nothing merges."""
    K = len(centres)
    if K < 2:
        return None
    dist = _mean_distance(centres, centres)
    views = [set(view[labels == k].tolist()) for k in range(K)]
    gone: set[int] = set()
    out = []
    for k in range(K):
        if k in gone:
            continue
        group = [k] + [m for m in range(k + 1, K) if m not in gone and dist[k, m] < merge_m
                       and not views[k] & views[m]]
        gone.update(group)
        out.append(_nanmean0(centres[group]) if len(group) > 1 else centres[k])
    return None if len(out) == K else np.array(out)


def _result(rig: Rig, kp: FloatArray, conf: FloatArray, skeleton: Skeleton, r: _Rays, labels: NDArray[np.int64],
            swapped: NDArray[np.bool_], shape: tuple[int, int], opts: AssociationOptions) -> FrameAssociation:
    K = int(labels.max()) + 1 if len(labels) and labels.max() >= 0 else 0
    obs, w = _observations(kp, conf, skeleton, r, labels, swapped, K)
    res = triangulate_rig(rig, obs, w, opts.triangulation)
    lab, sw = np.full(shape, -1, np.int64), np.zeros(shape, bool)
    lab[r.view, r.slot], sw[r.view, r.slot] = labels, swapped
    used = res.views_used
    conf = np.where(res.ok, (w * used).sum(0) / np.maximum(used.sum(0), 1), 0.0)
    return FrameAssociation(lab, sw, res.points_3d, res.reproj_error_px, res.n_views, conf)


def _join_fragments(a: FrameAssociation, kp: FloatArray, conf: FloatArray, skeleton: Skeleton,
                    opts: AssociationOptions) -> tuple[FloatArray, FloatArray] | None:
    """Detections with the two fragments of one person joined per view, or None when no two people are fragments.

    Two people are fragments of one when their joints barely overlap (≤ 2 shared, those within
    ``merge_distance_m``), some bone of the skeleton links a joint of one to a joint of the other with a
    plausible length (0.05-0.7 m), and in every view that saw both, their detections share no confident joint.
    """
    X = a.points_3d
    K = len(X)
    have: NDArray[np.bool_] = np.asarray(np.isfinite(X).all(-1))  # (K, J)
    bones = skeleton.bone_indices
    for k in range(K):
        for m in range(k + 1, K):
            shared = have[k] & have[m]
            if shared.sum() > 2 or not have[k].any() or not have[m].any():
                continue
            if shared.any() and np.linalg.norm(X[k, shared] - X[m, shared], axis=-1).max() > opts.merge_distance_m:
                continue
            links = [(i, j) for i, j in bones if (have[k, i] and have[m, j] and not have[k, j])
                     or (have[m, i] and have[k, j] and not have[m, j])]
            lengths = [np.linalg.norm((X[k, i] if have[k, i] else X[m, i]) - (X[m, j] if have[m, j] else X[k, j]))
                       for i, j in links]
            if not lengths or not all(0.05 <= v <= 0.7 for v in lengths):
                continue
            joined = _join_in_views(a, kp, conf, k, m, opts.min_confidence)
            if joined is not None:
                return joined
    return None


def _join_in_views(a: FrameAssociation, kp: FloatArray, conf: FloatArray, k: int, m: int, min_conf: float
                   ) -> tuple[FloatArray, FloatArray] | None:
    kp, conf = kp.copy(), conf.copy()
    for c in range(conf.shape[0]):
        pk, pm = np.nonzero(a.labels[c] == k)[0], np.nonzero(a.labels[c] == m)[0]
        if not len(pk) or not len(pm):
            continue
        p, q = int(pk[0]), int(pm[0])
        if ((conf[c, p] >= min_conf) & (conf[c, q] >= min_conf)).any():
            return None  # the same joint seen twice in one view: two people, not fragments
        take = conf[c, q] > conf[c, p]
        kp[c, p, take], conf[c, p, take] = kp[c, q, take], conf[c, q, take]
        kp[c, q], conf[c, q] = np.nan, 0.0
    return kp, conf
