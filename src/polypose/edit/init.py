"""Automatic initialisation of an editing session (issue item 7).

- Monocular: per frame, BlazePose's world landmarks (metric, hip-centred, camera-aligned: x right, y down, z away)
  → the body fit (one shape for the sequence, ``fit_shape``; rotations per frame, ``fit_to_joints``) → the
  weak-perspective camera of every frame from the 2D keypoints (``fit_weak_camera``, visibility-weighted).
- Multi-view: the triangulated Reconstruction's person → the same body fit in the world frame, seen through the
  rig's cameras.

Frames where the person is not found keep the nearest earlier (else later) frame's pose and camera, so the track is
complete and the editor can still correct them.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from ..body.fit import body_points_confidence, fill_rows, fit_shape, fit_to_joints, fit_weak_camera
from ..body.model import BodyModel, forward_kinematics
from ..camera import Camera, Rig
from ..detect.run import CameraDetections
from ..errors import PolyposeError
from ..geometry.temporal import lowpass
from ..reconstruction import Reconstruction
from ..skeleton import BLAZEPOSE33
from .state import BodyTrack

#: z-up body-fit frame (x right, y away, z up) → the camera-aligned model frame (x right, y down, z away).
Z_UP_TO_MODEL = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


def person_slots(det: CameraDetections, track: int | None = None) -> np.ndarray:
    """(T,) person slot of one track per frame, -1 where absent (default: the track seen in most frames)."""
    ids = det.track_id
    if track is None:
        valid = ids[ids >= 0]
        if valid.size == 0:
            raise PolyposeError(f"camera {det.name}: nobody detected in {len(det.frames)} frames; nothing to edit "
                                "(check the video shows a person, or lower the detector's min score)")
        track = int(np.bincount(valid).argmax())
    hit = ids == track
    return np.where(hit.any(1), hit.argmax(1), -1)


def _smoothed(x: np.ndarray, fps: float, smooth_hz: float | None) -> np.ndarray:
    """``x`` (T, ...) low-passed over time at ``smooth_hz`` (None, or a cut-off at or above Nyquist: unchanged)."""
    if smooth_hz is None or not 0 < smooth_hz < fps / 2:
        return x
    return lowpass(x, fps, smooth_hz)


def _observations(det: CameraDetections, track: int | None, fps: float, smooth_hz: float | None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Slots (T,), seen (T,), world landmarks (T, 33, 3), pixels (T, 33, 2), visibility (T, 33); low-passed."""
    slot = person_slots(det, track)
    seen = slot >= 0
    T = len(det.frames)
    s = np.maximum(slot, 0)
    world = det.world_m[np.arange(T), s].astype(float)  # (T, 33, 3)
    px = det.keypoints[np.arange(T), s].astype(float)
    vis = det.visibility[np.arange(T), s].astype(float)
    world[~seen], px[~seen], vis[~seen] = np.nan, np.nan, 0.0
    return slot, seen, _smoothed(world, fps, smooth_hz), _smoothed(px, fps, smooth_hz), vis


#: Temporal low-pass of the detector's output before the body fit (Hz; Pose2Sim's default Butterworth cut-off).
#: Pose2Sim demo cam01 (60 fps, 100 frames), MPJPE against the 4-camera reference: bench/RESULTS_edit.md.
SMOOTH_HZ = 6.0


def monocular_track(det: CameraDetections, track: int | None = None, fps: float = 30.0,
                    smooth_hz: float | None = SMOOTH_HZ) -> BodyTrack:
    """A body track for one person of one camera's BlazePose output (see the module docstring)."""
    _, seen, world, px, vis = _observations(det, track, fps, smooth_hz)
    T = len(det.frames)
    z_up = world @ Z_UP_TO_MODEL  # row vectors: X_zup = Q^T X_model
    shape = fit_shape(z_up[seen], BLAZEPOSE33)
    fit = fit_to_joints(z_up, BLAZEPOSE33, BodyModel.from_shape(shape), fixed_model=True)
    local = fit.local_rotations.copy()
    local[:, 0] = Z_UP_TO_MODEL @ local[:, 0]
    root = np.zeros((T, 3))  # hip-centred: the weak camera carries the position
    pos = forward_kinematics(BodyModel.from_shape(shape), local, root)[0]
    weak = fit_weak_camera(pos, *body_points_confidence(px, BLAZEPOSE33, vis), det.image_size[0])
    ok = seen & np.isfinite(weak).all(-1)
    if not ok.any():
        raise PolyposeError(f"camera {det.name}: no frame with enough joints to place the body")
    return BodyTrack(shape, fill_rows(local, ok), root, det.frames.astype(np.int64), weak=fill_rows(weak, ok),
                     image_size=det.image_size, fps=fps)


