"""Cross-view recovery: a person known in 3D tells every other calibrated view where to look.

The person detector misses people seen from behind, partly hidden or from high above, while other views see
them well. Once the calibrated pipeline has triangulated a person from two or more views, their projection into a
view that has no detection of them is exactly what BlazePose's landmark model needs: a region of interest. This
module builds that ROI the way the detector's keypoints would (centre at the projected hip centre, rotated so the
hips → shoulders axis points up, side ``roi_scale`` x twice the farthest projected joint's distance from the hip
centre — the ratio measured between the demos' tracking ROIs and their landmarks, median 1.36-1.42), runs the
landmark model there, and keeps the result when it is present and lies on the projection. The detector is never
called: the cost is one landmark call (≈ 20 ms) per missing person and frame, and nothing where everyone is seen.

:func:`recover_missing` returns the detections with the recovered people added (``recovered`` marks them) for the
pipeline to associate again; :func:`person_recall` measures, per camera and person, the frames in which a
detection lies on the person's projection — the figure recovery exists to raise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from ..camera import Camera
from ..conventions import FloatArray
from ..io.video import Session
from ..match.appearance import describe_people
from ..options import check_options
from ..reconstruction import JointStatus, Reconstruction
from ..skeleton import BLAZEPOSE33
from .blazepose import (
    LANDMARK_SIZE,
    BlazePoseModels,
    BlazePoseOptions,
    BlazePoseTracker,
    PersonLandmarks,
    Roi,
    roi_from_keypoints,
)
from .run import CameraDetections, SessionDetections

RECOVERED_TRACK_BASE = 1_000_000
"""Per-camera track id of a recovered person = this + the person's id (stable over the frames)."""

ProgressFn = Callable[[str, int, int], None]


@dataclass(frozen=True)
class RecoveryOptions:
    """When a view is searched for a person, and when what the landmark model finds there is kept.

    Distances are the median over joints of |2D joint - projection|, as a fraction of the projected body's size
    (the longer side of its joints' bounding box), so one rule holds for people near and far.

    Attributes
    ----------
    min_joints : int
        Projected joints (triangulated or interpolated) the person needs in that frame.
    min_inside : float
        Fraction of the projected joints that must fall inside the image.
    seen_gate : float
        A detection this close to the projection is the person, already seen: nothing to recover. On the
        Pose2Sim demo the detection of the person lies a median 0.013-0.08 (p90 0.2) from it.
    accept_gate : float
        Recovered landmarks are kept when they lie this close to the projection.
    min_visibility : float
        Joints with a lower landmark visibility take no part in the recovered landmarks' distance.
    min_presence : float
        The landmark model's pose-presence score a recovered person needs (the tracker's own threshold).
    roi_scale : float
        ROI side over twice the farthest projected joint's distance from the projected hip centre.
    mask_width : float
        Width of the projected bones, as a fraction of the body's size, in the second try's crop (the one with
        everything else greyed out); 0.08 keeps the limbs of a projection ~10 px off on the demo.
    """

    min_joints: int = 12
    min_inside: float = 0.6
    seen_gate: float = 0.15
    accept_gate: float = 0.15
    min_visibility: float = 0.5
    min_presence: float = 0.5
    roi_scale: float = 1.4
    mask_width: float = 0.08

    def __post_init__(self) -> None:
        check_options(self, fractions=("min_inside", "seen_gate", "accept_gate", "min_visibility", "min_presence"),
                      positive=("roi_scale", "mask_width"), at_least={"min_joints": 1})


@dataclass(frozen=True)
class Projection:
    """One person projected into one view in one frame: the joints (J, 2) px (NaN = unknown) and their size."""

    uv: FloatArray
    size: float


def project_person(camera: Camera, X: FloatArray, status: NDArray[np.int8], image_size: tuple[int, int],
                   opts: RecoveryOptions, uv: FloatArray | None = None) -> Projection | None:
    """The person's projection into ``camera`` when enough of them is known and inside the image, else None.

    ``uv`` (J, 2): the joints already projected (``camera.project(X)``), to project many people in one call.
    """
    known = (status != JointStatus.MISSING) & np.isfinite(X).all(-1)
    if known.sum() < opts.min_joints:
        return None
    uv = np.where(known[:, None], camera.project(X) if uv is None else uv, np.nan)
    ok = np.isfinite(uv).all(-1)
    w, h = image_size
    inside = ok & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    if ok.sum() < opts.min_joints or inside.sum() < opts.min_inside * known.sum():
        return None
    size = float(np.ptp(uv[ok], axis=0).max())
    return Projection(uv, size) if size > 1.0 else None


