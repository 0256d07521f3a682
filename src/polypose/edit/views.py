"""What the editor needs of a camera: project, the viewing ray of a pixel, and depth along the view.

Two kinds, behind one small interface (:class:`View`):

- :class:`WeakView` — iPose's weak-perspective camera (``polypose.camera.WeakPerspectiveCamera``) over a model
  space whose x and y are the image's (x right, y down) and z the depth away from the camera. Rays are parallel
  to z.
- :class:`PinholeView` — a calibrated camera of a rig (``polypose.camera.Camera``, distortion included), over the
  world frame: for multi-view sessions, an edit made in one camera is the same 3D change in all of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..camera import Camera, WeakPerspectiveCamera
from ..conventions import FloatArray


class View(Protocol):
    """A camera as the pose solvers use it."""

    def project(self, X: FloatArray) -> FloatArray:
        """Pixels (..., 2) of points (..., 3)."""
        ...

    def ray(self, px: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Origin (3,) and unit direction (3,) of the line of points projecting to ``px`` (2,)."""
        ...

    def depth(self, X: FloatArray) -> FloatArray:
        """(...) distance of points (..., 3) along the viewing direction (larger = farther)."""
        ...

    def view_direction(self, X: FloatArray) -> FloatArray:
        """(3,) unit direction from the camera towards point X (3,)."""
        ...


@dataclass(frozen=True)
class WeakView:
    """Weak perspective: ``x = ((X + t_x) s_x + 1) w / 2``, ``y = ((Y + t_y) s_y + 1) w / 2``; z is depth."""

    camera: WeakPerspectiveCamera

    def project(self, X: FloatArray) -> FloatArray:
        """Pixels (..., 2) of points (..., 3)."""
        return self.camera.project(X)

    def ray(self, px: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The line x, y = unproject(px), along z."""
        xy = self.camera.unproject_xy(np.asarray(px, float))
        return np.array([xy[0], xy[1], 0.0]), np.array([0.0, 0.0, 1.0])

    def depth(self, X: FloatArray) -> FloatArray:
        """Model z."""
        return np.asarray(X, float)[..., 2]

    def view_direction(self, X: FloatArray) -> FloatArray:
        """+z everywhere."""
        return np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class PinholeView:
    """A calibrated camera over the world frame."""

    camera: Camera

    def project(self, X: FloatArray) -> FloatArray:
        """Pixels (..., 2) of points (..., 3)."""
        return self.camera.project(X)

    def ray(self, px: FloatArray) -> tuple[FloatArray, FloatArray]:
        """From the camera centre through the (distorted) pixel."""
        return self.camera.center_world, self.camera.rays_world(np.asarray(px, float))

    def depth(self, X: FloatArray) -> FloatArray:
        """Camera-frame z."""
        return self.camera.world_to_cam(X)[..., 2]

    def view_direction(self, X: FloatArray) -> FloatArray:
        """From the camera centre towards X."""
        d = np.asarray(X, float) - self.camera.center_world
        return d / np.linalg.norm(d)
