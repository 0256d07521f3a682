"""Pose mode (iPose §5.2): a 2D joint-handle drag becomes a 3D rotation change under the joint's constraint.

Joint classes on the 24-joint body (Fig. 3(d)); 15 of them carry handles:

- fixed-based (no handle): pelvis, spine1, spine2, hips, collars, shoulders — they move with the torso;
- first-level: elbows, knees, chest (``spine3``) — the fixed-based parent and the second-level child stay put, so
  the joint moves on the **ring** of points at both bone lengths from them;
- second-level: wrists, ankles, neck — **two-bone IK** with the first-level parent: the 2D target is lifted onto
  the *minimum-skew view plane* (the plane through the joint's current position facing the camera), the
  first-level joint bends until base–target and base–joint distances agree, then the chain turns at the base
  (Fig. 5(d)). A straight chain bends towards its T-pose bend direction carried by the first-level joint
  (``BEND_DIRECTION``); a bent chain keeps its current bend plane (set it with the first-level handle);
- end-effectors: hands, feet, head — the **sphere** of the bone length around the parent.

Ring and sphere have two sides that project alike; the heuristic of the paper picks the side that keeps the
sign of the joint's depth relative to its parent (base) in the pose at the start of the drag and makes the
absolute relative depth grow. Every change is a rotation, so bone lengths are those of the model, exactly.

All solvers are functions of the pose at the start of the drag (not the last preview): a drag is replayable from
its start pose and its target alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.optimize import minimize_scalar

from ..body.model import JOINTS, PARENTS, BodyModel, forward_kinematics, rotation_aligning
from ..body.surface import HEAD_TOP
from ..conventions import FloatArray
from .views import View


class JointClass(Enum):
    """The paper's four joint classes (Fig. 3(d))."""

    FIXED = "fixed-based"
    FIRST_LEVEL = "first-level"
    SECOND_LEVEL = "second-level"
    END_EFFECTOR = "end-effector"


def _classes() -> dict[int, JointClass]:
    out = {JOINTS.index(n): JointClass.FIXED for n in ("pelvis", "spine1", "spine2")}
    for s in ("left", "right"):
        out.update({JOINTS.index(f"{s}_{n}"): JointClass.FIXED for n in ("hip", "collar", "shoulder")})
        out.update({JOINTS.index(f"{s}_{n}"): JointClass.FIRST_LEVEL for n in ("elbow", "knee")})
        out.update({JOINTS.index(f"{s}_{n}"): JointClass.SECOND_LEVEL for n in ("wrist", "ankle")})
        out.update({JOINTS.index(f"{s}_{n}"): JointClass.END_EFFECTOR for n in ("hand", "foot")})
    out[JOINTS.index("spine3")] = JointClass.FIRST_LEVEL
    out[JOINTS.index("neck")] = JointClass.SECOND_LEVEL
    out[JOINTS.index("head")] = JointClass.END_EFFECTOR
    out[HEAD_TOP] = JointClass.END_EFFECTOR  # not a handle: snapping moves it (the head's orientation)
    return out


JOINT_CLASS = _classes()
#: The 15 joints with a 2D handle, in the body's joint order.
HANDLES = tuple(j for j in range(24) if JOINT_CLASS[j] is not JointClass.FIXED)
#: First-level joint → its second-level child (the other children, e.g. the chest's collars, ride along).
SECOND_OF = {JOINTS.index("spine3"): JOINTS.index("neck"),
             **{JOINTS.index(f"{s}_{a}"): JOINTS.index(f"{s}_{b}") for s in ("left", "right")
                for a, b in (("elbow", "wrist"), ("knee", "ankle"))}}
#: Direction (body rest frame, carried by the first-level joint's rotation) a straight chain's outer bone bends to:
#: forearms and the neck forwards, shanks backwards.
BEND_DIRECTION = {JOINTS.index("spine3"): np.array([0, 1.0, 0]),
                  **{JOINTS.index(f"{s}_elbow"): np.array([0, 1.0, 0]) for s in ("left", "right")},
                  **{JOINTS.index(f"{s}_knee"): np.array([0, -1.0, 0]) for s in ("left", "right")}}


