"""Issue 23's engine: depth tools (flip, side-view drags, 3D placement, torso), chain drags, and propagation that
carries the correction (synthetic bodies seen by weak-perspective and pinhole views)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from polypose.body.model import JOINTS, PARENTS, BodyModel, Shape
from polypose.camera import Camera, WeakPerspectiveCamera, look_at
from polypose.edit.pose import (
    HANDLES,
    JOINT_CLASS,
    TORSO,
    JointClass,
    Pose,
    at_depth,
    drag_depth,
    drag_joint,
    flip_joint,
    parent_of,
    place_joint,
    place_torso,
    place_torso_2d,
    rotate_joint,
    triangulate_clicks,
)
from polypose.edit.propagate import (
    DetectionOffsetTracker,
    FixedTracks,
    PropagateOptions,
    _Problem,
    fade,
    handle_positions,
    propagate,
)
from polypose.edit.state import BodyTrack
from polypose.edit.views import PinholeView, WeakView

MODEL = BodyModel.from_shape(Shape(height_m=1.75))
Z_UP_TO_Y_DOWN = Rotation.from_euler("x", -90, degrees=True).as_matrix()


def _pose(rng: np.random.Generator, spread: float = 0.3, root=(0.0, 0.0, 0.0)) -> Pose:
    local = Rotation.from_rotvec(rng.normal(0, spread, (24, 3))).as_matrix()
    local[0] = Z_UP_TO_Y_DOWN @ local[0]
    return Pose(local, np.asarray(root, float))


def _pinhole(centre=(0.0, 0.0, 0.0), at=(0.0, 0.0, 3.0), name="cam") -> PinholeView:
    K = np.array([[1500.0, 0, 960], [0, 1500.0, 540], [0, 0, 1]])
    R = look_at(np.asarray(centre, float), np.asarray(at, float), up_world=(0.0, -1.0, 0.0))
    return PinholeView(Camera(name, K, np.zeros(5), R, -R @ np.asarray(centre, float), (1920, 1080)))


def _views():
    return {"weak": WeakView(WeakPerspectiveCamera((0.0, 0.0), (0.8, 0.8), 1000)), "pinhole": _pinhole()}


def _bones(P: np.ndarray) -> np.ndarray:
    return np.linalg.norm(P[1:24] - P[PARENTS[1:]], axis=-1)


@pytest.mark.parametrize("kind", ["weak", "pinhole"])
@pytest.mark.parametrize("chain", [False, True])
def test_flip_keeps_the_image_position_and_bones_and_turns_the_relative_depth(rng, kind, chain):
    view = _views()[kind]
    flipped_some = 0
    for _ in range(6):
        pose = _pose(rng, root=(0.0, 0.0, 0.0) if kind == "weak" else (0.1, 0.0, 3.2))
        P = pose.fk(MODEL)[0]
        for j in HANDLES:
            new = flip_joint(MODEL, pose, view, j, chain=chain)
            Q = new.fk(MODEL)[0]
            np.testing.assert_allclose(_bones(Q), _bones(P), atol=1e-9)
            np.testing.assert_allclose(view.project(Q[j]), view.project(P[j]), atol=2.0)
            p = parent_of(j)
            before, after = (float(view.depth(X[j]) - view.depth(X[p])) for X in (P, Q))
            if np.linalg.norm(Q[j] - P[j]) > 1e-6:
                flipped_some += 1
                if kind == "weak" and (JOINT_CLASS[j] is not JointClass.FIRST_LEVEL or chain):
                    assert after == pytest.approx(-before, abs=1e-9)  # the sphere's mirror along the parallel rays
                else:  # a ring, or a perspective ray: the other intersection, farther or nearer than before
                    assert abs(after - before) > 1e-6
    assert flipped_some > 20


@pytest.mark.parametrize("kind", ["weak", "pinhole"])
def test_a_side_view_drag_changes_depth_only(rng, kind):
    """A wrist, ankle or neck dragged in depth keeps its pixel (its elbow, knee or chest bends) and reaches the
    depth; a joint on a single bone takes its constraint's point nearest the target and keeps its bones."""
    view = _views()[kind]
    second = [j for j in HANDLES if JOINT_CLASS[j] is JointClass.SECOND_LEVEL]
    reached = 0
    for _ in range(5):
        pose = _pose(rng, root=(0.0, 0.0, 0.0) if kind == "weak" else (0.0, 0.1, 3.0))
        P = pose.fk(MODEL)[0]
        for j in HANDLES:
            first = parent_of(j)
            toward = float(view.depth(P[first]) - view.depth(P[j]))
            target = float(view.depth(P[j])) + float(np.clip(toward, -0.05, 0.05))
            Q = drag_depth(MODEL, pose, view, j, target).fk(MODEL)[0]
            np.testing.assert_allclose(_bones(Q), _bones(P), atol=1e-9)
            base = parent_of(first)
            l1, l2 = np.linalg.norm(P[first] - P[base]), np.linalg.norm(P[j] - P[first])
            reach = np.linalg.norm(at_depth(view, view.project(P[j]), target) - P[base])
            if j in second and abs(l1 - l2) + 1e-3 < reach < l1 + l2 - 1e-3:  # within the chain's reach
                np.testing.assert_allclose(view.project(Q[j]), view.project(P[j]), atol=1e-6)
                assert abs(float(view.depth(Q[j])) - target) < 1e-6
                reached += 1
    assert reached >= 2 * len(second)


