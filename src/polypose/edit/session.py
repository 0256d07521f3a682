"""An editing session: the current body track, the edit log under it, and the images the edits look at.

:class:`EditSession` is the engine's facade (the browser editor calls only this): every operation computes the new
track with the pure solvers (``pose``, ``camera_mode``, ``snap``, ``propagate``), records the change in the
:class:`~polypose.edit.log.EditLog` (one transaction: acknowledged = on disk) and returns an :class:`EditOutcome`
with the time it took. ``preview_drag`` is the live, unrecorded update while a handle is dragged.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Protocol

import cv2
import numpy as np

from ..body.model import JOINTS, Shape
from ..camera import WeakPerspectiveCamera
from ..conventions import FloatArray
from ..detect.blazepose import LANDMARK_SIZE, Roi
from ..detect.run import CameraDetections
from ..io.video import FrameSource
from .camera_mode import body_box, drag_box, scale_box
from .init import person_slots
from .log import Diff, EditLog
from .pose import HANDLES, Pose, drag_joint, rotate_joint
from .propagate import LucasKanadeTracker, PointTracker, PropagateOptions, propagate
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


class VideoMedia:
    """One video and its BlazePose detections (with masks) for one person; decoded frames kept in an LRU cache."""

    def __init__(self, source: FrameSource, detections: CameraDetections, track: int | None = None,
                 cache_frames: int = 48) -> None:
        self.source, self.det = source, detections
        self.slot = person_slots(detections, track)
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self.cache_frames = cache_frames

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
    def preview_drag(self, t: int, joint: int, target_px: Sequence[float], camera: int = 0) -> Pose:
        """The kinematic-only update while a handle is dragged (nothing recorded)."""
        return drag_joint(self.track.model, self.track.pose(t), self.track.view(t, camera), joint,
                          np.asarray(target_px, float))

    def drag(self, t: int, joint: int, target_px: Sequence[float], camera: int = 0,
             expected_version: int | None = None) -> EditOutcome:
        """A released handle drag, recorded (snap it with :meth:`snap`, which is a separate, undoable edit)."""
        t0 = time.perf_counter()
        pose = self.preview_drag(t, joint, target_px, camera)
        params = {"t": t, "joint": JOINTS[joint] if joint < 24 else "head_top",
                  "target_px": [float(v) for v in target_px], "camera": camera}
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
        """Eq. 3: carry frame index t's pose into the next ``tau`` frames (tracker: Lucas–Kanade on the video)."""
        t0 = time.perf_counter()
        if tracker is None:
            if self.media is None:
                raise ValueError("this session has no video: propagation needs a point tracker")
            media = self.media
            tracker = LucasKanadeTracker(lambda i: media.gray(i, camera))
        res = propagate(self.track, t, tau, tracker, options=self.propagate_options, camera=camera)
        details = {"error_before_px": res.error_before_px, "error_after_px": res.error_after_px,
                   "tracked_fraction": res.tracked_fraction}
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
