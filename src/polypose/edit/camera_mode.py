"""Camera mode (iPose §5.1): dragging and scaling the bounding box changes the weak-perspective camera.

With ``x = ((X + t_x) s_x + 1) w / 2`` (and y alike, with the same w):

- drag by Δx (Eq. 1): ``t'_x = t_x + (2 / w) Δx / s_x``;
- scale by moving one box edge x1 by Δx while the opposite edge x2 stays (Eq. 2): ``r = (x2 − x1') / (x2 − x1)``,
  ``s'_x = r s_x`` and ``t'_x = t_x + (1 − r)(2 x2 / w − 1) / (r s_x)`` (the paper's
  ``t_x + 1/s_x + (1 − r) x2 / (r s_x w/2) − 1 / (r s_x)``, regrouped).

Every point's new projection is then ``x2 + r (x − x2)``: the body scales about the fixed edge.
"""

from __future__ import annotations

import numpy as np

from ..camera import WeakPerspectiveCamera
from ..conventions import FloatArray


def drag_box(camera: WeakPerspectiveCamera, dx_px: float, dy_px: float) -> WeakPerspectiveCamera:
    """Eq. 1: the camera after dragging the box by (Δx, Δy) px."""
    w = camera.image_width
    tx, ty = camera.t
    sx, sy = camera.s
    return WeakPerspectiveCamera((tx + 2.0 / w * dx_px / sx, ty + 2.0 / w * dy_px / sy), (sx, sy), w)


def _scale_axis(t: float, s: float, moved: float, fixed: float, delta: float, w: int) -> tuple[float, float]:
    span = fixed - moved
    if abs(span) < 1e-9:
        raise ValueError("scale_box: the box has zero size along an axis")
    r = (fixed - (moved + delta)) / span
    if r <= 1e-6:
        raise ValueError(f"scale_box: the edge moved past the opposite one (scale factor {r:.3g})")
    return t + (1.0 - r) * (2.0 * fixed / w - 1.0) / (r * s), r * s


def scale_box(camera: WeakPerspectiveCamera, box_px: FloatArray, corner: str, dx_px: float, dy_px: float
              ) -> WeakPerspectiveCamera:
    """Eq. 2: the camera after dragging one corner of the box (x_min, y_min, x_max, y_max) by (Δx, Δy) px.

    ``corner``: two letters, ``t``/``b`` (top, bottom) then ``l``/``r`` (left, right), e.g. ``"bl"`` — the
    paper's left-bottom control point. The opposite corner stays put.
    """
    if len(corner) != 2 or corner[0] not in "tb" or corner[1] not in "lr":
        raise ValueError(f"scale_box: corner must be one of tl, tr, bl, br, got {corner!r}")
    x0, y0, x1, y1 = (float(v) for v in np.asarray(box_px, float))
    w = camera.image_width
    mx, fx = (x0, x1) if corner[1] == "l" else (x1, x0)
    my, fy = (y0, y1) if corner[0] == "t" else (y1, y0)
    tx, sx = _scale_axis(camera.t[0], camera.s[0], mx, fx, dx_px, w)
    ty, sy = _scale_axis(camera.t[1], camera.s[1], my, fy, dy_px, w)
    return WeakPerspectiveCamera((tx, ty), (sx, sy), w)


def body_box(points_px: FloatArray) -> FloatArray:
    """(4,) x_min, y_min, x_max, y_max px of projected points (N, 2) (the camera-mode widget)."""
    p = np.asarray(points_px, float)
    p = p[np.isfinite(p).all(-1)]
    return np.array([*p.min(0), *p.max(0)])