def parent_of(j: int) -> int:
    """Parent body point of joint j (the head top's is the head)."""
    return JOINTS.index("head") if j == HEAD_TOP else int(PARENTS[j])


@dataclass(frozen=True, eq=False)
class Pose:
    """One frame of a body: local rotations (24, 3, 3) (the root's relative to the model/world frame), root (3,) m."""

    local: FloatArray
    root: FloatArray

    def fk(self, model: BodyModel) -> tuple[FloatArray, FloatArray]:
        """Positions (25, 3) m and global rotations (24, 3, 3)."""
        P, R = forward_kinematics(model, self.local[None], self.root[None])
        return P[0], R[0]


def rotate_global(model: BodyModel, pose: Pose, joint: int, delta: FloatArray, R: FloatArray | None = None) -> Pose:
    """Turn ``joint`` (and everything below it) by the world-frame rotation ``delta`` (3, 3) about the joint."""
    if R is None:
        R = pose.fk(model)[1]
    local = pose.local.copy()
    if joint == 0:
        local[0] = delta @ R[0]
        return Pose(local, pose.root)
    p = int(PARENTS[joint])
    local[joint] = R[p].T @ delta @ R[joint]
    return Pose(local, pose.root)


def rotate_joint(model: BodyModel, pose: Pose, joint: int, rotvec_world: FloatArray) -> Pose:
    """The rotation widget's operation: turn a joint's subtree by an axis-angle (3,) rad given in the world frame."""
    from scipy.spatial.transform import Rotation

    return rotate_global(model, pose, joint, Rotation.from_rotvec(np.asarray(rotvec_world, float)).as_matrix())


