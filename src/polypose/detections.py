"""The hand-off between detection and matching: ``Detections2D``, every camera's people per frame."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .conventions import FloatArray, check_shape
from .skeleton import Skeleton


@dataclass(frozen=True, eq=False)
class Detections2D:
    """Per camera, per frame, per person 2D keypoints, padded to the most people seen in one image.

    Attributes
    ----------
    skeleton : Skeleton
    camera_names : tuple of str
        C names, matching the rig's.
    frames : (T,) int
        Frame numbers.
    keypoints : (C, T, P, J, 2) px
        NaN where missing or where slot p is padding.
    confidence : (C, T, P, J)
        In [0, 1]; 0 where missing.
    track_id : (C, T, P) int
        Per-camera track or person id, -1 when unknown or padding.
    appearance : (C, T, P, parts, bins) or None
        Optional appearance descriptors (``polypose.match.appearance``), NaN where not seen.
    """

    skeleton: Skeleton
    camera_names: tuple[str, ...]
    frames: NDArray[np.int64]
    keypoints: FloatArray
    confidence: FloatArray
    track_id: NDArray[np.int64]
    appearance: FloatArray | None = None

    def __post_init__(self) -> None:
        C, T = len(self.camera_names), len(self.frames)
        kp = check_shape("keypoints", self.keypoints, (C, T, None, len(self.skeleton), 2))
        check_shape("confidence", self.confidence, kp.shape[:-1])
        if np.shape(self.track_id) != kp.shape[:3]:
            raise ValueError(f"track_id: expected shape {kp.shape[:3]}, got {np.shape(self.track_id)}")
        if self.appearance is not None and np.shape(self.appearance)[:3] != kp.shape[:3]:
            raise ValueError(f"appearance: expected leading shape {kp.shape[:3]}, got {np.shape(self.appearance)}")

    @property
    def n_people(self) -> NDArray[np.int64]:
        """(C, T) number of non-empty person slots."""
        return np.asarray((self.confidence > 0).any(axis=-1).sum(axis=-1), dtype=np.int64)

    def chunks(self, size: int) -> Iterator[Detections2D]:
        """Consecutive views of at most ``size`` frames each (the interface ``OpenPoseStream`` shares)."""
        for s in range(0, len(self.frames), max(size, 1)):
            yield self.select_frames(slice(s, s + size))

    def select_frames(self, which: slice | NDArray[np.bool_] | NDArray[np.int64]) -> Detections2D:
        """The same detections on some frames only (a slice, a (T,) mask or frame positions)."""
        return Detections2D(self.skeleton, self.camera_names, self.frames[which], self.keypoints[:, which],
                            self.confidence[:, which], self.track_id[:, which],
                            None if self.appearance is None else self.appearance[:, which])

    def camera_index(self, name: str) -> int:
        """Position of a camera by name."""
        if name not in self.camera_names:
            raise KeyError(f"no camera {name!r} in the detections; they have {list(self.camera_names)}")
        return self.camera_names.index(name)


def stack_people(per_image: Sequence[Sequence[tuple[FloatArray, FloatArray, int]]], n_joints: int
                 ) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
    """Pad a list (over images) of lists of (keypoints (J, 2), confidence (J,), id) to arrays (N, P, ...)."""
    P = max((len(people) for people in per_image), default=0)
    kp = np.full((len(per_image), P, n_joints, 2), np.nan)
    conf = np.zeros((len(per_image), P, n_joints))
    ids = np.full((len(per_image), P), -1, dtype=np.int64)
    for i, people in enumerate(per_image):
        for p, (k, c, pid) in enumerate(people):
            kp[i, p], conf[i, p], ids[i, p] = k, c, pid
    return kp, conf, ids
