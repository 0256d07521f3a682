"""``Reconstruction``: every person's 3D joints over time, with how each joint was obtained."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .camera import Rig
from .conventions import FloatArray, check_shape
from .skeleton import Skeleton


class JointStatus(IntEnum):
    """How a joint's 3D position came about."""

    MISSING = 0
    TRIANGULATED = 1
    INTERPOLATED = 2  # filled over a short gap; never measured in that frame
    ESTIMATED = 3  # placed by a body model (a monocular estimate, an edit), not triangulated in that frame


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """3D people over time.

    Attributes
    ----------
    skeleton : Skeleton
    frames : (T,) int
        Frame numbers (of the input videos / detections).
    fps : float
    person_ids : (P,) int
        Track id of each person slot, stable over the sequence.
    points_3d : (T, P, J, 3) m, world z up; NaN where missing
    confidence : (T, P, J) in [0, 1]
        Mean 2D confidence of the observations used (interpolated joints: the lower of their neighbours').
    status : (T, P, J) int8
        ``JointStatus``.
    reproj_error_px : (T, P, J)
        Mean reprojection error over the views used (NaN unless triangulated).
    n_views : (T, P, J) int
        Views a joint was triangulated from (0 unless triangulated).
    rig : Rig or None
        The cameras (given or calibrated).
    provenance : dict
        Inputs, options and version that produced it (JSON-serialisable).
    """

    skeleton: Skeleton
    frames: NDArray[np.int64]
    fps: float
    person_ids: NDArray[np.int64]
    points_3d: FloatArray
    confidence: FloatArray
    status: NDArray[np.int8]
    reproj_error_px: FloatArray
    n_views: NDArray[np.int32]
    rig: Rig | None = None
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        T, P, J = len(self.frames), len(self.person_ids), len(self.skeleton)
        check_shape("points_3d", self.points_3d, (T, P, J, 3))
        for name in ("confidence", "status", "reproj_error_px", "n_views"):
            if np.shape(getattr(self, name)) != (T, P, J):
                raise ValueError(f"{name}: expected shape {(T, P, J)}, got {np.shape(getattr(self, name))}")

    def summary(self) -> str:
        """One line: the people and frames (stills: the people in each) and the median reprojection error.

        The median is over the triangulated joints.
        """
        tri = self.status == JointStatus.TRIANGULATED
        med = float(np.nanmedian(self.reproj_error_px[tri])) if tri.any() else float("nan")
        if self.provenance.get("stills"):
            T = len(self.frames)
            counts = ", ".join(str(int(n)) for n in self.present.sum(axis=1)[:20]) + (", ..." if T > 20 else "")
            return f"{T} still{'s' if T != 1 else ''}, people in each: {counts}; median reprojection {med:.1f} px"
        each = ", ".join(f"#{tid}: {int(self.present[:, p].sum())}" for p, tid in enumerate(self.person_ids))
        return (f"{len(self.person_ids)} people over {len(self.frames)} frames (frames per person {each}); "
                f"median reprojection {med:.1f} px")

    @property
    def present(self) -> NDArray[np.bool_]:
        """(T, P) person has at least one triangulated (or, edited / monocular, estimated) joint in the frame."""
        return np.asarray(np.isin(self.status, (JointStatus.TRIANGULATED, JointStatus.ESTIMATED)).any(-1))

    def person(self, person_id: int) -> int:
        """Slot of a person id."""
        hits = np.nonzero(self.person_ids == person_id)[0]
        if not len(hits):
            raise KeyError(f"no person {person_id}; ids are {self.person_ids.tolist()}")
        return int(hits[0])

    def select_people(self, person_ids: list[int]) -> Reconstruction:
        """The same reconstruction with only these people (in this order)."""
        slots = [self.person(p) for p in person_ids]
        return Reconstruction(self.skeleton, self.frames, self.fps, self.person_ids[slots], self.points_3d[:, slots],
                              self.confidence[:, slots], self.status[:, slots], self.reproj_error_px[:, slots],
                              self.n_views[:, slots], self.rig, dict(self.provenance))
