"""The editing engine: IK solvers, camera mode, snapping, propagation, edit log (synthetic and real data)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from polypose.body.model import JOINTS, PARENTS, BodyModel, Shape, forward_kinematics
from polypose.body.surface import PARTS, part_radii, part_segments, sample_surface
from polypose.camera import Camera, WeakPerspectiveCamera, look_at
from polypose.edit.camera_mode import body_box, drag_box, scale_box
from polypose.edit.log import Diff, EditConflict, EditLog, EditLogError
from polypose.edit.pose import (
    HANDLES,
    JOINT_CLASS,
    JointClass,
    Pose,
    drag_joint,
    ring_point,
    rotate_joint,
    sphere_point,
    two_bone,
)
from polypose.edit.propagate import FixedTracks, PropagateOptions, _Problem, handle_positions, propagate
from polypose.edit.session import EditSession
from polypose.edit.snap import snap_joint
from polypose.edit.state import BodyTrack
from polypose.edit.views import PinholeView, WeakView

MODEL = BodyModel.from_shape(Shape(height_m=1.75))
Z_UP_TO_Y_DOWN = Rotation.from_euler("x", -90, degrees=True).as_matrix()  # body z up → model y down, faces +z


def _pose(rng: np.random.Generator, spread: float = 0.25) -> Pose:
    local = Rotation.from_rotvec(rng.normal(0, spread, (24, 3))).as_matrix()
    local[0] = Z_UP_TO_Y_DOWN @ local[0]
    return Pose(local, np.zeros(3))


def _weak(s: float = 0.8) -> WeakView:
    return WeakView(WeakPerspectiveCamera((0.0, 0.0), (s, s), 1000))


def _bone_lengths(P: np.ndarray) -> np.ndarray:
    return np.linalg.norm(P[1:24] - P[PARENTS[1:]], axis=-1)


def test_joint_classes_match_the_paper():
    assert len(HANDLES) == 15
    names = {c: sorted(JOINTS[j] for j in range(24) if JOINT_CLASS[j] is c) for c in JointClass}
    assert "left_elbow" in names[JointClass.FIRST_LEVEL] and "spine3" in names[JointClass.FIRST_LEVEL]
    assert {"left_wrist", "right_ankle", "neck"} <= set(names[JointClass.SECOND_LEVEL])
    assert {"head", "left_hand", "right_foot"} <= set(names[JointClass.END_EFFECTOR])
    assert {"left_hip", "left_collar", "left_shoulder", "pelvis"} <= set(names[JointClass.FIXED])


@pytest.mark.parametrize("view_kind", ["weak", "pinhole"])
def test_drags_reach_reachable_targets_exactly_and_keep_bones(rng, view_kind):
    centre = np.array([0.4, -0.3, -3.5])
    R = look_at(centre, np.zeros(3), up_world=(0.0, -1.0, 0.0))  # the model frame is y down
    cam = Camera("c", np.array([[900.0, 0, 500], [0, 900, 500], [0, 0, 1]]), np.array([0.05, -0.01, 0, 0, 0]),
                 R, -R @ centre, (1000, 1000))
    view = _weak() if view_kind == "weak" else PinholeView(cam)
    for _ in range(5):
        start = _pose(rng)
        bones0 = _bone_lengths(start.fk(MODEL)[0])
        for j in HANDLES:
            # a reachable target: where the joint is in another pose of the same constraint family
            other = rotate_joint(MODEL, start, int(PARENTS[j]), rng.normal(0, 0.3, 3))
            if JOINT_CLASS[j] is JointClass.FIRST_LEVEL:  # ring: the outer joint must stay, so move along the ring
                P = start.fk(MODEL)[0]
                from polypose.edit.pose import SECOND_OF

                o = SECOND_OF[j]
                axis = P[o] - P[int(PARENTS[j])]
                delta = Rotation.from_rotvec(axis / np.linalg.norm(axis) * rng.uniform(-0.8, 0.8)).as_matrix()
                target_3d = P[int(PARENTS[j])] + delta @ (P[j] - P[int(PARENTS[j])])
            else:
                target_3d = other.fk(MODEL)[0][j]
            target = view.project(target_3d)
            new = drag_joint(MODEL, start, view, j, target)
            Pn = new.fk(MODEL)[0]
            # a ring's two sides can pass within the side-choice tolerance (1 px) of a target: the heuristic's
            # side may then be the one that misses by a fraction of that (exactness of the ring alone: below)
            tol = 1.0 if JOINT_CLASS[j] is JointClass.FIRST_LEVEL else 1e-6
            assert np.linalg.norm(view.project(Pn[j]) - target) < tol, JOINTS[j]
            np.testing.assert_allclose(_bone_lengths(Pn), bones0, atol=1e-9)
            if JOINT_CLASS[j] is JointClass.FIRST_LEVEL:  # the outer joint stayed
                from polypose.edit.pose import SECOND_OF

                np.testing.assert_allclose(Pn[SECOND_OF[j]], start.fk(MODEL)[0][SECOND_OF[j]], atol=1e-9)


def test_ring_reaches_reachable_targets_exactly(rng):
    view = PinholeView(Camera("c", np.array([[900.0, 0, 500], [0, 900, 500], [0, 0, 1]]), np.zeros(5), np.eye(3),
                              np.array([0, 0, 3.0]), (1000, 1000)))
    for _ in range(50):
        base, outer = rng.normal(0, 0.2, 3), rng.normal(0, 0.2, 3)
        d = np.linalg.norm(outer - base)
        l1, l2 = d * rng.uniform(0.55, 1.0), d * rng.uniform(0.55, 1.0)
        a = (l1 * l1 - l2 * l2 + d * d) / (2 * d)
        n = (outer - base) / d
        e = np.cross(n, rng.normal(size=3))
        e /= np.linalg.norm(e)
        on_ring = base + a * n + np.sqrt(l1 * l1 - a * a) * e
        p = ring_point(view, base, outer, l1, l2, base + a * n + 0.01 * np.cross(n, e), view.project(on_ring),
                       start_rel_depth=0.0, tol_px=0.0)
        assert np.linalg.norm(view.project(p) - view.project(on_ring)) < 1e-6
        assert np.linalg.norm(p - base) == pytest.approx(l1, abs=1e-12)
        assert np.linalg.norm(p - outer) == pytest.approx(l2, abs=1e-12)


def test_side_heuristic_keeps_the_relative_depth_tendency():
    view = _weak()
    base, outer = np.array([0.0, 0, 0]), np.array([0.5, 0, 0])  # ring axis in the image plane: sides project alike
    l1 = l2 = 0.3
    for sign in (1.0, -1.0):
        current = np.array([0.25, 0.05, sign * 0.16])
        target = view.project(np.array([0.25, 0.1, 0.0]))
        p = ring_point(view, base, outer, l1, l2, current, target, start_rel_depth=sign * 0.16)
        assert np.sign(p[2]) == sign
        assert np.linalg.norm(view.project(p) - target) < 1e-6
        assert np.linalg.norm(p - base) == pytest.approx(l1) and np.linalg.norm(p - outer) == pytest.approx(l2)
        q = sphere_point(view, base, 0.3, view.project(np.array([0.1, 0.1, 0])), start_rel_depth=sign * 0.1)
        assert np.sign(q[2]) == sign and np.linalg.norm(q - base) == pytest.approx(0.3)


def test_singular_cases(rng):
    view = _weak()
    start = _pose(rng, spread=0.0)  # T-pose: every limb fully stretched
    el, wr = JOINTS.index("left_elbow"), JOINTS.index("left_wrist")
    P = start.fk(MODEL)[0]
    sh = int(PARENTS[el])
    # stretched limb, target beyond reach: stays straight, points at the target's ray
    far = view.project(P[sh] + (P[wr] - P[sh]) * 3 + np.array([0, 0.3, 0]))
    new = drag_joint(MODEL, start, view, wr, far)
    Pn = new.fk(MODEL)[0]
    reach = np.linalg.norm(P[el] - P[sh]) + np.linalg.norm(P[wr] - P[el])
    assert np.linalg.norm(Pn[wr] - Pn[sh]) == pytest.approx(reach, abs=1e-9)
    # stretched limb, reachable target: it bends (towards the T-pose bend direction) and gets there
    near = view.project(P[sh] + (P[wr] - P[sh]) * 0.7)
    Pn = drag_joint(MODEL, start, view, wr, near).fk(MODEL)[0]
    assert np.linalg.norm(view.project(Pn[wr]) - near) < 1e-6
    # target on the base joint: folded as far as the bones allow, no NaN
    Pn = two_bone(MODEL, start, el, P[sh]).fk(MODEL)[0]
    assert np.isfinite(Pn).all()
    np.testing.assert_allclose(_bone_lengths(Pn), _bone_lengths(P), atol=1e-9)
    # target at the joint itself: nothing moves
    for j in HANDLES:
        Pn = drag_joint(MODEL, start, view, j, view.project(P[j])).fk(MODEL)[0]
        np.testing.assert_allclose(Pn, P, atol=1e-9)
    with pytest.raises(ValueError, match="fixed-based"):
        drag_joint(MODEL, start, view, JOINTS.index("left_hip"), [0, 0])


def test_camera_mode_equations(rng):
    cam = WeakPerspectiveCamera((0.1, -0.2), (0.7, 0.75), 800)
    X = rng.normal(0, 0.5, (30, 3))
    x = cam.project(X)
    moved = drag_box(cam, 12.5, -7.0)
    np.testing.assert_allclose(moved.project(X), x + [12.5, -7.0], atol=1e-9)  # Eq. 1
    box = body_box(x)
    for corner in ("tl", "tr", "bl", "br"):
        dx, dy = 20.0, -15.0
        new = scale_box(cam, box, corner, dx, dy)
        y = new.project(X)
        fx = box[2] if corner[1] == "l" else box[0]  # the opposite corner stays
        fy = box[3] if corner[0] == "t" else box[1]
        mx = box[0] if corner[1] == "l" else box[2]
        my = box[1] if corner[0] == "t" else box[3]
        r = np.array([(fx - (mx + dx)) / (fx - mx), (fy - (my + dy)) / (fy - my)])
        np.testing.assert_allclose(y, np.array([fx, fy]) + r * (x - [fx, fy]), atol=1e-9)  # Eq. 2
        np.testing.assert_allclose(new.s, np.asarray(cam.s) * r, rtol=1e-12)
        nb = body_box(y)
        assert nb[[0 if corner[1] == "l" else 2]][0] == pytest.approx(mx + dx)
    with pytest.raises(ValueError, match="past the opposite"):
        scale_box(cam, box, "bl", box[2] - box[0] + 5, 0)


def test_capsule_samples_lie_on_the_surface(rng):
    P = forward_kinematics(MODEL, _pose(rng).local[None], np.zeros((1, 3)))[0][0]
    pts, pid = sample_surface(P, 1.75, 64)
    a, b = part_segments(P)
    r = part_radii(1.75)
    ab = b[pid] - a[pid]
    t = np.clip(np.einsum("nd,nd->n", pts - a[pid], ab) / np.einsum("nd,nd->n", ab, ab), 0, 1)
    d = np.linalg.norm(pts - (a[pid] + t[:, None] * ab), axis=-1)
    np.testing.assert_allclose(d, r[pid], atol=1e-9)
    assert len(np.unique(pid)) == len(PARTS)


def _static_track(rng, T=12) -> BodyTrack:
    pose = _pose(rng, 0.2)
    return BodyTrack(Shape(height_m=1.75), np.repeat(pose.local[None], T, 0), np.zeros((T, 3)), np.arange(T),
                     weak=np.tile([0.0, 0.0, 0.8, 0.8], (T, 1)), image_size=(1000, 1000))


def test_propagation_with_a_perfect_tracker_reproduces_a_known_edit(rng):
    track = _static_track(rng)
    edited = rotate_joint(track.model, track.pose(0), JOINTS.index("left_shoulder"), [0.3, 0.2, 0.1])
    edited = drag_joint(track.model, edited, track.view(0), JOINTS.index("right_ankle"),
                        handle_positions(track, 0)[HANDLES.index(JOINTS.index("right_ankle"))] + [25, -10])
    T = track.n_frames
    truth = track.with_frames(np.arange(T), np.repeat(edited.local[None], T, 0), np.zeros((T, 3)), None)
    start = track.with_frames(np.array([0]), edited.local[None], np.zeros((1, 3)), None)
    tracks = np.stack([handle_positions(truth, t) for t in range(T)])
    res = propagate(start, 0, 10, FixedTracks(tracks), options=PropagateOptions(carry=False))  # the paper's Eq. 3
    assert res.error_before_px > 5 and res.error_after_px < 1e-6
    np.testing.assert_allclose(res.track.positions()[1:11], truth.positions()[1:11], atol=1e-6)
    np.testing.assert_allclose(res.track.local[11], track.local[11])  # outside the window: untouched


def test_equation_3_terms_and_jacobian(rng):
    track = _static_track(rng, T=6)
    targets = np.stack([handle_positions(track, t) for t in range(6)]) + rng.normal(0, 3, (6, 15, 2))
    opts = PropagateOptions(lambda_smooth=100, lambda_s=100, lambda_t=100, carry=False)
    prob = _Problem(track, 0, 4, list(HANDLES), targets[1:5], np.ones((4, 15), bool), opts, 0)
    x = rng.normal(0, 0.01, prob.n)
    r = prob.residual(x)
    X = x.reshape(4, prob.k)
    th = prob.theta + X[:, :72]
    smooth = 100 * (np.sum((th[0] - prob.theta_f) ** 2) + np.sum(np.diff(th, axis=0) ** 2))
    mag = 100 * np.sum(X[:, 72:] ** 2)
    data = np.sum(prob.data_residual(x) ** 2)
    assert r @ r == pytest.approx(data + smooth + mag, rel=1e-10)
    check_jacobian(prob, x, rng, atol=2e-3)


def check_jacobian(prob: _Problem, x: np.ndarray, rng: np.random.Generator, atol: float) -> None:
    """The problem's Jacobian against central differences of its residual, on 12 random columns."""
    J = prob.jacobian(x).toarray()
    h = 1e-6
    for i in rng.choice(prob.n, 12, replace=False):
        e = np.zeros(prob.n)
        e[i] = h
        np.testing.assert_allclose(J[:, i], (prob.residual(x + e) - prob.residual(x - e)) / (2 * h), atol=atol)


