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
from .model import JOINTS, PARENTS, TO_CANONICAL, BodyModel, Shape, forward_kinematics, rotation_aligning, wahba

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
        return skeleton_from_body(self.positions, skeleton)


def skeleton_from_body(positions: FloatArray, skeleton: Skeleton) -> FloatArray:
    """(T, J, 3) m: body points (T, 25, 3) as a polypose skeleton's joints (by name; NaN for those the body lacks)."""
    canon = np.full(positions.shape[:1] + (len(TARGETS), 3), np.nan)
    for j, name in enumerate(JOINTS):
        if name in TO_CANONICAL:
            canon[:, TARGETS.index(TO_CANONICAL[name])] = positions[:, j]
    canon[:, TARGETS.index("head_top")] = positions[:, 24]
    return convert_joints(canon, TARGETS, skeleton)[0]


def body_points(points: FloatArray, skeleton: Skeleton, confidence: FloatArray | None = None
                ) -> FloatArray:
    """The body joints (..., 25, D) a skeleton's joints (..., J, D) give.

    (..., 25, D): the body joints a skeleton's joints (..., J, D) give by name or derive directly (neck, pelvis,
    head bottom and top), NaN for the others (spine, collars, hands).
    """
    return body_points_confidence(points, skeleton, confidence)[0]


def body_points_confidence(points: FloatArray, skeleton: Skeleton, confidence: FloatArray | None = None
                           ) -> tuple[FloatArray, FloatArray]:
    """:func:`body_points` and their confidence (..., 25) (derived joints: the lowest of their sources')."""
    canon, conf = convert_joints(points, skeleton, TARGETS, confidence)
    out = np.full(canon.shape[:-2] + (25, canon.shape[-1]), np.nan)
    c = np.zeros(canon.shape[:-2] + (25,))
    for j, name in enumerate(JOINTS):
        if name in TO_CANONICAL:
            out[..., j, :] = canon[..., TARGETS.index(TO_CANONICAL[name]), :]
            c[..., j] = conf[..., TARGETS.index(TO_CANONICAL[name])]
    out[..., 24, :] = canon[..., TARGETS.index("head_top"), :]
    c[..., 24] = conf[..., TARGETS.index("head_top")]
    return out, c


def body_targets(points: FloatArray, skeleton: Skeleton, rest: BodyModel) -> FloatArray:
    """(T, 25, 3) m: a target for every body joint (and the head top) from a skeleton's joints, NaN where unknown."""
    out = body_points(points, skeleton)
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


def fit_to_joints(points: FloatArray, skeleton: Skeleton, rest: BodyModel | None = None, refine: bool = True,
                  fixed_model: bool = False) -> BodyFit:
    """Fit the body to (T, J, 3) m joints of ``skeleton`` (NaN = missing).

    ``refine``: after the analytic pass, per frame, least squares over all rotations and the root position of the
    distances between the body's joints and the joints the skeleton really has (not the derived spine, collars,
    hands), with a weak pull (``REG`` per radian) towards the analytic rotations for what the joints leave free.
    ``fixed_model``: keep ``rest``'s bone lengths (e.g. a body from :func:`fit_shape`) instead of measuring each bone.
    """
    rest = rest or BodyModel.from_shape()
    targets = body_targets(np.asarray(points, float), skeleton, rest)
    model = rest
    if not fixed_model:
        lengths = _lengths(targets, rest)
        model = rest.with_bone_lengths(lengths[:24])
        if len(lengths) == 25:
            model = BodyModel(model.offsets, rest.head_top_offset / np.linalg.norm(rest.head_top_offset)
                              * lengths[24], rest.shape)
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
    root = fill_rows(np.where(np.isfinite(targets[:, 0]), targets[:, 0], np.nan))
    if refine:
        observed = _observed_joints(skeleton)
        for t in range(T):
            local[t], root[t] = _refine(model, local[t], root[t], targets[t], observed)
    pos, _ = forward_kinematics(model, local, root)
    canon_fit = BodyFit(model, local, root, pos, np.zeros(0))
    fitted = canon_fit.to_skeleton(skeleton)
    err = np.linalg.norm(fitted - np.asarray(points, float), axis=-1)
    return BodyFit(model, local, root, pos, err)


#: Distances the shape fit matches (body point pairs): hip width, leg bones, trunk, shoulder width, arm bones, neck.
#: Not the head top: skeletons derive it below the crown, which the stature (``height_m``) reaches.
SHAPE_MEASURES = tuple((JOINTS.index(a), JOINTS.index(b)) for a, b in (
    ("left_hip", "right_hip"), ("left_hip", "left_knee"), ("right_hip", "right_knee"), ("left_knee", "left_ankle"),
    ("right_knee", "right_ankle"), ("left_ankle", "left_foot"), ("right_ankle", "right_foot"), ("pelvis", "neck"),
    ("left_shoulder", "right_shoulder"), ("left_shoulder", "left_elbow"), ("right_shoulder", "right_elbow"),
    ("left_elbow", "left_wrist"), ("right_elbow", "right_wrist"), ("neck", "head")))


