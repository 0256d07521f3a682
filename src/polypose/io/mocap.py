"""Motion-capture readers: BVH and Acclaim ASF/AMC, into one kinematic-tree form.

Both formats become a ``MocapData``: a tree of nodes where node j sits at
``pos_j = pos_parent + R_parent @ offset_j`` and turns by ``R_j = R_parent @ L_j`` (``L_j`` its local rotation
this frame); the root also translates. Forward kinematics is ``polypose.sim.motion.forward_kinematics``.

- **BVH**: nodes are the ``ROOT``/``JOINT`` entries plus one ``<parent>_end`` node per ``End Site``; channel
  rotations compose in the order they are listed (``Zrotation Yrotation Xrotation`` → ``L = Rz @ Ry @ Rx``).
- **ASF/AMC**: a node per bone at the bone's *start* (so node ``ltibia`` is the knee), with offset the parent
  bone's vector ``direction * length`` and local rotation ``C @ M @ C^-1`` (``C`` from the bone's ``axis``,
  ``M`` from the AMC values in the ``dof`` order, both ``Rz @ Ry @ Rx`` for "XYZ"); one ``<bone>_end`` node at
  the end of every leaf bone. Root translation from the AMC ``TX TY TZ``.

Both kinds of file keep their own units and axes (CMU: y up, units of ``1/length`` inches with ASF's
``length 0.45``); ``MocapData.unit_m`` says how many metres one file unit is (``None`` when the file does not
say, as in BVH).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..conventions import FloatArray
from ..errors import FileFormatError, MissingInputError

INCH_M = 0.0254


@dataclass(frozen=True, eq=False)
class MocapData:
    """A motion clip as a kinematic tree with per-frame local rotations.

    Attributes
    ----------
    names : tuple of str
        N node names (file's own names; ``*_end`` for end points).
    parents : (N,) int
        Parent index, -1 for the root; parents come before children.
    offsets : (N, 3) file units
        Rest offset of each node from its parent, in the parent's frame.
    local_rotations : (T, N, 3, 3)
        Rotation of each node relative to its parent, per frame.
    root_position : (T, 3) file units
        Root node position per frame.
    fps : float
    unit_m : float or None
        Metres per file unit, when the file tells.
    source : str
        The file it came from.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: FloatArray
    local_rotations: FloatArray
    root_position: FloatArray
    fps: float
    unit_m: float | None
    source: str

    @property
    def n_frames(self) -> int:
        """T."""
        return int(self.root_position.shape[0])


@contextmanager
def _reading(path: Path, what: str) -> Iterator[None]:
    try:
        yield
    except (ValueError, IndexError, KeyError) as exc:
        raise FileFormatError(f"not a readable {what} file ({exc})", path,
                              f"check that it is a complete {what} file (re-export or re-download it)") from exc


def _existing(path: str | Path) -> Path:
    p = Path(path)
    if not p.is_file():
        raise MissingInputError("motion file not found", p, "check the path")
    return p


def _euler(axes: str, angles_deg: FloatArray) -> FloatArray:
    """(..., 3, 3) from angles in degrees applied as ``R_axes[0] @ R_axes[1] @ ...`` (intrinsic order)."""
    if not axes:
        return np.broadcast_to(np.eye(3), angles_deg.shape[:-1] + (3, 3)).copy()
    flat = angles_deg.reshape(-1, len(axes))
    mats = Rotation.from_euler(axes.upper(), flat, degrees=True).as_matrix()
    return mats.reshape(angles_deg.shape[:-1] + (3, 3))


# --- BVH ------------------------------------------------------------------------------------------------
def read_bvh(path: str | Path) -> MocapData:
    """Read a BVH file (hierarchy + motion)."""
    path = _existing(path)
    with _reading(path, "BVH"):  # (a binary file fails to decode: a ValueError too)
        tokens = path.read_text().split()
        if not tokens or tokens[0] != "HIERARCHY":
            raise ValueError("it does not start with HIERARCHY")
        names, parents, offsets, channels, i = _bvh_hierarchy(tokens)
        if tokens[i] != "MOTION" or tokens[i + 1] != "Frames:" or tokens[i + 3:i + 5] != ["Frame", "Time:"]:
            raise ValueError("MOTION / Frames: / Frame Time: expected after the hierarchy")
        n_frames, frame_time = int(tokens[i + 2]), float(tokens[i + 5])
        n_ch = sum(len(c) for c in channels)
        values = np.asarray(tokens[i + 6:], dtype=float)
        if values.size != n_frames * n_ch or frame_time <= 0:
            raise ValueError(f"{values.size} motion values, expected {n_frames} frames x {n_ch} channels")
        values = values.reshape(n_frames, n_ch)
    rot, root = _bvh_channels(path, channels, values)
    return MocapData(tuple(names), np.asarray(parents), np.asarray(offsets, float), rot, root + offsets[0],
                     1.0 / frame_time, None, str(path))


def _bvh_hierarchy(tokens: list[str]) -> tuple[list[str], list[int], list[list[float]], list[list[str]], int]:
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    stack: list[int] = []
    i = 1
    while tokens[i] != "MOTION":
        tok = tokens[i]
        if tok in ("ROOT", "JOINT", "End"):
            name = f"{names[stack[-1]]}_end" if tok == "End" else tokens[i + 1]
            if tokens[i + 2] != "{" or tokens[i + 3] != "OFFSET":
                raise ValueError(f"'{{ OFFSET' expected after {tok} {tokens[i + 1]}")
            parents.append(stack[-1] if stack else -1)
            names.append(name)
            offsets.append([float(v) for v in tokens[i + 4:i + 7]])
            stack.append(len(names) - 1)
            i += 7
            if tok != "End":
                if tokens[i] != "CHANNELS":
                    raise ValueError(f"CHANNELS expected in {name}")
                n = int(tokens[i + 1])
                channels.append(tokens[i + 2:i + 2 + n])
                i += 2 + n
            else:
                channels.append([])
        elif tok == "}":
            stack.pop()
            i += 1
        else:
            raise ValueError(f"unexpected token {tok!r}")
    if stack:
        raise ValueError("unbalanced braces in the hierarchy")
    return names, parents, offsets, channels, i


def _bvh_channels(path: Path, channels: list[list[str]], values: FloatArray) -> tuple[FloatArray, FloatArray]:
    T = values.shape[0]
    rot = np.empty((T, len(channels), 3, 3))
    root = np.zeros((T, 3))
    col = 0
    for j, chans in enumerate(channels):
        axes = ""
        angle_cols = []
        for k, ch in enumerate(chans):
            if ch.endswith("position"):
                if j == 0:
                    root[:, "XYZ".index(ch[0].upper())] = values[:, col + k]
            elif ch.endswith("rotation"):
                axes += ch[0].upper()
                angle_cols.append(col + k)
            else:
                raise FileFormatError(f"unknown channel {ch!r}", path, "only X/Y/Z position and rotation exist in BVH")
        rot[:, j] = _euler(axes, values[:, angle_cols])
        col += len(chans)
    return rot, root


# --- ASF / AMC ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Bone:
    name: str
    direction: FloatArray
    length: float
    axis_deg: FloatArray
    axis_order: str
    dof: tuple[str, ...]


@dataclass(frozen=True)
class AsfSkeleton:
    """An ASF skeleton: bones, hierarchy, units.

    Attributes
    ----------
    bones : dict name → _Bone (``root`` included, length 0)
    children : dict name → list of child bone names
    length_scale : float
        ASF ``:units length`` (file lengths = inches x length_scale for CMU).
    root_order : tuple of str
        The AMC root channel order (``TX TY TZ RX RY RZ``).
    """

    bones: dict[str, _Bone]
    children: dict[str, list[str]]
    length_scale: float
    root_order: tuple[str, ...]
    angle_unit: str
    source: str


def read_asf(path: str | Path) -> AsfSkeleton:
    """Read an Acclaim ASF skeleton (CMU's mocap skeletons)."""
    path = _existing(path)
    with _reading(path, "ASF"):
        text = path.read_text()
        sections = {m.group(1): m.group(2) for m in re.finditer(r"^:(\w+)(.*?)(?=^:|\Z)", text, re.M | re.S)}
        units = dict(line.split()[:2] for line in sections.get("units", "").strip().splitlines() if line.strip())
        root_fields = _fields(sections["root"])
        root = _Bone("root", np.zeros(3), 0.0, np.asarray(root_fields["orientation"], float),
                     root_fields["axis"][0], ())
        bones = {"root": root}
        for block in re.findall(r"begin(.*?)end", sections["bonedata"], re.S):
            f = _fields(block)
            axis = f["axis"]
            bones[f["name"][0]] = _Bone(
                f["name"][0], np.asarray(f["direction"], float), float(f["length"][0]),
                np.asarray(axis[:3], float), axis[3], tuple(d.lower() for d in f.get("dof", [])))
        children: dict[str, list[str]] = {n: [] for n in bones}
        for line in sections["hierarchy"].strip().splitlines():
            words = line.split()
            if words and words[0] not in ("begin", "end"):
                for child in words[1:]:
                    children[words[0]].append(child)
        missing = [c for cs in children.values() for c in cs if c not in bones]
        if missing:
            raise ValueError(f"hierarchy names unknown bones {missing}")
    return AsfSkeleton(bones, children, float(units.get("length", 1.0)), tuple(root_fields["order"]),
                       units.get("angle", "deg"), str(path))


def _fields(block: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in block.strip().splitlines():
        words = line.split()
        if words and not words[0].startswith("("):
            out[words[0]] = words[1:]
    return out


def read_amc(path: str | Path, skeleton: AsfSkeleton, fps: float = 120.0) -> MocapData:
    """Read an AMC motion for its ASF skeleton. CMU captured at 120 Hz (AMC files do not store the rate)."""
    path = _existing(path)
    frames: list[dict[str, list[float]]] = []
    with _reading(path, "AMC"):
        for line in path.read_text().splitlines():
            words = line.split()
            if not words or words[0].startswith(("#", ":")):
                continue
            if len(words) == 1 and words[0].isdigit():
                frames.append({})
            elif frames:
                frames[-1][words[0]] = [float(v) for v in words[1:]]
        if not frames:
            raise ValueError("no frames")
        bones = set(frames[0])
        if len(frames) > 1 and set(frames[-1]) != bones:
            frames.pop()  # a file cut short (copy, download): its last frame is partial
        bad = [k for k, f in enumerate(frames) if set(f) != bones]
        if bad:
            raise ValueError(f"frame {bad[0] + 1} has bones {sorted(set(frames[bad[0]]) ^ bones)} that the first "
                             "frame has not, or lacks them")
    return _asf_tree(path, skeleton, frames, fps)


def _asf_tree(path: Path, skel: AsfSkeleton, frames: list[dict[str, list[float]]], fps: float) -> MocapData:
    names, parents, offsets, bones = ["root"], [-1], [np.zeros(3)], [skel.bones["root"]]
    queue = ["root"]
    while queue:  # breadth first: parents before children
        parent = queue.pop(0)
        pb = skel.bones[parent]
        for child in skel.children[parent]:
            names.append(child)
            parents.append(names.index(parent))
            offsets.append(pb.direction * pb.length)
            bones.append(skel.bones[child])
            queue.append(child)
    for b in list(bones[1:]):
        if not skel.children[b.name]:
            names.append(f"{b.name}_end")
            parents.append(names.index(b.name))
            offsets.append(b.direction * b.length)
            bones.append(_Bone(f"{b.name}_end", np.zeros(3), 0.0, np.zeros(3), "XYZ", ()))
    T = len(frames)
    deg = skel.angle_unit.startswith("deg")
    rot = np.empty((T, len(names), 3, 3))
    root_pos = np.zeros((T, 3))
    for j, b in enumerate(bones):
        C = _euler(b.axis_order[::-1], b.axis_deg[::-1] if deg else np.rad2deg(b.axis_deg[::-1]))
        order = tuple(c.lower() for c in skel.root_order) if b.name == "root" else b.dof
        values = np.array([frames[t].get(b.name, [0.0] * len(order)) for t in range(T)], float).reshape(T, -1)
        if values.shape[1] != len(order):
            raise FileFormatError(f"bone {b.name!r} has {values.shape[1]} values, its dof say {len(order)}", path,
                                  "use the AMC with the ASF it was captured with")
        if b.name == "root":
            for k, ch in enumerate(order):
                if ch.startswith("t"):
                    root_pos[:, "xyz".index(ch[1])] = values[:, k]
        rot_axes = "".join(ch[1].upper() for ch in order if ch.startswith("r"))
        angles = values[:, [k for k, ch in enumerate(order) if ch.startswith("r")]]
        M = _euler(rot_axes[::-1], (angles if deg else np.rad2deg(angles))[:, ::-1])
        rot[:, j] = C @ M @ C.T
    unit_m = INCH_M / skel.length_scale
    return MocapData(tuple(names), np.asarray(parents), np.asarray(offsets), rot, root_pos, fps, unit_m, str(path))


def read_mocap(path: str | Path, asf: str | Path | None = None) -> MocapData:
    """Read a ``.bvh`` or an ``.amc`` (with its ``.asf``: given, or ``<subject>.asf`` beside it)."""
    p = Path(path)
    if p.suffix.lower() == ".bvh":
        return read_bvh(p)
    if p.suffix.lower() == ".amc":
        if asf is None:
            asf = p.with_name(p.stem.split("_")[0] + ".asf")
        if not Path(asf).is_file():
            raise MissingInputError("no ASF skeleton for this AMC motion", p,
                                    f"put {Path(asf).name} beside it or pass the .asf explicitly")
        return read_amc(p, read_asf(asf))
    raise FileFormatError("unknown motion format", p, "give a .bvh or an .amc file")