def _mask_of(track: BodyTrack, t: int, pose: Pose, size=(1000, 1000)) -> np.ndarray:
    """A person mask rendered from the body's own capsules (each part's projected silhouette, filled)."""
    import cv2

    from polypose.body.surface import part_silhouette

    P = pose.fk(track.model)[0]
    pts, pid = sample_surface(P, track.shape.height_m, 96)
    px = track.view(t).project(pts)
    mask = np.zeros(size[::-1], np.uint8)
    for k in range(len(PARTS)):
        hull = part_silhouette(px[pid == k])
        cv2.fillConvexPoly(mask, np.round(hull).astype(np.int32), 255)
    return mask


def test_snapping_moves_a_part_onto_its_mask(rng):
    track = _static_track(rng, T=1)
    truth = track.pose(0)
    el, wr = JOINTS.index("left_elbow"), JOINTS.index("left_wrist")
    off = rotate_joint(track.model, truth, el, [0.0, 0.0, 0.35])  # the forearm turned in the image plane
    mask = _mask_of(track, 0, truth)
    view = track.view(0)
    before = np.linalg.norm(view.project(off.fk(track.model)[0][wr]) - view.project(truth.fk(track.model)[0][wr]))
    res = snap_joint(track.model, off, view, wr, mask)
    assert res.applied, res.message
    after = np.linalg.norm(view.project(res.pose.fk(track.model)[0][wr]) - view.project(truth.fk(track.model)[0][wr]))
    assert before > 20 and after < 0.3 * before
    np.testing.assert_allclose(_bone_lengths(res.pose.fk(track.model)[0]), _bone_lengths(truth.fk(track.model)[0]),
                               atol=1e-9)
    off_res = snap_joint(track.model, off, view, wr, mask, enabled=frozenset(HANDLES) - {wr})
    assert not off_res.applied and "disabled" in off_res.message


