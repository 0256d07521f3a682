"""CMU Panoptic: dome calibration and ``hdPose3d_stage1_coco19`` ground truth, in polypose's z-up metres."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..conventions import PANOPTIC_TO_ZUP, FloatArray
from ..errors import FileFormatError, MissingInputError


@dataclass(frozen=True)
class PanopticPoses:
    """Ground-truth 3D poses.

    Attributes
    ----------
    frames : (T,) int
        HD frame numbers from the file names.
    person_ids : (P,) int
        Panoptic body ids; slot p of every frame holds the body with person_ids[p].
    points_3d : (T, P, 19, 3) m
        PANOPTIC19 joints, world z up; NaN where missing (conf < 0) or the body is absent.
    confidence : (T, P, 19)
    """

    frames: np.ndarray
    person_ids: np.ndarray
    points_3d: FloatArray
    confidence: FloatArray


def read_panoptic_poses(folder: str | Path) -> PanopticPoses:
    """Read every ``body3DScene_*.json`` of a folder (cm, y down) into z-up metres."""
    folder = Path(folder)
    files = sorted(folder.glob("body3DScene_*.json"))
    if not files:
        raise MissingInputError("no body3DScene_*.json files", folder, "point to an hdPose3d_stage1_coco19 folder")
    frames, bodies = [], []
    for f in files:
        try:
            data = json.loads(f.read_text())
            bodies.append({int(b["id"]): np.asarray(b["joints19"], float).reshape(19, 4) for b in data["bodies"]})
        except (KeyError, ValueError) as exc:
            raise FileFormatError(f"not a Panoptic body3DScene file ({exc})", f, "re-download it") from exc
        frames.append(int(f.stem.split("_")[-1]))
    ids = sorted({i for b in bodies for i in b})
    pts = np.full((len(files), len(ids), 19, 3), np.nan)
    conf = np.zeros((len(files), len(ids), 19))
    for t, frame_bodies in enumerate(bodies):
        for p, pid in enumerate(ids):
            if pid in frame_bodies:
                j = frame_bodies[pid]
                ok = j[:, 3] >= 0
                pts[t, p, ok] = (j[ok, :3] / 100.0) @ PANOPTIC_TO_ZUP.T
                conf[t, p] = np.where(ok, j[:, 3], 0.0)
    return PanopticPoses(np.asarray(frames), np.asarray(ids), pts, conf)
