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

from ..body.model import JOINTS
from ..conventions import FloatArray
from ..metrics import pa_mpjpe
from .pose import HANDLES
from .propagate import PointTracker, PropagateOptions
from .session import EditSession

#: Body points compared (the skeleton joints both sides have): hips, knees, ankles, shoulders, elbows, wrists,
#: neck, head.
EVAL_POINTS = tuple(JOINTS.index(n) for n in (
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "neck", "head"))


@dataclass(frozen=True)
class ScriptedUserOptions:
    """The scripted user's habits."""

    keyframe_every: int = 10
    drags_per_keyframe: int = 6
    stop_px: float = 10.0
    snap: bool = True
    propagate: bool = True
    align_box: bool = True  # weak-perspective sessions only (camera mode)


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
                **self.extra}


def pose_errors_mm(pred_cam: FloatArray, ref_cam: FloatArray) -> tuple[float, float]:
    """MPJPE (pelvis-aligned) and PA-MPJPE in mm of body points (T, 25, 3) in one camera frame (EVAL_POINTS)."""
    p = pred_cam - pred_cam[:, :1]
    r = ref_cam - ref_cam[:, :1]
    ok = np.isfinite(r[:, list(EVAL_POINTS)]).all((1, 2)) & np.isfinite(p[:, list(EVAL_POINTS)]).all((1, 2))
    e = np.linalg.norm(p[ok][:, list(EVAL_POINTS)] - r[ok][:, list(EVAL_POINTS)], axis=-1)
    return float(e.mean() * 1e3), pa_mpjpe(p[ok][:, list(EVAL_POINTS)], r[ok][:, list(EVAL_POINTS)]) * 1e3


def _handle_errors(session: EditSession, t: int, ref_px: FloatArray) -> FloatArray:
    """(15,) px error of every handle against the reference (NaN where the reference lacks it)."""
    return np.linalg.norm(session.handles_px(t) - ref_px[t, list(HANDLES)], axis=-1)


#: Fixed-based body points the camera-mode alignment matches (no handle moves them): hips and shoulders.
TORSO_POINTS = tuple(JOINTS.index(n) for n in ("left_hip", "right_hip", "left_shoulder", "right_shoulder"))


def _align_box(session: EditSession, t: int, ref_px: FloatArray, min_px: float = 2.0) -> bool:
    """Camera mode first, as the paper's users do.

    Camera mode first, as the paper's users: scale the box by one corner, then drag it, so that the torso's
    projection best matches the reference (least squares over the hips and shoulders). True when it moved.
    """
    from ..body.fit import fit_weak_camera

    pos = session.positions(t)
    ref = ref_px[t, list(TORSO_POINTS)]
    if not np.isfinite(ref).all():
        return False
    w = session.track.image_size[0]
    want = fit_weak_camera(pos[None, list(TORSO_POINTS)], ref[None], np.ones((1, len(TORSO_POINTS))), w)[0]
    now = session.track.weak_camera(t)
    if np.linalg.norm(session.track.view(t).project(pos[list(TORSO_POINTS)]) - ref, axis=-1).mean() < min_px:
        return False
    box = session.box(t)  # scale about the top-left corner: move the bottom-right one
    r = want[2:] / np.asarray(now.s)
    session.scale_box(t, "br", float((r[0] - 1) * (box[2] - box[0])), float((r[1] - 1) * (box[3] - box[1])))
    cam = session.track.weak_camera(t)
    shift = (np.asarray(want[:2]) - np.asarray(cam.t)) * np.asarray(cam.s) * (w / 2.0)  # Eq. 1 inverted
    session.move_box(t, float(shift[0]), float(shift[1]))
    return True