#: How much a limb / torso scale of 1 ± 1 costs in the shape fit, as metres of measure error: the scales and the
#: height overlap (height x scale), so without a pull the fit trades one for the other.
SHAPE_PRIOR_M = 0.3


def _rest_distances(shape: Shape) -> FloatArray:
    pos, _ = forward_kinematics(BodyModel.from_shape(shape), np.eye(3)[None, None].repeat(24, 1), np.zeros((1, 3)))
    a, b = np.array(SHAPE_MEASURES).T
    return np.linalg.norm(pos[0, a] - pos[0, b], axis=-1)


def fit_shape(points: FloatArray, skeleton: Skeleton) -> Shape:
    """The semantic shape fitted to a sequence's joints.

    The semantic shape (height, leg/arm/torso scales, shoulder and hip width) whose T-pose best matches the
    sequence's median distances (``SHAPE_MEASURES``) between the joints of (T, J, 3) m ``points``.
    """
    return fit_shape_to_body_points(body_points(np.asarray(points, float), skeleton))


def fit_shape_to_body_points(bp: FloatArray) -> Shape:
    """:func:`fit_shape` of body points (T, 25, 3) m directly (NaN where not seen)."""
    a, b = np.array(SHAPE_MEASURES).T
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # measures never seen
        seen = np.nanmedian(np.linalg.norm(bp[:, a] - bp[:, b], axis=-1), axis=0)
    ok = np.isfinite(seen)
    if ok.sum() < 6:
        raise ValueError(f"fit_shape: {int(ok.sum())} of {len(seen)} body measures seen; at least 6 needed")

    def shape(x: FloatArray) -> Shape:
        return Shape(float(x[0]), float(x[1]), float(x[2]), float(x[3]), float(x[4]), float(x[5]))

    def residual(x: FloatArray) -> FloatArray:  # the scales are pulled to 1 (SHAPE_PRIOR_M per unit of scale)
        return np.concatenate([(_rest_distances(shape(x)) - seen)[ok], SHAPE_PRIOR_M * (x[1:4] - 1.0)])

    d = Shape()
    x0 = np.array([d.height_m, 1.0, 1.0, 1.0, 0.21 * d.height_m, 0.11 * d.height_m])
    sol = least_squares(residual, x0, bounds=([1.0, 0.6, 0.6, 0.6, 0.1, 0.05], [2.4, 1.5, 1.5, 1.5, 0.7, 0.5]))
    return shape(sol.x)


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


def fill_rows(x: FloatArray, ok: NDArray[np.bool_] | None = None) -> FloatArray:
    """Rows not ``ok`` (default: not all finite) copied from the nearest earlier (else later) ok row; zeros if none."""
    good = np.asarray(np.isfinite(x).all(axis=tuple(range(1, x.ndim))) if ok is None else ok, bool)
    if not good.any():
        return np.zeros_like(x)
    idx = np.where(good, np.arange(len(x)), 0)
    np.maximum.accumulate(idx, out=idx)
    idx[:int(np.argmax(good))] = int(np.argmax(good))
    return x[idx]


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


def fit_weak_camera(positions: FloatArray, px: FloatArray, weights: FloatArray, image_width: int) -> FloatArray:
    """IPose's weak-perspective camera per frame (paper §3): ``(t_x, t_y, s_x, s_y)`` (T, 4).

    Per frame and axis, weighted linear least squares of ``u = x 2 / w - 1 = s X + s t`` over the joints seen
    (``positions`` (T, K, 3) model frame — x right, y down —, ``px`` (T, K, 2), ``weights`` (T, K) ≥ 0, NaN or 0 =
    unseen). Frames with fewer than 2 joints seen get NaN.
    """
    X = np.asarray(positions, float)[..., :2]
    u = np.asarray(px, float) * (2.0 / image_width) - 1.0
    w = np.where(np.isfinite(u).all(-1) & np.isfinite(X).all(-1), np.nan_to_num(np.asarray(weights, float)), 0.0)
    X, u = np.nan_to_num(X), np.nan_to_num(u)
    out = np.full((X.shape[0], 4), np.nan)
    for t in range(X.shape[0]):
        if (w[t] > 0).sum() < 2:
            continue
        for axis in range(2):
            A = np.stack([X[t, :, axis], np.ones(X.shape[1])], axis=-1) * np.sqrt(w[t])[:, None]
            (s, st), *_ = np.linalg.lstsq(A, u[t, :, axis] * np.sqrt(w[t]), rcond=None)
            out[t, axis], out[t, 2 + axis] = st / s, s
    return out
