"""Debug pictures of simulated scenes.

Per camera, the true skeletons with each joint's visibility marked and the simulated detections on top; and one
sheet with every camera of a time-freeze.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from ..camera import Camera
from ..conventions import FloatArray
from ..sim.occlusion import Visibility
from ..skeleton import Skeleton
from .overlay import _pt, track_colour

_OCCLUDED = (230, 30, 30)
_SELF = (255, 160, 0)


def render_simulated_view(camera: Camera, skeleton: Skeleton, pixels: FloatArray, visibility: NDArray[np.int8],
                          det_keypoints: FloatArray | None = None, det_person: NDArray[np.int64] | None = None,
                          label: str | None = None) -> NDArray[np.uint8]:
    """One camera's picture (image-sized, RGB).

    Parameters
    ----------
    pixels : (P, J, 2) px true projections; visibility : (P, J) ``Visibility`` codes
    det_keypoints : (D, J, 2) px, optional simulated detections; det_person : (D,) their true person (-1: false
        positive, drawn white)

    Legend: filled dot = visible, red cross = hidden by another person, orange ring = hidden by the person's own
    body; detections are small squares in the person's colour.
    """
    w, h = camera.image_size
    img = np.full((h, w, 3), 40, np.uint8)
    s = max(w, h) / 1000.0
    thick, r = max(1, round(2 * s)), max(3, round(6 * s))
    for p, (kp, vis) in enumerate(zip(pixels, visibility, strict=True)):
        colour = track_colour(p)
        drawn = np.isfinite(kp).all(-1) & (vis != Visibility.BEHIND)
        for a, b in skeleton.bone_indices:
            if drawn[a] and drawn[b]:
                cv2.line(img, _pt(kp[a]), _pt(kp[b]), colour, thick, cv2.LINE_AA)
        for j in np.nonzero(drawn)[0]:
            if vis[j] == Visibility.VISIBLE:
                cv2.circle(img, _pt(kp[j]), r, colour, -1, cv2.LINE_AA)
            elif vis[j] == Visibility.OCCLUDED:
                x, y = _pt(kp[j])
                cv2.line(img, (x - r, y - r), (x + r, y + r), _OCCLUDED, thick + 1, cv2.LINE_AA)
                cv2.line(img, (x - r, y + r), (x + r, y - r), _OCCLUDED, thick + 1, cv2.LINE_AA)
            elif vis[j] == Visibility.SELF_OCCLUDED:
                cv2.circle(img, _pt(kp[j]), r, _SELF, thick, cv2.LINE_AA)
    if det_keypoints is not None and det_person is not None:
        for kp, who in zip(det_keypoints, det_person, strict=True):
            colour = (255, 255, 255) if who < 0 else track_colour(int(who))
            for j in np.nonzero(np.isfinite(kp).all(-1))[0]:
                x, y = _pt(kp[j])
                cv2.rectangle(img, (x - r // 2, y - r // 2), (x + r // 2, y + r // 2), colour, 1)
    if label:
        cv2.putText(img, label, (10, int(30 * s) + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.9 * s, (255, 255, 255), thick,
                    cv2.LINE_AA)
    return img


def contact_sheet(images: list[NDArray[np.uint8]], columns: int = 6, tile_width: int = 320) -> NDArray[np.uint8]:
    """Images tiled in a grid, each resized to ``tile_width`` wide (RGB)."""
    tiles = [cv2.resize(im, (tile_width, round(im.shape[0] * tile_width / im.shape[1])), interpolation=cv2.INTER_AREA)
             for im in images]
    th = max(t.shape[0] for t in tiles)
    rows = -(-len(tiles) // columns)
    sheet = np.zeros((rows * th, columns * tile_width, 3), np.uint8)
    for i, t in enumerate(tiles):
        y, x = (i // columns) * th, (i % columns) * tile_width
        sheet[y:y + t.shape[0], x:x + tile_width] = t
    return sheet
