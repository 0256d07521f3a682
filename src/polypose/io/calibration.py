"""Calibration files: read and write every rig format polypose meets.

CMU Panoptic JSON, Shelf ``calibration_metres.json``, VoxelPose JSON (Shelf, Campus, Panoptic demos),
Qualisys ``.qca.txt`` (Pose2Sim demo) and the Pose2Sim/aniposelib TOML (read and write).

Every reader returns a :class:`~polypose.camera.Rig` in polypose's conventions (metres, OpenCV camera
frame, ``x_cam = R X_world + t``) and raises :class:`~polypose.errors.FileFormatError` naming the file
when the content does not fit the format.
"""

from __future__ import annotations

import json
import tempfile
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import tomli_w

from ..camera import Camera, Rig
from ..conventions import PANOPTIC_TO_ZUP
from ..errors import CalibrationError, FileFormatError, MissingInputError, PolyposeError
from .atomic import atomic_write_bytes

FORMATS = ("panoptic", "shelf", "voxelpose", "qualisys", "toml", "opencv")


@contextmanager
def _reading(path: Path, fmt: str) -> Iterator[None]:
    """Turn the parsing errors of one file into a single FileFormatError naming it."""
    try:
        yield
    except PolyposeError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError, ET.ParseError, tomllib.TOMLDecodeError) as exc:
        detail = f"missing field {exc}" if isinstance(exc, KeyError) else str(exc)
        raise FileFormatError(f"not a valid {fmt} calibration ({detail})", path,
                              f"check the file, or pass the right --format ({', '.join(FORMATS)})") from exc



def _camera(path: Path, name: str, K: Any, dist: Any, R: Any, t: Any, size: Any) -> Camera:
    """Build a Camera, reporting impossible values as a CalibrationError that names file and camera."""
    try:
        return Camera(str(name), np.asarray(K, float), np.asarray(dist, float).ravel(), np.asarray(R, float),
                      np.asarray(t, float).ravel(), (int(size[0]), int(size[1])))
    except ValueError as exc:
        raise CalibrationError(f"camera {name!r}: {exc}", path, "fix or remove this camera") from exc


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:  # a truncated export, or not text at all
        raise FileFormatError(f"not valid JSON ({exc})", path, "the file may be truncated; re-export it") from exc


# --- CMU Panoptic ---------------------------------------------------------------------------------------
def read_panoptic_calibration(path: str | Path, camera_type: str = "hd", names: list[str] | None = None) -> Rig:
    """Read a CMU Panoptic ``calibration_<seq>.json``.

    Panoptic's world is y down in centimetres; the rig comes back in polypose's z-up metres:
    ``X_zup = PANOPTIC_TO_ZUP @ X_panoptic / 100`` (the world axes VoxelPose uses for Panoptic).

    Parameters
    ----------
    path : path to the JSON file
    camera_type : {"hd", "vga", "kinect-color", "all"}
    names : list of str, optional
        Keep only these cameras ("00_03" ...), in this order.
    """
    path = Path(path)
    data = _load_json(_existing(path))
    with _reading(path, "Panoptic"):
        cams = [c for c in data["cameras"] if camera_type == "all" or c["type"] == camera_type]
        R_fix = PANOPTIC_TO_ZUP.T  # x_cam = R_p (A^T X_zup) + t_p
        out = {c["name"]: _camera(path, c["name"], c["K"], c["distCoef"], np.asarray(c["R"], float) @ R_fix,
                                  np.asarray(c["t"], float).ravel() / 100.0, c["resolution"]) for c in cams}
    return _select(path, out, names)


def _select(path: Path, cams: dict[str, Camera], names: list[str] | None) -> Rig:
    if not cams:
        raise FileFormatError("no cameras of the requested type", path, "check --camera-type")
    if names is None:
        return Rig(tuple(cams.values()))
    missing = [n for n in names if n not in cams]
    if missing:
        raise FileFormatError(f"no cameras named {missing}", path, f"choose among {sorted(cams)}")
    return Rig(tuple(cams[n] for n in names))


# --- Shelf calibration_metres.json ----------------------------------------------------------------------
def read_shelf_calibration(path: str | Path) -> Rig:
    """Read Shelf's ``calibration_metres.json``: per camera ``K`` (row-major 3x3), ``RT`` (3x4, m), ``imgSize``."""
    path = Path(path)
    data = _load_json(_existing(path))
    with _reading(path, "Shelf (calibration_metres.json)"):
        cams = []
        for name in sorted(data, key=_natural_key):
            c = data[name]
            RT = np.asarray(c["RT"], float).reshape(3, 4)
            cams.append(_camera(path, name, np.asarray(c["K"], float).reshape(3, 3), np.zeros(5),
                                RT[:, :3], RT[:, 3], c["imgSize"]))
    return Rig(tuple(cams))


