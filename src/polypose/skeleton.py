"""Named joint sets, their bones and left/right pairs, and name-based conversion between them.

Every joint has a canonical name (``left_shoulder``, ``pelvis``, ``head_top`` ...). Converting from one set
to another copies joints that share a name and derives the rest when a formula is known:

- ``neck`` = mid-shoulders; ``pelvis`` = mid-hips (OpenPose's MidHip and Panoptic's body centre are both
  approximately this point).
- Shelf's ``head_bottom`` / ``head_top`` from nose n, mid-ears c and mid-shoulders m, VoxelPose's
  ``coco2shelf3D`` (lib/dataset/shelf.py): hb = (m + c) / 2, ht = 2c - hb;
  head_bottom = 0.75 (m + 0.5 (n - m)) + 0.25 hb, head_top = 0.75 (m + (n - m) ⊙ v) + 0.25 ht with
  v = (0.75, 0.75, 1.5) in 3D (world z up) and (0.75, 1.5) in 2D (image y is the vertical axis).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .conventions import FloatArray, check_shape


@dataclass(frozen=True)
class Skeleton:
    """A joint set.

    Attributes
    ----------
    name : str
        e.g. "BODY25".
    joints : tuple of str
        Canonical joint names in the set's own order.
    bones : tuple of (str, str)
        Parent-child or limb segments, by joint name, used for drawing and bone lengths.
    """

    name: str
    joints: tuple[str, ...]
    bones: tuple[tuple[str, str], ...]
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        index = {n: i for i, n in enumerate(self.joints)}
        if len(index) != len(self.joints):
            raise ValueError(f"{self.name}: repeated joint names")
        for a, b in self.bones:
            if a not in index or b not in index:
                raise ValueError(f"{self.name}: bone ({a}, {b}) names a joint not in the set")
        object.__setattr__(self, "_index", index)

    def __len__(self) -> int:
        return len(self.joints)

    def index(self, joint: str) -> int:
        """Position of a joint by canonical name."""
        if joint not in self._index:
            raise KeyError(f"{self.name} has no joint {joint!r}; it has {list(self.joints)}")
        return self._index[joint]

    def __contains__(self, joint: object) -> bool:
        return joint in self._index

    @property
    def bone_indices(self) -> NDArray[np.intp]:
        """(B, 2) joint indices of the bones."""
        return np.array([[self._index[a], self._index[b]] for a, b in self.bones], dtype=np.intp).reshape(-1, 2)

    @property
    def flip_permutation(self) -> NDArray[np.intp]:
        """(J,) index map that swaps every left joint with its right twin (identity for central joints).

        ``points[..., skel.flip_permutation, :]`` is the same person with left and right exchanged.
        """
        perm = np.arange(len(self.joints))
        for i, name in enumerate(self.joints):
            twin = _mirror_name(name)
            if twin in self._index:
                perm[i] = self._index[twin]
        return perm

    @property
    def left_right_pairs(self) -> list[tuple[int, int]]:
        """(left, right) index pairs."""
        perm = self.flip_permutation
        return [(i, int(perm[i])) for i, n in enumerate(self.joints) if n.startswith("left_") and perm[i] != i]


def _mirror_name(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name


def _sym(*pairs: tuple[str, str]) -> tuple[tuple[str, str], ...]:
    """Expand bones written with a ``side_`` placeholder into the left and right copies."""
    out: list[tuple[str, str]] = []
    for a, b in pairs:
        if "side_" in a or "side_" in b:
            for side in ("left_", "right_"):
                out.append((a.replace("side_", side), b.replace("side_", side)))
        else:
            out.append((a, b))
    return tuple(out)


_LIMBS = _sym(
    ("side_shoulder", "side_elbow"), ("side_elbow", "side_wrist"),
    ("side_hip", "side_knee"), ("side_knee", "side_ankle"),
)

BODY25 = Skeleton(
    "BODY25",
    (
        "nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder", "left_elbow",
        "left_wrist", "pelvis", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee",
        "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear", "left_big_toe", "left_small_toe",
        "left_heel", "right_big_toe", "right_small_toe", "right_heel",
    ),
    _LIMBS + _sym(
        ("neck", "nose"), ("neck", "side_shoulder"), ("neck", "pelvis"), ("pelvis", "side_hip"),
        ("nose", "side_eye"), ("side_eye", "side_ear"), ("side_ankle", "side_heel"),
        ("side_ankle", "side_big_toe"), ("side_big_toe", "side_small_toe"),
    ),
)

#: OpenPose BODY25 part-affinity-field order as the network outputs it (limb k joins joints
#: BODY25_PAF_PAIRS[k]); the Shelf detection files (4D Association's format, its ``skel.h`` pafDict) store
#: one PAF score matrix per pair in this order.
BODY25_PAF_PAIRS: tuple[tuple[int, int], ...] = (
    (1, 8), (9, 10), (10, 11), (8, 9), (8, 12), (12, 13), (13, 14), (1, 2), (2, 3), (3, 4), (2, 17), (1, 5),
    (5, 6), (6, 7), (5, 18), (1, 0), (0, 15), (0, 16), (15, 17), (16, 18), (14, 19), (19, 20), (14, 21),
    (11, 22), (22, 23), (11, 24),
)

COCO17 = Skeleton(
    "COCO17",
    (
        "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
        "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee",
        "right_knee", "left_ankle", "right_ankle",
    ),
    _LIMBS + _sym(
        ("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"), ("side_shoulder", "side_hip"),
        ("nose", "side_eye"), ("side_eye", "side_ear"),
    ),
)

BLAZEPOSE33 = Skeleton(
    "BLAZEPOSE33",
    (
        "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
        "right_eye_outer", "left_ear", "right_ear", "left_mouth", "right_mouth", "left_shoulder",
        "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
        "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip", "right_hip",
        "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel", "right_heel",
        "left_foot_index", "right_foot_index",
    ),
    _LIMBS + _sym(
        ("left_shoulder", "right_shoulder"), ("left_hip", "right_hip"), ("side_shoulder", "side_hip"),
        ("nose", "side_eye_inner"), ("side_eye_inner", "side_eye"), ("side_eye", "side_eye_outer"),
        ("side_eye_outer", "side_ear"), ("left_mouth", "right_mouth"), ("side_wrist", "side_pinky"),
        ("side_wrist", "side_index"), ("side_pinky", "side_index"), ("side_wrist", "side_thumb"),
        ("side_ankle", "side_heel"), ("side_heel", "side_foot_index"), ("side_ankle", "side_foot_index"),
    ),
)

_PANOPTIC_BODY = (
    "neck", "nose", "pelvis", "left_shoulder", "left_elbow", "left_wrist", "left_hip", "left_knee",
    "left_ankle", "right_shoulder", "right_elbow", "right_wrist", "right_hip", "right_knee", "right_ankle",
)
_PANOPTIC_BONES = _LIMBS + _sym(("neck", "nose"), ("neck", "side_shoulder"), ("neck", "pelvis"), ("pelvis", "side_hip"))

#: CMU Panoptic COCO-19 ("joints19"), Panoptic's own order.
PANOPTIC19 = Skeleton(
    "PANOPTIC19",
    (*_PANOPTIC_BODY, "left_eye", "left_ear", "right_eye", "right_ear"),
    _PANOPTIC_BONES + _sym(("nose", "side_eye"), ("side_eye", "side_ear")),
)

#: The 15 body joints of Panoptic COCO-19 that ACTOR reconstructs (no eyes or ears).
PANOPTIC15 = Skeleton("PANOPTIC15", _PANOPTIC_BODY, _PANOPTIC_BONES)

#: The Shelf/Campus 14 joints, the official evaluation order.
SHELF14 = Skeleton(
    "SHELF14",
    (
        "right_ankle", "right_knee", "right_hip", "left_hip", "left_knee", "left_ankle", "right_wrist",
        "right_elbow", "right_shoulder", "left_shoulder", "left_elbow", "left_wrist", "head_bottom", "head_top",
    ),
    _LIMBS + _sym(("side_shoulder", "head_bottom"), ("head_bottom", "head_top"), ("side_hip", "side_shoulder")),
)

SKELETONS: dict[str, Skeleton] = {
    s.name: s for s in (BODY25, COCO17, BLAZEPOSE33, PANOPTIC19, PANOPTIC15, SHELF14)
}


def get_skeleton(name: str) -> Skeleton:
    """Look a skeleton up by name (case-insensitive)."""
    key = name.upper()
    if key not in SKELETONS:
        raise ValueError(f"unknown skeleton {name!r}; known: {sorted(SKELETONS)}")
    return SKELETONS[key]


# --- derived joints ------------------------------------------------------------------------------------
_Getter = Callable[[str], FloatArray]


def _mid(a: str, b: str) -> Callable[[_Getter], FloatArray]:
    return lambda g: 0.5 * (g(a) + g(b))


def _centre(g: _Getter, *pairs: tuple[str, str]) -> FloatArray:
    """Midpoint of the first pair with a finite joint: both when both are there, else the one that is."""
    out: FloatArray | None = None
    for a, b in pairs:
        pa, pb = g(a), g(b)
        with np.errstate(invalid="ignore"):
            mid = np.where(np.isfinite(pa) & np.isfinite(pb), 0.5 * (pa + pb), np.where(np.isfinite(pa), pa, pb))
        out = mid if out is None else np.where(np.isfinite(out), out, mid)
    assert out is not None
    return out


def _head_terms(g: _Getter) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Mid-shoulders, nose, and mid-ears (one ear, else the eyes).

    A person seen from the side or from behind often has one ear or eye triangulated only.
    """
    m = 0.5 * (g("left_shoulder") + g("right_shoulder"))
    c = _centre(g, ("left_ear", "right_ear"), ("left_eye", "right_eye"))
    return m, g("nose"), c


