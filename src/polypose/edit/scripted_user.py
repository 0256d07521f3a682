"""A scripted user of the editing engine, to measure it without people (issue 8, item 8).

On a monocular body track with a reference (here: the calibrated multi-view reconstruction of the same person),
at every keyframe (every ``keyframe_every`` frames) the user repeatedly picks the handle with the largest 2D
error against the reference's projection into the edited camera, drags it there, lets snapping act (when on),
until every handle with a reference is within ``stop_px`` or ``drags_per_keyframe`` drags are spent; then it
propagates the keyframe into the frames up to the next keyframe. Only 2D information is used, as a person
looking at the video would; the reference's depth is never shown to the user.

Counted as in the paper's Table 2: *edits* are keyframes (frames the user corrected by hand); drags are also
reported.

Errors are measured in the edited camera's frame (x right, y down, z forward, metres): MPJPE after subtracting
the pelvis from both (protocol 1), PA-MPJPE after a per-frame similarity alignment.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..body.model import JOINTS, PARENTS
from ..conventions import FloatArray
from ..metrics import pa_mpjpe
from .pose import HANDLES, TORSO, parent_of, place_torso_2d
from .propagate import PointTracker, PropagateOptions, handle_positions
from .session import EditSession
from .state import BodyTrack
from .views import View


def _depth_in_tree(j: int) -> int:
    d = 0
    while j > 0:
        j = parent_of(j) if j >= 24 else int(PARENTS[j])
        d += 1
    return d


#: Body points compared (the skeleton joints both sides have): hips, knees, ankles, shoulders, elbows, wrists,
#: neck, head.
EVAL_POINTS = tuple(JOINTS.index(n) for n in (
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "neck", "head"))


#: The scripted users and what each may know of the reference (``--user``).
USERS = {
    "2d": "clicks each handle's image position (the reference's projection + click noise)",
    "2d+order": "2d, and knows for each handle whether the joint is nearer the camera than its parent (where the "
                "two differ by more than order_min_cm); flips the joint when the model disagrees",
    "2d+side": "2d, and reads each joint's depth relative to the pelvis off the side view (the reference's plus "
               "Gaussian noise of depth_noise_cm): drags each joint there in the side view, turns the torso the "
               "way it shows, and measures the body's bone lengths for the shape",
}


@dataclass(frozen=True)
class ScriptedUserOptions:
    """The scripted user's abilities and habits.

    ``user`` is one of :data:`USERS`; clicks in several views come from the session's cameras
    (:func:`run_scripted_user`'s ``views``).
    """

    keyframe_every: int = 10
    drags_per_keyframe: int = 15
    stop_px: float = 10.0
    snap: bool = True
    propagate: bool = True
    align_box: bool = True  # weak-perspective sessions only (camera mode)
    user: str = "2d+order"
    click_noise_px: float = 2.0
    order_min_cm: float = 5.0  # nearer than 5 cm in depth, a person cannot tell which joint is in front
    depth_noise_cm: float = 5.0
    flips_per_keyframe: int = 15
    torso: bool = True  # drag the torso's four corners first (the body turned and moved rigidly onto them)
    shape: bool = True  # users who can measure 3D (2d+side, several views) set the body's shape from it first
    seed: int = 0

    def __post_init__(self) -> None:
        if self.user not in USERS:
            raise ValueError(f"unknown scripted user {self.user!r}: choose one of {', '.join(USERS)}")


@dataclass
class ScriptedUserReport:
    """Figures of one run (``as_json`` gives the issue's keys)."""

    mpjpe_before_mm: float
    mpjpe_after_mm: float
    pa_mpjpe_before_mm: float
    pa_mpjpe_after_mm: float
    keyframes: int
    drags: int
    snaps_applied: int
    snaps_declined: int
    n_frames: int
    ms_per_drag: float
    ms_per_drag_recorded: float
    ms_per_snap: float
    ms_per_propagation: float
    error_2d_before_px: float
    error_2d_after_px: float
    keyframe_error_2d_before_px: float
    keyframe_error_2d_after_px: float
    extra: dict[str, Any] = field(default_factory=dict)

    def as_json(self) -> dict[str, Any]:
        """The figures under the issue's JSON keys (mm, ms, per 100 frames), rounded."""
        return {"mpjpe_before_mm": round(self.mpjpe_before_mm, 1), "mpjpe_after_mm": round(self.mpjpe_after_mm, 1),
                "pa_mpjpe_before_mm": round(self.pa_mpjpe_before_mm, 1),
                "pa_mpjpe_after_mm": round(self.pa_mpjpe_after_mm, 1),
                "edits_per_100_frames": round(100.0 * self.keyframes / self.n_frames, 2),
                "drags_per_100_frames": round(100.0 * self.drags / self.n_frames, 2),
                "ms_per_drag": round(self.ms_per_drag, 2), "ms_per_drag_recorded": round(self.ms_per_drag_recorded, 2),
                "ms_per_snap": round(self.ms_per_snap, 1), "ms_per_propagation": round(self.ms_per_propagation, 1),
                "snaps_applied": self.snaps_applied, "snaps_declined": self.snaps_declined,
                "error_2d_before_px": round(self.error_2d_before_px, 1),
                "error_2d_after_px": round(self.error_2d_after_px, 1),
                "keyframe_error_2d_before_px": round(self.keyframe_error_2d_before_px, 1),
                "keyframe_error_2d_after_px": round(self.keyframe_error_2d_after_px, 1), "frames": self.n_frames,
                **{k: (round(v, 1) if isinstance(v, float) else v) for k, v in self.extra.items()}}


def pose_errors_mm(pred_cam: FloatArray, ref_cam: FloatArray) -> tuple[float, float]:
    """MPJPE (pelvis-aligned) and PA-MPJPE in mm of body points (T, 25, 3) in one camera frame (EVAL_POINTS)."""
    p = pred_cam - pred_cam[:, :1]
    r = ref_cam - ref_cam[:, :1]
    ok = np.isfinite(r[:, list(EVAL_POINTS)]).all((1, 2)) & np.isfinite(p[:, list(EVAL_POINTS)]).all((1, 2))
    if not ok.any():
        return float("nan"), float("nan")
    e = np.linalg.norm(p[ok][:, list(EVAL_POINTS)] - r[ok][:, list(EVAL_POINTS)], axis=-1)
    return float(e.mean() * 1e3), pa_mpjpe(p[ok][:, list(EVAL_POINTS)], r[ok][:, list(EVAL_POINTS)]) * 1e3


def _handle_errors(session: EditSession, t: int, ref_px: FloatArray, camera: int = 0) -> FloatArray:
    """(15,) px error of every handle against the reference (NaN where the reference lacks it)."""
    return np.linalg.norm(session.handles_px(t, camera) - ref_px[t, list(HANDLES)], axis=-1)




def _align_box(session: EditSession, t: int, ref_px: FloatArray, min_px: float = 2.0) -> bool:
    """Camera mode first, as the paper's users do.

    Camera mode first, as the paper's users: scale the box by one corner, then drag it, so that the torso's
    projection best matches the reference (least squares over the hips and shoulders). True when it moved.
    """
    from ..body.fit import fit_weak_camera

    pos = session.positions(t)
    ref = ref_px[t, list(TORSO)]
    if not np.isfinite(ref).all():
        return False
    w = session.track.image_size[0]
    want = fit_weak_camera(pos[None, list(TORSO)], ref[None], np.ones((1, len(TORSO))), w)[0]
    now = session.track.weak_camera(t)
    if np.linalg.norm(session.track.view(t).project(pos[list(TORSO)]) - ref, axis=-1).mean() < min_px:
        return False
    box = session.box(t)  # scale about the top-left corner: move the bottom-right one
    r = want[2:] / np.asarray(now.s)
    session.scale_box(t, "br", float((r[0] - 1) * (box[2] - box[0])), float((r[1] - 1) * (box[3] - box[1])))
    cam = session.track.weak_camera(t)
    shift = (np.asarray(want[:2]) - np.asarray(cam.t)) * np.asarray(cam.s) * (w / 2.0)  # Eq. 1 inverted
    session.move_box(t, float(shift[0]), float(shift[1]))
    return True


PELVIS = JOINTS.index("pelvis")
#: Handles from the torso outwards (a person fixes the elbow before the wrist it carries).
_OUTWARDS = tuple(sorted(HANDLES, key=lambda j: (_depth_in_tree(j), j)))


def _order_disagreements(session: EditSession, t: int, ref_cam: FloatArray, min_m: float) -> list[int]:
    """Handles whose depth order against their parent differs from the reference's (where it is judgeable)."""
    pos = session.positions(t)
    view = session.track.view(t, 0)
    out = []
    for j in _OUTWARDS:
        p = parent_of(j)
        want = ref_cam[t, j, 2] - ref_cam[t, p, 2]
        if not np.isfinite(want) or abs(want) < min_m:
            continue
        have = float(view.depth(pos[j]) - view.depth(pos[p]))
        if np.sign(have) != np.sign(want):
            out.append(j)
    return out


def _torso_order_wrong(pos: FloatArray, view: View, ref_cam_t: FloatArray, min_m: float) -> bool:
    """Whether the body points' (25, 3) near and far sides disagree with the reference's (25, 3, camera frame).

    Which hip and which shoulder is in front, each judged where the two differ in depth by ``min_m`` or more;
    False when neither can be judged.
    """
    votes = 0
    for a, b in ((TORSO[0], TORSO[1]), (TORSO[2], TORSO[3])):
        want = ref_cam_t[a, 2] - ref_cam_t[b, 2]
        if np.isfinite(want) and abs(want) >= min_m:
            have = float(view.depth(pos[a]) - view.depth(pos[b]))
            votes += 1 if np.sign(have) != np.sign(want) else -1
    return votes > 0


def _torso_depth_misfit(P: FloatArray, view: View, estimate: FloatArray) -> float:
    """Squared misfit (m²) of the torso points' depths relative to the pelvis to a person's estimate (side view)."""
    rel = view.depth(P[list(TORSO)]) - view.depth(P[PELVIS])
    return float(np.sum((rel - estimate) ** 2))


@dataclass
class _Counts:
    drags: int = 0
    flips: int = 0
    depth_drags: int = 0
    placements: int = 0
    snaps_applied: int = 0
    snaps_declined: int = 0
    ms_drag: list[float] = field(default_factory=list)
    ms_recorded: list[float] = field(default_factory=list)
    ms_snap: list[float] = field(default_factory=list)


def _edit_keyframe_2d(session: EditSession, key: int, ref_px: FloatArray, ref_cam: FloatArray,
                      opts: ScriptedUserOptions, rng: np.random.Generator, n: _Counts) -> bool:
    """One keyframe by a user of one view.

    The torso's corners first (order users take the mirrored torso when its near side is wrong); then passes
    from the torso outwards, each handle off by ``stop_px`` or more dragged to its click (chain drags: the joints
    below follow, so a handle set stays set), order users flipping a joint whose depth order against its parent
    is wrong, ``2d+side`` users dragging each joint, after its image drag, in the side view to the reference's
    depth relative to the pelvis plus noise. At most ``drags_per_keyframe`` image drags.
    """
    edited = False
    ordered = opts.user == "2d+order"
    torso = ref_px[key, list(TORSO)] + rng.normal(0.0, opts.click_noise_px, (len(TORSO), 2))
    if opts.torso and np.isfinite(torso).all():
        model, pose, view = session.track.model, session.pose(key), session.track.view(key, 0)

        def placed(mirrored: bool) -> FloatArray:
            return place_torso_2d(model, pose, view, torso, mirrored=mirrored).fk(model)[0]

        mirrored = False
        if opts.user == "2d+side":  # the side view shows which way the torso turns: the nearer attitude
            est = ref_cam[key, list(TORSO), 2] - ref_cam[key, PELVIS, 2] + rng.normal(
                0.0, opts.depth_noise_cm / 100.0, len(TORSO))
            mirrored = _torso_depth_misfit(placed(True), view, est) <= _torso_depth_misfit(placed(False), view, est)
        elif ordered:
            mirrored = _torso_order_wrong(placed(False), view, ref_cam[key], opts.order_min_cm / 100.0)
        session.place_torso_2d(key, torso, mirrored=mirrored)
        n.placements += 1
        n.flips += int(mirrored)
        edited = True
    drags = flips = 0
    for _ in range(3):
        moved = False
        for j in _OUTWARDS:
            err = float(_handle_errors(session, key, ref_px)[HANDLES.index(j)])
            if np.isfinite(err) and err >= opts.stop_px and drags < opts.drags_per_keyframe:
                target = ref_px[key, j] + rng.normal(0.0, opts.click_noise_px, 2)
                t0 = time.perf_counter()
                session.preview_drag(key, j, target, chain=True)
                n.ms_drag.append((time.perf_counter() - t0) * 1e3)
                n.ms_recorded.append(session.drag(key, j, target, chain=True).ms)
                n.drags += 1
                drags += 1
                moved = edited = True
                if opts.snap:
                    t0 = time.perf_counter()
                    _, res = session.snap(key, j)
                    n.ms_snap.append((time.perf_counter() - t0) * 1e3)
                    n.snaps_applied += int(res.applied)
                    n.snaps_declined += int(not res.applied)
            if opts.user == "2d+side" and moved:  # the side view: the joint dragged to the depth read there
                want = ref_cam[key, j, 2] - ref_cam[key, PELVIS, 2]  # (its pixel moves as far as the bone needs;
                if np.isfinite(want):  # the next pass drags it back in the image, on the side now chosen)
                    depth = session.depth(key, PELVIS) + want + rng.normal(0.0, opts.depth_noise_cm / 100.0)
                    session.drag_depth(key, j, depth, chain=True)
                    n.depth_drags += 1
                continue
            if ordered and flips < opts.flips_per_keyframe and j in _order_disagreements(
                    session, key, ref_cam, opts.order_min_cm / 100.0):
                session.flip(key, j, chain=True)
                n.flips += 1
                flips += 1
                moved = edited = True
        if not moved:
            break
    return edited


def _edit_keyframe_views(session: EditSession, key: int, ref_px: FloatArray, opts: ScriptedUserOptions,
                         rng: np.random.Generator, n: _Counts) -> bool:
    """One keyframe by a user who clicks each joint in every calibrated view of the session.

    The torso first (its hips and shoulders clicked in each view: the body placed rigidly on them), then every
    handle off by ``stop_px`` or more in some view, from the torso outwards (chain placements: a handle placed
    stays placed).
    """
    cams = range(ref_px.shape[0])

    def click(j: int, c: int) -> FloatArray:
        return ref_px[c, key, j] + rng.normal(0.0, opts.click_noise_px, 2)

    torso = {c: [click(j, c) for j in TORSO] for c in cams}
    if not all(np.isfinite(np.asarray(v)).all() for v in torso.values()):
        return False
    session.place_torso(key, torso)
    n.placements += 1
    for j in _OUTWARDS:
        errs = [float(_handle_errors(session, key, ref_px[c], c)[HANDLES.index(j)]) for c in cams]
        if not np.isfinite(errs).all() or max(errs) < opts.stop_px:
            continue
        session.place(key, j, {c: click(j, c) for c in cams}, chain=True)
        n.placements += 1
    return True


def _measure_shape(session: EditSession, keys: range, ref_views: FloatArray, ref_cam: FloatArray,
                   opts: ScriptedUserOptions, rng: np.random.Generator, views: int) -> bool:
    """Shape mode from what the user can measure at the keyframes.

    Every body point's 3D position — its clicks triangulated (two or more views), or its click in the image at
    the depth read off the side view (``2d+side``) — then the semantic shape fitted to their distances
    (:func:`~polypose.body.fit.fit_shape_to_body_points`).

    Bone lengths are what a single view cannot give and what limits its depth (the BlazePose fit's forearm is
    21 cm where the reference's is 26). False when the user cannot measure (``2d``, ``2d+order``) or the fit fails.
    """
    from ..body.fit import fit_shape_to_body_points
    from .pose import at_depth, triangulate_clicks

    if views < 2 and opts.user != "2d+side":
        return False
    pts = np.full((len(keys), ref_cam.shape[1], 3), np.nan)
    for k, t in enumerate(keys):
        for j in range(ref_cam.shape[1]):
            clicks = ref_views[:views, t, j] + rng.normal(0.0, opts.click_noise_px, (views if views >= 2 else 1, 2))
            if not np.isfinite(clicks).all():
                continue
            if views >= 2:
                pts[k, j] = triangulate_clicks([session.track.view(t, c) for c in range(views)], list(clicks))
            else:
                want = ref_cam[t, j, 2] - ref_cam[t, PELVIS, 2] + rng.normal(0.0, opts.depth_noise_cm / 100.0)
                view = session.track.view(t, 0)
                pts[k, j] = at_depth(view, clicks[0], float(view.depth(session.positions(t)[PELVIS])) + want)
    try:
        shape = fit_shape_to_body_points(pts)
    except ValueError:
        return False
    session.set_shape(shape)
    return True


def run_scripted_user(session: EditSession, reference_px: FloatArray, reference_cam: FloatArray,
                      to_camera: Any = None, options: ScriptedUserOptions | None = None,
                      tracker: PointTracker | None = None, views: int = 1) -> ScriptedUserReport:
    """Edit a session towards a reference and report the figures.

    ``reference_px``: body points (T, 25, 2) px in the edited camera, or (V, T, 25, 2) in the session's first V
    cameras; ``reference_cam``: (T, 25, 3) m in the edited camera's frame. ``to_camera`` maps the session's model
    points into that frame (default: identity; the monocular model frame is camera-aligned). ``views`` ≥ 2: the
    user clicks each joint in that many calibrated views of the session (:func:`_edit_keyframe_views`).
    """
    opts = options or ScriptedUserOptions()
    rng = np.random.default_rng(opts.seed)
    T = session.track.n_frames
    conv = to_camera or (lambda X: X)
    ref_views = reference_px if np.ndim(reference_px) == 4 else np.asarray(reference_px)[None]
    ref_px = ref_views[0]

    def errors(track: BodyTrack, frames: NDArray[np.intp] | None = None) -> tuple[float, float, float]:
        """MPJPE, PA-MPJPE (mm) and the mean 2D handle error (px) of ``track`` over ``frames`` (default all)."""
        sel = np.arange(T) if frames is None else frames
        if not len(sel):
            return float("nan"), float("nan"), float("nan")
        m, pa = pose_errors_mm(conv(track.positions())[sel], reference_cam[sel])
        e2 = np.nanmean([np.nanmean(np.linalg.norm(handle_positions(track, int(t)) - ref_px[t, list(HANDLES)],
                                                   axis=-1)) for t in sel])
        return m, pa, float(e2)

    before_track = session.track
    m0, pa0, e0 = errors(before_track)
    t_prop: list[float] = []
    n = _Counts()
    keyframes = 0
    key_before, key_after = [], []
    propagated: list[int] = []
    refused: list[int] = []
    edited_keys: list[int] = []
    measured = opts.shape and _measure_shape(session, range(0, T, opts.keyframe_every), ref_views, reference_cam,
                                             opts, rng, views)
    for key in range(0, T, opts.keyframe_every):
        key_before.append(float(np.nanmean(_handle_errors(session, key, ref_px))))
        edited = False
        if opts.align_box and session.track.weak is not None:
            edited |= _align_box(session, key, ref_px)
        if views >= 2:
            edited |= _edit_keyframe_views(session, key, ref_views[:views], opts, rng, n)
        else:
            edited |= _edit_keyframe_2d(session, key, ref_px, reference_cam, opts, rng, n)
        keyframes += int(edited)
        key_after.append(float(np.nanmean(_handle_errors(session, key, ref_px))))
        if edited:
            edited_keys.append(key)
    if opts.propagate:  # each keyframe into the frames up to the next (whose correction the window ends on)
        for a, b in zip(edited_keys, [*edited_keys[1:], None], strict=True):
            tau = (b - a - 1) if b is not None else min(opts.keyframe_every - 1, T - 1 - a)
            if tau > 0:
                out = session.propagate(a, tau, tracker)
                t_prop.append(out.ms)
                propagated += [int(f) for f in out.frames]
                refused += [int(f) for f in out.details.get("refused", [])]
    m1, pa1, e1 = errors(session.track)
    idx = np.asarray(sorted(set(propagated)), np.intp)
    keys = np.arange(0, T, opts.keyframe_every)
    mp0, mp1 = (errors(track, idx)[0] for track in (before_track, session.track))  # the propagated frames
    mk0, mk1 = (errors(track, keys)[0] for track in (before_track, session.track))  # the keyframes

    def med(x: list[float]) -> float:
        return statistics.median(x) if x else float("nan")

    report = ScriptedUserReport(m0, m1, pa0, pa1, keyframes, n.drags + n.depth_drags + n.placements,
                                n.snaps_applied, n.snaps_declined, T, med(n.ms_drag), med(n.ms_recorded),
                                med(n.ms_snap), med(t_prop), e0, e1, float(np.mean(key_before)),
                                float(np.mean(key_after)))
    report.extra.update(user=opts.user, shape_measured=bool(measured), flips=n.flips, depth_drags=n.depth_drags,
                        placements=n.placements,
                        handle_drags=n.drags, propagated_frames=len(idx), refused_frames=len(set(refused)),
                        mpjpe_propagated_frames_before_mm=mp0, mpjpe_propagated_frames_after_mm=mp1,
                        mpjpe_keyframes_before_mm=mk0, mpjpe_keyframes_after_mm=mk1)
    return report


@dataclass(frozen=True, eq=False)
class EditCase:
    """A monocular video with its detections and a reference: what the scripted user edits.

    Attributes
    ----------
    source : the video (FrameSource); detections : its BlazePose output with masks (CameraDetections)
    camera : the calibrated camera of that video (Camera)
    reference_px : (T, 25, 2) px and reference_cam : (T, 25, 3) m (camera frame) body points of the reference
    fps : float
    """

    source: Any
    detections: Any
    camera: Any
    reference_px: FloatArray
    reference_cam: FloatArray
    fps: float
    rig: Any = None
    reference_world: FloatArray | None = None

    def views_of(self, names: tuple[str, ...]) -> tuple[Any, FloatArray]:
        """The cameras ``names`` (the edited one first) in the edited camera's frame, and the reference in each.

        Returns a Rig and the reference's projection (V, T, 25, 2) px.
        """
        from dataclasses import replace as _replace

        from ..camera import Rig

        if self.rig is None or self.reference_world is None:
            raise ValueError("this case has no calibrated rig: edits in several views need one")
        if not names or names[0] != self.camera.name:
            raise ValueError(f"the first view must be the edited camera {self.camera.name!r}, got {names}")
        missing = [n for n in names if n not in self.rig.names]
        if missing:
            raise ValueError(f"cameras {missing} are not in the rig (cameras: {list(self.rig.names)})")
        R0, t0 = self.camera.R_cam_from_world, self.camera.t_cam_from_world
        cams = []
        for name in names:
            cam = self.rig[name]
            R = cam.R_cam_from_world @ R0.T  # x_c = R_c (R0ᵀ (x_0 − t0)) + t_c
            cams.append(_replace(cam, R_cam_from_world=R, t_cam_from_world=cam.t_cam_from_world - R @ t0))
        px = np.stack([self.rig[name].project(self.reference_world) for name in names])
        return Rig(tuple(cams)), px

    def handle_detections_px(self) -> FloatArray:
        """(T, 15, 2) px the detector's own positions of the handle joints (NaN where it has none)."""
        from .session import VideoMedia

        out = VideoMedia(self.source, self.detections).handle_detections_px()
        assert out is not None
        return out


def load_pose2sim_case(camera: str = "cam01") -> EditCase:
    """The Pose2Sim single-person demo: ``camera``'s video and detections, the 4-camera reconstruction as reference."""
    from ..body.fit import body_points
    from ..datasets.pose2sim_demo import demo_dir
    from ..detect.run import detect_camera
    from ..geometry.temporal import SmoothingOptions
    from ..io.video import open_session
    from ..reconstruct import ReconstructOptions, reconstruct

    session = open_session([demo_dir("Demo_SinglePerson")])
    if camera not in session.camera_names:
        raise ValueError(f"camera {camera!r} is not in the demo (cameras: {session.camera_names})")
    # The reference is the measurement: triangulated and filtered, without the pipeline's one-skeleton-per-person
    # step (a body-model prior; against it the scripted user's keyframe error falls 21.2 → 17.3 px, not 20.3 → 15.1)
    recon = reconstruct(session, ReconstructOptions(smoothing=SmoothingOptions(rigid_bones=False)))
    assert recon.rig is not None
    cam = recon.rig[camera]
    src = session.sources[session.camera_names.index(camera)]
    det = detect_camera(src, cache_dir=session.detections_dir, masks=True)
    if len(det.frames) != len(recon.frames) or not np.array_equal(det.frames, recon.frames):
        raise ValueError(f"{camera}: detections and reconstruction cover different frames")
    ref_world = body_points(recon.points_3d[:, 0], recon.skeleton)
    return EditCase(src, det, cam, cam.project(ref_world), cam.world_to_cam(ref_world), recon.fps, recon.rig,
                    ref_world)


def pose2sim_scripted_user(work_dir: Path, camera: str = "cam01", options: ScriptedUserOptions | None = None,
                           projection: str = "pinhole", propagate_options: PropagateOptions | None = None,
                           tracker: str = "detections", case: EditCase | None = None,
                           views: tuple[str, ...] | None = None) -> ScriptedUserReport:
    """The issue's experiment on the Pose2Sim single-person demo.

    Edit ``camera``'s monocular reconstruction with the 4-camera calibrated reconstruction as the reference;
    ``work_dir`` receives the edit log. ``projection``: ``weak`` (iPose's weak-perspective camera) or ``pinhole``
    (the camera's calibrated intrinsics, the body placed in its frame). ``tracker``: ``lk`` (Lucas–Kanade on the
    video) or ``detections`` (:class:`~polypose.edit.propagate.DetectionOffsetTracker`).
    ``views`` (``camera`` first, two or more): the user clicks in those calibrated cameras; the session is then
    pinhole, the body in ``camera``'s frame, seen by all of them.
    """
    from dataclasses import replace as _replace

    from .init import monocular_pinhole_track, monocular_track
    from .log import EditLog
    from .propagate import DetectionOffsetTracker, LucasKanadeTracker
    from .session import VideoMedia

    if projection not in ("weak", "pinhole"):
        raise ValueError(f"projection must be weak or pinhole, got {projection!r}")
    if tracker not in ("lk", "detections"):
        raise ValueError(f"tracker must be lk or detections, got {tracker!r}")
    case = case or load_pose2sim_case(camera)
    ref_px: FloatArray = case.reference_px
    if views is not None and len(views) >= 2:
        projection = "pinhole"
        rig, ref_px = case.views_of(tuple(views))
    track = (monocular_track(case.detections, fps=case.fps) if projection == "weak"
             else monocular_pinhole_track(case.detections, case.camera, fps=case.fps))
    if views is not None and len(views) >= 2:
        track = _replace(track, rig=rig)
    work_dir.mkdir(parents=True, exist_ok=True)
    db = work_dir / f"edit_{camera}.sqlite"
    if db.exists():
        db.unlink()
    log = EditLog(db, track, {"source": str(case.source.path.name), "camera": camera})
    media = VideoMedia(case.source, case.detections)
    edit = EditSession(log, media, propagate_options=propagate_options)
    trk: PointTracker = (DetectionOffsetTracker(case.handle_detections_px()) if tracker == "detections"
                         else LucasKanadeTracker(lambda i: media.gray(i)))
    report = run_scripted_user(edit, ref_px, case.reference_cam, options=options, tracker=trk,
                               views=len(views) if views else 1)
    report.extra.update(camera=camera, projection=projection, tracker=tracker, edit_log=db.name,
                        versions=edit.version, views=list(views) if views else [camera])
    log.close()
    return report
