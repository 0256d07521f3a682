"""The editor's video frames.

A sequential reader, a shared LRU of decoded frames, and what a session shows (a session's videos, one video).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from ..edit.session import VideoMedia
from ..errors import PolyposeError
from ..io.video import FrameSource


class FrameReader:
    """One camera's frames for display, decoded by a video reader kept open between requests.

    Stepping or playing forwards decodes only the frames in between (a few ms each) instead of opening the file
    and seeking for every frame (75–150 ms for the demo's 1088x1920 H.264). Thread-safe: the web server asks from
    its worker threads.
    """

    def __init__(self, source: FrameSource, max_forward: int = 30) -> None:
        self.source, self.max_forward = source, max_forward
        self._cap: Any = None
        self._pos = 0  # the frame number the next read returns
        self._lock = threading.Lock()

    def rgb(self, frame: int) -> np.ndarray | None:
        """(h, w, 3) uint8 frame number ``frame``; None when it cannot be decoded."""
        from ..io.video import VideoSource

        if not isinstance(self.source, VideoSource):
            return next((img for _, img in self.source.frames([frame])), None)
        with self._lock:
            if self._cap is None:
                self._cap = cv2.VideoCapture(str(self.source.path))
                self._pos = 0
            if frame < self._pos or frame - self._pos > self.max_forward:
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, frame)
                self._pos = frame
            while self._pos < frame:
                self._cap.grab()
                self._pos += 1
            ok, bgr = self._cap.read()
            if not ok:
                self._cap.release()
                self._cap = None
                return None
            self._pos += 1
            return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.uint8)


class FrameCache:
    """The frames decoded last (the least recently used dropped first), shared by the web server's threads.

    48 frames of the demo's 1088x1920 video are ~300 MB: a step back, a second view or a thumbnail of a frame
    seen a moment ago is not decoded again.
    """

    def __init__(self, size: int = 48) -> None:
        self.size = size
        self._frames: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    def __contains__(self, key: tuple[int, int]) -> bool:
        with self._lock:
            return key in self._frames

    def get(self, key: tuple[int, int], decode: Callable[[], np.ndarray | None]) -> np.ndarray | None:
        """The frame under ``key`` (camera, frame index), decoded by ``decode`` when it is not kept (None: failed)."""
        with self._lock:
            if key in self._frames:
                self._frames.move_to_end(key)
                return self._frames[key]
        img = decode()  # outside the lock: the readers have their own, one per camera
        if img is not None:
            with self._lock:
                self._frames[key] = img
                while len(self._frames) > self.size:
                    self._frames.popitem(last=False)
        return img


class SessionMedia:
    """The videos of a calibrated session, and (when cached) the detector's people in each camera.

    No person masks: snapping needs a single video's masks. The detections serve the per-view disagreement
    (:meth:`disagreement_px`); propagation follows the video (Lucas–Kanade) as before.
    """

    def __init__(self, sources: list[FrameSource], frames: np.ndarray,
                 detections: list[Any] | None = None) -> None:
        self.sources, self.frames = sources, frames
        self.detections = detections  # CameraDetections per camera (rig order), or None
        self.readers = [FrameReader(s) for s in sources]
        self._cache = FrameCache()

    def rgb(self, t: int, camera: int = 0) -> np.ndarray:
        """(h, w, 3) uint8 frame index t of ``camera``."""
        img = self._cache.get((camera, t), lambda: self.readers[camera].rgb(int(self.frames[t])))
        if img is None:
            raise PolyposeError(f"frame {int(self.frames[t])} cannot be decoded from {self.sources[camera].path}")
        return img

    def has(self, t: int, camera: int = 0) -> bool:
        """Whether frame index t of ``camera`` is decoded already."""
        return (camera, t) in self._cache

    def gray(self, t: int, camera: int = 0) -> np.ndarray:
        """(h, w) uint8."""
        return cv2.cvtColor(self.rgb(t, camera), cv2.COLOR_RGB2GRAY)

    def mask(self, t: int, camera: int = 0) -> np.ndarray | None:
        """None: no masks for a calibrated session."""
        return None

    def handle_detections_px(self, camera: int = 0) -> np.ndarray | None:
        """None: propagation in a calibrated session follows the video (Lucas–Kanade)."""
        return None

    def frame_detections_px(self, t: int, camera: int) -> np.ndarray | None:
        """(n, 15, 2) px: the handles of everybody the detector found in frame index t of ``camera``.

        NaN where a landmark is not visible; None without cached detections.
        """
        from ..body.fit import body_points
        from ..edit.pose import HANDLES
        from ..skeleton import BLAZEPOSE33

        if self.detections is None or self.detections[camera] is None:
            return None
        det = self.detections[camera]
        i = int(np.searchsorted(det.frames, self.frames[t]))
        if i >= len(det.frames) or det.frames[i] != self.frames[t]:
            return np.zeros((0, len(HANDLES), 2))
        here = det.presence[i] > 0.5
        kp = det.keypoints[i, here].astype(float)
        kp[det.visibility[i, here] < 0.5] = np.nan
        return np.asarray(body_points(kp, BLAZEPOSE33)[:, list(HANDLES)], float)

    def disagreement_px(self, t: int, camera: int, handles_px: np.ndarray, reference_px: np.ndarray
                        ) -> float | None:
        """Mean px between the pose's handles (15, 2) and the detection of this person in this view.

        The mean, not the median: one joint put wrong shows. The detection is the one nearest (median over
        handles) to ``reference_px`` — the automatic pose's
        handles, so that a bad edit does not pick another person's detection. None without detections, or when
        nobody detected is within 25% of the person's projected size.
        """
        found = self.frame_detections_px(t, camera)
        if found is None or not len(found):
            return None
        ref = np.asarray(reference_px, float)
        seen = np.isfinite(ref).all(-1)
        size = float(np.ptp(ref[seen], axis=0).max()) if seen.sum() >= 2 else np.nan
        d = np.nanmedian(np.linalg.norm(found - ref, axis=-1), axis=1) if np.isfinite(found).any() else None
        if d is None or not np.isfinite(d).any() or not np.isfinite(size):
            return None
        k = int(np.nanargmin(d))
        if d[k] > 0.25 * size:
            return None
        return float(np.nanmean(np.linalg.norm(found[k] - np.asarray(handles_px, float), axis=-1)))


class VideoFrames:
    """RGB frames of a single video for display, next to its :class:`VideoMedia` (gray frames, masks)."""

    def __init__(self, media: VideoMedia) -> None:
        self.media = media
        self.reader = FrameReader(media.source)
        self._cache = FrameCache()

    def rgb(self, t: int, camera: int = 0) -> np.ndarray:
        """(h, w, 3) uint8 frame index t."""
        img = self._cache.get((0, t), lambda: self.reader.rgb(int(self.media.det.frames[t])))
        if img is None:
            raise PolyposeError(f"frame {t} cannot be decoded from {self.media.source.path}")
        return img

    def has(self, t: int, camera: int = 0) -> bool:
        """Whether frame index t is decoded already."""
        return (0, t) in self._cache
