"""Editing sessions on disk: what an input gives to edit, one session per person, and one writer at a time.

Layout of an editing folder::

    editor.lock      held (an exclusive lock) by the one editor writing here: its pid and URL inside
    ui.json          what the page showed last (person, and per person frame, camera, τ, auto-snap)
    edit.sqlite      a single video's session: the edit log (polypose.edit.log), the initial track and every edit
    p<id>/edit.sqlite  a calibrated session's or reconstruction's person <id>: one edit log per person
    source_reconstruction.json  a calibrated session folder's reconstruction (made once, when first opened)
    detections/      the detector's cache for a single video (BlazePose with masks)
    exports/         what the editor's export button writes (reconstruction.json, TRC, BVH)

For a video ``clip.mp4`` the folder is ``clip.polypose-edit/`` beside it; for a session folder (videos + a
calibration) it is ``SESSION/edit/``, for a reconstruction the folder beside it. Reopening reads the logs: nothing
is recomputed but the (cached) detections.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..edit.log import EditLog
from ..edit.session import EditSession, VideoMedia
from ..errors import MissingInputError, PolyposeError
from ..io.video import open_source
from .frames import SessionMedia, VideoFrames

VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm"}
LOCK_NAME = "editor.lock"
UI_STATE_NAME = "ui.json"

#: ``progress(message)``: what a long step of opening is doing (the CLI prints it, the page shows it).
Progress = Callable[[str], None]


class SessionLocked(PolyposeError):
    """Another editor writes this editing session."""


class EditLock:
    """One writer per editing folder: an exclusive ``flock`` on ``editor.lock``, which names its holder.

    The operating system releases the lock when the holder exits, however it exits (a crash included), so a stale
    file never blocks; the pid and URL inside are only what the next editor reports.
    """

    def __init__(self, folder: Path) -> None:
        self.path = folder / LOCK_NAME
        self._fd: int | None = None

    def holder(self) -> dict[str, Any]:
        """What the lock file says about its holder ({} when unreadable)."""
        try:
            return dict(json.loads(self.path.read_text()))
        except (OSError, ValueError):
            return {}

    def acquire(self, url: str) -> None:
        """Take the lock (or raise :class:`SessionLocked` naming the holder) and write pid and URL into it."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            h = self.holder()
            raise SessionLocked(f"{self.path.parent} is open in another editor (pid {h.get('pid', '?')}, "
                                f"{h.get('url', 'URL unknown')}); edit there, stop it, or open this one with "
                                "--read-only") from None
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "url": url, "since": time.time()}).encode())
        os.fsync(fd)
        self._fd = fd

    def remove_if_alone(self) -> None:
        """Remove the (released) lock file, and its folder when nothing else is in it."""
        with contextlib.suppress(OSError):
            self.path.unlink()
            self.path.parent.rmdir()  # only when empty

    def release(self) -> None:
        """Give the lock back."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, 0)
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None


@dataclass
class OpenedSession:
    """One person's editing session: the engine, where it lives, whose it is."""

    session: EditSession
    folder: Path
    person: int = 0


@dataclass(frozen=True)
class EditTarget:
    """What ``polypose edit INPUT`` edits: the input (normalised), its kind and the editing folder."""

    path: Path  # the video, the session folder or the reconstruction file
    kind: str  # "video" | "calibrated" | "reconstruction"
    folder: Path

    @property
    def name(self) -> str:
        """How the page names the input."""
        return self.path.parent.name + "/" + self.path.name if self.kind == "reconstruction" else self.path.name


def session_folder(input_path: Path) -> Path:
    """Where the editing session of a video, a session folder or a reconstruction lives."""
    if input_path.is_dir():
        return input_path / "edit"
    if input_path.name == "reconstruction.json":
        return input_path.parent / "edit"
    return input_path.with_name(input_path.stem + ".polypose-edit")


