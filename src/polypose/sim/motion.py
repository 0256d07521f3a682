"""Motion of simulated people: mocap clips → joint positions in metres, world z up, in polypose skeletons.

``load_clip(path)`` reads a BVH or ASF/AMC file (``polypose.io.mocap``), runs forward kinematics, maps the
file's joints by name to the ``MOCAP`` joint set (CMU's three naming families: ASF bones, the CMU-BVH
conversion's ``LeftUpLeg``..., and the bvh11 ``LeftHip``...), converts units and axes (file y up → z up), and adds
the face landmarks mocap does not record (nose, eyes, ears) as points fixed to the head.

Face landmarks: offsets from the neck in the torso frame (left, up, forward), in units of the neck–pelvis
distance, measured on the Panoptic band1 ground truth (medians over its complete frames, left/right
symmetrised: ``bench/fit_face_offsets`` is the test ``test_face_offsets_match_panoptic``); placed in the clip's
rest pose and carried by the head's rotation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..conventions import FloatArray
from ..io.mocap import MocapData, read_mocap
from ..skeleton import Skeleton, _sym, convert_joints

#: File y up → polypose z up: (x, y, z) → (x, -z, y).
YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

#: The joints a mocap clip gives, by canonical name.
MOCAP = Skeleton(
    "MOCAP",
    (
        "pelvis", "left_hip", "left_knee", "left_ankle", "left_big_toe", "right_hip", "right_knee", "right_ankle",
        "right_big_toe", "neck", "head_bottom", "head_top", "left_shoulder", "left_elbow", "left_wrist",
        "right_shoulder", "right_elbow", "right_wrist", "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    ),
    _sym(("side_shoulder", "side_elbow"), ("side_elbow", "side_wrist"), ("side_hip", "side_knee"),
         ("side_knee", "side_ankle"), ("side_ankle", "side_big_toe"), ("pelvis", "side_hip"), ("neck", "side_shoulder"),
         ("neck", "pelvis"), ("neck", "head_bottom"), ("head_bottom", "head_top")),
)

_FAMILIES: dict[str, dict[str, str]] = {
    "asf": {"left_hip": "lfemur", "left_knee": "ltibia", "left_ankle": "lfoot", "left_big_toe": "ltoes_end",
            "right_hip": "rfemur", "right_knee": "rtibia", "right_ankle": "rfoot", "right_big_toe": "rtoes_end",
            "neck": "lowerneck", "head_bottom": "head", "head_top": "head_end", "left_shoulder": "lhumerus",
            "left_elbow": "lradius", "left_wrist": "lwrist", "right_shoulder": "rhumerus", "right_elbow": "rradius",
            "right_wrist": "rwrist"},
    "cmu_bvh": {"left_hip": "LeftUpLeg", "left_knee": "LeftLeg", "left_ankle": "LeftFoot",
                "left_big_toe": "LeftToeBase_end", "right_hip": "RightUpLeg", "right_knee": "RightLeg",
                "right_ankle": "RightFoot", "right_big_toe": "RightToeBase_end", "neck": "Neck",
                "head_bottom": "Head", "head_top": "Head_end", "left_shoulder": "LeftArm", "left_elbow": "LeftForeArm",
                "left_wrist": "LeftHand", "right_shoulder": "RightArm", "right_elbow": "RightForeArm",
                "right_wrist": "RightHand"},
    "bvh11": {"left_hip": "LeftHip", "left_knee": "LeftKnee", "left_ankle": "LeftAnkle", "left_big_toe": "LeftToe_end",
              "right_hip": "RightHip", "right_knee": "RightKnee", "right_ankle": "RightAnkle",
              "right_big_toe": "RightToe_end", "neck": "lowerneck", "head_bottom": "Head", "head_top": "Head_end",
              "left_shoulder": "LeftShoulder", "left_elbow": "LeftElbow", "left_wrist": "LeftWrist",
              "right_shoulder": "RightShoulder", "right_elbow": "RightElbow", "right_wrist": "RightWrist"},
}

#: Face landmarks from the neck in the torso frame (left, up, forward) / neck–pelvis distance (Panoptic band1).
FACE_OFFSETS = {
    "nose": (0.0, 0.239, 0.338),
    "left_eye": (0.063, 0.296, 0.30), "right_eye": (-0.063, 0.296, 0.30),
    "left_ear": (0.155, 0.257, 0.13), "right_ear": (-0.155, 0.257, 0.13),
}

#: Metres per file unit that ``infer_unit_m`` chooses among.
UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.0254 / 0.45}


@dataclass(frozen=True, eq=False)
class MotionClip:
    """Joint positions of one captured person over time.

    Attributes
    ----------
    name : str
    points : (T, J, 3) m
        ``MOCAP`` joints, world z up, as captured (the capture's own floor position and heading).
    fps : float
    """

    name: str
    points: FloatArray
    fps: float

    @property
    def n_frames(self) -> int:
        """T."""
        return int(self.points.shape[0])

    @property
    def duration_s(self) -> float:
        """Length in seconds."""
        return self.n_frames / self.fps

    def to_skeleton(self, skeleton: Skeleton) -> FloatArray:
        """(T, J', 3) m in another joint set (missing joints NaN), by name (``skeleton.convert_joints``)."""
        return convert_joints(self.points, MOCAP, skeleton)[0]

    def resampled(self, fps: float) -> MotionClip:
        """The clip at another frame rate (linear interpolation of positions)."""
        return MotionClip(self.name, resample(self.points, self.fps, fps), fps)


def forward_kinematics(data: MocapData) -> tuple[FloatArray, FloatArray]:
    """Node positions and global rotations of a mocap clip.

    Returns
    -------
    positions : (T, N, 3) file units
    rotations : (T, N, 3, 3) node-to-world rotation
    """
    T, N = data.local_rotations.shape[:2]
    R = np.empty((T, N, 3, 3))
    P = np.empty((T, N, 3))
    for j in range(N):  # parents come first; N ~ 40, the work is over T
        p = int(data.parents[j])
        if p < 0:
            R[:, j] = data.local_rotations[:, j]
            P[:, j] = data.root_position
        else:
            R[:, j] = R[:, p] @ data.local_rotations[:, j]
            P[:, j] = P[:, p] + np.einsum("tab,b->ta", R[:, p], data.offsets[j])
    return P, R


def naming_family(names: tuple[str, ...]) -> str:
    """Which CMU naming a clip uses ("asf", "cmu_bvh" or "bvh11")."""
    for family, table in _FAMILIES.items():
        if all(n in names for n in table.values()):
            return family
    raise ValueError(f"the mocap joints {list(names)[:8]}... follow none of the known namings {list(_FAMILIES)}")


def rest_positions(data: MocapData) -> FloatArray:
    """(N, 3) file units: node positions with every rotation at identity, root at the origin."""
    P = np.zeros((len(data.names), 3))
    for j in range(1, len(data.names)):
        P[j] = P[int(data.parents[j])] + data.offsets[j]
    return P


def infer_unit_m(data: MocapData, family: str) -> float:
    """Metres per file unit.

    The file's own when it says, else the unit of ``UNITS_M`` that makes the rest pose (head top above the lowest
    toe) closest to 1.7 m tall on a log scale.
    """
    if data.unit_m is not None:
        return data.unit_m
    table, rest = _FAMILIES[family], rest_positions(data)
    height = rest[data.names.index(table["head_top"]), 1] - min(
        rest[data.names.index(table[k]), 1] for k in ("left_big_toe", "right_big_toe", "left_ankle", "right_ankle"))
    return min(UNITS_M.values(), key=lambda u: abs(np.log(max(height, 1e-9) * u / 1.7)))


def clip_from_mocap(data: MocapData, name: str | None = None) -> MotionClip:
    """MOCAP joints (m, z up) from a parsed clip."""
    family = naming_family(data.names)
    table = _FAMILIES[family]
    P, R = forward_kinematics(data)
    idx = {k: data.names.index(v) for k, v in table.items()}
    out = np.full((P.shape[0], len(MOCAP), 3), np.nan)
    for k, i in idx.items():
        out[:, MOCAP.index(k)] = P[:, i]
    out[:, MOCAP.index("pelvis")] = 0.5 * (P[:, idx["left_hip"]] + P[:, idx["right_hip"]])
    for k, pts in _face(data, idx).items():
        out[:, MOCAP.index(k)] = pts(P, R)
    out = np.einsum("ab,tjb->tja", YUP_TO_ZUP, out * infer_unit_m(data, family))
    return MotionClip(name or Path(data.source).stem, out, data.fps)


def _face(data: MocapData, idx: dict[str, int]) -> dict[str, Callable[[FloatArray, FloatArray], FloatArray]]:
    rest = rest_positions(data)  # file frame at rest: x left, y up, z forward (CMU)
    neck = rest[idx["neck"]]
    pelvis = 0.5 * (rest[idx["left_hip"]] + rest[idx["right_hip"]])
    scale = float(np.linalg.norm(neck - pelvis))
    head = idx["head_bottom"]
    out: dict[str, Callable[[FloatArray, FloatArray], FloatArray]] = {}
    for k, off in FACE_OFFSETS.items():
        d = neck + scale * np.asarray(off) - rest[head]
        out[k] = _head_point(head, d)
    return out


def _head_point(head: int, d: FloatArray) -> Callable[[FloatArray, FloatArray], FloatArray]:
    """A point fixed to node ``head`` at rest offset ``d``: (positions, rotations) → (T, 3)."""
    return lambda P, R: P[:, head] + np.einsum("tab,b->ta", R[:, head], d)


def load_clip(path: str | Path, asf: str | Path | None = None) -> MotionClip:
    """A mocap file (``.bvh``, or ``.amc`` with its ``.asf``) as a ``MotionClip``."""
    return clip_from_mocap(read_mocap(path, asf))


def resample(points: FloatArray, fps_in: float, fps_out: float) -> FloatArray:
    """(T', ...) linear interpolation in time of (T, ...) samples from ``fps_in`` to ``fps_out``."""
    if fps_in <= 0 or fps_out <= 0:
        raise ValueError(f"frame rates must be positive, got {fps_in} and {fps_out}")
    T = points.shape[0]
    t_out = np.arange(0.0, (T - 1) / fps_in + 1e-9, 1.0 / fps_out) * fps_in
    i0 = np.minimum(np.floor(t_out).astype(int), T - 1)
    i1 = np.minimum(i0 + 1, T - 1)
    w = (t_out - i0).reshape((-1,) + (1,) * (points.ndim - 1))
    return (1 - w) * points[i0] + w * points[i1]
