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

from collections.abc import Callable, Sequence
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
def _ring(base: FloatArray, outer: FloatArray, l1: float, l2: float, current: FloatArray
          ) -> tuple[FloatArray, float, FloatArray, FloatArray, FloatArray] | None:
    """Centre, radius, axis and in-plane basis (e1 towards ``current``) of the ring at l1 from base, l2 from outer."""
    n = _unit(outer - base)
    d = float(np.linalg.norm(outer - base))
    if d < 1e-12 or not n.any():
        return None
    a = (l1 * l1 - l2 * l2 + d * d) / (2 * d)
    r = float(np.sqrt(max(l1 * l1 - a * a, 0.0)))
    c = base + a * n
    e1 = _unit((current - c) - np.dot(current - c, n) * n)
    if not e1.any():
        e1 = _unit(np.cross(n, [1.0, 0, 0]) if abs(n[0]) < 0.9 else np.cross(n, [0, 1.0, 0]))
    return c, r, n, e1, np.cross(n, e1)


def ring_point(view: View, base: FloatArray, outer: FloatArray, l1: float, l2: float, current: FloatArray,
               target_px: FloatArray, start_rel_depth: float, tol_px: float = 1.0, samples: int = 720) -> FloatArray:
    """The point at distance l1 from ``base`` and l2 from ``outer`` whose projection is nearest ``target_px``.

    The ring is sampled, every local minimum of the 2D distance refined (bounded scalar search on the angle), and
    the side picked among the minima within ``tol_px`` of the best (:func:`_pick_side`).
    """
    cands = _ring_candidates(view, base, outer, l1, l2, current, target_px, samples)
    return _pick_side(view, cands, base, start_rel_depth, tol_px) if cands else current


def _ring_candidates(view: View, base: FloatArray, outer: FloatArray, l1: float, l2: float, current: FloatArray,
                     target_px: FloatArray, samples: int = 720) -> list[tuple[float, FloatArray]]:
    """(2D distance to ``target_px``, point) of every local minimum of the ring's projected distance, refined."""
    ring = _ring(base, outer, l1, l2, current)
    if ring is None:
        return []
    c, r, _, e1, e2 = ring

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
    return cands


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


def _ray_sphere(view: View, px: FloatArray, centre: FloatArray, radius: float) -> list[FloatArray]:
    """The points (0 or 2) where the ray of pixel ``px`` meets the sphere about ``centre``."""
    o, u = view.ray(px)
    w = o - centre
    b = float(np.dot(u, w))
    disc = b * b - (float(np.dot(w, w)) - radius * radius)
    if disc <= 0:
        return []
    return [o + (-b - np.sqrt(disc)) * u, o + (-b + np.sqrt(disc)) * u]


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


def drag_joint(model: BodyModel, start: Pose, view: View, joint: int, target_px: FloatArray,
               chain: bool = False) -> Pose:
    """The pose-mode update of a handle drag.

    The pose-mode update of a handle drag: ``joint`` moved towards ``target_px`` (2,) under its class's
    constraint, from the pose at the start of the drag. ``chain``: every class moves like an end-effector — on
    the sphere of its bone around its parent, the joints below it following (the parent's rotation turns; the
    other handles above it keep their image positions). Dragged from the torso outwards, each handle then lands
    exactly on its pixel with its bone lengths kept (the paper's constraints keep the second-level joint still
    while a first-level joint moves, and move the first-level joint while a second-level one does).
    """
    target_px = np.asarray(target_px, float)
    cls = JOINT_CLASS[joint]
    P, _ = start.fk(model)
    if cls is JointClass.FIXED:
        raise ValueError(f"joint {JOINTS[joint]!r} is fixed-based: it has no handle (handles: "
                         f"{[JOINTS[j] for j in HANDLES]})")
    parent = parent_of(joint)
    rel0 = float(view.depth(P[joint]) - view.depth(P[parent]))
    if cls is JointClass.END_EFFECTOR or chain:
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


