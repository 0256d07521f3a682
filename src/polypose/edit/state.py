"""What an editing session edits: one person's body over the frames, and the camera(s) it is seen through.

Monocular (a single video): the body lives in a camera-aligned model frame (x right, y down, z away from the
camera, metres, pelvis at the origin) and every frame has its own weak-perspective camera ``(t_x, t_y, s_x, s_y)``
(iPose §3). Multi-view: the body lives in the rig's world frame (z up) with its root position per frame, and every
camera of the rig projects it (``views``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ..body.fit import skeleton_from_body
from ..body.model import BodyModel, Shape, forward_kinematics
from ..camera import Rig, WeakPerspectiveCamera
from ..conventions import FloatArray
from ..reconstruction import JointStatus, Reconstruction
from ..skeleton import SHELF14, Skeleton
from .pose import Pose
from .views import PinholeView, View, WeakView


@dataclass(frozen=True, eq=False)
class BodyTrack:
    """One person's editable body.

    Attributes
    ----------
    shape : Shape
        The semantic body parameters (bone lengths, shared by all frames).
    local : (T, 24, 3, 3) local joint rotations (the root's relative to the model / world frame)
    root : (T, 3) m pelvis position
    frames : (T,) int frame numbers of the video(s)
    weak : (T, 4) or None
        Monocular: per frame weak-perspective ``t_x, t_y, s_x, s_y``.
    image_size : (w, h) px of the monocular video
    rig : Rig or None
        Multi-view: the calibrated cameras (the body is in their world frame).
    fps : float
    """

    shape: Shape
    local: FloatArray
    root: FloatArray
    frames: NDArray[np.int64]
    weak: FloatArray | None = None
    image_size: tuple[int, int] = (0, 0)
    rig: Rig | None = None
    fps: float = 30.0

    def __post_init__(self) -> None:
        T = len(self.frames)
        if np.shape(self.local) != (T, 24, 3, 3) or np.shape(self.root) != (T, 3):
            raise ValueError(f"BodyTrack: expected local (T, 24, 3, 3) and root (T, 3) with T = {T}, got "
                             f"{np.shape(self.local)} and {np.shape(self.root)}")
        if (self.weak is None) == (self.rig is None):
            raise ValueError("BodyTrack: give exactly one of weak (monocular) or rig (multi-view)")
        if self.weak is not None and np.shape(self.weak) != (T, 4):
            raise ValueError(f"BodyTrack: weak must be (T, 4) = ({T}, 4), got {np.shape(self.weak)}")

    @property
    def model(self) -> BodyModel:
        """The body of ``shape``."""
        return BodyModel.from_shape(self.shape)

    @property
    def n_frames(self) -> int:
        """T."""
        return len(self.frames)

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The rig's camera names, or ``("video",)``."""
        return tuple(self.rig.names) if self.rig is not None else ("video",)

    def pose(self, t: int) -> Pose:
        """Frame index t's pose."""
        return Pose(self.local[t].copy(), self.root[t].copy())

    def weak_camera(self, t: int) -> WeakPerspectiveCamera:
        """Frame index t's weak-perspective camera (monocular tracks)."""
        if self.weak is None:
            raise ValueError("a multi-view body track has no weak-perspective camera")
        tx, ty, sx, sy = (float(v) for v in self.weak[t])
        return WeakPerspectiveCamera((tx, ty), (sx, sy), self.image_size[0])

    def view(self, t: int, camera: str | int | None = None) -> View:
        """The view of frame index t through ``camera`` (multi-view: a rig camera, default the first)."""
        if self.rig is None:
            return WeakView(self.weak_camera(t))
        return PinholeView(self.rig[camera if camera is not None else 0])

    def positions(self) -> FloatArray:
        """(T, 25, 3) m body points of every frame (24 joints + head top)."""
        return forward_kinematics(self.model, self.local, self.root)[0]

    def to_reconstruction(self, skeleton: Skeleton = SHELF14) -> Reconstruction:
        """The edited body as a Reconstruction (one person, id 0; every joint ``ESTIMATED``: placed by the body model).

        ``skeleton``: default SHELF14, every joint of which is a body point. Monocular tracks are in the
        camera-aligned model frame (x right, y down, z away, pelvis at the origin; ``provenance['frame']`` says so);
        multi-view tracks in the rig's world frame.
        """
        pts = skeleton_from_body(self.positions(), skeleton)[:, None]  # (T, 1, J, 3)
        T, J = pts.shape[0], pts.shape[2]
        ok = np.isfinite(pts).all(-1)
        frame = "world (z up)" if self.rig is not None else "camera-aligned model frame (x right, y down, z away)"
        return Reconstruction(skeleton, self.frames.astype(np.int64), self.fps, np.array([0], np.int64), pts,
                              ok.astype(float), np.where(ok, JointStatus.ESTIMATED, JointStatus.MISSING).astype(
                                  np.int8), np.full((T, 1, J), np.nan), np.zeros((T, 1, J), np.int32), self.rig,
                              {"edited": True, "frame": frame, "shape": asdict(self.shape)})

    def with_frames(self, idx: NDArray[np.intp], local: FloatArray, root: FloatArray, weak: FloatArray | None
                    ) -> BodyTrack:
        """A copy with frame indices ``idx`` replaced."""
        L, Rt = self.local.copy(), self.root.copy()
        L[idx], Rt[idx] = local, root
        W = None
        if self.weak is not None:
            W = self.weak.copy()
            if weak is not None:
                W[idx] = weak
        return replace(self, local=L, root=Rt, weak=W)