def _head_bottom(g: _Getter) -> FloatArray:
    m, n, c = _head_terms(g)
    return 0.75 * (m + 0.5 * (n - m)) + 0.25 * (0.5 * (m + c))


def _head_top(g: _Getter) -> FloatArray:
    m, n, c = _head_terms(g)
    hb = 0.5 * (m + c)
    v = np.array([0.75, 0.75, 1.5]) if m.shape[-1] == 3 else np.array([0.75, 1.5])
    return 0.75 * (m + (n - m) * v) + 0.25 * (2.0 * c - hb)


_DERIVED: dict[str, tuple[tuple[str, ...], Callable[[_Getter], FloatArray]]] = {
    "neck": (("left_shoulder", "right_shoulder"), _mid("left_shoulder", "right_shoulder")),
    "pelvis": (("left_hip", "right_hip"), _mid("left_hip", "right_hip")),
    "head_bottom": (("left_shoulder", "right_shoulder", "nose", "left_ear", "right_ear", "left_eye", "right_eye"),
                    _head_bottom),
    "head_top": (("left_shoulder", "right_shoulder", "nose", "left_ear", "right_ear", "left_eye", "right_eye"),
                 _head_top),
}


def convert_joints(
    points: ArrayLike, source: Skeleton, target: Skeleton, confidence: ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """Convert joints from one skeleton to another by name, deriving joints the source lacks.

    Parameters
    ----------
    points : (..., J_source, D)
        D = 2 (px) or 3 (m, world z up). NaN = missing.
    source, target : Skeleton
    confidence : (..., J_source), optional
        Defaults to 1 where the point is finite.

    Returns
    -------
    points : (..., J_target, D)
        NaN where the joint is neither in the source nor derivable from it.
    confidence : (..., J_target)
        Copied, or the minimum over the joints a derived one is built from; 0 where missing.
    """
    pts = check_shape("points", points, ("...", len(source), None))
    if confidence is None:
        conf = np.all(np.isfinite(pts), axis=-1).astype(np.float64)
    else:
        conf = check_shape("confidence", confidence, pts.shape[:-1])

    def get(name: str) -> FloatArray:
        return pts[..., source.index(name), :]

    out = np.full(pts.shape[:-2] + (len(target), pts.shape[-1]), np.nan)
    out_conf = np.zeros(pts.shape[:-2] + (len(target),))
    for j, name in enumerate(target.joints):
        if name in source:
            out[..., j, :] = get(name)
            out_conf[..., j] = conf[..., source.index(name)]
        elif name in _DERIVED and all(n in source for n in _DERIVED[name][0]):
            needed, formula = _DERIVED[name]
            out[..., j, :] = formula(get)
            used = np.stack([conf[..., source.index(n)] for n in needed])
            least = np.min(np.where(used > 0, used, np.inf), axis=0)  # over the joints present (fallbacks)
            out_conf[..., j] = np.where(np.isfinite(least), least, 0.0)
    missing = ~np.all(np.isfinite(out), axis=-1)
    out_conf[missing] = 0.0
    return out, out_conf
