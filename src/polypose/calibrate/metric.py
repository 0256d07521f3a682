"""Metric scale and a world frame for a self-calibrated rig (step 4 of :mod:`polypose.calibrate.from_people`).

The ankle-knee-hip-shoulder-eye chain is 0.897 of the stature (Drillis-Contini proportions: shank 0.246, thigh
0.245, hip-shoulder 0.288, shoulder-eye 0.118), the plane of the ankles is the floor (z up), the origin at the
people's centre. A segment seen too rarely is left out and the scale taken from the others' share of the stature
(OpenPose's hips on Shelf 450-599 never reach confidence 0.8: with the whole chain required the rig stayed in the
bundle's units, 2.7x off, with the status OK).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from ..camera import Rig
from ..conventions import FloatArray
from ..detections import Detections2D

CHAIN = (("ankle", "knee"), ("knee", "hip"), ("hip", "shoulder"), ("shoulder", "eye"))  # each side's
#: Each segment of :data:`CHAIN` as a fraction of the stature (Drillis-Contini); together 0.897.
SEGMENT_FRACTION_OF_STATURE = (0.246, 0.245, 0.288, 0.118)
CHAIN_FRACTION_OF_STATURE = sum(SEGMENT_FRACTION_OF_STATURE)
#: A segment counts towards the scale when seen at least this often (frames x people x sides).
MIN_SEGMENT_SAMPLES = 10


def metric_world(rig: Rig, X: FloatArray, keys: NDArray[np.int64], dets: Detections2D, height_m: float
                  ) -> tuple[Rig, float]:
    """Scale from the stature prior; z up from the ankles' plane; origin at the people's centre on the floor.

    The scale is ``height_m`` times the share of the stature of the chain's segments seen at least
    :data:`MIN_SEGMENT_SAMPLES` times, over the sum of their median lengths; NaN (and the rig keeps the
    reconstruction's units, the first pair's baseline) when no segment is seen that often.

    Without three ankles seen, up is the cameras' mean image up (they are usually held level) and the origin the
    people's centre.
    """
    J = len(dets.skeleton)
    pts = np.full((keys.max() + 1 if len(keys) else 0, 3), np.nan)
    pts[keys] = X
    people = pts[: (len(pts) // J) * J].reshape(-1, J, 3)  # (frame x person, J, 3)
    # each segment's median over the frames it is seen in, left and right sides pooled (all four segments in one
    # frame, person and side can be rare: Shelf frames 300-349 at confidence 0.8 never have them)
    def lengths(a: str, b: str) -> FloatArray:
        index = dets.skeleton.index
        return np.concatenate([np.linalg.norm(people[:, index(f"{side}_{a}")] - people[:, index(f"{side}_{b}")],
                                              axis=-1) for side in ("left", "right")])

    seen = [seg[np.isfinite(seg)] for seg in (lengths(a, b) for a, b in CHAIN)]
    used = [i for i, seg in enumerate(seen) if len(seg) >= MIN_SEGMENT_SAMPLES]
    chain = sum(float(np.median(seen[i])) for i in used)
    share = sum(SEGMENT_FRACTION_OF_STATURE[i] for i in used)
    scale = height_m * share / chain if used and chain > 0 else float("nan")
    ankles = people[:, [dets.skeleton.index("left_ankle"), dets.skeleton.index("right_ankle")]].reshape(-1, 3)
    ankles = ankles[np.isfinite(ankles).all(-1)]
    body = people.reshape(-1, 3)
    body = body[np.isfinite(body).all(-1)]  # the people's joints lie above the ankles' plane on average
    if len(ankles) >= 3:
        centre = ankles.mean(0)
        _, _, vt = np.linalg.svd(ankles - centre)
        up = vt[2] if (body.mean(0) - centre) @ vt[2] > 0 else -vt[2]
    else:  # no floor seen: up is the cameras' mean up (image -y), the origin the people's (or the rig's) centre
        up = np.mean([cam.R_cam_from_world.T @ [0.0, -1.0, 0.0] for cam in rig], axis=0)
        up /= np.linalg.norm(up)
        centre = body.mean(0) if len(body) else np.mean([cam.center_world for cam in rig], axis=0)
    x_axis = np.cross([0.0, 1.0, 0.0], up) if abs(up[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], up)
    x_axis /= np.linalg.norm(x_axis)
    R_w_from_o = np.stack([x_axis, np.cross(up, x_axis), up])  # rows: world axes in the old frame
    cams = []
    for cam in rig:
        # X_old = R_w_from_oᵀ X_w / scale + centre  →  x_cam = R (R_w_from_oᵀ X_w / scale + centre) + t
        R = cam.R_cam_from_world @ R_w_from_o.T
        t = (scale if np.isfinite(scale) else 1.0) * (cam.R_cam_from_world @ centre + cam.t_cam_from_world)
        cams.append(replace(cam, R_cam_from_world=R, t_cam_from_world=t))
    return Rig(tuple(cams)), scale
