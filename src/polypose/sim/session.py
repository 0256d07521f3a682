"""A simulated session on disk, readable by the rest of polypose.

``<out>/``::

    calibration.toml            the rig (aniposelib/Pose2Sim TOML; calibration.json in Panoptic's format when a
                                lens has k3, which TOML cannot hold)
    detections/<camera>/        OpenPose JSON per frame (the simulated detector's output)
    ground_truth/people.json    the true 3D people as a Reconstruction file (+ .npz)
    ground_truth/truth.npz      visibility (C, T, P, J) codes, pixels (C, T, P, J, 2), person (C, T, D): the true
                                person of the k-th person of each detection file (-1: a false positive)
    scene.json                  how it was made (rig, options, clips, statures, detector model)
    debug/                      a picture per camera of the middle frame and a sheet of every camera
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..camera import Rig
from ..errors import FileFormatError, MissingInputError
from ..io.atomic import atomic_write, atomic_write_bytes
from ..io.calibration import read_calibration, write_panoptic_calibration, write_toml_calibration
from ..io.detections import Detections2D, OpenPoseStream, write_openpose_folder
from ..io.reconstruction import read_reconstruction, write_reconstruction
from ..reconstruction import JointStatus, Reconstruction
from ..skeleton import get_skeleton
from . import Simulation


def ground_truth_reconstruction(sim: Simulation) -> Reconstruction:
    """The simulated people as a Reconstruction.

    Status TRIANGULATED where the joint exists; ``n_views`` = the cameras that see it.
    """
    pts = sim.people
    ok = np.isfinite(pts).all(-1)
    n_views = (sim.detections.visibility == 0).sum(0).astype(np.int32)  # (T, P, J)
    return Reconstruction(sim.skeleton, np.arange(len(pts), dtype=np.int64), sim.scene.fps,
                          np.arange(pts.shape[1], dtype=np.int64), pts, ok.astype(float),
                          np.where(ok, JointStatus.TRIANGULATED, JointStatus.MISSING).astype(np.int8),
                          np.where(ok, 0.0, np.nan), n_views, sim.rig.rig,
                          {"kind": "simulated ground truth", "clips": list(sim.scene.clips)})


def write_sim_session(sim: Simulation, out: str | Path, debug_images: bool = True) -> Path:
    """Write the session folder; returns it."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    d = sim.detections.detections
    for c, name in enumerate(d.camera_names):
        write_openpose_folder(out / "detections" / name, d.frames, d.keypoints[c], d.confidence[c])
    write_reconstruction(ground_truth_reconstruction(sim), out / "ground_truth" / "people.json")
    atomic_write(out / "ground_truth" / "truth.npz", lambda f: np.savez_compressed(
        f, visibility=sim.detections.visibility, pixels=sim.detections.pixels, person=_file_order(sim)))
    meta = {"format": "polypose-sim-session", "version": 1, "rig": sim.rig.name, "skeleton": sim.skeleton.name,
            "fps": sim.scene.fps, "frames": len(d.frames), "options": asdict(sim.scene.options),
            "clips": list(sim.scene.clips), "start_s": sim.scene.start_s.round(3).tolist(),
            "heights_m": sim.scene.heights_m.round(3).tolist(), "detector_model": sim.model.name}
    atomic_write_bytes(out / "scene.json", (json.dumps(meta, indent=1) + "\n").encode())
    if any(abs(c.dist[4]) > 0 for c in sim.rig.rig):  # the dome's own format, as its files are
        write_panoptic_calibration(sim.rig.rig, out / "calibration.json")
    else:
        write_toml_calibration(sim.rig.rig, out / "calibration.toml")
    if debug_images:
        _debug_images(sim, out / "debug")
    return out


def _file_order(sim: Simulation) -> NDArray[np.int64]:
    """(C, T, D') the true person of every detection in the order the OpenPose files list them.

    Empty slots are not written, so a file's k-th person is the k-th non-empty slot.
    """
    d = sim.detections
    filled = np.asarray((d.detections.confidence > 0).any(-1))  # (C, T, D)
    out = np.full(d.person.shape[:2] + (max(int(filled.sum(-1).max()), 1),), -1, np.int64)
    for c, t in np.ndindex(*d.person.shape[:2]):
        who = d.person[c, t][filled[c, t]]
        out[c, t, :len(who)] = who
    return out


def _debug_images(sim: Simulation, folder: Path) -> None:
    from ..viz.overlay import save_png
    from ..viz.sim import contact_sheet, render_simulated_view

    t = len(sim.detections.detections.frames) // 2
    d = sim.detections
    views = [render_simulated_view(cam, sim.skeleton, d.pixels[c, t], d.visibility[c, t],
                                   d.detections.keypoints[c, t], d.person[c, t], label=f"{cam.name} frame {t}")
             for c, cam in enumerate(sim.rig.rig)]
    for cam, img in zip(sim.rig.rig, views, strict=True):
        save_png(folder / f"{cam.name}_frame{t:06d}.png", img)
    save_png(folder / f"all_cameras_frame{t:06d}.png", contact_sheet(views, columns=min(len(views), 6)), max_side=1920)


def sim_session_stream(folder: str | Path, cameras: list[str] | None = None
                       ) -> tuple[OpenPoseStream, Rig, dict[str, object]]:
    """Detections (read a chunk at a time), rig and metadata of a session written by ``write_sim_session``.

    ``cameras``: only these of the session's cameras (e.g. those a calibration from the people placed).
    """
    folder = Path(folder)
    meta_path = folder / "scene.json"
    if not meta_path.is_file():
        raise MissingInputError("no scene.json: not a simulated session", folder, "write one with polypose sim")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise FileFormatError(f"scene.json is not valid JSON ({exc})", meta_path, "rewrite the session") from exc
    cal = folder / "calibration.toml"
    rig = read_calibration(cal if cal.is_file() else folder / "calibration.json")
    if cameras is not None:
        unknown = [n for n in cameras if n not in rig.names]
        if unknown:
            raise MissingInputError(f"cameras {', '.join(unknown)} are not in this session", folder,
                                    f"the session's cameras are {', '.join(rig.names)}")
        rig = rig.subset(list(cameras))
    stream = OpenPoseStream([folder / "detections" / n for n in rig.names], rig.names,
                            get_skeleton(str(meta["skeleton"])))
    return stream, rig, meta


def read_sim_session(folder: str | Path) -> tuple[Detections2D, Rig, Reconstruction, dict[str, object]]:
    """Detections, rig, ground truth and metadata of a session written by ``write_sim_session``."""
    stream, rig, meta = sim_session_stream(folder)
    truth = read_reconstruction(Path(folder) / "ground_truth" / "people.json")
    return stream.read_all(), rig, truth, meta