def resolve_input(input_path: str | Path, session_dir: Path | None = None) -> EditTarget:
    """Check the input of ``polypose edit`` and say what it is and where its editing folder is (nothing opened)."""
    path = Path(input_path)
    if not path.exists():
        raise MissingInputError("no such video or session folder", path,
                                "give a video file, a session folder (videos/ + calibration) or an edit folder")
    if path.is_dir() and ((path / "edit.sqlite").is_file() or (path / LOCK_NAME).is_file()):
        raise PolyposeError(f"{path} is an editing session folder; open the video or session it belongs to "
                            f"(polypose edit <video | session>)")
    if path.is_dir() and not (path / "videos").is_dir() and (path / "reconstruction.json").is_file():
        path = path / "reconstruction.json"  # an output folder (make demo's out/demo): edit its reconstruction
    is_recon = path.is_file() and path.suffix.lower() in (".json", ".npz")
    if path.is_file() and not is_recon and path.suffix.lower() not in VIDEO_SUFFIXES:
        raise PolyposeError(f"{path}: not a video ({', '.join(sorted(VIDEO_SUFFIXES))}), a reconstruction "
                            "(.json) nor a session folder")
    kind = "reconstruction" if is_recon else "video" if path.is_file() else "calibrated"
    return EditTarget(path, kind, session_dir or session_folder(path))


@dataclass
class EditWorkspace:
    """Everything one input gives to edit: its people (id → frames seen), one editing session per person.

    A person's session is opened (created the first time: the body fitted to the reconstruction) by
    :meth:`person`; a single video has one person. ``read_only``: sessions are opened for reading, and a person
    without a session yet cannot be opened.
    """

    target: EditTarget
    people: dict[int, int]
    camera_names: tuple[str, ...]
    media: SessionMedia | VideoFrames
    description: str
    read_only: bool = False
    source: Any = None  # the Reconstruction the people come from (None for a single video)
    fps: float = 30.0
    current: int = 0  # the person the editor opens on
    _opened: dict[int, OpenedSession] = field(default_factory=dict)
    _make: Callable[[int], OpenedSession] | None = None
    _lock: Any = field(default_factory=threading.Lock)

    @property
    def folder(self) -> Path:
        """The editing folder."""
        return self.target.folder

    @property
    def first(self) -> int:
        """The default person: the one seen in most frames (the first of them)."""
        return max(self.people, key=lambda p: (self.people[p], -p))

    def is_open(self, pid: int) -> bool:
        """Whether person ``pid``'s session is open in this editor."""
        return pid in self._opened

    def has_session(self, pid: int) -> bool:
        """Whether person ``pid`` has an editing session on disk (or open)."""
        return pid in self._opened or (self.target.kind == "video" and (self.folder / "edit.sqlite").exists()) or (
            self.folder / f"p{pid}" / "edit.sqlite").exists()

    def person(self, pid: int) -> OpenedSession:
        """Person ``pid``'s editing session (opened once, created the first time; safe from several threads)."""
        if pid not in self.people:
            raise PolyposeError(f"person {pid} is not in {self.target.path} (people: {sorted(self.people)})")
        with self._lock:
            if pid not in self._opened:
                assert self._make is not None
                self._opened[pid] = self._make(pid)
        return self._opened[pid]

    def close(self) -> None:
        """Checkpoint and close every open session's log."""
        for o in self._opened.values():
            with contextlib.suppress(Exception):
                o.session.log.close()
        self._opened.clear()

    # --- what the page showed last ----------------------------------------------------------------
    def ui_state(self) -> dict[str, Any]:
        """``ui.json``: {"person": id, "people": {id: {"t", "camera", "tau", "auto_snap"}}} ({} when none)."""
        try:
            return dict(json.loads((self.folder / UI_STATE_NAME).read_text()))
        except (OSError, ValueError):
            return {}

    def save_ui_state(self, person: int, state: dict[str, Any]) -> None:
        """Remember the page's person and its view of that person (written atomically; not in read-only mode)."""
        if self.read_only:
            return
        doc = self.ui_state()
        doc["person"] = person
        doc.setdefault("people", {})[str(person)] = state
        tmp = self.folder / (UI_STATE_NAME + ".tmp")
        tmp.write_text(json.dumps(doc))
        os.replace(tmp, self.folder / UI_STATE_NAME)