# --- VoxelPose JSON -------------------------------------------------------------------------------------
def read_voxelpose_calibration(
    path: str | Path, image_size: tuple[int, int] | None = None, names: list[str] | None = None
) -> Rig:
    """Read a VoxelPose-style calibration (Shelf, Campus, Panoptic demos).

    Per camera: ``R`` (3x3), ``T`` = camera centre in mm, so ``x_cam = R (X - T)``; ``fx, fy, cx, cy``;
    ``k`` (k1 k2 k3), ``p`` (p1 p2). The format stores no image size: pass ``image_size``; without it the
    size is estimated as twice the principal point (exact only for centred principal points).
    The top level is either ``{name: camera}`` or ``{sequence: [camera, ...]}`` (named "0", "1", ...).
    """
    path = Path(path)
    data = _load_json(_existing(path))
    with _reading(path, "VoxelPose"):
        if len(data) == 1 and isinstance(next(iter(data.values())), list):
            entries = {str(i): c for i, c in enumerate(next(iter(data.values())))}
        else:
            entries = {k: data[k] for k in sorted(data, key=_natural_key)}
        cams = {}
        for name, c in entries.items():
            R = np.asarray(c["R"], float)
            C_m = np.asarray(c["T"], float).ravel() / 1000.0
            K = np.array([[c["fx"], 0.0, c["cx"]], [0.0, c["fy"], c["cy"]], [0.0, 0.0, 1.0]], float)
            k = np.asarray(c.get("k", [0, 0, 0]), float).ravel()
            p = np.asarray(c.get("p", [0, 0]), float).ravel()
            dist = [k[0], k[1], p[0], p[1], k[2] if k.size > 2 else 0.0]
            size = image_size or (round(2 * (c["cx"] + 0.5)), round(2 * (c["cy"] + 0.5)))
            cams[name] = _camera(path, name, K, dist, R, -R @ C_m, size)
    return _select(path, cams, names)


# --- Qualisys .qca.txt -------------------------------------------------------------------------------
def read_qualisys_calibration(path: str | Path) -> Rig:
    """Read a Qualisys ``.qca.txt`` calibration as the Pose2Sim demo ships it.

    Image size from ``fov_video`` (w = right - left + 1); intrinsics in 1/64-pixel sensor units:
    fx = focalLengthU / 64, cx = centerPointU / 64 - fov_video.left (likewise v/top); ``transform`` gives
    the camera centre (mm) and a matrix M = [[r11 r12 r13], ...]; ``R_cam_from_world = diag(1, -1, -1) M``
    (Qualisys cameras look down -z with y up) and ``t = -R C``. Distortion (radial 1-3, tangential 1-2)
    is taken as stored (RESEARCH.md §5: on the demo, dividing it by 64 as Pose2Sim does changes nothing
    measurable).
    """
    path = Path(path)
    _existing(path)
    with _reading(path, "Qualisys .qca.txt"):
        root = ET.parse(path).getroot()
        cams = []
        for cam in root.iter("camera"):
            fov = {k: float(v) for k, v in cam.find("fov_video").attrib.items()}  # type: ignore[union-attr]
            tr = {k: float(v) for k, v in cam.find("transform").attrib.items()}  # type: ignore[union-attr]
            it = {k: float(v) for k, v in cam.find("intrinsic").attrib.items()}  # type: ignore[union-attr]
            size = (int(fov["right"] - fov["left"] + 1), int(fov["bottom"] - fov["top"] + 1))
            K = np.array([[it["focalLengthU"] / 64, it.get("skew", 0.0), it["centerPointU"] / 64 - fov["left"]],
                          [0.0, it["focalLengthV"] / 64, it["centerPointV"] / 64 - fov["top"]], [0.0, 0.0, 1.0]])
            dist = [it["radialDistortion1"], it["radialDistortion2"], it["tangentalDistortion1"],
                    it["tangentalDistortion2"], it["radialDistortion3"]]
            M = np.array([[tr[f"r{i}{j}"] for j in (1, 2, 3)] for i in (1, 2, 3)])
            R = np.diag([1.0, -1.0, -1.0]) @ M
            center = np.array([tr["x"], tr["y"], tr["z"]]) / 1000.0
            cams.append(_camera(path, cam.attrib["serial"], K, dist, R, -R @ center, size))
    if not cams:
        raise FileFormatError("no <camera> elements", path, "is this a Qualisys .qca.txt export?")
    return Rig(tuple(cams))


