"""BVH export of a fitted body (``polypose.body.fit``): one file per person.

Hierarchy: the body's 24 joints (SMPL's tree) with ``End Site`` s at the feet, the hands and the head top; OFFSETs
are the sequence's fitted bone lengths along the rest (T-pose) directions. Channels: the root has ``Xposition
Yposition Zposition Zrotation Xrotation Yrotation``, every other joint ``Zrotation Xrotation Yrotation`` — local
rotation = Rz @ Rx @ Ry (intrinsic Z, X, Y), degrees. Axes: BVH's y up (Blender, Unity, MotionBuilder): ``(x, y,
z)_bvh = (x, z, -y)`` of polypose's z-up world; units: centimetres (``unit_m`` = 0.01; pass 1.0 for metres).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..io.atomic import atomic_write_bytes
from ..io.export import ZUP_TO_YUP
from .fit import BodyFit
from .model import JOINTS, PARENTS

_A = ZUP_TO_YUP


def bvh_text(fit: BodyFit, fps: float, unit_m: float = 0.01) -> str:
    """The BVH document of one fitted person."""
    scale = 1.0 / unit_m
    off = fit.model.offsets @ _A.T * scale
    head_top = _A @ fit.model.head_top_offset * scale
    buf = io.StringIO()
    buf.write("HIERARCHY\n")
    order: list[int] = []

    def joint(j: int, depth: int) -> None:
        pad = "\t" * depth
        kind = "ROOT" if j == 0 else "JOINT"
        buf.write(f"{pad}{kind} {JOINTS[j]}\n{pad}{{\n")
        o = np.zeros(3) if j == 0 else off[j]
        buf.write(f"{pad}\tOFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}\n")
        chans = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" if j == 0 else \
            "CHANNELS 3 Zrotation Xrotation Yrotation"
        buf.write(f"{pad}\t{chans}\n")
        order.append(j)
        kids = np.flatnonzero(np.equal(PARENTS, j))
        for c in kids:
            joint(int(c), depth + 1)
        if len(kids) == 0:
            e = head_top if JOINTS[j] == "head" else off[j] * 0.5  # feet, hands: a stub along the bone
            buf.write(f"{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}\n{pad}\t}}\n")
        buf.write(f"{pad}}}\n")

    joint(0, 0)
    T = fit.local_rotations.shape[0]
    local = _A @ fit.local_rotations @ _A.T  # (T, 24, 3, 3) in BVH axes
    euler = Rotation.from_matrix(local[:, order].reshape(-1, 3, 3)).as_euler("ZXY", degrees=True).reshape(T, 24, 3)
    root = fit.root_position @ _A.T * scale
    buf.write(f"MOTION\nFrames: {T}\nFrame Time: {1.0 / fps:.8f}\n")
    for t in range(T):
        vals = np.concatenate([root[t], euler[t].ravel()])
        buf.write(" ".join(f"{v:.6f}" for v in vals) + "\n")
    return buf.getvalue()


def write_bvh(fit: BodyFit, path: str | Path, fps: float, unit_m: float = 0.01) -> Path:
    """Write one fitted person as BVH (atomically)."""
    return atomic_write_bytes(path, bvh_text(fit, fps, unit_m).encode())