def open_editing_session(input_path: str | Path, session_dir: Path | None = None, person: int | None = None,
                         videos: Path | None = None, read_only: bool = False,
                         progress: Progress | None = None) -> EditWorkspace:
    """The people of a video, a session folder or a reconstruction, ready to edit (``person`` opened).

    A reconstruction (``reconstruction.json``) is edited over the videos of the session it came from (its
    provenance says which; ``videos`` overrides). ``person``: the one to open first (default: the one edited last
    in this folder, else the one seen in most frames).
    """
    target = resolve_input(input_path, session_dir)
    if not read_only:
        target.folder.mkdir(parents=True, exist_ok=True)
    say = progress or (lambda _m: None)
    if target.kind == "video":
        ws = _open_video(target, say, read_only)
    else:
        ws = _open_calibrated(target, videos, say, read_only)
    if person is None:
        last = ws.ui_state().get("person")
        person = int(last) if last is not None and int(last) in ws.people and ws.has_session(int(last)) else ws.first
    elif person not in ws.people:
        raise PolyposeError(f"person {person} is not in {target.path} (people: {sorted(ws.people)})",
                            fix="choose one of them with --person")
    else:  # asked for by name: the page opens on this person
        ws.save_ui_state(person, ws.ui_state().get("people", {}).get(str(person), {}))
    if read_only and not ws.has_session(person):
        raise PolyposeError(f"{target.folder}: person {person} has no editing session yet; open it without "
                            "--read-only to create one")
    say(f"opening person {person}'s editing session …")
    ws.person(person)
    ws.current = person
    return ws


def _open_video(target: EditTarget, say: Progress, read_only: bool) -> EditWorkspace:
    from ..detect.run import detect_camera
    from ..edit.init import monocular_track

    path, folder = target.path, target.folder
    source = open_source(path)
    say(f"detecting the person in {path.name} ({source.n_frames} frames; cached after the first time) …")
    det = detect_camera(source, cache_dir=folder / "detections", masks=True)
    media = VideoMedia(source, det)
    frames_seen = int((media.slot >= 0).sum())
    fps = float(getattr(source, "fps", 30.0))

    def make(pid: int) -> OpenedSession:
        db = folder / "edit.sqlite"
        if db.exists():
            log = EditLog(db, read_only=read_only)
        else:
            say("fitting the body to the detections …")
            log = EditLog(db, monocular_track(det, fps=fps), {"source": str(path.name), "kind": "video"})
        return OpenedSession(EditSession(log, media), folder, pid)

    return EditWorkspace(target, {0: frames_seen}, (source.name,), VideoFrames(media),
                         f"{path.name}: {len(det.frames)} frames, monocular (weak perspective)", read_only, None,
                         fps, _make=make)


def _source_reconstruction(target: EditTarget, videos: Path | None, say: Progress) -> tuple[Any, Path]:
    """The reconstruction whose people are edited, and the session folder of its videos."""
    from ..io.reconstruction import read_reconstruction, write_reconstruction
    from ..io.video import open_session
    from ..reconstruct import reconstruct

    if target.kind == "reconstruction":
        recon = read_reconstruction(target.path)
        root = videos or (Path(recon.provenance["session"]) if "session" in recon.provenance else None)
        if root is None or not root.is_dir():
            raise MissingInputError("the reconstruction's session folder (its videos) is not found", target.path,
                                    "give it with --videos SESSION_FOLDER")
        return recon, root
    session = open_session([target.path])
    if session.calibration is None:
        raise PolyposeError(f"{target.path}: a session folder for editing needs a calibration (calibration.toml or "
                            "another format polypose reads); for one video, give the video file")
    made = target.folder / "source_reconstruction.json"
    if made.is_file():
        return read_reconstruction(made), target.path
    say(f"reconstructing {target.path.name} with its calibration ({len(session.sources)} cameras; once, then "
        "kept in the editing folder) …")
    recon = reconstruct(session)
    if target.folder.is_dir():
        write_reconstruction(recon, made)
    return recon, target.path


