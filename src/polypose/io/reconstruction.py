"""The reconstruction file: ``<name>.json`` (metadata, readable anywhere) + ``<name>.npz`` (the arrays).

``<name>.json``::

    {"format": "polypose-reconstruction", "version": 1,
     "skeleton": "BODY25", "joints": [...], "fps": 60.0, "frames": [...], "person_ids": [...],
     "arrays": "<name>.npz", "units": "m, world z up",
     "status_codes": {"0": "missing", "1": "triangulated", "2": "interpolated", "3": "estimated"},
     "rig": [{"name", "image_size": [w, h], "K", "dist", "R_cam_from_world", "t_cam_from_world"}, ...] or null,
     "provenance": {...}}

``<name>.npz``: ``points_3d`` (T, P, J, 3) float64 m, ``confidence`` (T, P, J), ``status`` (T, P, J) int8,
``reproj_error_px`` (T, P, J), ``n_views`` (T, P, J) int32. Both files are written atomically (arrays first, then
the metadata that points at them).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..camera import Camera, Rig
from ..errors import FileFormatError, MissingInputError, PolyposeError
from ..reconstruction import Reconstruction
from ..skeleton import get_skeleton
from .atomic import atomic_write, atomic_write_bytes

FORMAT = "polypose-reconstruction"
VERSION = 1
ARRAYS = ("points_3d", "confidence", "status", "reproj_error_px", "n_views")


def _rig_doc(rig: Rig | None) -> list[dict[str, Any]] | None:
    if rig is None:
        return None
    return [{"name": c.name, "image_size": list(c.image_size), "K": c.K.tolist(), "dist": c.dist.tolist(),
             "R_cam_from_world": c.R_cam_from_world.tolist(), "t_cam_from_world": c.t_cam_from_world.tolist()}
            for c in rig]


def _rig_from(doc: list[dict[str, Any]] | None) -> Rig | None:
    if doc is None:
        return None
    return Rig(tuple(Camera(d["name"], np.array(d["K"]), np.array(d["dist"]), np.array(d["R_cam_from_world"]),
                            np.array(d["t_cam_from_world"]), tuple(d["image_size"])) for d in doc))


def write_reconstruction(recon: Reconstruction, path: str | Path) -> Path:
    """Write ``path`` (``.json``) and its arrays beside it (same stem, ``.npz``); returns the JSON path."""
    path = Path(path).with_suffix(".json")
    path.parent.mkdir(parents=True, exist_ok=True)
    npz = path.with_suffix(".npz")
    atomic_write(npz, lambda f: np.savez_compressed(f, **{k: getattr(recon, k) for k in ARRAYS}))
    doc = {"format": FORMAT, "version": VERSION, "skeleton": recon.skeleton.name,
           "joints": list(recon.skeleton.joints), "fps": recon.fps, "frames": recon.frames.tolist(),
           "person_ids": recon.person_ids.tolist(), "arrays": npz.name, "units": "m, world z up",
           "status_codes": {"0": "missing", "1": "triangulated", "2": "interpolated", "3": "estimated"},
           "rig": _rig_doc(recon.rig), "provenance": recon.provenance}
    atomic_write_bytes(path, json.dumps(doc, indent=1).encode())
    return path


def read_reconstruction(path: str | Path) -> Reconstruction:
    """Read what :func:`write_reconstruction` wrote (pass the ``.json`` or the ``.npz``)."""
    given = Path(path)
    if given.is_dir() and (given / "reconstruction.json").is_file():
        given = given / "reconstruction.json"
    if given.suffix not in (".json", ".npz"):
        raise FileFormatError("not a reconstruction (.json)", given,
                              "pass the reconstruction.json written by polypose reconstruct")
    path = given.with_suffix(".json")
    if not path.is_file():
        raise MissingInputError("reconstruction not found", path, "pass the .json written by polypose reconstruct")
    try:
        doc = json.loads(path.read_text())
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise FileFormatError(f"not a {FORMAT} file", path, "pass the .json written by polypose reconstruct")
        arrays_file = path.with_name(doc["arrays"])
        if not arrays_file.is_file():
            raise MissingInputError(f"its arrays file {arrays_file.name} is missing", path,
                                    f"keep {arrays_file.name} beside the .json (they are written together)")
        try:
            with np.load(arrays_file) as z:
                arrays = {k: z[k] for k in ARRAYS}
        except (OSError, ValueError, KeyError, EOFError) as exc:
            raise FileFormatError(f"its arrays file {arrays_file.name} is damaged or not polypose's "
                                  f"({type(exc).__name__})", path, "write the reconstruction again") from exc
        return Reconstruction(get_skeleton(doc["skeleton"]), np.asarray(doc["frames"], np.int64), float(doc["fps"]),
                              np.asarray(doc["person_ids"], np.int64), arrays["points_3d"], arrays["confidence"],
                              arrays["status"], arrays["reproj_error_px"], arrays["n_views"], _rig_from(doc["rig"]),
                              doc.get("provenance", {}))
    except PolyposeError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as exc:  # ValueError: also arrays of the wrong shapes
        raise FileFormatError(f"unreadable reconstruction ({exc})", path, "write it again") from exc
