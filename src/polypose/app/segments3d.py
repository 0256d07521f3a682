"""A 3D view object for NiceGUI's scene: many line segments in one three.js object, replaced in one message.

The editor's 3D view redraws every time the frame or the pose changes; made of one ``scene.line`` per bone it
cleared and re-created ~50 objects per step (each an element on the server and a mesh in the browser), the
largest part of a frame step's cost. ``Segments`` holds all bones of a colour at once.
"""

from __future__ import annotations

import numpy as np
from nicegui.elements.scene.scene_object3d import Object3D


class Segments(Object3D, component="segments3d.js"):
    """Line segments (pairs of 3D points) in one object; ``set_segments`` replaces them all."""

    def __init__(self, pairs: np.ndarray | None = None) -> None:
        super().__init__(_flat(pairs))

    def set_segments(self, pairs: np.ndarray | None) -> None:
        """Replace the segments: ``pairs`` (S, 2, 3) start and end points; rows with a NaN are left out."""
        flat = _flat(pairs)
        if flat != self.args[0]:
            self.args[0] = flat
            self.run_method("set_segments", flat)


def _flat(pairs: np.ndarray | None) -> list[float]:
    if pairs is None or len(pairs) == 0:
        return []
    P = np.asarray(pairs, dtype=float).reshape(-1, 2, 3)
    P = P[np.isfinite(P).all(axis=(1, 2))]
    return [round(float(v), 4) for v in P.reshape(-1)]