# --- depth tools: the flip, 3D targets (side / top views, other cameras) and the torso ----------------------------
def flip_joint(model: BodyModel, pose: Pose, view: View, joint: int, tol_px: float = 2.0, chain: bool = False
               ) -> Pose:
    """The other side of the joint's constraint, at the same image position.

    First-level joints take the other point of their ring (the parent and the second-level child stay; with
    ``chain``, like the others, the sphere); second-level joints and end-effectors the other intersection of
    their pixel's ray with the sphere of the bone around the parent (the parent's rotation turns; the joint's
    children follow it). Bone lengths are kept exactly (every change is a rotation). Where no other side exists
    within ``tol_px`` (the ray grazes the sphere, the ring's projection has a single nearest point), the pose is
    returned unchanged.
    """
    cls = JOINT_CLASS[joint]
    if cls is JointClass.FIXED:
        raise ValueError(f"joint {JOINTS[joint]!r} is fixed-based: it has no other side to flip to")
    P, _ = pose.fk(model)
    parent = parent_of(joint)
    px = view.project(P[joint])
    if cls is JointClass.FIRST_LEVEL and not chain:
        outer = SECOND_OF[joint]
        l1 = float(np.linalg.norm(P[joint] - P[parent]))
        l2 = float(np.linalg.norm(P[outer] - P[joint]))
        cands = [p for d, p in _ring_candidates(view, P[parent], P[outer], l1, l2, P[joint], px) if d <= tol_px]
        if not cands:
            return pose
        new = max(cands, key=lambda p: float(np.linalg.norm(p - P[joint])))
        if np.linalg.norm(new - P[joint]) < 1e-6:
            return pose
        flipped = _swing(model, pose, parent, P[joint], new)
        return _swing(model, flipped, joint, flipped.fk(model)[0][outer], P[outer])
    pts = _ray_sphere(view, px, P[parent], float(np.linalg.norm(P[joint] - P[parent])))
    if not pts:
        return pose
    new = max(pts, key=lambda p: float(np.linalg.norm(p - P[joint])))
    return _swing(model, pose, parent, P[joint], new)


def place_joint(model: BodyModel, start: Pose, joint: int, target: FloatArray, chain: bool = False) -> Pose:
    """Move ``joint`` to the point of its constraint nearest a 3D ``target`` (3,).

    The operation behind depth drags in the side and top views and drags in other cameras: end-effectors take the
    sphere's point towards the target, first-level joints the ring's nearest point (parent and second-level child
    stay), second-level joints two-bone IK (clipped to the chain's reach). ``chain``: every class takes its
    sphere's point, the joints below following (placed from the torso outwards, each bone then points exactly at
    its target).
    """
    target = np.asarray(target, float)
    cls = JOINT_CLASS[joint]
    if cls is JointClass.FIXED:
        raise ValueError(f"joint {JOINTS[joint]!r} is fixed-based: it moves with the torso (place_torso)")
    P, _ = start.fk(model)
    parent = parent_of(joint)
    if cls is JointClass.END_EFFECTOR or chain:
        d = _unit(target - P[parent])
        if not d.any():
            return start
        return _swing(model, start, parent, P[joint], P[parent] + d * float(np.linalg.norm(P[joint] - P[parent])))
    if cls is JointClass.FIRST_LEVEL:
        outer = SECOND_OF[joint]
        ring = _ring(P[parent], P[outer], float(np.linalg.norm(P[joint] - P[parent])),
                     float(np.linalg.norm(P[outer] - P[joint])), P[joint])
        if ring is None:
            return start
        c, r, n, e1, _ = ring
        v = (target - c) - np.dot(target - c, n) * n
        new = c + r * (_unit(v) if np.linalg.norm(v) > 1e-9 else e1)
        pose = _swing(model, start, parent, P[joint], new)
        return _swing(model, pose, joint, pose.fk(model)[0][outer], P[outer])
    return two_bone(model, start, parent, target)


def at_depth(view: View, px: FloatArray, depth: float) -> FloatArray:
    """The point (3,) that projects to ``px`` at ``depth`` along the view (depth is affine along a ray)."""
    o, u = view.ray(np.asarray(px, float))
    d0 = float(view.depth(o))
    slope = float(view.depth(o + u)) - d0
    return o + (float(depth) - d0) / slope * u


def drag_depth(model: BodyModel, start: Pose, view: View, joint: int, depth: float, chain: bool = False) -> Pose:
    """A drag in the side or top view: ``joint`` moved along the view's depth axis to ``depth``, image position kept.

    The target is the joint's pixel in ``view`` at ``depth``; the constraint takes its nearest point
    (:func:`place_joint`, ``chain`` as there). A second-level joint (wrist, ankle, neck) reaches it exactly within
    its chain's reach — the elbow or knee bends: depth only. A joint on the sphere or ring of a bone whose other
    end stays (a knee or elbow below the fixed torso, a hand, a foot; every joint with ``chain``) can only meet its
    pixel's ray at two depths: it takes the constraint's point nearest the target, so its pixel moves as far as
    the bone requires (the flip, :func:`flip_joint`, takes the other of the two depths with the pixel kept).
    """
    P, _ = start.fk(model)
    return place_joint(model, start, joint, at_depth(view, view.project(P[joint]), depth), chain)