# --- Pose2Sim / aniposelib TOML ------------------------------------------------------------------------
def read_toml_calibration(path: str | Path) -> Rig:
    """Read a Pose2Sim/aniposelib TOML calibration.

    One table per camera with ``name``, ``size`` [w, h], ``matrix``, ``distortions`` (k1 k2 p1 p2 [k3]),
    ``rotation`` (Rodrigues vector) and ``translation`` (m), both cam_from_world.
    """
    path = Path(path)
    _existing(path)
    with _reading(path, "TOML"):
        data = tomllib.loads(path.read_text())
        cams = []
        for key, c in data.items():
            if key == "metadata" or not isinstance(c, dict):
                continue
            R = cv2.Rodrigues(np.asarray(c["rotation"], float).reshape(3, 1))[0]
            cams.append(_camera(path, c.get("name", key), c["matrix"], c["distortions"], R, c["translation"],
                                [round(v) for v in c["size"]]))
    if not cams:
        raise FileFormatError("no camera tables", path, "expected [cam_01] tables with name, size, matrix, ...")
    return Rig(tuple(cams))


def write_toml_calibration(rig: Rig, path: str | Path) -> None:
    """Write ``rig`` as a Pose2Sim/aniposelib TOML calibration.

    The format's ``distortions`` are OpenCV's k1 k2 p1 p2; a camera with a non-zero k3 gets it as a fifth value
    (OpenCV's order, which the readers of Pose2Sim and aniposelib pass to OpenCV as it is) rather than losing it:
    the simulated Panoptic dome's lenses have one, and its calibration from the people was refused after 5 minutes.
    """
    doc: dict[str, Any] = {}
    for i, cam in enumerate(rig):
        doc[f"cam_{i + 1:02d}"] = {
            "name": cam.name,
            "size": [float(cam.image_size[0]), float(cam.image_size[1])],
            "matrix": cam.K.tolist(),
            "distortions": (cam.dist if cam.dist[4] != 0 else cam.dist[:4]).tolist(),
            "rotation": cv2.Rodrigues(np.asarray(cam.R_cam_from_world))[0].ravel().tolist(),
            "translation": cam.t_cam_from_world.tolist(),
            "fisheye": False,
        }
    doc["metadata"] = {"adjusted": False, "error": 0.0}
    atomic_write_bytes(path, tomli_w.dumps(doc).encode())


def write_panoptic_calibration(rig: Rig, path: str | Path, camera_type: str = "hd") -> Path:
    """Write ``rig`` as a CMU Panoptic ``calibration_<seq>.json`` (cm, y down; every camera of ``camera_type``).

    The inverse of :func:`read_panoptic_calibration`: ``R_p = R @ PANOPTIC_TO_ZUP``, ``t_p = 100 t``.
    """
    cams = [{"name": c.name, "type": camera_type, "resolution": list(c.image_size), "K": c.K.tolist(),
             "distCoef": c.dist.tolist(), "R": (c.R_cam_from_world @ PANOPTIC_TO_ZUP).tolist(),
             "t": (100.0 * c.t_cam_from_world).reshape(3, 1).tolist()} for c in rig]
    return atomic_write_bytes(path, json.dumps({"cameras": cams}, indent=1).encode())


