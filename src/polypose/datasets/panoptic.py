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


PIZZA1_LETTERBOX = (512 / 1080, 52.5)
"""The pizza1 demo's JPEGs: the 1920x1080 views scaled by 512/1080 with 52.5-px (original) bars left and right."""


def pizza1_still_session(data: Path, root: Path) -> Path:
    """The ``160906_pizza1_demo`` still (5 views, one frame) laid out as a user's image session at ``root``.

    ``images/view_<i>/00000168.jpg`` (the HD frame number of the band/pizza files) and ``calibration.json`` for
    the letterboxed 960x512 images: K' = S K with S the letterbox's scale and shift (distortion acts on
    normalized coordinates, so it is unchanged). ``data`` is the shared data folder's ``panoptic/``.
    """
    import shutil
    from dataclasses import replace

    from ..io.calibration import read_calibration, write_panoptic_calibration

    folder = data / "160906_pizza1_demo"
    if not (folder / "calibration.json").is_file():
        raise MissingInputError("the pizza1 demo is not there", folder, "point at the shared data's panoptic/")
    rig = read_calibration(folder / "calibration.json", image_size=(1920, 1080))
    s, bar = PIZZA1_LETTERBOX
    S = np.array([[s, 0.0, bar * s], [0.0, s, 0.0], [0.0, 0.0, 1.0]])
    cams = []
    for v, cam in enumerate(rig):
        (root / "images" / f"view_{v}").mkdir(parents=True, exist_ok=True)
        shutil.copy(folder / "images" / f"view_{v}.jpg", root / "images" / f"view_{v}" / "00000168.jpg")
        cams.append(replace(cam, name=f"view_{v}", K=S @ cam.K, image_size=(960, 512)))
    write_panoptic_calibration(type(rig)(tuple(cams)), root / "calibration.json")
    return root
