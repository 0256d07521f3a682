"""The edit log: every operation of an editing session as a row of an SQLite database (WAL).

Undo/redo are exact, a crash loses no acknowledged edit, and a session reopens where it was left.

Tables::

    meta(key TEXT PRIMARY KEY, value TEXT)     'version' (increments with every change), 'created', 'source', ...
    base(id INTEGER PRIMARY KEY, track BLOB)   the initial BodyTrack (npz bytes), one row
    edits(seq INTEGER PRIMARY KEY, kind TEXT, params TEXT, diff BLOB, undone INTEGER, created REAL)

An edit's ``diff`` holds, for the frame indices it changed, the arrays before and after (local rotations, root, weak
camera) and the shape before/after: undo writes ``before`` back, redo ``after``; replaying the active edits in order
over the base gives the current track. ``params`` (JSON) records what the user did (kind, frame, joint, target ...)
for the history and for the scripted user's statistics. A new edit after an undo drops the undone ones (the redo
branch), as editors do.

Every write is one transaction that also checks and bumps ``version``: a writer holding a stale version gets
:class:`EditConflict` instead of overwriting another tab's edit. After every write the WAL is checkpointed into the
database file (and on close), so ``edit.sqlite`` copied alone is the whole session. ``read_only=True`` opens an
existing log for reading: every write raises :class:`EditLogError`.
"""

from __future__ import annotations

import io
import json
import sqlite3
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..body.model import Shape
from ..camera import Camera, Rig
from ..errors import PolyposeError
from .state import BodyTrack

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS base (id INTEGER PRIMARY KEY CHECK (id = 1), track BLOB NOT NULL);
CREATE TABLE IF NOT EXISTS edits (seq INTEGER PRIMARY KEY AUTOINCREMENT, kind TEXT NOT NULL, params TEXT NOT NULL,
                                  diff BLOB NOT NULL, undone INTEGER NOT NULL DEFAULT 0, created REAL NOT NULL);