def distance_to_projection(keypoints: FloatArray, weight: FloatArray, proj: Projection, min_weight: float,
                           swaps: bool = True) -> float:
    """Median distance of the joints with ``weight`` ≥ ``min_weight`` to the projection, / its size (inf: none).

    With ``swaps`` the 2D joints may have left and right exchanged (the landmark model often mirrors a person
    seen from behind; the association undoes such swaps): the smaller of the two distances.
    """
    return float(distances_to_projection(keypoints[None], weight[None], proj, min_weight, swaps)[0])


def distances_to_projection(keypoints: FloatArray, weight: FloatArray, proj: Projection, min_weight: float,
                            swaps: bool = True) -> FloatArray:
    """:func:`distance_to_projection` of several people at once: keypoints (S, J, 2), weight (S, J) → (S,)."""
    def median(kp: FloatArray, w: FloatArray) -> FloatArray:
        use = (w >= min_weight) & np.isfinite(kp).all(-1) & np.isfinite(proj.uv).all(-1)
        d = np.sort(np.where(use, np.linalg.norm(np.nan_to_num(kp) - np.nan_to_num(proj.uv), axis=-1), np.inf), -1)
        n = use.sum(-1)  # the median of each row's n finite entries, which sorting put first
        rows = np.arange(len(d))
        lo, hi = d[rows, np.maximum((n - 1) // 2, 0)], d[rows, np.minimum(n // 2, d.shape[1] - 1)]
        mid = (lo + hi) / 2  # (n odd: one index twice)
        return np.where(n >= 5, mid / proj.size, np.inf)

    d = median(keypoints, weight)
    if swaps and keypoints.shape[1] == len(BLAZEPOSE33):
        perm = BLAZEPOSE33.flip_permutation
        d = np.minimum(d, median(keypoints[:, perm], weight[:, perm]))
    return np.asarray(d, float)


def roi_from_projection(proj: Projection, scale: float) -> Roi:
    """The landmark model's ROI for a projected BlazePose-33 person (continuous image coordinates)."""
    uv = proj.uv
    sk = BLAZEPOSE33
    hip = np.nanmean(uv[[sk.index("left_hip"), sk.index("right_hip")]], axis=0)
    shoulder = np.nanmean(uv[[sk.index("left_shoulder"), sk.index("right_shoulder")]], axis=0)
    ok = np.isfinite(uv).all(-1)
    if not (np.isfinite(hip).all() and np.isfinite(shoulder).all()):
        hip, shoulder = uv[ok].mean(axis=0), uv[ok].mean(axis=0) - np.array([0.0, 1.0])
    radius = float(np.max(np.linalg.norm(uv[ok] - hip, axis=1)))
    up = shoulder - hip
    up = up / max(float(np.hypot(*up)), 1e-9) * radius  # the detector's second keypoint: scale and tilt
    centre = hip + 0.5  # pixel centres at integers → the models' continuous coordinates
    return roi_from_keypoints(centre, centre + up, scale)


@dataclass
class Recovery:
    """What :func:`recover_missing` did.

    Attributes
    ----------
    detections : SessionDetections
        The input detections with the recovered people added (their ``recovered`` flag set).
    tried, found : dict camera → int
        Person-frames searched (missing and in view) and kept.
    found_people : list of (camera, frame, person id, (33, 2) keypoints)
        Every recovered detection (for the report's overlays).
    seconds : float
        Wall time of the recovery (decoding and landmark calls).
    """

    detections: SessionDetections
    tried: dict[str, int] = field(default_factory=dict)
    found: dict[str, int] = field(default_factory=dict)
    found_people: list[tuple[str, int, int, FloatArray]] = field(default_factory=list)
    seconds: float = 0.0


def projections(cam: CameraDetections, camera: Camera, recon: Reconstruction, opts: RecoveryOptions
                 ) -> list[list[Projection | None]]:
    """Per frame of ``recon``, every person's :func:`project_person` (one projection call for all)."""
    uv = camera.project(recon.points_3d)  # (T, P, J, 2)
    return [[project_person(camera, recon.points_3d[t, p], recon.status[t, p], cam.image_size, opts, uv[t, p])
             for p in range(len(recon.person_ids))] for t in range(len(recon.frames))]


def match_detections(cam: CameraDetections, i: int, projections: list[Projection | None], opts: RecoveryOptions
                     ) -> list[int]:
    """Per person, the detection slot (row ``i`` of ``cam``) on their projection, -1 for none.

    One detection explains one person: pairs are taken closest first, within ``seen_gate`` (two people
    overlapping in the image are both near one detection, but it lies on one of them).
    """
    slots = np.nonzero(cam.track_id[i] >= 0)[0]
    D = np.full((len(projections), len(slots)), np.inf)
    for p, proj in enumerate(projections):
        if proj is not None and len(slots):
            D[p] = distances_to_projection(cam.keypoints[i, slots], cam.visibility[i, slots], proj,
                                           opts.min_visibility)
    out = [-1] * len(projections)
    while D.size and np.isfinite(D).any():
        best = np.unravel_index(int(np.argmin(D)), D.shape)
        pi, ki = int(best[0]), int(best[1])
        if D[pi, ki] >= opts.seen_gate:
            break
        out[pi] = int(slots[ki])
        D[pi, :], D[:, ki] = np.inf, np.inf
    return out


def _camera_jobs(cam: CameraDetections, camera: Camera, recon: Reconstruction, opts: RecoveryOptions
                 ) -> dict[int, tuple[list[int], list[Projection | None]]]:
    """Frame number → (people in view with no detection on their projection, everyone's projection)."""
    jobs: dict[int, tuple[list[int], list[Projection | None]]] = {}
    row = {int(f): i for i, f in enumerate(cam.frames)}
    for frame, projs in zip(recon.frames.tolist(), projections(cam, camera, recon, opts), strict=True):
        i = row.get(int(frame))
        if i is None:
            continue
        missing = [p for p, (proj, slot) in enumerate(zip(projs, match_detections(cam, i, projs, opts), strict=True))
                   if proj is not None and slot < 0]
        if missing:
            jobs[int(frame)] = (missing, projs)
    return jobs


def recover_missing(session: Session, detections: SessionDetections, recon: Reconstruction,
                    options: RecoveryOptions | None = None, detect_options: BlazePoseOptions | None = None,
                    progress: ProgressFn | None = None, models: BlazePoseModels | None = None) -> Recovery:
    """Search every view for the reconstructed people it has no detection of; add those the landmarks confirm.

    Parameters
    ----------
    session : Session
        The videos or images the detections came from (the frames are decoded again where someone is missing).
    detections : SessionDetections
    recon : Reconstruction
        The calibrated pipeline's result on ``detections`` (its rig is used for the projections).
    models : BlazePoseModels, optional
        Loaded models to reuse (loaded here, once, when someone is missing).
    """
    import time

    t0 = time.perf_counter()
    opts = options or RecoveryOptions()
    if recon.rig is None or recon.skeleton.name != BLAZEPOSE33.name or not len(recon.person_ids):
        return Recovery(detections)
    tracker: BlazePoseTracker | None = None
    cameras, rec = [], Recovery(detections)
    all_jobs = [_camera_jobs(cam, recon.rig[cam.name], recon, opts) for cam in detections.cameras]
    total, done = sum(len(j) for j in all_jobs), 0
    for cam, src, jobs in zip(detections.cameras, session.sources, all_jobs, strict=True):
        rec.tried[cam.name] = sum(len(v[0]) for v in jobs.values())
        kept: dict[int, list[tuple[int, PersonLandmarks, FloatArray]]] = {}
        if jobs:
            tracker = tracker or BlazePoseTracker(replace(detect_options or BlazePoseOptions(), num_threads=1),
                                                  models or BlazePoseModels(1))
            for frame, rgb in src.frames(sorted(jobs)):
                missing, projs = jobs[frame]
                got = [(p, person) for p in missing
                       if (person := _confirm(tracker, rgb, cam, frame, p, projs, opts)) is not None]
                if got:
                    app = describe_people(rgb, np.array([q.keypoints for _, q in got]),
                                          np.array([q.visibility for _, q in got]), BLAZEPOSE33)
                    kept[frame] = [(p, q, a) for (p, q), a in zip(got, app, strict=True)]
                done += 1
                if progress is not None:  # frames searched, over all cameras
                    progress("cross-view recovery", done, total)
        rec.found[cam.name] = sum(len(v) for v in kept.values())
        rec.found_people += [(cam.name, frame, int(recon.person_ids[p]), q.keypoints)
                             for frame, got in kept.items() for p, q, _ in got]
        cameras.append(_with_recovered(cam, kept, recon.person_ids))
    rec.detections = SessionDetections(tuple(cameras))
    rec.seconds = time.perf_counter() - t0
    return rec


def _confirm(tracker: BlazePoseTracker, rgb: NDArray[np.uint8], cam: CameraDetections, frame: int, p: int,
             projs: list[Projection | None], opts: RecoveryOptions) -> PersonLandmarks | None:
    """The landmark model in person ``p``'s projected ROI, first on the plain crop, then on a masked one.

    The second crop has everything but the projected body greyed out: where another person overlaps, the plain
    crop often gives a mix of the two. A result is kept when it is present, on the projection (``accept_gate``,
    and :func:`_whole`) and nearer to it than to anybody else's projection or detection (else it is somebody
    else, found again).
    """
    proj = projs[p]
    assert proj is not None
    roi = roi_from_projection(proj, opts.roi_scale)
    i = int(np.searchsorted(cam.frames, frame))
    others = [q for k, q in enumerate(projs) if k != p and q is not None]
    others += [Projection(cam.keypoints[i, s], proj.size) for s in np.nonzero(cam.track_id[i] >= 0)[0]]
    for keep in (None, body_mask(proj, roi, opts.mask_width)):
        person = tracker.run_landmarks(rgb, roi, keep)
        if person.presence < opts.min_presence:
            continue
        d = distance_to_projection(person.keypoints, person.visibility, proj, opts.min_visibility)
        if d > opts.accept_gate or not _whole(person, proj, cam.image_size, opts):
            continue
        if all(distance_to_projection(person.keypoints, person.visibility, o, opts.min_visibility) > d
               for o in others):
            return person
    return None


def _whole(person: PersonLandmarks, proj: Projection, image_size: tuple[int, int], opts: RecoveryOptions) -> bool:
    """Whether the landmarks are one body on the projection, not only a median's worth of one.

    80% of the visible ones lie inside the image and within twice ``accept_gate`` of their projected joints
    (left/right as the closer of the two orders).
    """
    use = (person.visibility >= opts.min_visibility) & np.isfinite(proj.uv).all(-1)
    if use.sum() < 5:
        return False
    w, h = image_size
    kp = person.keypoints
    inside = (kp[:, 0] >= 0) & (kp[:, 0] < w) & (kp[:, 1] >= 0) & (kp[:, 1] < h)
    perm = BLAZEPOSE33.flip_permutation
    spreads = []
    for order in (np.arange(len(kp)), perm):
        u = use & (person.visibility[order] >= opts.min_visibility)
        d = np.linalg.norm(kp[order][u] - proj.uv[u], axis=1) / proj.size
        spreads.append((float(np.median(d)), float(np.percentile(d, 80))) if len(d) >= 5 else (np.inf, np.inf))
    return bool(inside[use].mean() >= 0.8 and min(spreads)[1] <= 2 * opts.accept_gate)


def body_mask(proj: Projection, roi: Roi, width: float) -> NDArray[np.bool_]:
    """(256, 256) crop pixels on the projected body: its bones drawn ``width`` x its size wide, the torso filled."""
    A = roi.crop_to_image(LANDMARK_SIZE)
    inv = np.linalg.inv(np.vstack([A, [0.0, 0.0, 1.0]]))[:2]
    uv = proj.uv @ inv[:, :2].T + inv[:, 2]  # image → crop pixels
    ok = np.asarray(np.isfinite(uv).all(axis=-1))
    thick = max(round(width * proj.size * LANDMARK_SIZE / roi.size), 2)
    m = np.zeros((LANDMARK_SIZE, LANDMARK_SIZE), np.uint8)
    for a, b in BLAZEPOSE33.bone_indices:
        if ok[a] and ok[b]:
            cv2.line(m, _int(uv[a]), _int(uv[b]), 255, thick)
    torso = [BLAZEPOSE33.index(n) for n in ("left_shoulder", "right_shoulder", "right_hip", "left_hip")]
    if ok[torso].all():
        cv2.fillPoly(m, [np.round(uv[torso]).astype(np.int32)], 255)
    for q in uv[ok]:
        cv2.circle(m, _int(q), thick // 2 + 2, 255, -1)
    return m > 0


def _int(p: FloatArray) -> tuple[int, int]:
    return round(float(np.clip(p[0], -1e5, 1e5))), round(float(np.clip(p[1], -1e5, 1e5)))


def _with_recovered(cam: CameraDetections, kept: dict[int, list[tuple[int, PersonLandmarks, FloatArray]]],
                    person_ids: NDArray[np.int64]) -> CameraDetections:
    """``cam`` with the recovered people in free (or new) person slots, flagged in ``recovered``."""
    recovered = np.zeros(cam.track_id.shape, bool) if cam.recovered is None else cam.recovered.copy()
    if not kept:
        return replace(cam, recovered=recovered)
    T = cam.track_id.shape[0]
    free = (cam.track_id < 0).sum(axis=1)
    rows = {int(f): i for i, f in enumerate(cam.frames)}
    extra = max(max(len(got) - int(free[rows[f]]), 0) for f, got in kept.items())

    def grow(a: NDArray[np.generic], fill: object) -> NDArray[np.generic]:
        pad = np.full((T, extra) + a.shape[2:], fill, a.dtype)
        return np.concatenate([a, pad], axis=1)

    out = {"keypoints": grow(cam.keypoints, np.nan), "visibility": grow(cam.visibility, 0.0),
           "presence": grow(cam.presence, 0.0), "track_id": grow(cam.track_id, -1),
           "world_m": grow(cam.world_m, np.nan), "roi": grow(cam.roi, np.nan),
           "appearance": grow(cam.appearance, np.nan)}
    recovered = np.concatenate([recovered, np.zeros((T, extra), bool)], axis=1)
    masks = None if cam.masks is None else grow(cam.masks, 0)
    for frame, got in kept.items():
        i = rows[frame]
        slots = np.nonzero(out["track_id"][i] < 0)[0]
        for slot, (p, person, app) in zip(slots, got, strict=False):
            r = person.roi
            out["keypoints"][i, slot], out["visibility"][i, slot] = person.keypoints, person.visibility
            out["presence"][i, slot], out["world_m"][i, slot] = person.presence, person.world
            out["track_id"][i, slot] = RECOVERED_TRACK_BASE + int(person_ids[p])
            out["roi"][i, slot], out["appearance"][i, slot] = (r.cx, r.cy, r.size, r.angle), app
            recovered[i, slot] = True
            if masks is not None:
                masks[i, slot] = person.mask
    return replace(cam, masks=masks, recovered=recovered, **out)  # type: ignore[arg-type]


def person_recall(detections: SessionDetections, recon: Reconstruction, options: RecoveryOptions | None = None
                  ) -> dict[str, dict[int, tuple[int, int]]]:
    """Per camera and person id: (frames with a detection on the person's projection, frames the person is in view).

    "In view" is :func:`project_person`'s test (enough of the person known and inside the image); "on the
    projection" is ``seen_gate``. Occlusion is not modelled: a person fully hidden behind another counts as missed.
    """
    opts = options or RecoveryOptions()
    out: dict[str, dict[int, tuple[int, int]]] = {}
    if recon.rig is None:
        return out
    for cam in detections.cameras:
        camera = recon.rig[cam.name]
        rows = {int(f): i for i, f in enumerate(cam.frames)}
        counts = {int(pid): [0, 0] for pid in recon.person_ids}
        for frame, projs in zip(recon.frames.tolist(), projections(cam, camera, recon, opts), strict=True):
            i = rows.get(int(frame))
            if i is None:
                continue
            for pid, proj, slot in zip(recon.person_ids.tolist(), projs, match_detections(cam, i, projs, opts),
                                       strict=True):
                if proj is not None:
                    counts[pid][1] += 1
                    counts[pid][0] += slot >= 0
        out[cam.name] = {pid: (c[0], c[1]) for pid, c in counts.items()}
    return out


def detected_views(detections: SessionDetections, recon: Reconstruction, options: RecoveryOptions | None = None
                   ) -> NDArray[np.int64]:
    """(T, P): per frame and person, the views with a detection on the person's projection.

    Counted as :func:`person_recall` counts. Given the detector's own detections, a person that recovery alone
    made (out of detections recovered for somebody else) has fewer than two.
    """
    opts = options or RecoveryOptions()
    out = np.zeros((len(recon.frames), len(recon.person_ids)), np.int64)
    if recon.rig is None:
        return out
    for cam in detections.cameras:
        rows = {int(f): i for i, f in enumerate(cam.frames)}
        per_frame = projections(cam, recon.rig[cam.name], recon, opts)
        for t, (frame, projs) in enumerate(zip(recon.frames.tolist(), per_frame, strict=True)):
            i = rows.get(int(frame))
            if i is not None:
                out[t] += np.asarray(match_detections(cam, i, projs, opts)) >= 0
    return out