def triangulate_clicks(views: Sequence[View], pixels: Sequence[FloatArray]) -> FloatArray:
    """(3,) the point nearest (least squares) the rays of one click in each of two or more views."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for view, px in zip(views, pixels, strict=True):
        o, u = view.ray(np.asarray(px, float))
        M = np.eye(3) - np.outer(u, u)
        A += M
        b += M @ o
    return np.asarray(np.linalg.solve(A, b), float)


#: The torso's body points the torso placement matches (hips and shoulders; none of them has a handle).
TORSO = tuple(JOINTS.index(n) for n in ("left_hip", "right_hip", "left_shoulder", "right_shoulder"))
#: The torso points the chest carries (the spine turned at spine3 matches them after the rigid fit).
CHEST_POINTS = frozenset(JOINTS.index(n) for n in ("left_shoulder", "right_shoulder"))


def place_torso(model: BodyModel, pose: Pose, targets: FloatArray, points: tuple[int, ...] = TORSO) -> Pose:
    """Turn and move the whole body rigidly so that its torso points best match 3D ``targets`` (len(points), 3).

    Least squares over rotations and translations (Kabsch); the body's own joint angles are kept. Calibrated
    sessions get the targets from clicks in two views (:func:`triangulate_clicks`); fixed-based joints have no
    handle, so this is how they are corrected.
    """
    P, _ = pose.fk(model)
    src, dst = P[list(points)], np.asarray(targets, float)
    ok = np.isfinite(dst).all(-1)
    if ok.sum() < 3:
        raise ValueError(f"place_torso needs at least 3 finite targets, got {int(ok.sum())}")
    cs, cd = src[ok].mean(0), dst[ok].mean(0)
    U, _, Vt = np.linalg.svd((dst[ok] - cd).T @ (src[ok] - cs))
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
    Q = U @ D @ Vt
    local = pose.local.copy()
    local[0] = Q @ local[0]
    return Pose(local, Q @ (pose.root - cs) + cd)


def mirror_in_depth(model: BodyModel, pose: Pose, view: View) -> Pose:
    """The whole body turned to its depth-mirrored attitude about the pelvis (the torso's Necker reversal).

    With S the reflection along the viewing direction at the pelvis, the root's rotation G becomes S G S: a
    planar torso (hips and shoulders) then projects (weak perspective: exactly) as before, with its near and far
    sides exchanged. The joint angles are kept.
    """
    P, R = pose.fk(model)
    d = view.view_direction(P[0])
    S = np.eye(3) - 2.0 * np.outer(d, d)
    Q = S @ R[0] @ S @ R[0].T  # the world rotation taking G to S G S
    local = pose.local.copy()
    local[0] = Q @ local[0]
    return Pose(local, pose.root)


def place_torso_2d(model: BodyModel, pose: Pose, view: View, targets_px: FloatArray,
                   points: tuple[int, ...] = TORSO, mirrored: bool = False) -> Pose:
    """Turn and move the whole body rigidly so that its torso points project onto ``targets_px`` (len(points), 2).

    The one-view form of :func:`place_torso` (the four torso corners dragged in the image): least squares over the
    root's rotation and position from the current pose (``mirrored``: from its depth mirror,
    :func:`mirror_in_depth`: the other side of the torso's depth ambiguity), the body's own joint angles kept.
    Under weak perspective the depth of the root is free (it does not change the image) and stays.
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    targets_px = np.asarray(targets_px, float)
    ok = np.asarray(np.isfinite(targets_px).all(-1), bool)
    if ok.sum() < 3:
        raise ValueError(f"place_torso_2d needs at least 3 finite targets, got {int(ok.sum())}")
    if mirrored:
        pose = mirror_in_depth(model, pose, view)
    P, _ = pose.fk(model)
    c = P[0]
    rel = P[list(points)][ok] - c

    def moved(x: FloatArray) -> FloatArray:
        return np.asarray(Rotation.from_rotvec(x[:3]).apply(rel) + c + x[3:], float)

    def residual(x: FloatArray) -> FloatArray:
        return np.asarray((view.project(moved(x)) - targets_px[ok]).ravel(), float)

    sol = least_squares(residual, np.zeros(6), method="trf", x_scale=np.r_[np.full(3, 0.1), np.full(3, 0.1)])
    Q = Rotation.from_rotvec(sol.x[:3]).as_matrix()
    local = pose.local.copy()
    local[0] = Q @ local[0]
    placed = Pose(local, c + sol.x[3:] + Q @ (pose.root - c))
    # the chest: the spine turned at spine3 so the shoulders land on theirs (the rigid fit is a compromise when the
    # model's spine bends otherwise than the person's)
    shoulders = [k for k, j in enumerate(points) if j in CHEST_POINTS and ok[k]]
    if len(shoulders) < 2:
        return placed
    chest = JOINTS.index("spine3")
    R_all = placed.fk(model)[1]

    def chest_residual(v: FloatArray) -> FloatArray:
        turned = rotate_global(model, placed, chest, Rotation.from_rotvec(v).as_matrix(), R_all)
        Pn = turned.fk(model)[0]
        return np.asarray((view.project(Pn[[points[k] for k in shoulders]]) - targets_px[shoulders]).ravel(), float)

    v = least_squares(chest_residual, np.zeros(3), method="trf", x_scale=0.1).x
    return rotate_global(model, placed, chest, Rotation.from_rotvec(v).as_matrix(), R_all)
