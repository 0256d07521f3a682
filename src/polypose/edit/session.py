"""An editing session: the current body track, the edit log under it, and the images the edits look at.

:class:`EditSession` is the engine's facade (the browser editor calls only this): every operation computes the new
track with the pure solvers (``pose``, ``camera_mode``, ``snap``, ``propagate``), records the change in the
:class:`~polypose.edit.log.EditLog` (one transaction: acknowledged = on disk) and returns an :class:`EditOutcome`
with the time it took. ``preview_drag`` is the live, unrecorded update while a handle is dragged.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import ArrayLike

from ..body.model import JOINTS, Shape
from ..camera import WeakPerspectiveCamera
from ..conventions import FloatArray
from ..detect.blazepose import LANDMARK_SIZE, Roi
from ..detect.run import CameraDetections
from ..io.video import FrameSource
from .camera_mode import body_box, drag_box, scale_box
from .init import person_slots
from .log import Diff, EditLog
from .pose import (
    HANDLES,
    TORSO,
    Pose,
    drag_depth,
    drag_joint,
    flip_joint,
    place_joint,
    place_torso,
    place_torso_2d,
    rotate_joint,
    triangulate_clicks,
)
from .propagate import DetectionOffsetTracker, LucasKanadeTracker, PointTracker, PropagateOptions, propagate
from .snap import SnapOptions, SnapResult, snap_joint
from .state import BodyTrack


class Media(Protocol):
    """The images behind a session: frame index t of camera c as gray (h, w) uint8, and the person's mask."""

    def gray(self, t: int, camera: int = 0) -> np.ndarray:
        """(h, w) uint8 frame index t."""
        ...

    def mask(self, t: int, camera: int = 0) -> np.ndarray | None:
        """(h, w) uint8 person mask (0-255) of frame index t, None when the person is not there."""
        ...

    def handle_detections_px(self, camera: int = 0) -> FloatArray | None:
        """(T, 15, 2) px the detector's positions of the handle joints (NaN where none), or None."""
        ...


class VideoMedia:
    """One video and its BlazePose detections (with masks) for one person; decoded frames kept in an LRU cache."""

    def __init__(self, source: FrameSource, detections: CameraDetections, track: int | None = None,
                 cache_frames: int = 48) -> None:
        self.source, self.det = source, detections
        self.slot = person_slots(detections, track)
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self.cache_frames = cache_frames
        self._handles: FloatArray | None = None

    def gray(self, t: int, camera: int = 0) -> np.ndarray:
        """(h, w) uint8 frame index t (decoded with a few frames of read-ahead)."""
        if t not in self._cache:
            frame = int(self.det.frames[t])
            for idx, rgb in self.source.frames(range(frame, frame + 16)):  # read ahead: propagation walks forwards
                ti = int(np.searchsorted(self.det.frames, idx))
                if ti < len(self.det.frames) and self.det.frames[ti] == idx:
                    self._cache[ti] = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
            while len(self._cache) > self.cache_frames:
                self._cache.popitem(last=False)
        if t not in self._cache:
            raise IndexError(f"frame index {t} cannot be decoded from {self.source.path}")
        self._cache.move_to_end(t)
        return self._cache[t]

    def handle_detections_px(self, camera: int = 0) -> FloatArray | None:
        """(T, 15, 2) px the detector's own positions of the handle joints (NaN where it has none)."""
        from ..body.fit import body_points
        from ..skeleton import BLAZEPOSE33

        if camera != 0:
            return None
        if self._handles is None:  # once: every propagation asks for them
            T = len(self.slot)
            kp = self.det.keypoints[np.arange(T), np.maximum(self.slot, 0)].astype(float)
            kp[self.slot < 0] = np.nan
            self._handles = np.asarray(body_points(kp, BLAZEPOSE33)[:, list(HANDLES)], float)
        return self._handles

    def mask(self, t: int, camera: int = 0) -> np.ndarray | None:
        """The person's BlazePose segmentation put back into the frame."""
        if self.det.masks is None or self.slot[t] < 0:
            return None
        cx, cy, size, angle = (float(v) for v in self.det.roi[t, self.slot[t]])
        M = Roi(cx, cy, size, angle).crop_to_image(LANDMARK_SIZE)
        return np.asarray(cv2.warpAffine(self.det.masks[t, self.slot[t]], M, self.det.image_size,
                                         flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT), np.uint8)


