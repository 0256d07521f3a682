"""What the editor draws: SVG overlays of the projected body over a frame, and the fixed side/top views.

Pure functions from arrays to SVG text (no UI imports), so they are tested without a browser. Coordinates are
display pixels: image pixels times the display ``scale``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..body.model import JOINTS, PARENTS
from ..conventions import FloatArray
from ..edit.pose import HANDLES, JOINT_CLASS, JointClass

#: Handle colours by joint class (fixed-based joints have no handle).
CLASS_COLOURS = {JointClass.FIRST_LEVEL: "#ff9800", JointClass.SECOND_LEVEL: "#e53935",
                 JointClass.END_EFFECTOR: "#1e88e5"}
HANDLE_RADIUS_PX = 9


def _bones(P2: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
    out = [(P2[int(PARENTS[j])], P2[j]) for j in range(1, 24)]
    out.append((P2[JOINTS.index("head")], P2[24]))
    return [(a, b) for a, b in out if np.isfinite(a).all() and np.isfinite(b).all()]


def handle_radius_px(points_display_px: FloatArray) -> float:
    """Handle radius (display px) for a body drawn this big: 2.2% of its height, 5–12 px."""
    P = np.asarray(points_display_px, float)
    P = P[np.isfinite(P).all(-1)]
    if not len(P):
        return float(HANDLE_RADIUS_PX)
    return float(np.clip(0.022 * np.ptp(P[:, 1]), 5.0, 12.0))


def overlay_svg(points_px: FloatArray, cloud_px: FloatArray | None, scale: float, selected: int | None = None,
                box_px: FloatArray | None = None, handles: bool = True, colour: str = "#00e676",
                offset: tuple[float, float] = (0.0, 0.0), others: Sequence[tuple[int, FloatArray]] = (),
                handle_r: float | None = None, ids: bool = True) -> str:
    """The projected body: a point cloud, bones, the 15 handles (ids ``h-<joint name>``), the camera box.

    ``points_px`` (25, 2) body points, ``cloud_px`` (M, 2) surface samples, both in image pixels; the display
    shows image pixel p at ``(p - offset) * scale``. ``others``: (person id, (25, 2) image px) of the people not
    edited, drawn dimmed under the edited one (groups ``other-<id>``; ``ids=False``: no element ids, for a second
    drawing on the same page). ``handle_r``: the handles' radius in display px (default: :func:`handle_radius_px`).
    """
    o = np.asarray(offset, float)
    P = (np.asarray(points_px, float) - o) * scale
    parts = []
    for pid, Q in others:
        Qd = (np.asarray(Q, float) - o) * scale
        gid = f' id="other-{pid}"' if ids else ""
        parts.append(f'<g{gid} stroke="#cfd8dc" stroke-opacity="0.55" stroke-width="3" '
                     'stroke-linecap="round">' + "".join(
                         f'<line x1="{a[0]:.1f}" y1="{a[1]:.1f}" x2="{b[0]:.1f}" y2="{b[1]:.1f}"/>'
                         for a, b in _bones(Qd)) + "</g>")
    if cloud_px is not None:
        C = (np.asarray(cloud_px, float) - o) * scale
        C = C[np.isfinite(C).all(-1)]
        # one path of zero-length round-capped segments: dots, but a single element for the browser to redraw
        parts.append('<path stroke="#b3e5fc" stroke-opacity="0.6" stroke-width="4" stroke-linecap="round" d="'
                     + "".join(f"M{x:.1f} {y:.1f}h0" for x, y in C) + '"/>')
    parts.append(f'<g stroke="{colour}" stroke-width="2.5" stroke-linecap="round">' + "".join(
        f'<line x1="{a[0]:.1f}" y1="{a[1]:.1f}" x2="{b[0]:.1f}" y2="{b[1]:.1f}"/>' for a, b in _bones(P)) + "</g>")
    if box_px is not None:
        x0, y0, x1, y1 = (np.asarray(box_px, float).reshape(2, 2) - o).ravel() * scale
        parts.append(f'<rect id="camera-box" x="{x0:.1f}" y="{y0:.1f}" width="{x1 - x0:.1f}" height="{y1 - y0:.1f}" '
                     'fill="none" stroke="#ffeb3b" stroke-width="2" stroke-dasharray="6 4"/>')
        parts.append("".join(f'<rect x="{x - 5:.1f}" y="{y - 5:.1f}" width="10" height="10" fill="#ffeb3b"/>'
                             for x, y in ((x0, y0), (x1, y0), (x0, y1), (x1, y1))))
    if handles:
        r = handle_radius_px(P) if handle_r is None else handle_r
        for j in HANDLES:
            x, y = P[j]
            if not (np.isfinite(x) and np.isfinite(y)):
                continue
            ring = ' stroke="white" stroke-width="3"' if j == selected else ' stroke="black" stroke-width="1"'
            parts.append(f'<circle id="h-{JOINTS[j]}" cx="{x:.1f}" cy="{y:.1f}" r="{r:.1f}" '
                         f'fill="{CLASS_COLOURS[JOINT_CLASS[j]]}"{ring}><title>{JOINTS[j]}</title></circle>')
    return "".join(parts)


def nearest_handle(points_px: FloatArray, x_px: float, y_px: float, max_px: float) -> int | None:
    """The handle joint whose projection (image px, points (25, 2)) is nearest (x, y), within ``max_px``."""
    P = np.asarray(points_px, float)[list(HANDLES)]
    d = np.linalg.norm(P - [x_px, y_px], axis=-1)
    if not np.isfinite(d).any():
        return None
    k = int(np.nanargmin(d))
    return HANDLES[k] if d[k] <= max_px else None


def box_corner(box_px: FloatArray, x_px: float, y_px: float, max_px: float) -> str | None:
    """``tl``/``tr``/``bl``/``br`` when (x, y) is within ``max_px`` of that corner of the box, else None."""
    x0, y0, x1, y1 = np.asarray(box_px, float)
    for name, (cx, cy) in {"tl": (x0, y0), "tr": (x1, y0), "bl": (x0, y1), "br": (x1, y1)}.items():
        if np.hypot(x_px - cx, y_px - cy) <= max_px:
            return name
    return None


def ortho_uv(positions: FloatArray, axes: tuple[int, int], size_px: int = 220, flip: tuple[bool, bool]
             = (False, False), extent_m: float = 2.2) -> FloatArray:
    """(25, 2) px of the body points in a fixed orthographic view about the pelvis (:func:`ortho_view_svg`)."""
    P = np.asarray(positions, float)
    c = P[0]
    s = size_px / extent_m
    return np.stack([(P[:, axes[0]] - c[axes[0]]) * (-1 if flip[0] else 1),
                     (P[:, axes[1]] - c[axes[1]]) * (-1 if flip[1] else 1)], axis=-1) * s + size_px / 2


def ortho_coordinate(positions: FloatArray, axis: int, value_px: float, size_px: int = 220, flip: bool = False,
                     extent_m: float = 2.2) -> float:
    """The body-frame coordinate (m) along ``axis`` of a pixel coordinate of :func:`ortho_uv`'s view."""
    c = float(np.asarray(positions, float)[0, axis])
    return c + (value_px - size_px / 2) / (size_px / extent_m) * (-1 if flip else 1)