# --- OpenCV YAML (EasyMocap's intri.yml / extri.yml) ---------------------------------------------------
def write_opencv_calibration(rig: Rig, folder: str | Path) -> tuple[Path, Path]:
    """Write the rig as EasyMocap's ``intri.yml`` and ``extri.yml`` (OpenCV FileStorage YAML).

    ``intri.yml``: ``names``, ``K_<cam>``, ``dist_<cam>`` (1x5), ``H_<cam>``, ``W_<cam>``; ``extri.yml``: ``names``,
    ``R_<cam>`` (Rodrigues 3x1), ``Rot_<cam>`` (3x3), ``T_<cam>`` (3x1, m).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = (folder / "intri.yml", folder / "extri.yml")
    for path, kind in zip(paths, ("intri", "extri"), strict=True):
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / path.name
            fs = cv2.FileStorage(str(f), cv2.FILE_STORAGE_WRITE)
            fs.startWriteStruct("names", cv2.FileNode_SEQ)
            for cam in rig:
                fs.write("", cam.name)
            fs.endWriteStruct()
            for cam in rig:
                if kind == "intri":
                    fs.write(f"K_{cam.name}", np.asarray(cam.K))
                    fs.write(f"dist_{cam.name}", np.asarray(cam.dist).reshape(1, 5))
                    fs.write(f"H_{cam.name}", int(cam.image_size[1]))
                    fs.write(f"W_{cam.name}", int(cam.image_size[0]))
                else:
                    R = np.asarray(cam.R_cam_from_world)
                    fs.write(f"R_{cam.name}", cv2.Rodrigues(R)[0])
                    fs.write(f"Rot_{cam.name}", R)
                    fs.write(f"T_{cam.name}", np.asarray(cam.t_cam_from_world).reshape(3, 1))
            fs.release()
            atomic_write_bytes(path, f.read_bytes())
    return paths


def read_opencv_calibration(intri: str | Path, extri: str | Path | None = None,
                            image_size: tuple[int, int] | None = None) -> Rig:
    """Read EasyMocap's ``intri.yml`` + ``extri.yml`` (default: ``extri.yml`` beside ``intri``).

    The image size comes from ``H_``/``W_`` when the file has them, else from ``image_size``.
    """
    ip = _existing(Path(intri))
    ep = _existing(Path(extri) if extri is not None else ip.with_name("extri.yml"))
    fi, fe = cv2.FileStorage(str(ip), cv2.FILE_STORAGE_READ), cv2.FileStorage(str(ep), cv2.FILE_STORAGE_READ)
    with _reading(ip, "OpenCV YAML"):
        node = fi.getNode("names")
        if node.empty():
            raise ValueError("no 'names' list")
        names = [node.at(i).string() for i in range(node.size())]
        cams = {}
        for n in names:
            K, dist = fi.getNode(f"K_{n}").mat(), fi.getNode(f"dist_{n}").mat()
            Rot, T = fe.getNode(f"Rot_{n}").mat(), fe.getNode(f"T_{n}").mat()
            if Rot is None:
                rvec = fe.getNode(f"R_{n}").mat()
                Rot = None if rvec is None else cv2.Rodrigues(rvec)[0]
            if K is None or T is None or Rot is None:
                raise ValueError(f"camera {n!r} lacks K_, T_ or Rot_/R_")
            h, w = fi.getNode(f"H_{n}"), fi.getNode(f"W_{n}")
            size = (int(w.real()), int(h.real())) if not (h.empty() or w.empty()) else image_size
            if size is None:
                raise FileFormatError(f"camera {n!r} has no H_/W_", ip, "pass image_size=(w, h)")
            cams[n] = _camera(ip, n, K, np.zeros(5) if dist is None else dist.ravel(), Rot, T.ravel(), size)
    return _select(ip, cams, None)


# --- dispatch ------------------------------------------------------------------------------------------
def detect_calibration_format(path: str | Path) -> str:
    """Guess a calibration file's format from its name and content."""
    path = Path(path)
    name = path.name.lower()
    if name.endswith(".toml"):
        return "toml"
    if name.endswith((".yml", ".yaml")):
        return "opencv"
    if name.endswith((".qca.txt", ".qca", ".xml")):
        return "qualisys"
    if name.endswith(".json"):
        data = _load_json(_existing(path))
        if isinstance(data, dict) and isinstance(data.get("cameras"), list):
            return "panoptic"
        first = next(iter(data.values()), None) if isinstance(data, dict) else None
        if isinstance(first, dict) and "RT" in first:
            return "shelf"
        if isinstance(first, (dict, list)):
            return "voxelpose"
    raise FileFormatError("unknown calibration format", path,
                          f"use a .toml, .qca.txt or .json calibration, or pass --format ({', '.join(FORMATS)})")


def read_calibration(path: str | Path, fmt: str | None = None, image_size: tuple[int, int] | None = None) -> Rig:
    """Read any supported calibration file; ``fmt`` overrides detection (one of ``FORMATS``).

    ``image_size`` is used by the VoxelPose format and by OpenCV YAML files without ``H_``/``W_``. An OpenCV
    ``intri.yml`` is read with the ``extri.yml`` beside it.
    """
    path = Path(path)
    fmt = fmt or detect_calibration_format(path)
    readers: dict[str, Callable[[], Rig]] = {
        "panoptic": lambda: read_panoptic_calibration(path),
        "shelf": lambda: read_shelf_calibration(path),
        "voxelpose": lambda: read_voxelpose_calibration(path, image_size),
        "qualisys": lambda: read_qualisys_calibration(path),
        "toml": lambda: read_toml_calibration(path),
        "opencv": lambda: read_opencv_calibration(path, None, image_size),
    }
    if fmt not in readers:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    return readers[fmt]()


def _existing(path: Path) -> Path:
    if not path.is_file():
        raise MissingInputError("file not found", path, "check the path")
    if path.stat().st_size == 0:
        raise FileFormatError("file is empty", path, "re-export the calibration")
    return path


def _natural_key(name: str) -> tuple[int, str]:
    return (int(name), "") if name.isdigit() else (1 << 30, name)