@dataclass(frozen=True, eq=False)
class EditOutcome:
    """What one operation did: its kind, the frame indices changed, the new version, milliseconds, details."""

    kind: str
    frames: np.ndarray
    version: int
    ms: float
    details: dict[str, Any] = field(default_factory=dict)


class EditSession:
    """Edit one person's body track (see the module docstring)."""

    def __init__(self, log: EditLog, media: Media | None = None, snap_options: SnapOptions | None = None,
                 propagate_options: PropagateOptions | None = None) -> None:
        self.log, self.media = log, media
        self.snap_options = snap_options or SnapOptions()
        self.propagate_options = propagate_options or PropagateOptions()
        self.track = log.current()
        self._base = log.base()  # the automatic track: what a keyframe's correction is measured against
        self.version = log.version
        self.snap_enabled: set[int] = set(HANDLES)

    # --- reading -------------------------------------------------------------------------------------
    def pose(self, t: int) -> Pose:
        """Frame index t's pose."""
        return self.track.pose(t)

    def positions(self, t: int) -> FloatArray:
        """(25, 3) body points of frame index t."""
        return self.track.pose(t).fk(self.track.model)[0]

    def handles_px(self, t: int, camera: int = 0) -> FloatArray:
        """(15, 2) px handle positions (``HANDLES`` order) of frame index t in ``camera``."""
        return self.track.view(t, camera).project(self.positions(t)[list(HANDLES)])

    def base_handles_px(self, t: int, camera: int = 0) -> FloatArray:
        """(15, 2) px handle positions of the automatic track (before any edit) in frame index t of ``camera``."""
        base = self._base
        return base.view(t, camera).project(base.pose(t).fk(base.model)[0][list(HANDLES)])

    def edited_frames(self) -> list[int]:
        """Frame indices some active edit changed by hand (the timeline's markers; propagation not counted)."""
        out: set[int] = set()
        for r in self.log.records():
            if not r.undone and r.kind != "propagate" and "t" in r.params:
                out.add(int(r.params["t"]))
        return sorted(out)

    # --- recording -----------------------------------------------------------------------------------
    def _commit(self, kind: str, params: dict[str, Any], new: BodyTrack, t0: float,
                expected_version: int | None, details: dict[str, Any] | None = None) -> EditOutcome:
        diff = Diff.between(self.track, new)
        self.version = self.log.append(kind, params, diff, expected_version)
        self.track = new
        return EditOutcome(kind, diff.frames, self.version, (time.perf_counter() - t0) * 1e3, details or {})

    def _set_pose(self, t: int, pose: Pose) -> BodyTrack:
        return self.track.with_frames(np.array([t]), pose.local[None], pose.root[None], None)

    # --- pose mode -----------------------------------------------------------------------------------
    def preview_drag(self, t: int, joint: int, target_px: Sequence[float], camera: int = 0, chain: bool = False
                     ) -> Pose:
        """The kinematic-only update while a handle is dragged (nothing recorded; ``chain``: see drag_joint)."""
        return drag_joint(self.track.model, self.track.pose(t), self.track.view(t, camera), joint,
                          np.asarray(target_px, float), chain)

    def drag(self, t: int, joint: int, target_px: Sequence[float], camera: int = 0,
             expected_version: int | None = None, chain: bool = False) -> EditOutcome:
        """A released handle drag, recorded (snap it with :meth:`snap`, which is a separate, undoable edit)."""
        t0 = time.perf_counter()
        pose = self.preview_drag(t, joint, target_px, camera, chain)
        params = {"t": t, "joint": JOINTS[joint] if joint < 24 else "head_top",
                  "target_px": [float(v) for v in target_px], "camera": camera, "chain": chain}
        return self._commit("drag", params, self._set_pose(t, pose), t0, expected_version)

    def rotate(self, t: int, joint: int, rotvec_world: Sequence[float], expected_version: int | None = None
               ) -> EditOutcome:
        """The rotation widget: turn a joint's subtree by a world-frame axis-angle (rad)."""
        t0 = time.perf_counter()
        pose = rotate_joint(self.track.model, self.track.pose(t), joint, np.asarray(rotvec_world, float))
        params = {"t": t, "joint": JOINTS[joint], "rotvec_world": [float(v) for v in rotvec_world]}
        return self._commit("rotate", params, self._set_pose(t, pose), t0, expected_version)

    def snap(self, t: int, joint: int, camera: int = 0, expected_version: int | None = None
             ) -> tuple[EditOutcome | None, SnapResult]:
        """Snap the part of ``joint`` to the person mask; recorded only when the snap is applied."""
        if self.media is None:
            raise ValueError("this session has no images: snapping needs the video and its person masks")
        t0 = time.perf_counter()
        mask = self.media.mask(t, camera)
        if mask is None:
            return None, SnapResult(self.track.pose(t), False, "no person mask in this frame")
        res = snap_joint(self.track.model, self.track.pose(t), self.track.view(t, camera), joint, mask,
                         frozenset(self.snap_enabled), self.snap_options)
        if not res.applied:
            return None, res
        params = {"t": t, "joint": JOINTS[joint], "camera": camera, "message": res.message}
        return self._commit("snap", params, self._set_pose(t, res.pose), t0, expected_version), res

    # --- depth tools ---------------------------------------------------------------------------------
    def flip(self, t: int, joint: int, camera: int = 0, expected_version: int | None = None, chain: bool = False
             ) -> EditOutcome:
        """The other side of the joint's ring or sphere, the same image position in ``camera`` (bones kept)."""
        t0 = time.perf_counter()
        pose = flip_joint(self.track.model, self.track.pose(t), self.track.view(t, camera), joint, chain=chain)
        return self._commit("flip", {"t": t, "joint": JOINTS[joint], "camera": camera, "chain": chain},
                            self._set_pose(t, pose), t0, expected_version)

    def preview_depth(self, t: int, joint: int, depth_m: float, camera: int = 0, chain: bool = False) -> Pose:
        """The live update of a side- or top-view drag: ``joint`` at ``depth_m`` along ``camera``'s view."""
        return drag_depth(self.track.model, self.track.pose(t), self.track.view(t, camera), joint, depth_m, chain)

    def drag_depth(self, t: int, joint: int, depth_m: float, camera: int = 0, expected_version: int | None = None,
                   chain: bool = False) -> EditOutcome:
        """A released side- or top-view drag: the joint moved along ``camera``'s depth axis (see drag_depth)."""
        t0 = time.perf_counter()
        pose = self.preview_depth(t, joint, depth_m, camera, chain)
        params = {"t": t, "joint": JOINTS[joint], "depth_m": float(depth_m), "camera": camera, "chain": chain}
        return self._commit("drag_depth", params, self._set_pose(t, pose), t0, expected_version)

    def depth(self, t: int, joint: int, camera: int = 0) -> float:
        """The joint's depth (m) along ``camera``'s view in frame index t."""
        return float(self.track.view(t, camera).depth(self.positions(t)[joint]))

    def place(self, t: int, joint: int, clicks_px: Mapping[int, ArrayLike], expected_version: int | None = None,
              chain: bool = False) -> EditOutcome:
        """Clicks of one joint in two or more cameras (camera index → px).

        The joint moves to the point their rays meet, under its constraint (calibrated sessions).
        """
        t0 = time.perf_counter()
        target = self._triangulate(t, clicks_px)
        pose = place_joint(self.track.model, self.track.pose(t), joint, target, chain)
        params = {"t": t, "joint": JOINTS[joint], "chain": chain,
                  "clicks_px": {str(c): np.asarray(p, float).tolist() for c, p in clicks_px.items()}}
        return self._commit("place", params, self._set_pose(t, pose), t0, expected_version,
                            {"target_m": [float(v) for v in target]})

    def place_torso(self, t: int, clicks_px: Mapping[int, ArrayLike],
                    expected_version: int | None = None) -> EditOutcome:
        """Clicks of the hips and shoulders (``TORSO`` order, (4, 2) px per camera) in two or more cameras.

        The body turns and moves rigidly onto the points their rays meet (the torso has no handle of its own).
        """
        t0 = time.perf_counter()
        cams = sorted(clicks_px)
        clicks = {c: np.asarray(clicks_px[c], float) for c in cams}
        targets = np.stack([self._triangulate(t, {c: clicks[c][k] for c in cams}) for k in range(len(TORSO))])
        pose = place_torso(self.track.model, self.track.pose(t), targets)
        params = {"t": t, "clicks_px": {str(c): np.asarray(clicks_px[c], float).tolist() for c in cams}}
        return self._commit("place_torso", params, self._set_pose(t, pose), t0, expected_version)

    def place_torso_2d(self, t: int, targets_px: ArrayLike, camera: int = 0, mirrored: bool = False,
                       expected_version: int | None = None) -> EditOutcome:
        """The torso's four corners (``TORSO``: hips, shoulders; (4, 2) px) dragged in one camera.

        The body turns and moves rigidly so that they project there, then the chest turns at spine3 so that the
        shoulders do; ``mirrored``: from the other side of the torso's depth ambiguity (which shoulder and hip are
        in front).
        """
        t0 = time.perf_counter()
        targets = np.asarray(targets_px, float)
        pose = place_torso_2d(self.track.model, self.track.pose(t), self.track.view(t, camera), targets,
                              mirrored=mirrored)
        params = {"t": t, "targets_px": targets.tolist(), "camera": camera, "mirrored": mirrored}
        return self._commit("place_torso_2d", params, self._set_pose(t, pose), t0, expected_version)

    def _triangulate(self, t: int, clicks_px: Mapping[int, ArrayLike]) -> FloatArray:
        if len(clicks_px) < 2 or self.track.rig is None or len(self.track.rig) < 2:
            raise ValueError("a 3D click needs two or more calibrated cameras of the session, got "
                             f"{sorted(clicks_px)} of {list(self.track.camera_names)}")
        cams = sorted(clicks_px)
        return triangulate_clicks([self.track.view(t, c) for c in cams], [np.asarray(clicks_px[c], float)
                                                                           for c in cams])

    # --- camera and shape modes ------------------------------------------------------------------------
    def _weak(self, t: int) -> WeakPerspectiveCamera:
        if self.track.weak is None:
            raise ValueError("camera mode edits the weak-perspective camera of a single video; a calibrated rig "
                             "is not edited")
        return self.track.weak_camera(t)

    def _set_weak(self, t: int, cam: WeakPerspectiveCamera) -> BodyTrack:
        w = np.array([[*cam.t, *cam.s]])
        return self.track.with_frames(np.array([t]), self.track.local[t:t + 1], self.track.root[t:t + 1], w)

    def box(self, t: int) -> FloatArray:
        """(4,) the camera-mode bounding box of frame index t (projected body points)."""
        return body_box(self.track.view(t).project(self.positions(t)))

    def move_box(self, t: int, dx_px: float, dy_px: float, expected_version: int | None = None) -> EditOutcome:
        """Camera mode, Eq. 1."""
        t0 = time.perf_counter()
        cam = drag_box(self._weak(t), dx_px, dy_px)
        return self._commit("move_box", {"t": t, "delta_px": [dx_px, dy_px]}, self._set_weak(t, cam), t0,
                            expected_version)

    def scale_box(self, t: int, corner: str, dx_px: float, dy_px: float, expected_version: int | None = None
                  ) -> EditOutcome:
        """Camera mode, Eq. 2 (``corner``: tl, tr, bl, br; the opposite corner stays)."""
        t0 = time.perf_counter()
        cam = scale_box(self._weak(t), self.box(t), corner, dx_px, dy_px)
        return self._commit("scale_box", {"t": t, "corner": corner, "delta_px": [dx_px, dy_px]},
                            self._set_weak(t, cam), t0, expected_version)

    def set_shape(self, shape: Shape, expected_version: int | None = None) -> EditOutcome:
        """Shape mode: new semantic body parameters (all frames)."""
        t0 = time.perf_counter()
        return self._commit("shape", {"shape": asdict(shape)}, replace(self.track, shape=shape), t0,
                            expected_version)

    # --- propagation -----------------------------------------------------------------------------------
    def propagate(self, t: int, tau: int, tracker: PointTracker | None = None, camera: int = 0,
                  expected_version: int | None = None) -> EditOutcome:
        """Eq. 3: carry frame index t's correction into the next ``tau`` frames (τ = 0: none).

        The correction is the change of t against the track before any hand edit (the log's base); the window
        stops before the next frame edited by hand (its own keyframe). Tracker: the frames' own detections
        shifted by the faded 2D correction when the media has detections, else Lucas–Kanade on the video. The
        outcome's details say what changed: ``frames`` touched, ``refused`` (their 2D error against their
        detections would have grown), and the per-frame ``detection_error_before_px`` / ``_after_px``.
        """
        t0 = time.perf_counter()
        if tau <= 0:
            return EditOutcome("propagate", np.zeros(0, int), self.version, 0.0,
                               {"frames": [], "refused": [], "message": "τ = 0: nothing propagated"})
        hand = [f for f in self.edited_frames() if t < f <= t + tau]
        if hand:
            tau = hand[0] - t - 1
        detections = self.media.handle_detections_px(camera) if self.media is not None else None
        if tracker is None:
            if detections is not None:
                tracker = DetectionOffsetTracker(detections)
            elif self.media is not None:
                media = self.media
                tracker = LucasKanadeTracker(lambda i: media.gray(i, camera))
            else:
                raise ValueError("this session has no video: propagation needs a point tracker")
        res = propagate(self.track, t, tau, tracker, options=self.propagate_options, camera=camera,
                        base=self._base, detections_px=detections)
        details = {"error_before_px": res.error_before_px, "error_after_px": res.error_after_px,
                   "tracked_fraction": res.tracked_fraction, "frames": [int(f) for f in res.frames],
                   "refused": [int(f) for f in res.refused], "stopped_before": hand[0] if hand else None,
                   "detection_error_before_px": [round(float(v), 2) for v in res.detection_error_before_px],
                   "detection_error_after_px": [round(float(v), 2) for v in res.detection_error_after_px]}
        return self._commit("propagate", {"from_t": t, "tau": tau, **details}, res.track, t0, expected_version,
                            details)

    # --- history -----------------------------------------------------------------------------------------
    def undo(self, expected_version: int | None = None) -> bool:
        """Undo the last active edit; False when there is none."""
        diff = self.log.undo(expected_version)
        if diff is None:
            return False
        self.track, self.version = diff.apply(self.track, forward=False), self.log.version
        return True

    def redo(self, expected_version: int | None = None) -> bool:
        """Redo the first undone edit; False when there is none."""
        diff = self.log.redo(expected_version)
        if diff is None:
            return False
        self.track, self.version = diff.apply(self.track), self.log.version
        return True

    def reload(self) -> None:
        """Re-read the log (another writer changed it)."""
        self.track, self.version = self.log.current(), self.log.version