def ortho_view_svg(positions: FloatArray, axes: tuple[int, int], size_px: int = 220, flip: tuple[bool, bool]
                   = (False, False), extent_m: float = 2.2, title: str = "", selected: int | None = None) -> str:
    """A fixed orthographic view of the body points (25, 3) about the pelvis, as a standalone SVG.

    ``axes``: the (horizontal, vertical) axes of the body's frame; ``extent_m`` metres across.
    """
    uv = ortho_uv(positions, axes, size_px, flip, extent_m)
    lines = "".join(f'<line x1="{a[0]:.1f}" y1="{a[1]:.1f}" x2="{b[0]:.1f}" y2="{b[1]:.1f}"/>'
                    for a, b in _bones(uv))
    dots = "".join(f'<circle cx="{uv[j, 0]:.1f}" cy="{uv[j, 1]:.1f}" r="{6 if j == selected else 3}"'
                   + (' fill="#ff7043"' if j == selected else "") + "/>" for j in HANDLES)
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{size_px}" height="{size_px}" '
            f'style="background:#263238"><text x="6" y="16" fill="#eceff1" font-size="12">{title}</text>'
            f'<g stroke="#80cbc4" stroke-width="2">{lines}</g><g fill="#ffcc80">{dots}</g></svg>')


@dataclass(frozen=True)
class ViewWindow:
    """The part of an image a view shows.

    Image px ``(x0, y0)`` at its top left, ``scale`` display px per image px, ``width`` x ``height`` display px.
    Zoom and pan keep the image point under the cursor where it was.
    """

    x0: float
    y0: float
    scale: float
    width: int
    height: int

    @classmethod
    def whole(cls, image_size: tuple[int, int], scale: float) -> ViewWindow:
        """The whole image at ``scale``."""
        w, h = image_size
        return cls(0.0, 0.0, scale, round(w * scale), round(h * scale))

    def to_image(self, u: float, v: float) -> tuple[float, float]:
        """Image px of display px (u, v)."""
        return self.x0 + u / self.scale, self.y0 + v / self.scale

    def clamped(self, image_size: tuple[int, int]) -> ViewWindow:
        """Kept inside the image (centred along an axis where the view is larger than the image)."""
        w, h = image_size
        span_x, span_y = self.width / self.scale, self.height / self.scale
        x0 = (w - span_x) / 2 if span_x >= w else float(np.clip(self.x0, 0, w - span_x))
        y0 = (h - span_y) / 2 if span_y >= h else float(np.clip(self.y0, 0, h - span_y))
        return replace(self, x0=x0, y0=y0)

    def zoomed(self, u: float, v: float, factor: float, image_size: tuple[int, int], min_scale: float,
               max_scale: float) -> ViewWindow:
        """Zoom by ``factor`` about display px (u, v) (the image point there stays there unless clamped)."""
        s = float(np.clip(self.scale * factor, min_scale, max_scale))
        x, y = self.to_image(u, v)
        return replace(self, x0=x - u / s, y0=y - v / s, scale=s).clamped(image_size)

    def panned(self, du: float, dv: float, image_size: tuple[int, int]) -> ViewWindow:
        """The image moved by (du, dv) display px (a drag on the background)."""
        return replace(self, x0=self.x0 - du / self.scale, y0=self.y0 - dv / self.scale).clamped(image_size)

    def around(self, box_px: FloatArray, image_size: tuple[int, int], min_scale: float, max_scale: float,
               margin: float = 0.25) -> ViewWindow:
        """Centred on an image-px box (x0, y0, x1, y1) with ``margin`` of its size around it (iPose's crop)."""
        x0, y0, x1, y1 = (float(v) for v in box_px)
        bw, bh = (x1 - x0) * (1 + 2 * margin), (y1 - y0) * (1 + 2 * margin)
        if not (np.isfinite([bw, bh]).all() and bw > 0 and bh > 0):
            return self
        s = float(np.clip(min(self.width / bw, self.height / bh), min_scale, max_scale))
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        return replace(self, x0=cx - self.width / s / 2, y0=cy - self.height / s / 2, scale=s).clamped(image_size)
