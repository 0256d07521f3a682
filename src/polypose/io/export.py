"""Exports of a Reconstruction that other tools open: TRC (OpenSim), C3D, flat CSV; every file written atomically.

Axes: polypose's world is z up (metres). OpenSim is y up, so TRC and C3D are written y up by default:
``(x, y, z)_yup = (x, z, -y)_zup`` (a rotation of -90° about x); ``axes="zup"`` keeps polypose's.

- **TRC** (OpenSim's marker file, format 4 "(X/Y/Z)"): one file per person; tab-separated header
  ``PathFileType / DataRate CameraRate NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames``,
  marker names = the skeleton's joint names, ``Frame# Time`` then X1 Y1 Z1 ...; a missing marker is an empty
  field, which OpenSim reads as NaN.
- **C3D** (through ``ezc3d``): all people in one file, labels ``p<id>_<joint>`` (or the joint names for one
  person), ``POINT:UNITS`` m, ``POINT:RATE`` = fps; residual = 1 - confidence (to 0.01: ``POINT:SCALE`` = -0.01), -1
  where missing (C3D's "invalid", which readers return as NaN).
- **CSV**: ``frame,time_s,person,joint,x,y,z,confidence,status`` (world z up, m), one row per present joint.
- **BVH** (``polypose.body.bvh``): the body fitted to each person (shared bone lengths, per-frame rotations).
"""

from __future__ import annotations

import csv
import io
import struct
import tempfile
from pathlib import Path
from typing import Literal

import numpy as np

from ..conventions import FloatArray
from ..errors import PolyposeError
from ..reconstruction import JointStatus, Reconstruction
from .atomic import atomic_write_bytes

Axes = Literal["yup", "zup"]
RESIDUAL_RESOLUTION = 0.01
#: z-up world → y-up (OpenSim): x stays, y_new = z, z_new = -y.
ZUP_TO_YUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


class ExportError(PolyposeError):
    """The reconstruction cannot be exported as asked."""


def _people(recon: Reconstruction, person: int | None, path: Path) -> list[int]:
    """Slots of the people to export (all present ones, or the one with id ``person``)."""
    if len(recon.person_ids) == 0 or not recon.present.any():
        raise ExportError("the reconstruction has no people", path, "reconstruct a session with people in it first")
    if person is None:
        return [p for p in range(len(recon.person_ids)) if recon.present[:, p].any()]
    hits = np.nonzero(recon.person_ids == person)[0]
    if hits.size == 0:
        raise ExportError(f"no person with id {person}", path, f"choose one of {recon.person_ids.tolist()}")
    return [int(hits[0])]


def _axes(points: FloatArray, axes: Axes) -> FloatArray:
    return points @ ZUP_TO_YUP.T if axes == "yup" else points


def _writable(path: Path) -> Path:
    parent = path.parent if str(path.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExportError(f"cannot create the folder ({exc.strerror})", parent, "choose a writable --out") from exc
    if not parent.is_dir() or not _can_write(parent):
        raise ExportError("the folder is not writable", parent, "choose a writable --out")
    return path


def _can_write(folder: Path) -> bool:
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def trc_text(recon: Reconstruction, slot: int, name: str, axes: Axes = "yup") -> str:
    """The TRC file of one person slot."""
    pts = _axes(recon.points_3d[:, slot], axes)  # (T, J, 3)
    T, J = pts.shape[:2]
    fps = recon.fps
    joints = recon.skeleton.joints
    buf = io.StringIO()
    buf.write(f"PathFileType\t4\t(X/Y/Z)\t{name}\n")
    buf.write("DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n")
    buf.write(f"{fps:.6g}\t{fps:.6g}\t{T}\t{J}\tm\t{fps:.6g}\t{int(recon.frames[0]) + 1 if T else 1}\t{T}\n")
    buf.write("Frame#\tTime\t" + "\t\t\t".join(joints) + "\t\t\n")
    buf.write("\t\t" + "\t".join(f"X{j + 1}\tY{j + 1}\tZ{j + 1}" for j in range(J)) + "\n\n")
    for t in range(T):
        vals = ["" if not np.isfinite(v) else f"{v:.6f}" for v in pts[t].ravel()]
        buf.write(f"{t + 1}\t{(recon.frames[t] - recon.frames[0]) / fps:.6f}\t" + "\t".join(vals) + "\n")
    return buf.getvalue()


def write_trc(recon: Reconstruction, path: str | Path, person: int | None = None, axes: Axes = "yup") -> list[Path]:
    """One TRC per exported person: ``path`` itself for one person, else ``<stem>_p<id>.trc`` beside it."""
    path = _writable(Path(path))
    slots = _people(recon, person, path)
    out = []
    for slot in slots:
        p = path if len(slots) == 1 else path.with_name(f"{path.stem}_p{int(recon.person_ids[slot])}{path.suffix}")
        out.append(atomic_write_bytes(p, trc_text(recon, slot, p.name, axes).encode()))
    return out


def write_c3d(recon: Reconstruction, path: str | Path, person: int | None = None, axes: Axes = "yup") -> Path:
    """All exported people in one C3D file (``ezc3d``)."""
    import ezc3d

    path = _writable(Path(path))
    slots = _people(recon, person, path)
    pts = _axes(recon.points_3d[:, slots], axes)  # (T, S, J, 3)
    T, S, J = pts.shape[:3]
    labels = [n if len(slots) == 1 else f"p{int(recon.person_ids[s])}_{n}" for s in slots
              for n in recon.skeleton.joints]
    data = np.ones((4, S * J, T))
    data[:3] = pts.reshape(T, S * J, 3).transpose(2, 1, 0)
    conf = recon.confidence[:, slots].reshape(T, S * J).T  # (S*J, T)
    ok = np.isfinite(data[:3]).all(0)
    data[:3][:, ~ok] = 0.0
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(recon.fps)]
    # negative = float storage; |scale| is the residuals' resolution (C3D stores them in one byte x |scale|)
    c["parameters"]["POINT"]["SCALE"]["value"] = [-RESIDUAL_RESOLUTION]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(labels)
    c["data"]["points"] = data
    residual = np.round((1.0 - np.clip(conf, 0, 1)) / RESIDUAL_RESOLUTION) * RESIDUAL_RESOLUTION + 1e-6  # C3D truncates
    c["data"]["meta_points"] = {"residuals": np.where(ok, residual, -1.0)[None],
                                "camera_masks": np.zeros((7, S * J, T), dtype=bool)}
    c.add_parameter("POINT", "UNITS", "m")
    with tempfile.TemporaryDirectory() as tmp:
        c.write(str(Path(tmp) / "out.c3d"))
        raw = bytearray((Path(tmp) / "out.c3d").read_bytes())
    # ezc3d leaves the header's scale factor (bytes 12-15, a little-endian float: ezc3d writes Intel files) at -1
    # while POINT:SCALE says -0.01; readers such as `c3d` reject that, so make the header agree
    struct.pack_into("<f", raw, 12, -RESIDUAL_RESOLUTION)
    return atomic_write_bytes(path, bytes(raw))