def test_place_joint_reaches_targets_its_bones_allow(rng):
    """Chain placement from the torso outwards rebuilds the limbs of another pose exactly (the torso given)."""
    limbs = [JOINTS.index(f"{s}_{n}") for s in ("left", "right")
             for n in ("knee", "ankle", "foot", "elbow", "wrist", "hand")]
    for _ in range(5):
        pose, truth = _pose(rng), _pose(rng)
        T = truth.fk(MODEL)[0]
        local = pose.local.copy()
        torso = [j for j in range(24) if JOINT_CLASS[j] is JointClass.FIXED or j == JOINTS.index("spine3")]
        local[torso] = truth.local[torso]
        placed = Pose(local, truth.root)
        for j in sorted(limbs, key=lambda j: (len(_ancestors(j)), j)):
            placed = place_joint(MODEL, placed, j, T[j], chain=True)
        np.testing.assert_allclose(placed.fk(MODEL)[0][limbs], T[limbs], atol=1e-9)


def _ancestors(j: int) -> list[int]:
    out = []
    while j > 0:
        j = parent_of(j) if j >= 24 else int(PARENTS[j])
        out.append(j)
    return out


def test_two_views_triangulate_a_click_and_place_the_torso(rng):
    a = _pinhole((0.0, 0.0, 0.0), (0.0, 0.0, 3.0), "a")
    b = _pinhole((2.5, 0.0, 1.0), (0.0, 0.0, 3.0), "b")
    X = np.array([0.2, -0.4, 3.1])
    np.testing.assert_allclose(triangulate_clicks([a, b], [a.project(X), b.project(X)]), X, atol=1e-9)
    pose = _pose(rng, root=(0.0, 0.0, 3.0))
    Q = Rotation.from_rotvec([0.2, -0.5, 0.1]).as_matrix()
    moved = Pose(np.concatenate([(Q @ pose.local[0])[None], pose.local[1:]]), Q @ pose.root + [0.1, 0.2, -0.3])
    targets = moved.fk(MODEL)[0][list(TORSO)]
    placed = place_torso(MODEL, pose, targets)
    np.testing.assert_allclose(placed.fk(MODEL)[0], moved.fk(MODEL)[0], atol=1e-9)
    one = place_torso_2d(MODEL, pose, a, a.project(targets))  # one view: the corners land on their pixels
    assert np.abs(a.project(one.fk(MODEL)[0][list(TORSO)]) - a.project(targets)).max() < 0.5


def _moving_track(T: int = 16, kind: str = "pinhole") -> BodyTrack:
    """A person whose right arm swings and whose body turns, frame after frame (the motion a propagation keeps)."""
    rng = np.random.default_rng(7)
    pose = _pose(rng, 0.15)
    local = np.repeat(pose.local[None], T, 0).copy()
    shoulder, elbow = JOINTS.index("right_shoulder"), JOINTS.index("right_elbow")
    for t in range(T):
        local[t, shoulder] = Rotation.from_rotvec([0.0, 0.08 * t, 0.05 * t]).as_matrix() @ local[t, shoulder]
        local[t, elbow] = Rotation.from_rotvec([0.06 * t, 0.0, 0.0]).as_matrix() @ local[t, elbow]
        local[t, 0] = Rotation.from_rotvec([0.0, 0.02 * t, 0.0]).as_matrix() @ local[t, 0]
    if kind == "weak":
        return BodyTrack(MODEL.shape, local, np.zeros((T, 3)), np.arange(T), weak=np.tile([0.0, 0.0, 0.8, 0.8], (T, 1)),
                         image_size=(1000, 1000))
    from polypose.camera import Rig

    return BodyTrack(MODEL.shape, local, np.tile([0.0, 0.0, 3.2], (T, 1)), np.arange(T), rig=Rig((_pinhole().camera,)))