def _unit(v: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else np.zeros(3)


def _swing(model: BodyModel, pose: Pose, joint: int, child_now: FloatArray, child_new: FloatArray) -> Pose:
    """Turn ``joint`` by the smallest rotation taking its child from ``child_now`` to ``child_new`` (same length)."""
    P, R = pose.fk(model)
    a, b = _unit(child_now - P[joint]), _unit(child_new - P[joint])
    if not a.any() or not b.any():
        return pose
    return rotate_global(model, pose, joint, rotation_aligning(a, b), R)


def _pick_side(view: View, candidates: list[tuple[float, FloatArray]], base: FloatArray, start_rel_depth: float,
               tol_px: float) -> FloatArray:
    """Among (2D distance, point) candidates within ``tol_px`` of the best, the paper's side heuristic."""
    best = min(d for d, _ in candidates)
    near = [p for d, p in candidates if d <= best + tol_px]
    if len(near) == 1 or abs(start_rel_depth) < 1e-12:
        return min(candidates, key=lambda c: c[0])[1]
    sign = np.sign(start_rel_depth)
    return max(near, key=lambda p: float(sign * (view.depth(p) - view.depth(base))))


# --- constraint surfaces ---------------------------------------------------------------------------------
def ring_point(view: View, base: FloatArray, outer: FloatArray, l1: float, l2: float, current: FloatArray,
               target_px: FloatArray, start_rel_depth: float, tol_px: float = 1.0, samples: int = 720) -> FloatArray:
    """The point at distance l1 from ``base`` and l2 from ``outer`` whose projection is nearest ``target_px``.

    The ring is sampled, every local minimum of the 2D distance refined (bounded scalar search on the angle), and
    the side picked among the minima within ``tol_px`` of the best (:func:`_pick_side`).
    """
    n = _unit(outer - base)
    d = float(np.linalg.norm(outer - base))
    if d < 1e-12 or not n.any():
        return current
    a = (l1 * l1 - l2 * l2 + d * d) / (2 * d)
    r = float(np.sqrt(max(l1 * l1 - a * a, 0.0)))
    c = base + a * n
    e1 = _unit((current - c) - np.dot(current - c, n) * n)
    if not e1.any():
        e1 = _unit(np.cross(n, [1.0, 0, 0]) if abs(n[0]) < 0.9 else np.cross(n, [0, 1.0, 0]))
    e2 = np.cross(n, e1)

    def point(phi: FloatArray | float) -> FloatArray:
        phi = np.asarray(phi, float)[..., None]
        return c + r * (np.cos(phi) * e1 + np.sin(phi) * e2)

    def dist2(phi: float) -> float:  # squared: smooth at an exact hit, where Brent's search converges fast
        return float(np.sum((view.project(point(phi)) - target_px) ** 2))

    phis = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    dd = np.linalg.norm(view.project(point(phis)) - target_px, axis=-1)
    minima = np.flatnonzero((dd <= np.roll(dd, 1)) & (dd <= np.roll(dd, -1)))
    step = 2 * np.pi / samples
    cands = []
    for k in minima:
        res = minimize_scalar(dist2, bounds=(phis[k] - step, phis[k] + step), method="bounded",
                              options={"xatol": 1e-12})
        phi = _gauss_newton_angle(lambda a: view.project(point(a)) - target_px, float(res.x))
        cands.append((float(np.sqrt(dist2(phi))), point(phi)))
    return _pick_side(view, cands, base, start_rel_depth, tol_px)


def _gauss_newton_angle(residual: Callable[[float], FloatArray], phi: float, steps: int = 4) -> float:
    """Polish an angle minimising |residual(φ)|² (2,) with Gauss–Newton steps (central-difference derivative)."""
    h = 1e-7
    for _ in range(steps):
        r = residual(phi)
        J = (residual(phi + h) - residual(phi - h)) / (2 * h)
        jj = float(J @ J)
        if jj < 1e-18:
            break
        new = phi - float(J @ r) / jj
        if np.sum(residual(new) ** 2) >= np.sum(r ** 2):
            break
        phi = new
    return phi


def sphere_point(view: View, centre: FloatArray, radius: float, target_px: FloatArray, start_rel_depth: float
                 ) -> FloatArray:
    """The point of a sphere projecting onto a pixel.

    The point of the sphere projecting onto ``target_px``: the heuristic's side of the two ray intersections,
    or, when the ray misses, the sphere's point nearest the ray (the best the constraint allows).
    """
    o, u = view.ray(target_px)
    w = o - centre
    b = float(np.dot(u, w))
    disc = b * b - (float(np.dot(w, w)) - radius * radius)
    if disc < 0:
        q = o - b * u  # the ray's point nearest the centre
        return centre + radius * _unit(q - centre)
    pts = [o + (-b - np.sqrt(disc)) * u, o + (-b + np.sqrt(disc)) * u]
    return _pick_side(view, [(0.0, p) for p in pts], centre, start_rel_depth, tol_px=0.0)


def view_plane_point(view: View, through: FloatArray, target_px: FloatArray) -> FloatArray:
    """Lift a pixel onto the minimum-skew view plane: the plane through ``through`` facing the camera."""
    o, u = view.ray(target_px)
    n = view.view_direction(through)
    return o + float(np.dot(through - o, n) / np.dot(u, n)) * u


def reachable_target(view: View, base: FloatArray, wanted: FloatArray, target_px: FloatArray, reach: float
                     ) -> FloatArray:
    """A 3D target the chain can reach, on the pixel's ray when possible.

    ``wanted`` if within ``reach`` of ``base``; else the point of the pixel's ray at that distance nearest it,
    or the fully stretched point towards the ray when the ray passes beyond reach.
    """
    if np.linalg.norm(wanted - base) <= reach:
        return wanted
    o, u = view.ray(target_px)
    w = o - base
    b = float(np.dot(u, w))
    disc = b * b - (float(np.dot(w, w)) - reach * reach)
    if disc < 0:
        return base + reach * _unit(o - b * u - base)
    t_wanted = float(np.dot(wanted - o, u))
    ts = np.array([-b - np.sqrt(disc), -b + np.sqrt(disc)])
    return o + ts[np.argmin(np.abs(ts - t_wanted))] * u


# --- the solvers ----------------------------------------------------------------------------------------
def two_bone(model: BodyModel, pose: Pose, first: int, target: FloatArray) -> Pose:
    """Two-bone IK towards a 3D target.

    Two-bone IK: bend ``first`` then turn its parent so that ``first``'s second-level child reaches ``target``
    (3,) (clipped to the chain's reach).
    """
    base, second = int(PARENTS[first]), SECOND_OF[first]
    P, R = pose.fk(model)
    B, J, C = P[base], P[first], P[second]
    l1, l2 = float(np.linalg.norm(J - B)), float(np.linalg.norm(C - J))
    d_t = float(np.clip(np.linalg.norm(target - B), abs(l1 - l2), l1 + l2))
    u, v = _unit(J - B), _unit(C - J)
    axis = np.cross(u, v)
    if np.linalg.norm(axis) < 1e-9:  # straight (or folded) chain: bend towards the T-pose bend direction
        axis = np.cross(u, R[first] @ BEND_DIRECTION[first])
    axis = _unit(axis)
    if axis.any():
        bend_now = float(np.arctan2(np.dot(np.cross(u, v), axis), np.dot(u, v)))
        cos_new = np.clip((l1 * l1 + l2 * l2 - d_t * d_t) / (2 * l1 * l2), -1.0, 1.0)
        bend_new = np.pi - float(np.arccos(cos_new))  # bend angle = π − interior angle
        from scipy.spatial.transform import Rotation

        delta = Rotation.from_rotvec(axis * (bend_new - bend_now)).as_matrix()
        pose = rotate_global(model, pose, first, delta, R)
    C_new = pose.fk(model)[0][second]
    if np.linalg.norm(target - B) > 1e-12:
        pose = _swing(model, pose, base, C_new, B + _unit(target - B) * np.linalg.norm(C_new - B))
    return pose


def drag_joint(model: BodyModel, start: Pose, view: View, joint: int, target_px: FloatArray) -> Pose:
    """The pose-mode update of a handle drag.

    The pose-mode update of a handle drag: ``joint`` moved towards ``target_px`` (2,) under its class's
    constraint, from the pose at the start of the drag.
    """
    target_px = np.asarray(target_px, float)
    cls = JOINT_CLASS[joint]
    P, _ = start.fk(model)
    if cls is JointClass.FIXED:
        raise ValueError(f"joint {JOINTS[joint]!r} is fixed-based: it has no handle (handles: "
                         f"{[JOINTS[j] for j in HANDLES]})")
    parent = parent_of(joint)
    rel0 = float(view.depth(P[joint]) - view.depth(P[parent]))
    if cls is JointClass.END_EFFECTOR:
        new = sphere_point(view, P[parent], float(np.linalg.norm(P[joint] - P[parent])), target_px, rel0)
        return _swing(model, start, parent, P[joint], new)
    if cls is JointClass.FIRST_LEVEL:
        outer = SECOND_OF[joint]
        l1 = float(np.linalg.norm(P[joint] - P[parent]))
        l2 = float(np.linalg.norm(P[outer] - P[joint]))
        new = ring_point(view, P[parent], P[outer], l1, l2, P[joint], target_px, rel0)
        pose = _swing(model, start, parent, P[joint], new)
        Pn = pose.fk(model)[0]
        return _swing(model, pose, joint, Pn[outer], P[outer])
    first = parent  # second-level: two-bone IK with its first-level parent
    base = int(PARENTS[first])
    reach = float(np.linalg.norm(P[first] - P[base]) + np.linalg.norm(P[joint] - P[first]))
    wanted = view_plane_point(view, P[joint], target_px)
    return two_bone(model, start, first, reachable_target(view, P[base], wanted, target_px, reach))