def test_edit_log_undo_redo_reopen_and_conflicts(tmp_path, rng):
    track = _static_track(rng, T=5)
    path = tmp_path / "edit.sqlite"
    s = EditSession(EditLog(path, track))
    wr = JOINTS.index("right_wrist")
    target = s.handles_px(2)[HANDLES.index(wr)] + [30, 12]
    out = s.drag(2, wr, target)
    assert list(out.frames) == [2] and out.version == 1
    after_drag = s.track.local.copy()
    s.move_box(3, 5.0, -4.0)
    s.set_shape(Shape(height_m=1.9))
    assert s.undo() and s.undo()
    np.testing.assert_allclose(s.track.local, after_drag)
    np.testing.assert_allclose(s.track.weak, track.weak)
    assert s.track.shape == track.shape
    assert s.redo()
    assert s.track.weak[3, 0] != track.weak[3, 0]
    # a new edit drops the redo branch
    s.rotate(1, JOINTS.index("head"), [0.1, 0, 0])
    assert not s.redo()
    # reopening replays to the same state (what a crash or a restart would leave)
    v = s.version
    s.log.close()
    again = EditSession(EditLog(path))
    assert again.version == v
    np.testing.assert_allclose(again.track.local, s.track.local)
    np.testing.assert_allclose(again.track.weak, s.track.weak)
    assert [r.kind for r in again.log.records()] == ["drag", "move_box", "rotate"]
    assert again.edited_frames() == [1, 2, 3]
    with pytest.raises(EditConflict, match="reload"):
        again.move_box(0, 1.0, 1.0, expected_version=v - 1)
    with pytest.raises(EditLogError, match="no such editing session"):
        EditLog(tmp_path / "missing.sqlite")
    (tmp_path / "junk.sqlite").write_text("not a database at all, just text" * 100)
    with pytest.raises(EditLogError, match="not an editing session"):
        EditLog(tmp_path / "junk.sqlite")


def test_diff_round_trip(rng):
    a = _static_track(rng, T=4)
    b = a.with_frames(np.array([1, 3]), a.local[[0, 0]], a.root[[1, 3]] + 0.1, a.weak[[1, 3]] * 1.1)
    d = Diff.from_bytes(Diff.between(a, b).to_bytes())
    assert list(d.frames) == [1, 3]
    np.testing.assert_allclose(d.apply(a).local, b.local)
    np.testing.assert_allclose(d.apply(b, forward=False).weak, a.weak)
