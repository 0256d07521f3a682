"""Fitting the body to 3D joints: bone lengths shared over the sequence, rotations per frame.

1. Targets: the skeleton's joints converted by name (``convert_joints``: neck, pelvis, head joints derived when the
   skeleton lacks them); the spine is split in four equal parts along pelvis → neck, the collars sit where the rest
   pose puts them between the neck and the shoulders, the hands continue the forearms.
2. Bone lengths: the median over the frames of each observed bone (least squares for one length seen many times
   is the mean; the median resists the odd swapped frame), the rest model's where a bone is never seen.
3. Rotations, top-down: each joint's global rotation is the Wahba (Kabsch) solution taking its children's rest
   directions onto the observed ones; a joint with one child also uses the grandchild (weight 0.1) to fix the twist,
   or keeps its parent's twist (minimal rotation) when there is none. A joint unseen in a frame keeps its local
   rotation of the previous frame.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from ..conventions import FloatArray
from ..skeleton import Skeleton, _sym, convert_joints
from .model import JOINTS, PARENTS, TO_CANONICAL, BodyModel, forward_kinematics, rotation_aligning, wahba

#: What fitting reads of a skeleton (canonical names).
#: Pull of the refinement towards the analytic rotations, per radian (what the joints leave free).
REG = 0.01

TARGETS = Skeleton("BODY_TARGETS", (*TO_CANONICAL.values(), "head_top"),
                   _sym(("side_hip", "side_knee"), ("side_knee", "side_ankle")))


@dataclass(frozen=True, eq=False)
class BodyFit:
    """A fitted sequence.

    Attributes
    ----------
    model : BodyModel with the sequence's bone lengths
    local_rotations : (T, 24, 3, 3)
    root_position : (T, 3) m
    positions : (T, 25, 3) m, forward kinematics of the fit (24 joints + head top)
    error_m : (T, J) distance of every target joint (in the input skeleton's order) to the fit, NaN where unseen
    """

    model: BodyModel
    local_rotations: FloatArray
    root_position: FloatArray
    positions: FloatArray
    error_m: FloatArray

    def to_skeleton(self, skeleton: Skeleton) -> FloatArray:
        """(T, J, 3) m: the fitted joints in a polypose skeleton (by name; NaN for joints the body lacks)."""
        canon = np.full(self.positions.shape[:1] + (len(TARGETS), 3), np.nan)
        for j, name in enumerate(JOINTS):
            if name in TO_CANONICAL:
                canon[:, TARGETS.index(TO_CANONICAL[name])] = self.positions[:, j]
        canon[:, TARGETS.index("head_top")] = self.positions[:, 24]
        return convert_joints(canon, TARGETS, skeleton)[0]


def body_targets(points: FloatArray, skeleton: Skeleton, rest: BodyModel) -> FloatArray:
    """(T, 25, 3) m: a target for every body joint (and the head top) from a skeleton's joints, NaN where unknown."""
    canon = convert_joints(points, skeleton, TARGETS)[0]
    T = canon.shape[0]
    out = np.full((T, 25, 3), np.nan)
    for j, name in enumerate(JOINTS):
        if name in TO_CANONICAL:
            out[:, j] = canon[:, TARGETS.index(TO_CANONICAL[name])]
    out[:, 24] = canon[:, TARGETS.index("head_top")]
    pelvis, neck = out[:, 0], out[:, JOINTS.index("neck")]
    for k, name in enumerate(("spine1", "spine2", "spine3"), start=1):
        out[:, JOINTS.index(name)] = pelvis + (neck - pelvis) * k / 4
    for side in ("left", "right"):
        sh = out[:, JOINTS.index(f"{side}_shoulder")]
        o_col = rest.offsets[JOINTS.index(f"{side}_collar")]
        o_sh = rest.offsets[JOINTS.index(f"{side}_shoulder")]
        frac = float(np.linalg.norm(o_col[:2])) / max(float(np.linalg.norm(o_col[:2] + o_sh[:2])), 1e-9)
        out[:, JOINTS.index(f"{side}_collar")] = neck + (sh - neck) * frac
        wr, el = out[:, JOINTS.index(f"{side}_wrist")], out[:, JOINTS.index(f"{side}_elbow")]
        d = wr - el
        with np.errstate(invalid="ignore", divide="ignore"):
            d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        out[:, JOINTS.index(f"{side}_hand")] = wr + d * rest.bone_lengths[JOINTS.index(f"{side}_hand")]
    return out


def _lengths(targets: FloatArray, rest: BodyModel) -> FloatArray:
    lengths = rest.bone_lengths.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # bones never seen
        for j in range(1, 24):
            d = np.linalg.norm(targets[:, j] - targets[:, PARENTS[j]], axis=-1)
            if np.isfinite(d).sum() >= 1:
                lengths[j] = float(np.nanmedian(d))
        head_top = np.nanmedian(np.linalg.norm(targets[:, 24] - targets[:, JOINTS.index("head")], axis=-1))
    return lengths if not np.isfinite(head_top) else np.r_[lengths, head_top]


def fit_to_joints(points: FloatArray, skeleton: Skeleton, rest: BodyModel | None = None, refine: bool = True
                  ) -> BodyFit:
    """Fit the body to (T, J, 3) m joints of ``skeleton`` (NaN = missing).

    ``refine``: after the analytic pass, per frame, least squares over all rotations and the root position of the
    distances between the body's joints and the joints the skeleton really has (not the derived spine, collars,
    hands), with a weak pull (``REG`` per radian) towards the analytic rotations for what the joints leave free.
    """
    rest = rest or BodyModel.from_shape()
    targets = body_targets(np.asarray(points, float), skeleton, rest)
    lengths = _lengths(targets, rest)
    model = rest.with_bone_lengths(lengths[:24])
    if len(lengths) == 25:
        model = BodyModel(model.offsets, rest.head_top_offset / np.linalg.norm(rest.head_top_offset) * lengths[24],
                          rest.shape)
    T = targets.shape[0]
    local = np.broadcast_to(np.eye(3), (T, 24, 3, 3)).copy()
    glob = np.empty((T, 24, 3, 3))
    for t in range(T):
        for j in range(24):
            parent_R = glob[t, PARENTS[j]] if j else np.eye(3)
            R = _joint_rotation(targets[t], j, model, parent_R)
            if R is None:  # unseen: keep the previous local rotation
                R = parent_R @ (local[t - 1, j] if t else np.eye(3))
            glob[t, j] = R
            local[t, j] = parent_R.T @ R
    root = _fill(np.where(np.isfinite(targets[:, 0]), targets[:, 0], np.nan))
    if refine:
        observed = _observed_joints(skeleton)
        for t in range(T):
            local[t], root[t] = _refine(model, local[t], root[t], targets[t], observed)
    pos, _ = forward_kinematics(model, local, root)
    canon_fit = BodyFit(model, local, root, pos, np.zeros(0))
    fitted = canon_fit.to_skeleton(skeleton)
    err = np.linalg.norm(fitted - np.asarray(points, float), axis=-1)
    return BodyFit(model, local, root, pos, err)


def _observed_joints(skeleton: Skeleton) -> NDArray[np.intp]:
    """Body joints (0-24, 24 = head top) whose targets come from joints the skeleton has or derives directly."""
    names = {**{n: JOINTS.index(b) for b, n in TO_CANONICAL.items()}, "head_top": 24}
    direct = set(skeleton.joints) | {"neck", "pelvis", "head_bottom", "head_top"}
    return np.array(sorted(i for n, i in names.items() if n in direct), dtype=np.intp)


def _refine(model: BodyModel, local: FloatArray, root: FloatArray, targets: FloatArray,
            observed: NDArray[np.intp]) -> tuple[FloatArray, FloatArray]:
    """One frame's least-squares rotations (24, 3, 3) and root (3,) against the observed targets."""
    ok = observed[np.isfinite(targets[observed]).all(-1)]
    if len(ok) < 3:
        return local, root
    r0 = Rotation.from_matrix(local).as_rotvec().ravel()
    n = 3 + 72
    h = 1e-6

    def joints(X: FloatArray) -> FloatArray:  # (B, 75) → (B, K*3), every candidate in one batched FK
        L = Rotation.from_rotvec(X[:, 3:].reshape(-1, 3)).as_matrix().reshape(len(X), 24, 3, 3)
        return forward_kinematics(model, L, X[:, :3])[0][:, ok].reshape(len(X), -1)

    def residual(x: FloatArray) -> FloatArray:
        return np.concatenate([joints(x[None])[0] - targets[ok].ravel(), REG * (x[3:] - r0)])

    def jacobian(x: FloatArray) -> FloatArray:  # forward differences, batched
        X = np.vstack([x, x + h * np.eye(n)])
        Y = joints(X)
        return np.vstack([((Y[1:] - Y[0]) / h).T, np.hstack([np.zeros((72, 3)), REG * np.eye(72)])])

    sol = least_squares(residual, np.concatenate([root, r0]), jac=jacobian, method="lm", max_nfev=100)
    return Rotation.from_rotvec(sol.x[3:].reshape(24, 3)).as_matrix(), sol.x[:3]


def _fill(x: FloatArray) -> FloatArray:
    """Missing rows carried from the nearest earlier (else later) finite row; zeros if none."""
    out = x.copy()
    ok = np.isfinite(out).all(-1)
    if not ok.any():
        return np.zeros_like(out)
    idx = np.where(ok, np.arange(len(out)), 0)
    np.maximum.accumulate(idx, out=idx)
    first = int(np.argmax(ok))
    idx[:first] = first
    return out[idx]


def _joint_rotation(targets: FloatArray, j: int, model: BodyModel, parent_R: FloatArray) -> FloatArray | None:
    """Global rotation of joint j from the observed directions to its children (None when none is seen)."""
    kids = list(np.flatnonzero(np.equal(PARENTS, j)))
    extra = [(24, JOINTS.index("head"))] if JOINTS[j] == "head" else []
    rest_dirs, obs_dirs, weights = [], [], []
    for c in kids:
        rest_dirs.append(model.offsets[c])
        obs_dirs.append(targets[c] - targets[j])
        weights.append(1.0)
    for top, _head in extra:
        rest_dirs.append(model.head_top_offset)
        obs_dirs.append(targets[top] - targets[j])
        weights.append(1.0)
    if len(kids) == 1:  # the grandchild fixes the twist
        for g in np.flatnonzero(np.equal(PARENTS, kids[0])):
            rest_dirs.append(model.offsets[kids[0]] + model.offsets[g])
            obs_dirs.append(targets[g] - targets[j])
            weights.append(0.1)
    rd, od, w = np.array(rest_dirs).reshape(-1, 3), np.array(obs_dirs).reshape(-1, 3), np.array(weights)
    ok = np.isfinite(od).all(-1) & (np.linalg.norm(rd, axis=-1) > 1e-9) & (np.linalg.norm(od, axis=-1) > 1e-9)
    if not ok[:max(len(kids), 1)].any() and not (extra and ok[len(kids):len(kids) + 1].any()):
        return None
    rd = rd[ok] / np.linalg.norm(rd[ok], axis=-1, keepdims=True)
    od = od[ok] / np.linalg.norm(od[ok], axis=-1, keepdims=True)
    if len(rd) == 1:  # one direction: the smallest turn from the parent's frame
        return rotation_aligning(parent_R @ rd[0], od[0]) @ parent_R
    return wahba(rd, od, w[ok])
