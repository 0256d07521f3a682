"""A rerun recording (``.rrd``) of a reconstruction: the rig, the people per frame, the session's videos.

``rerun-sdk`` is optional (``pip install rerun-sdk==0.41.0``). Entities: ``world/cameras/<name>`` (a transform
from the camera to the world + a pinhole), ``world/people/<id>`` (the joints as points, the bones as line strips,
per frame on the ``frame`` timeline), ``world/cameras/<name>/video`` (the session's video, frame by frame through
video references) when the session has videos. World z up, metres.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MissingInputError
from ..reconstruction import Reconstruction
from .overlay import track_colour


def _rerun() -> Any:
    try:
        import rerun as rr
    except ImportError as exc:
        raise MissingInputError("rerun-sdk is not installed", None,
                                "pip install rerun-sdk==0.41.0 (polypose view needs it)") from exc
    return rr


def write_rerun(recon: Reconstruction, path: str | Path | None, videos: dict[str, Path] | None = None,
                spawn: bool = False) -> Path | None:
    """Log ``recon`` to ``path`` (a ``.rrd`` file) or, with ``spawn``, to a viewer; returns the file."""
    rr = _rerun()
    rec = rr.RecordingStream("polypose")
    if spawn:
        rec.spawn()
    else:
        assert path is not None
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(path))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for cam in recon.rig or []:
        base = f"world/cameras/{cam.name}"
        rec.log(base, rr.Transform3D(translation=cam.t_cam_from_world, mat3x3=cam.R_cam_from_world,
                                     relation=rr.TransformRelation.ChildFromParent), static=True)
        rec.log(base, rr.Pinhole(image_from_camera=cam.K, resolution=list(cam.image_size)), static=True)
        if videos and cam.name in videos:
            rec.log(f"{base}/video", rr.AssetVideo(path=str(videos[cam.name])), static=True)
    bones = recon.skeleton.bone_indices
    for t, frame in enumerate(recon.frames):
        rec.set_time("frame", sequence=int(frame))
        for p, pid in enumerate(recon.person_ids):
            X = recon.points_3d[t, p]
            ok = np.isfinite(X).all(-1)
            if not ok.any():
                rec.log(f"world/people/{pid}", rr.Clear(recursive=True))
                continue
            colour = track_colour(int(pid))
            rec.log(f"world/people/{pid}/joints", rr.Points3D(X[ok], radii=0.02, colors=[colour]))
            strips = [X[[a, b]] for a, b in bones if ok[a] and ok[b]]
            rec.log(f"world/people/{pid}/bones", rr.LineStrips3D(strips, radii=0.01, colors=[colour]))
        if videos:
            for name in videos:
                rec.log(f"world/cameras/{name}/video",
                        rr.VideoFrameReference(nanoseconds=round((frame - recon.frames[0]) / recon.fps * 1e9)))
    rec.flush()
    return None if spawn else Path(path) if path is not None else None