def run_scripted_user(session: EditSession, reference_px: FloatArray, reference_cam: FloatArray,
                      to_camera: Any = None, options: ScriptedUserOptions | None = None,
                      tracker: PointTracker | None = None) -> ScriptedUserReport:
    """Edit a monocular session towards a reference and report the figures.

    Edit ``session`` (monocular) towards a reference (body points (T, 25, 2) px in the edited camera, and
    (T, 25, 3) m in its camera frame); ``to_camera`` maps the session's model points into that frame
    (default: identity, the monocular model frame is camera-aligned).
    """
    opts = options or ScriptedUserOptions()
    T = session.track.n_frames
    conv = to_camera or (lambda X: X)

    def errors() -> tuple[float, float, float]:
        pos = session.track.positions()
        m, pa = pose_errors_mm(conv(pos), reference_cam)
        e2 = np.nanmean([np.nanmean(_handle_errors(session, t, reference_px)) for t in range(T)])
        return m, pa, float(e2)

    m0, pa0, e0 = errors()
    t_drag, t_rec, t_snap, t_prop = [], [], [], []
    drags = applied = declined = keyframes = 0
    key_before, key_after = [], []
    for key in range(0, T, opts.keyframe_every):
        key_before.append(float(np.nanmean(_handle_errors(session, key, reference_px))))
        edited = False
        if opts.align_box and session.track.weak is not None:
            edited |= _align_box(session, key, reference_px)
        for _ in range(opts.drags_per_keyframe):
            err = _handle_errors(session, key, reference_px)
            if not np.isfinite(err).any() or np.nanmax(err) < opts.stop_px:
                break
            j = HANDLES[int(np.nanargmax(err))]
            target = reference_px[key, j]
            t0 = time.perf_counter()
            session.preview_drag(key, j, target)
            t_drag.append((time.perf_counter() - t0) * 1e3)
            t_rec.append(session.drag(key, j, target).ms)
            drags += 1
            edited = True
            if opts.snap:
                t0 = time.perf_counter()
                _, res = session.snap(key, j)
                t_snap.append((time.perf_counter() - t0) * 1e3)
                applied += int(res.applied)
                declined += int(not res.applied)
        keyframes += int(edited)
        key_after.append(float(np.nanmean(_handle_errors(session, key, reference_px))))
        if edited and opts.propagate:
            tau = min(opts.keyframe_every - 1, T - 1 - key)
            if tau > 0:
                t_prop.append(session.propagate(key, tau, tracker).ms)
    m1, pa1, e1 = errors()

    def med(x: list[float]) -> float:
        return statistics.median(x) if x else float("nan")

    return ScriptedUserReport(m0, m1, pa0, pa1, keyframes, drags, applied, declined, T, med(t_drag), med(t_rec),
                              med(t_snap), med(t_prop), e0, e1, float(np.mean(key_before)), float(np.mean(key_after)))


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

    def handle_detections_px(self) -> FloatArray:
        """(T, 15, 2) px the detector's own positions of the handle joints (NaN where it has none)."""
        from ..body.fit import body_points
        from ..skeleton import BLAZEPOSE33
        from .init import person_slots

        slot = person_slots(self.detections)
        T = len(slot)
        kp = self.detections.keypoints[np.arange(T), np.maximum(slot, 0)].astype(float)
        kp[slot < 0] = np.nan
        return body_points(kp, BLAZEPOSE33)[:, list(HANDLES)]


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
    return EditCase(src, det, cam, cam.project(ref_world), cam.world_to_cam(ref_world), recon.fps)


def pose2sim_scripted_user(work_dir: Path, camera: str = "cam01", options: ScriptedUserOptions | None = None,
                           projection: str = "weak", propagate_options: PropagateOptions | None = None,
                           tracker: str = "lk", case: EditCase | None = None) -> ScriptedUserReport:
    """The issue's experiment on the Pose2Sim single-person demo.

    Edit ``camera``'s monocular reconstruction with the 4-camera calibrated reconstruction as the reference;
    ``work_dir`` receives the edit log. ``projection``: ``weak`` (iPose's weak-perspective camera, the default)
    or ``pinhole`` (the camera's calibrated intrinsics, the body placed in its frame). ``tracker``: ``lk``
    (Lucas–Kanade on the video) or ``detections`` (:class:`~polypose.edit.propagate.DetectionOffsetTracker`).
    """
    from .init import monocular_pinhole_track, monocular_track
    from .log import EditLog
    from .propagate import DetectionOffsetTracker
    from .session import VideoMedia

    if projection not in ("weak", "pinhole"):
        raise ValueError(f"projection must be weak or pinhole, got {projection!r}")
    if tracker not in ("lk", "detections"):
        raise ValueError(f"tracker must be lk or detections, got {tracker!r}")
    case = case or load_pose2sim_case(camera)
    track = (monocular_track(case.detections, fps=case.fps) if projection == "weak"
             else monocular_pinhole_track(case.detections, case.camera, fps=case.fps))
    work_dir.mkdir(parents=True, exist_ok=True)
    db = work_dir / f"edit_{camera}.sqlite"
    if db.exists():
        db.unlink()
    log = EditLog(db, track, {"source": str(case.source.path.name), "camera": camera})
    edit = EditSession(log, VideoMedia(case.source, case.detections), propagate_options=propagate_options)
    trk = DetectionOffsetTracker(case.handle_detections_px()) if tracker == "detections" else None
    report = run_scripted_user(edit, case.reference_px, case.reference_cam, options=options, tracker=trk)
    report.extra.update(camera=camera, projection=projection, tracker=tracker, edit_log=db.name,
                        versions=edit.version)
    log.close()
    return report