def multiview_track(recon: Reconstruction, person_id: int | None = None) -> BodyTrack:
    """A body track in the world frame for one person of a triangulated Reconstruction (default: the first)."""
    if recon.rig is None:
        raise PolyposeError("the reconstruction has no cameras (rig); a multi-view edit needs them")
    ids = [int(i) for i in recon.person_ids]
    if not ids:
        raise PolyposeError("the reconstruction has nobody in it; nothing to edit")
    pid = ids[0] if person_id is None else int(person_id)
    if pid not in ids:
        raise PolyposeError(f"person {pid} is not in the reconstruction (people: {ids})")
    pts = recon.points_3d[:, ids.index(pid)]
    seen = np.isfinite(pts).all(-1).sum(-1) >= 6
    shape = fit_shape(pts[seen], recon.skeleton)
    fit = fit_to_joints(pts, recon.skeleton, BodyModel.from_shape(shape), fixed_model=True)
    return BodyTrack(shape, fill_rows(fit.local_rotations, seen), fill_rows(fit.root_position, seen),
                     recon.frames.astype(np.int64), rig=recon.rig, fps=recon.fps)


def fit_root_pinhole(positions: np.ndarray, px: np.ndarray, weights: np.ndarray, camera: Camera,
                     start_depth_m: float = 3.0) -> np.ndarray:
    """Root translations (T, 3) m placing the body in front of a pinhole camera.

    (T, 3) m root translations placing hip-centred model points (T, K, 3) (camera-aligned frame) in front of a
    pinhole ``camera`` (world = its camera frame) so that their projections best match ``px`` (T, K, 2),
    weighted; NaN for frames with fewer than 3 joints seen.
    """
    out = np.full((len(positions), 3), np.nan)
    prev = np.array([0.0, 0.0, start_depth_m])
    for t in range(len(positions)):
        ok = (weights[t] > 0) & np.isfinite(px[t]).all(-1) & np.isfinite(positions[t]).all(-1)
        if ok.sum() < 3:
            continue
        X, x, w = positions[t, ok], px[t, ok], np.sqrt(weights[t, ok])[:, None]

        def residual(T: np.ndarray, X: np.ndarray = X, x: np.ndarray = x, w: np.ndarray = w) -> np.ndarray:
            return ((camera.project(X + T) - x) * w).ravel()

        sol = least_squares(residual, prev, method="lm")
        if sol.x[2] > 0:
            out[t] = prev = sol.x
    return out


def monocular_pinhole_track(det: CameraDetections, camera: Camera, track: int | None = None,
                            fps: float = 30.0, smooth_hz: float | None = SMOOTH_HZ) -> BodyTrack:
    """A monocular body track seen through a pinhole camera of known intrinsics.

    Like :func:`monocular_track`, but seen through a pinhole ``camera`` with known intrinsics (its frame is the
    world): each frame's root is placed by least squares on the 2D keypoints (:func:`fit_root_pinhole`) instead of
    a weak-perspective camera. Near cameras (a person spanning a large depth range, wide lenses) need this: the
    weak-perspective model cannot match their projections.
    """
    weak_track = monocular_track(det, track, fps, smooth_hz)
    cam = Camera(camera.name, camera.K, camera.dist, np.eye(3), np.zeros(3), camera.image_size)
    _, _, _, px, vis = _observations(det, track, fps, smooth_hz)
    pos = forward_kinematics(weak_track.model, weak_track.local, weak_track.root)[0]
    root = fit_root_pinhole(pos, *body_points_confidence(px, BLAZEPOSE33, vis), cam)
    ok = np.isfinite(root).all(-1)
    if not ok.any():
        raise PolyposeError(f"camera {det.name}: no frame with enough joints to place the body")
    return BodyTrack(weak_track.shape, weak_track.local, fill_rows(root, ok), weak_track.frames,
                     rig=Rig((cam,)), fps=fps)