@pytest.mark.parametrize("kind", ["weak", "pinhole"])
def test_propagation_carries_the_correction_and_keeps_the_motion(kind):
    """An elbow correction at frame 3 of a moving arm, τ = 6, with a tracker that sees the corrected person: every
    frame of the window gets its own pose plus the faded correction (not frame 3's pose), frame 10 joins without a
    jump beyond the motion, and frames outside the window are untouched."""
    base = _moving_track(kind=kind)
    t_f, tau = 3, 6
    wrist = JOINTS.index("right_wrist")
    target = handle_positions(base, t_f)[HANDLES.index(wrist)] + [30.0, -25.0]
    edited = drag_joint(base.model, base.pose(t_f), base.view(t_f), wrist, target)
    track = base.with_frames(np.array([t_f]), edited.local[None], edited.root[None], None)
    idx = np.arange(t_f + 1, t_f + 1 + tau)
    from polypose.edit.propagate import carry_correction

    truth = carry_correction(track, base, t_f, idx, fade(tau))
    tracks = np.stack([handle_positions(truth, t) for t in range(base.n_frames)])
    res = propagate(track, t_f, tau, FixedTracks(tracks), base=base)
    np.testing.assert_allclose(res.track.positions()[idx], truth.positions()[idx], atol=1e-4)
    P, B = res.track.positions(), base.positions()
    # the motion is kept: the propagated wrist moves as the base's does, not frozen at frame 3
    moved = np.linalg.norm(np.diff(P[idx, wrist], axis=0), axis=-1)
    base_moved = np.linalg.norm(np.diff(B[idx, wrist], axis=0), axis=-1)
    assert moved.min() > 0.3 * base_moved.min() > 0
    # the correction fades: largest next to the keyframe, gone at t_f + τ + 1
    corr = np.linalg.norm(P[:, wrist] - B[:, wrist], axis=-1)
    assert corr[t_f + 1] > corr[t_f + tau] and corr[t_f + tau + 1] == 0
    jump = np.linalg.norm(P[t_f + tau + 1] - P[t_f + tau], axis=-1).max()
    assert jump <= np.linalg.norm(B[t_f + tau + 1] - B[t_f + tau], axis=-1).max() + corr[t_f + tau] + 1e-9
    untouched = np.r_[np.arange(t_f), np.arange(t_f + tau + 1, base.n_frames)]
    np.testing.assert_array_equal(res.track.local[untouched], track.local[untouched])


def test_propagation_refuses_frames_it_would_take_away_from_their_detections():
    """Detections that agree with the uncorrected frames (the user's correction is not carried by them): every
    frame whose 2D error against them would grow is left as it was and reported."""
    base = _moving_track()
    t_f, tau = 3, 6
    wrist = JOINTS.index("right_wrist")
    target = handle_positions(base, t_f)[HANDLES.index(wrist)] + [40.0, 10.0]
    edited = drag_joint(base.model, base.pose(t_f), base.view(t_f), wrist, target)
    track = base.with_frames(np.array([t_f]), edited.local[None], edited.root[None], None)
    dets = np.stack([handle_positions(base, t) for t in range(base.n_frames)])
    res = propagate(track, t_f, tau, FixedTracks(dets), base=base, detections_px=dets)
    assert len(res.refused) > 0 and set(res.refused) | set(res.frames) == set(res.window)
    for t in res.refused:
        np.testing.assert_array_equal(res.track.local[t], track.local[t])
    assert (res.detection_error_after_px <= res.detection_error_before_px + 1e-9).all()
    # the detection-offset tracker carries the user's offset: against it the same correction is kept
    res2 = propagate(track, t_f, tau, DetectionOffsetTracker(dets), base=base, detections_px=dets)
    assert len(res2.refused) == 0 and len(res2.frames) == tau


def test_carry_mode_jacobian(rng):
    track = _moving_track(T=8)
    targets = np.stack([handle_positions(track, t) for t in range(8)]) + rng.normal(0, 3, (8, 15, 2))
    prob = _Problem(track, 0, 5, list(HANDLES), targets[1:6], np.ones((5, 15), bool), PropagateOptions(), 0)
    x = rng.normal(0, 0.01, prob.n)
    X = x.reshape(5, prob.k)
    smooth = 1e4 * np.sum(np.diff(np.vstack([np.zeros(72), X[:, :72], np.zeros(72)]), axis=0) ** 2)
    prior = prob._prior(x)
    assert np.sum(prior[: 6 * 72] ** 2) == pytest.approx(smooth, rel=1e-10)
    from test_edit import check_jacobian

    check_jacobian(prob, x, rng, atol=5e-2)


def test_at_depth_and_chain_drags(rng):
    view = _pinhole()
    px = np.array([700.0, 400.0])
    X = at_depth(view, px, 3.4)
    assert abs(float(view.depth(X)) - 3.4) < 1e-9 and np.allclose(view.project(X), px)
    pose = _pose(rng, root=(0.0, 0.0, 3.0))
    P = pose.fk(MODEL)[0]
    knee = JOINTS.index("left_knee")
    ankle = JOINTS.index("left_ankle")
    target = view.project(P[knee]) + [6.0, -4.0]
    Q = drag_joint(MODEL, pose, view, knee, target, chain=True).fk(MODEL)[0]
    assert np.linalg.norm(view.project(Q[knee]) - target) < 1e-3
    np.testing.assert_allclose(_bones(Q), _bones(P), atol=1e-9)
    assert np.linalg.norm(Q[ankle] - P[ankle]) > 1e-3  # the ankle follows its knee (chain)
    rot = rotate_joint(MODEL, pose, knee, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(rot.local, pose.local)