def _cached_detections(session: Any, names: tuple[str, ...]) -> list[Any] | None:
    """Each camera's detections when the detector's default cache holds every frame (never runs the detector)."""
    from ..detect.blazepose import BlazePoseOptions
    from ..detect.run import detect_camera
    from ..io.detection_cache import CacheKey

    out = []
    opts = BlazePoseOptions()
    for name in names:
        src = session.sources[session.camera_names.index(name)]
        key = CacheKey.for_source(session.detections_dir, src.name, src.path, f"{opts.key()}_m0_stride1")
        if len(key.done_frames()) < src.n_frames:
            return None
        out.append(detect_camera(src, options=opts, cache_dir=session.detections_dir))
    return out


def _open_calibrated(target: EditTarget, videos: Path | None, say: Progress, read_only: bool) -> EditWorkspace:
    from ..edit.init import multiview_track
    from ..io.video import open_session

    recon, root = _source_reconstruction(target, videos, say)
    if recon.rig is None:
        raise PolyposeError(f"{target.path}: the reconstruction has no cameras (rig); a multi-view edit needs them")
    session = open_session([root])
    names = recon.rig.names
    missing = [n for n in names if n not in session.camera_names]
    if missing:
        raise PolyposeError(f"{root}: the reconstruction's cameras {missing} have no video in the session")
    seen = np.isfinite(recon.points_3d).all(-1).sum(-1) >= 6  # (T, P)
    people = {int(p): int(seen[:, k].sum()) for k, p in enumerate(recon.person_ids)}
    if not people:
        raise PolyposeError(f"{target.path}: the reconstruction has nobody in it; nothing to edit")
    try:
        dets = _cached_detections(session, names)
    except Exception:  # an unreadable cache only costs the per-view disagreement
        dets = None
    media = SessionMedia([session.sources[session.camera_names.index(n)] for n in names], recon.frames, dets)
    description = f"{target.name}: {len(recon.frames)} frames, {len(names)} calibrated cameras, {len(people)} " + (
        "person" if len(people) == 1 else "people")

    def make(pid: int) -> OpenedSession:
        folder = target.folder / f"p{pid}"
        db = folder / "edit.sqlite"
        if db.exists():
            log = EditLog(db, read_only=read_only)
        elif read_only:
            raise PolyposeError(f"{target.folder}: person {pid} has no editing session yet (read-only: nothing is "
                                "created); open it in the editor that holds this folder")
        else:
            say(f"fitting the body to person {pid} …")
            folder.mkdir(parents=True, exist_ok=True)
            log = EditLog(db, multiview_track(recon, pid), {"source": str(target.path.name), "kind": "calibrated",
                                                            "person": str(pid)})
        return OpenedSession(EditSession(log, media), folder, pid)

    ws = EditWorkspace(target, people, names, media, description, read_only, recon, float(recon.fps), _make=make)
    _migrate_single_log(target.folder, ws.first, read_only)
    return ws


def _migrate_single_log(folder: Path, first: int, read_only: bool) -> None:
    """An editing folder from before sessions were per person (``edit/edit.sqlite``) becomes ``edit/p<first>/``."""
    old = folder / "edit.sqlite"
    if read_only or not old.is_file() or (folder / f"p{first}").exists():
        return
    log = EditLog(old)
    person = log.meta().get("person")
    log.close()
    new = folder / f"p{int(person) if person is not None else first}"
    new.mkdir(parents=True)
    shutil.move(str(old), new / "edit.sqlite")


