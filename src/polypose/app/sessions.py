"""Editing sessions on disk: create one from a video, a session folder or a reconstruction, or reopen it.

Layout of an editing session folder::

    edit.sqlite      the edit log (polypose.edit.log): the initial body track and every edit
    detections/      the detector's cache for a single video (BlazePose with masks)
    exports/         what the editor's export button writes (reconstruction.json, TRC, BVH)

For a video ``clip.mp4`` the folder is ``clip.polypose-edit/`` beside it; for a session folder (videos + a
calibration) it is ``SESSION/edit/``. Reopening reads the log: nothing is recomputed but the (cached) detections.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..edit.log import EditLog
from ..edit.session import EditSession, VideoMedia
from ..errors import MissingInputError, PolyposeError
from ..io.video import FrameSource, open_source

VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm"}


class SessionMedia:
    """The videos of a calibrated session (no person masks: snapping needs a single video's detections)."""

    def __init__(self, sources: list[FrameSource], frames: np.ndarray) -> None:
        self.sources, self.frames = sources, frames
        self._cache: dict[tuple[int, int], np.ndarray] = {}

    def rgb(self, t: int, camera: int = 0) -> np.ndarray:
        """(h, w, 3) uint8 frame index t of ``camera``."""
        key = (camera, t)
        if key not in self._cache:
            if len(self._cache) > 64:
                self._cache.clear()
            frame = int(self.frames[t])
            for _, img in self.sources[camera].frames([frame]):
                self._cache[key] = img
        if key not in self._cache:
            raise PolyposeError(f"frame {int(self.frames[t])} cannot be decoded from {self.sources[camera].path}")
        return self._cache[key]

    def gray(self, t: int, camera: int = 0) -> np.ndarray:
        """(h, w) uint8."""
        return cv2.cvtColor(self.rgb(t, camera), cv2.COLOR_RGB2GRAY)

    def mask(self, t: int, camera: int = 0) -> np.ndarray | None:
        """None: no masks for a calibrated session."""
        return None

    def handle_detections_px(self, camera: int = 0) -> np.ndarray | None:
        """None: propagation in a calibrated session follows the video (Lucas–Kanade)."""
        return None


class VideoFrames:
    """RGB frames of a single video for display, next to its :class:`VideoMedia` (gray frames, masks)."""

    def __init__(self, media: VideoMedia) -> None:
        self.media = media
        self._cache: dict[int, np.ndarray] = {}

    def rgb(self, t: int, camera: int = 0) -> np.ndarray:
        """(h, w, 3) uint8 frame index t."""
        if t not in self._cache:
            if len(self._cache) > 64:
                self._cache.clear()
            frame = int(self.media.det.frames[t])
            for _, img in self.media.source.frames([frame]):
                self._cache[t] = img
        if t not in self._cache:
            raise PolyposeError(f"frame {t} cannot be decoded from {self.media.source.path}")
        return self._cache[t]


@dataclass
class OpenedSession:
    """An editing session ready for the editor: the engine, the images, names, where it lives."""

    session: EditSession
    folder: Path
    camera_names: tuple[str, ...]
    frames_rgb: SessionMedia | VideoFrames
    description: str


def session_folder(input_path: Path) -> Path:
    """Where the editing session of a video, a session folder or a reconstruction lives."""
    if input_path.is_dir():
        return input_path / "edit"
    if input_path.name == "reconstruction.json":
        return input_path.parent / "edit"
    return input_path.with_name(input_path.stem + ".polypose-edit")


def open_editing_session(input_path: str | Path, session_dir: Path | None = None, person: int | None = None,
                         videos: Path | None = None) -> OpenedSession:
    """Create (first time) or reopen the editing session of a video, a session folder or a reconstruction.

    A reconstruction (``reconstruction.json``) is edited over the videos of the session it came from (its
    provenance says which; ``videos`` overrides), one ``person`` (default: the first).
    """
    path = Path(input_path)
    if not path.exists():
        raise MissingInputError("no such video or session folder", path,
                                "give a video file, a session folder (videos/ + calibration) or an edit folder")
    if path.is_dir() and (path / "edit.sqlite").is_file():
        raise PolyposeError(f"{path} is an editing session folder; open the video or session it belongs to "
                            f"(polypose edit <video | session>)")
    if path.is_dir() and not (path / "videos").is_dir() and (path / "reconstruction.json").is_file():
        path = path / "reconstruction.json"  # an output folder (make demo's out/demo): edit its reconstruction
    is_recon = path.is_file() and path.suffix.lower() in (".json", ".npz")
    if path.is_file() and not is_recon and path.suffix.lower() not in VIDEO_SUFFIXES:
        raise PolyposeError(f"{path}: not a video ({', '.join(sorted(VIDEO_SUFFIXES))}), a reconstruction "
                            "(.json) nor a session folder")
    folder = session_dir or session_folder(path)
    folder.mkdir(parents=True, exist_ok=True)
    if is_recon:
        return _open_reconstruction(path, folder, person, videos)
    if path.is_file():
        return _open_video(path, folder)
    return _open_calibrated(path, folder, person)


def _open_video(path: Path, folder: Path) -> OpenedSession:
    from ..detect.run import detect_camera
    from ..edit.init import monocular_track

    source = open_source(path)
    det = detect_camera(source, cache_dir=folder / "detections", masks=True)
    media = VideoMedia(source, det)
    db = folder / "edit.sqlite"
    log = EditLog(db) if db.exists() else EditLog(db, monocular_track(det, fps=getattr(source, "fps", 30.0)),
                                                   {"source": str(path.name), "kind": "video"})
    return OpenedSession(EditSession(log, media), folder, (source.name,), VideoFrames(media),
                         f"{path.name}: {len(det.frames)} frames, monocular (weak perspective)")


def _open_reconstruction(path: Path, folder: Path, person: int | None, videos: Path | None) -> OpenedSession:
    from ..io.reconstruction import read_reconstruction

    recon = read_reconstruction(path)
    root = videos or (Path(recon.provenance["session"]) if "session" in recon.provenance else None)
    if root is None or not root.is_dir():
        raise MissingInputError("the reconstruction's session folder (its videos) is not found", path,
                                "give it with --videos SESSION_FOLDER")
    return _open_calibrated(root, folder, person, recon)


def _open_calibrated(path: Path, folder: Path, person: int | None, recon: object = None) -> OpenedSession:
    from ..edit.init import multiview_track
    from ..io.video import open_session
    from ..reconstruct import reconstruct
    from ..reconstruction import Reconstruction

    session = open_session([path])
    if session.calibration is None and recon is None:
        raise PolyposeError(f"{path}: a session folder for editing needs a calibration (calibration.toml or "
                            "another format polypose reads); for one video, give the video file")
    db = folder / "edit.sqlite"
    if db.exists():
        log = EditLog(db)
    else:
        rec = recon if isinstance(recon, Reconstruction) else reconstruct(session)
        log = EditLog(db, multiview_track(rec, person), {"source": str(path.name), "kind": "calibrated"})
    track = log.base()
    assert track.rig is not None
    missing = [n for n in track.rig.names if n not in session.camera_names]
    if missing:
        raise PolyposeError(f"{path}: the editing session's cameras {missing} have no video in the session")
    media = SessionMedia([session.sources[session.camera_names.index(n)] for n in track.rig.names], track.frames)
    return OpenedSession(EditSession(log, media), folder, track.camera_names, media,
                         f"{path.name}: {len(track.frames)} frames, {len(session.sources)} calibrated cameras")

