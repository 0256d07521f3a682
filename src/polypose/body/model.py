"""polypose's articulated body (SMPL cannot be shipped).

SMPL's 24-joint tree, bone lengths from a few shape parameters with visual meaning, batched forward kinematics,
conversion to the polypose skeletons (``polypose.body.fit`` fits it to 3D joints).

Body frame (and world at rest): z up, the person faces +y, its left is -x (polypose's world convention for a
standing person). Rest pose: standing, arms straight out to the sides (a T-pose), so every bone's rest direction is
an axis: legs and spine along ±z, arms along ±x, feet along +y.

Shape → bone lengths (fractions of stature H, Drillis–Contini / Winter's anthropometric table): hip joint to
knee 0.245 H, knee to ankle 0.246 H, ankle height 0.039 H, foot 0.152 H (we put the toes 0.11 H forward), hips to
shoulders 0.288 H (three spine segments + neck), neck to head 0.052 H, head (to its top) 0.130 H, shoulder width
0.21 H, hip width 0.11 H, upper arm 0.186 H, forearm 0.146 H, hand 0.108 H. The semantic parameters scale
groups of them: ``height_m``, ``leg_scale`` (thigh, shank), ``arm_scale`` (arm), ``torso_scale`` (spine, neck),
``shoulder_width_m``, ``hip_width_m``. Widths and the head are between joint *centres* as polypose's skeletons place
them (shoulder and hip joint centres), not the anthropometric breadths (0.259 H
biacromial, 0.191 H bi-iliac), which put the joints outside the body.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..conventions import FloatArray

#: SMPL's 24 joints (its order), and each one's parent.
JOINTS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle", "right_ankle",
    "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hand", "right_hand",
)
PARENTS = np.array([-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21])
#: End sites (not rotated themselves): head top, above ``head``.
HEAD_TOP = "head_top"

_LEFT, _UP, _FWD = np.array([-1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, 1.0, 0])


@dataclass(frozen=True)
class Shape:
    """Semantic body parameters (the editor's sliders)."""

    height_m: float = 1.70
    leg_scale: float = 1.0
    arm_scale: float = 1.0
    torso_scale: float = 1.0
    shoulder_width_m: float | None = None  # default 0.21 H
    hip_width_m: float | None = None  # default 0.11 H


@dataclass(frozen=True, eq=False)
class BodyModel:
    """A body: rest offsets of every joint from its parent (24 + the head top), in metres, body frame.

    ``offsets[j]`` is joint j's rest position relative to its parent (the pelvis' is 0); ``head_top`` sits
    ``head_top_offset`` above ``head``.
    """

    offsets: FloatArray  # (24, 3)
    head_top_offset: FloatArray  # (3,)
    shape: Shape = field(default_factory=Shape)

    @classmethod
    def from_shape(cls, shape: Shape | None = None) -> BodyModel:
        """Bone lengths from the semantic parameters (see the module docstring for the fractions)."""
        s = shape or Shape()
        H = s.height_m
        hip_w = s.hip_width_m if s.hip_width_m is not None else 0.11 * H
        sh_w = s.shoulder_width_m if s.shoulder_width_m is not None else 0.21 * H
        thigh, shank = 0.245 * H * s.leg_scale, 0.246 * H * s.leg_scale
        spine = 0.288 * H * s.torso_scale
        ua, fa, hand = 0.186 * H * s.arm_scale, 0.146 * H * s.arm_scale, 0.108 * H * s.arm_scale
        off = np.zeros((24, 3))
        for side, sign in (("left", 1.0), ("right", -1.0)):
            lat = sign * _LEFT
            off[JOINTS.index(f"{side}_hip")] = lat * hip_w / 2
            off[JOINTS.index(f"{side}_knee")] = -_UP * thigh
            off[JOINTS.index(f"{side}_ankle")] = -_UP * shank
            off[JOINTS.index(f"{side}_foot")] = -_UP * 0.039 * H + _FWD * 0.11 * H
            off[JOINTS.index(f"{side}_collar")] = lat * sh_w * 0.12 + _UP * spine * 0.25  # at the neck's height
            off[JOINTS.index(f"{side}_shoulder")] = lat * sh_w * 0.38
            off[JOINTS.index(f"{side}_elbow")] = lat * ua
            off[JOINTS.index(f"{side}_wrist")] = lat * fa
            off[JOINTS.index(f"{side}_hand")] = lat * hand * 0.5
        off[JOINTS.index("spine1")] = _UP * spine * 0.25
        off[JOINTS.index("spine2")] = _UP * spine * 0.25
        off[JOINTS.index("spine3")] = _UP * spine * 0.25
        off[JOINTS.index("neck")] = _UP * spine * 0.25
        off[JOINTS.index("head")] = _UP * 0.052 * H * s.torso_scale
        return cls(off, _UP * 0.130 * H, s)

    def with_bone_lengths(self, lengths: FloatArray) -> BodyModel:
        """The same rest directions with other bone lengths (24,) (``lengths[0]`` is ignored)."""
        norm = np.linalg.norm(self.offsets, axis=1, keepdims=True)
        dirs = np.divide(self.offsets, norm, out=np.zeros_like(self.offsets), where=norm > 0)
        return BodyModel(dirs * np.asarray(lengths, float)[:, None], self.head_top_offset, self.shape)

    @property
    def bone_lengths(self) -> FloatArray:
        """(24,) m, distance of every joint from its parent."""
        return np.linalg.norm(self.offsets, axis=1)


def forward_kinematics(model: BodyModel, local_rotations: FloatArray, root_position: FloatArray
                       ) -> tuple[FloatArray, FloatArray]:
    """Joint positions and global rotations.

    Parameters
    ----------
    local_rotations : (T, 24, 3, 3), joint rotation relative to its parent (the root's: relative to the world)
    root_position : (T, 3) m, pelvis position

    Returns
    -------
    positions : (T, 25, 3) m — the 24 joints, then the head top
    rotations : (T, 24, 3, 3) body-to-world of each joint
    """
    L = np.asarray(local_rotations, float)
    T = L.shape[0]
    R = np.empty_like(L)
    P = np.empty((T, 25, 3))
    R[:, 0] = L[:, 0]
    P[:, 0] = root_position
    for j in range(1, 24):
        p = PARENTS[j]
        R[:, j] = R[:, p] @ L[:, j]
        P[:, j] = P[:, p] + np.einsum("tab,b->ta", R[:, p], model.offsets[j])
    head = JOINTS.index("head")
    P[:, 24] = P[:, head] + np.einsum("tab,b->ta", R[:, head], model.head_top_offset)
    return P, R


#: Body joint → polypose canonical joint name (for conversions to BODY25, COCO17, SHELF14, ...).
TO_CANONICAL = {
    "pelvis": "pelvis", "left_hip": "left_hip", "right_hip": "right_hip", "left_knee": "left_knee",
    "right_knee": "right_knee", "left_ankle": "left_ankle", "right_ankle": "right_ankle",
    "left_foot": "left_big_toe", "right_foot": "right_big_toe", "neck": "neck", "head": "head_bottom",
    "left_shoulder": "left_shoulder", "right_shoulder": "right_shoulder", "left_elbow": "left_elbow",
    "right_elbow": "right_elbow", "left_wrist": "left_wrist", "right_wrist": "right_wrist",
}


def rotation_aligning(a: FloatArray, b: FloatArray) -> FloatArray:
    """(..., 3, 3) the smallest rotation taking unit directions a (..., 3) to b (..., 3) (Rodrigues)."""
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    s = np.linalg.norm(v, axis=-1)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s > 1e-12, (1 - c) / np.maximum(s, 1e-12) ** 2, 0.5)
    R = np.eye(3) + K + K @ K * k[..., None, None]
    flip = c < -1 + 1e-9  # opposite directions: a half turn about any axis orthogonal to a
    if np.any(flip):
        axis = np.cross(a[flip], np.array([1.0, 0, 0]))
        bad = np.linalg.norm(axis, axis=-1) < 1e-6
        axis[bad] = np.cross(a[flip][bad], np.array([0, 1.0, 0]))
        axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
        R[flip] = 2 * axis[..., :, None] * axis[..., None, :] - np.eye(3)
    return R


def wahba(rest: FloatArray, target: FloatArray, weights: FloatArray) -> FloatArray:
    """(..., 3, 3) the rotation best taking rest directions (..., K, 3) to targets (..., K, 3) (Kabsch/SVD)."""
    B = np.einsum("...k,...ki,...kj->...ij", weights, target, rest)
    U, _, Vt = np.linalg.svd(B)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.broadcast_to(np.eye(3), B.shape).copy()
    D[..., 2, 2] = d
    return U @ D @ Vt

