"""``sync.toml``: each camera's time offset against the reference camera (:mod:`polypose.sync`), in the session.

::

    reference = "cam01"
    [cameras.cam02]
    fps = 60.0
    offset_s = -0.1075      # how much later a moment appears in cam02 than in cam01
    offset_frames = -6.45   # the same in cam02's frames
    cost_px = 10.46         # the evidence (see polypose.sync.CameraOffset)
    ambiguity = 0.91
    method = "fitted geometry"
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import tomli_w

from ..errors import FileFormatError
from ..sync import CameraOffset, Sync
from .atomic import atomic_write_bytes

SYNC_FILE = "sync.toml"


def write_sync(sync: Sync, path: str | Path) -> Path:
    """Write ``sync`` as TOML (atomically); returns the path."""
    doc: dict[str, object] = {"reference": sync.reference, "cameras": {
        c.name: {"fps": c.fps, "offset_s": round(c.offset_s, 6), "offset_frames": round(c.offset_frames, 4),
                 "cost_px": round(c.cost_px, 3),
                 **({"ambiguity": round(c.ambiguity, 3)} if math.isfinite(c.ambiguity) else {}), "method": c.method}
        for c in sync.cameras}}
    path = Path(path)
    atomic_write_bytes(path, tomli_w.dumps(doc).encode())
    return path


def read_sync(path: str | Path) -> Sync:
    """Read a ``sync.toml``; one clear error for a file that is not one."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
        cams = tuple(CameraOffset(name, float(c["fps"]), float(c["offset_s"]), float(c.get("cost_px", 0.0)),
                                  float(c.get("ambiguity", math.nan)), str(c.get("method", "")))
                     for name, c in doc["cameras"].items())
        reference = str(doc["reference"])
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as e:
        raise FileFormatError(f"not a sync file ({type(e).__name__}: {e})", path,
                              "run polypose sync on the session again, or delete the file") from None
    if reference not in {c.name for c in cams}:
        raise FileFormatError(f"its reference {reference!r} is not one of its cameras", path,
                              "run polypose sync on the session again")
    return Sync(reference, cams)