"""


class EditLogError(PolyposeError):
    """The edit log cannot be read or written."""


class EditConflict(EditLogError):
    """Someone else changed the session since this writer last read it."""


@dataclass(frozen=True, eq=False)
class Diff:
    """Frame indices (n,) and their arrays before/after; shapes before/after (None = unchanged)."""

    frames: np.ndarray
    local_before: np.ndarray
    local_after: np.ndarray
    root_before: np.ndarray
    root_after: np.ndarray
    weak_before: np.ndarray | None
    weak_after: np.ndarray | None
    shape_before: Shape | None = None
    shape_after: Shape | None = None

    @classmethod
    def between(cls, old: BodyTrack, new: BodyTrack) -> Diff:
        """What changed from ``old`` to ``new`` (frames whose rotations, root or camera differ)."""
        changed = (~np.isclose(old.local, new.local, rtol=0, atol=0).all((1, 2, 3))
                   | ~np.isclose(old.root, new.root, rtol=0, atol=0).all(1))
        if old.weak is not None and new.weak is not None:
            changed |= ~np.isclose(old.weak, new.weak, rtol=0, atol=0).all(1)
        idx = np.flatnonzero(changed)
        shape_changed = old.shape != new.shape
        return cls(idx, old.local[idx], new.local[idx], old.root[idx], new.root[idx],
                   None if old.weak is None else old.weak[idx], None if new.weak is None else new.weak[idx],
                   old.shape if shape_changed else None, new.shape if shape_changed else None)

    def apply(self, track: BodyTrack, forward: bool = True) -> BodyTrack:
        """``track`` with the after (forward) or before (undo) state written in."""
        local, root, weak = ((self.local_after, self.root_after, self.weak_after) if forward
                             else (self.local_before, self.root_before, self.weak_before))
        out = track.with_frames(self.frames, local, root, weak)
        shape = self.shape_after if forward else self.shape_before
        return replace(out, shape=shape) if shape is not None else out

    def to_bytes(self) -> bytes:
        """The diff as npz bytes (shapes as JSON inside)."""
        arrays: dict[str, Any] = {"frames": self.frames, "local_before": self.local_before,
                                  "local_after": self.local_after, "root_before": self.root_before,
                                  "root_after": self.root_after}
        if self.weak_before is not None and self.weak_after is not None:
            arrays.update(weak_before=self.weak_before, weak_after=self.weak_after)
        shapes = {k: asdict(v) for k, v in (("before", self.shape_before), ("after", self.shape_after)) if v}
        arrays["shapes"] = np.frombuffer(json.dumps(shapes).encode(), np.uint8)
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Diff:
        """The inverse of :meth:`to_bytes`."""
        z = np.load(io.BytesIO(data))
        shapes = json.loads(bytes(z["shapes"]).decode())
        return cls(z["frames"], z["local_before"], z["local_after"], z["root_before"], z["root_after"],
                   z.get("weak_before"), z.get("weak_after"),
                   Shape(**shapes["before"]) if "before" in shapes else None,
                   Shape(**shapes["after"]) if "after" in shapes else None)


def track_to_bytes(track: BodyTrack) -> bytes:
    """A BodyTrack as npz bytes (the rig's cameras as arrays, exactly)."""
    arrays: dict[str, Any] = {"local": track.local, "root": track.root, "frames": track.frames,
                              "image_size": np.array(track.image_size), "fps": np.array(track.fps),
                              "shape": np.frombuffer(json.dumps(asdict(track.shape)).encode(), np.uint8)}
    if track.weak is not None:
        arrays["weak"] = track.weak
    if track.rig is not None:
        cams = list(track.rig)
        arrays.update(rig_names=np.frombuffer(json.dumps([c.name for c in cams]).encode(), np.uint8),
                      rig_K=np.stack([c.K for c in cams]), rig_dist=np.stack([c.dist for c in cams]),
                      rig_R=np.stack([c.R_cam_from_world for c in cams]),
                      rig_t=np.stack([c.t_cam_from_world for c in cams]),
                      rig_size=np.array([c.image_size for c in cams]))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def track_from_bytes(data: bytes) -> BodyTrack:
    """The inverse of :func:`track_to_bytes`."""
    z = np.load(io.BytesIO(data))
    rig: Rig | None = None
    if "rig_K" in z:
        names = json.loads(bytes(z["rig_names"]).decode())
        rig = Rig(tuple(Camera(n, K, d, R, t, (int(sz[0]), int(sz[1]))) for n, K, d, R, t, sz in
                        zip(names, z["rig_K"], z["rig_dist"], z["rig_R"], z["rig_t"], z["rig_size"], strict=True)))
    return BodyTrack(Shape(**json.loads(bytes(z["shape"]).decode())), z["local"], z["root"], z["frames"],
                     weak=z.get("weak"), image_size=(int(z["image_size"][0]), int(z["image_size"][1])),
                     rig=rig, fps=float(z["fps"]))


@dataclass(frozen=True)
class EditRecord:
    """One row of the log."""

    seq: int
    kind: str
    params: dict[str, Any]
    undone: bool
    created: float


class EditLog:
    """An editing session's database (``path``, created with ``base`` when new)."""

    def __init__(self, path: str | Path, base: BodyTrack | None = None, meta: dict[str, str] | None = None,
                 read_only: bool = False) -> None:
        self.path = Path(path)
        self.read_only = read_only
        new = not self.path.exists()
        if new and (base is None or read_only):
            raise EditLogError(f"{self.path}: no such editing session; create it from a video, a session folder "
                               "or a reconstruction first (polypose edit <input>)")
        try:
            if read_only:
                self.db = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True, isolation_level=None,
                                          check_same_thread=False)
            else:
                self.db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.execute("PRAGMA synchronous=FULL")
                self.db.executescript(SCHEMA)
        except sqlite3.DatabaseError as exc:
            raise EditLogError(f"{self.path}: not an editing session database ({exc}); choose another file") from exc
        if new:
            assert base is not None
            with self._tx():
                self.db.execute("INSERT INTO base (id, track) VALUES (1, ?)", (track_to_bytes(base),))
                for k, v in {"version": "0", "created": str(time.time()), **(meta or {})}.items():
                    self.db.execute("INSERT INTO meta (key, value) VALUES (?, ?)", (k, v))
        elif self.db.execute("SELECT COUNT(*) FROM base").fetchone()[0] != 1:
            raise EditLogError(f"{self.path}: the session has no initial body track; recreate it")

    def _tx(self) -> sqlite3.Connection:
        if self.read_only:
            raise EditLogError(f"{self.path}: this editing session is open read-only (another editor holds it)")
        self.db.execute("BEGIN IMMEDIATE")
        return _Commit(self.db)  # type: ignore[return-value]


    @property
    def version(self) -> int:
        """Increments with every change (the conflict check)."""
        return int(self.db.execute("SELECT value FROM meta WHERE key = 'version'").fetchone()[0])

    def meta(self) -> dict[str, str]:
        """The session's metadata."""
        return dict(self.db.execute("SELECT key, value FROM meta").fetchall())

    def base(self) -> BodyTrack:
        """The initial body track."""
        return track_from_bytes(self.db.execute("SELECT track FROM base WHERE id = 1").fetchone()[0])

    def current(self) -> BodyTrack:
        """The base with every active edit applied, in order."""
        track = self.base()
        for (blob,) in self.db.execute("SELECT diff FROM edits WHERE undone = 0 ORDER BY seq"):
            track = Diff.from_bytes(blob).apply(track)
        return track

    def records(self) -> list[EditRecord]:
        """Every edit, in order (undone ones flagged)."""
        rows = self.db.execute("SELECT seq, kind, params, undone, created FROM edits ORDER BY seq").fetchall()
        return [EditRecord(s, k, json.loads(p), bool(u), c) for s, k, p, u, c in rows]

    def _bump(self, expected_version: int | None) -> int:
        v = self.version
        if expected_version is not None and expected_version != v:
            raise EditConflict(f"{self.path}: the session changed (version {v}, this view has {expected_version});"
                               " reload to see the other edits, then redo yours")
        self.db.execute("UPDATE meta SET value = ? WHERE key = 'version'", (str(v + 1),))
        return v + 1

    def append(self, kind: str, params: dict[str, Any], diff: Diff, expected_version: int | None = None) -> int:
        """Record an edit (dropping the redo branch); returns the new version."""
        with self._tx():
            v = self._bump(expected_version)
            self.db.execute("DELETE FROM edits WHERE undone = 1")
            self.db.execute("INSERT INTO edits (kind, params, diff, undone, created) VALUES (?, ?, ?, 0, ?)",
                            (kind, json.dumps(params), diff.to_bytes(), time.time()))
        return v

    def undo(self, expected_version: int | None = None) -> Diff | None:
        """Mark the last active edit undone; its diff (to apply backwards), or None when there is nothing to undo."""
        return self._toggle(undone=False, expected_version=expected_version)

    def redo(self, expected_version: int | None = None) -> Diff | None:
        """Re-apply the first undone edit; its diff, or None when there is nothing to redo."""
        return self._toggle(undone=True, expected_version=expected_version)

    def _toggle(self, undone: bool, expected_version: int | None) -> Diff | None:
        """Flip the undone flag of the last active edit (undo) or of the first undone one (redo)."""
        order = "ASC" if undone else "DESC"
        with self._tx():
            row = self.db.execute(f"SELECT seq, diff FROM edits WHERE undone = ? ORDER BY seq {order} LIMIT 1",
                                  (int(undone),)).fetchone()
            if row is None:
                return None
            self._bump(expected_version)
            self.db.execute("UPDATE edits SET undone = ? WHERE seq = ?", (int(not undone), row[0]))
        return Diff.from_bytes(row[1])

    def checkpoint(self) -> None:
        """Write the WAL into the database file (``edit.sqlite`` alone is then the whole session)."""
        if not self.read_only:
            self.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")

    def close(self) -> None:
        """Checkpoint and close the database."""
        try:
            self.checkpoint()
        finally:
            self.db.close()


class _Commit:
    """``with`` block: COMMIT on success, ROLLBACK on error (the transaction is already begun)."""

    def __init__(self, db: sqlite3.Connection) -> None:
        self.db = db

    def __enter__(self) -> sqlite3.Connection:
        return self.db

    def __exit__(self, exc_type: object, *_: object) -> None:
        self.db.execute("ROLLBACK" if exc_type is not None else "COMMIT")
        if exc_type is None:  # acknowledged = in the database file itself, not only in its WAL
            self.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