def csv_text(recon: Reconstruction, slots: list[int]) -> str:
    """``frame,time_s,person,joint,x,y,z,confidence,status`` rows of the present joints."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "time_s", "person", "joint", "x", "y", "z", "confidence", "status"])
    status_name = {int(s): s.name.lower() for s in JointStatus}
    for t, frame in enumerate(recon.frames):
        for s in slots:
            for j, name in enumerate(recon.skeleton.joints):
                X = recon.points_3d[t, s, j]
                if np.isfinite(X).all():
                    w.writerow([int(frame), f"{(frame - recon.frames[0]) / recon.fps:.6f}", int(recon.person_ids[s]),
                                name, f"{X[0]:.6f}", f"{X[1]:.6f}", f"{X[2]:.6f}",
                                f"{recon.confidence[t, s, j]:.4f}", status_name[int(recon.status[t, s, j])]])
    return buf.getvalue()


def write_csv(recon: Reconstruction, path: str | Path, person: int | None = None) -> Path:
    """The flat CSV (world z up)."""
    path = _writable(Path(path))
    return atomic_write_bytes(path, csv_text(recon, _people(recon, person, path)).encode())


def write_bvh_people(recon: Reconstruction, path: str | Path, person: int | None = None) -> list[Path]:
    """Fit the body to each exported person and write one BVH each.

    The fit is ``polypose.body.fit.fit_to_joints``; several people go to ``<stem>_p<id>.bvh``. (The one place
    ``io`` reaches into a package above it: a BVH is the fitted body's, so the format needs the fit.)
    """
    from ..body.bvh import write_bvh
    from ..body.fit import fit_to_joints

    path = _writable(Path(path))
    slots = _people(recon, person, path)
    out = []
    for slot in slots:
        p = path if len(slots) == 1 else path.with_name(f"{path.stem}_p{int(recon.person_ids[slot])}{path.suffix}")
        out.append(write_bvh(fit_to_joints(recon.points_3d[:, slot], recon.skeleton), p, recon.fps))
    return out


FORMATS = ("trc", "c3d", "csv", "json", "bvh")


def export(recon: Reconstruction, fmt: str, path: str | Path, person: int | None = None, axes: Axes = "yup"
           ) -> list[Path]:
    """Write ``recon`` as ``fmt`` (one of ``FORMATS``); returns the files written."""
    from .reconstruction import write_reconstruction

    p = Path(path)
    if fmt == "trc":
        return write_trc(recon, p, person, axes)
    if fmt == "c3d":
        return [write_c3d(recon, p, person, axes)]
    if fmt == "csv":
        return [write_csv(recon, p, person)]
    if fmt == "json":
        _people(recon, person, p)
        _writable(p)
        sub = recon if person is None else recon.select_people([person])
        j = write_reconstruction(sub, p)
        return [j, j.with_suffix(".npz")]
    if fmt == "bvh":
        return write_bvh_people(recon, p, person)
    raise ExportError(f"unknown format {fmt!r}", p, f"choose one of {', '.join(FORMATS)}")
