"""Shelf (Belagiannis et al.): calibration, OpenPose BODY25 detections of frames 300-600, ground truth."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..camera import Rig
from ..conventions import FloatArray
from ..detections import Detections2D
from ..errors import FileFormatError, MissingInputError
from ..io.calibration import read_shelf_calibration
from ..io.detections import JointCandidates, read_shelf_candidates
from ..match.paf import candidates_to_detections

if TYPE_CHECKING:
    from ..reconstruct import ReconstructOptions

#: Shelf frames covered by the detection files.
DETECTION_FRAMES = range(300, 601)
#: Shelf frames covered by the default ground truth (``gt_frames_300_449.txt``).
GROUND_TRUTH_FRAMES = range(300, 450)
IMAGE_SIZE = (1032, 776)
N_ACTORS = 4


@dataclass(frozen=True)
class ShelfGroundTruth:
    """3D ground truth.

    Attributes
    ----------
    frames : (T,) int
        Shelf frame numbers.
    points_3d : (T, 4, 14, 3) m
        Actors 1-4 (index 0-3), SHELF14 joints, world z up; NaN where the actor is absent.
    """

    frames: np.ndarray
    points_3d: FloatArray

    @property
    def present(self) -> np.ndarray:
        """(T, 4) bool: actor annotated in the frame."""
        return np.asarray(np.isfinite(self.points_3d).all(axis=(-1, -2)))


def _existing(path: str | Path, fix: str) -> Path:
    """``path`` as a Path, or a MissingInputError naming it."""
    path = Path(path)
    if not path.is_file():
        raise MissingInputError("no such file", path, fix)
    return path


def read_shelf_ground_truth(path: str | Path, first_frame: int = 300) -> ShelfGroundTruth:
    """Read ``gt_frames_*.txt`` (4D Association layout).

    Header ``J T``, per frame the number of people, then per person an actor-id line and 4 rows of J
    values (x, y, z in m, valid flag). Only the 14 official joints are kept.
    """
    path = _existing(path, "pass --gt a Shelf ground-truth file (gt_frames_*.txt)")
    tokens = path.read_text().split()
    try:
        n_joints, n_frames = int(tokens[0]), int(tokens[1])
        pts = np.full((n_frames, N_ACTORS, 14, 3), np.nan)
        i = 2
        for t in range(n_frames):
            n_people = int(tokens[i])
            i += 1
            for _ in range(n_people):
                actor = int(tokens[i])
                block = np.asarray(tokens[i + 1 : i + 1 + 4 * n_joints], float).reshape(4, n_joints)
                i += 1 + 4 * n_joints
                xyz = block[:3, :14].T.copy()
                xyz[block[3, :14] <= 0] = np.nan
                pts[t, actor] = xyz
    except (IndexError, ValueError) as exc:
        raise FileFormatError(f"not a Shelf ground-truth file ({exc})", path,
                              "expected the 4D Association layout") from exc
    return ShelfGroundTruth(np.arange(first_frame, first_frame + n_frames), pts)


def load_shelf(data_dir: str | Path) -> tuple[Rig, ShelfGroundTruth, list[JointCandidates]]:
    """Calibration (metres file), ground truth of frames 300-449 and the 5 cameras' detections."""
    root = Path(data_dir) / "shelf"
    rig = read_shelf_calibration(root / "calibration_metres.json")
    gt = read_shelf_ground_truth(root / "gt_frames_300_449.txt")
    dets = [read_shelf_candidates(root / "detections" / f"{c}.txt", IMAGE_SIZE, first_frame=300) for c in range(5)]
    return rig, gt, dets


def select_actor_detections(
    dets: Detections2D, rig: Rig, gt: ShelfGroundTruth, max_median_px: float = 40.0, ambiguity_ratio: float = 1.5
) -> tuple[FloatArray, FloatArray]:
    """Pick, per camera, frame and ground-truth actor, the detected person that is unambiguously that actor.

    This uses the ground truth, so it is an evaluation aid (what a perfect cross-view association would
    give), not an association method. A detection is taken when the median distance of its joints to the
    actor's projected ground truth (the joints SHELF14 shares with BODY25) is <= ``max_median_px`` and
    the next-nearest detection is at least ``ambiguity_ratio`` times farther.

    Returns
    -------
    keypoints (C, T, A, 25, 2) px and confidence (C, T, A, 25), NaN / 0 where nothing was taken.
    """
    from ..skeleton import BODY25, SHELF14

    shared = [n for n in SHELF14.joints if n in BODY25]
    i_gt = [SHELF14.index(n) for n in shared]
    i_det = [BODY25.index(n) for n in shared]
    frames = list(dets.frames)
    C, A = len(rig), gt.points_3d.shape[1]
    kp = np.full((C, len(gt.frames), A, 25, 2), np.nan)
    conf = np.zeros((C, len(gt.frames), A, 25))
    for c in range(C):
        proj = rig[c].project(gt.points_3d[:, :, i_gt])  # (T, A, S, 2)
        for t, frame in enumerate(gt.frames):
            td = frames.index(frame)
            people = dets.keypoints[c, td][:, i_det]  # (P, S, 2)
            for a in np.nonzero(gt.present[t])[0]:
                d = np.linalg.norm(people - proj[t, a][None], axis=-1)  # (P, S)
                enough = np.isfinite(d).sum(-1) >= 4
                if not enough.any():
                    continue
                med = np.full(len(d), np.inf)
                med[enough] = np.nanmedian(d[enough], axis=-1)
                order = np.argsort(med)
                best = med[order[0]]
                second = med[order[1]] if len(order) > 1 else np.inf
                if best <= max_median_px and second >= ambiguity_ratio * best:
                    kp[c, t, a] = dets.keypoints[c, td, order[0]]
                    conf[c, t, a] = dets.confidence[c, td, order[0]]
    return kp, conf


SHELF_FIX = "pass --data the folder holding shelf/ (calibration_metres.json, detections/0.txt ... 4.txt)"


def shelf_ground_truth(root: Path, frames: tuple[int, int], gt_file: str | Path | None = None
                       ) -> ShelfGroundTruth | None:
    """The ground truth of half-open ``frames``, or None where there is none.

    ``gt_file``'s first entry is ``frames[0]``; without it, the default file's frames of the range (None when the
    range is not inside its 300-449).
    """
    first, stop = frames
    if gt_file is not None:
        gt = read_shelf_ground_truth(gt_file, first_frame=first)
        if len(gt.frames) != stop - first:
            raise FileFormatError(f"the ground truth holds {len(gt.frames)} frames but --frames {first}:{stop} asks "
                                  f"for {stop - first}", gt_file, f"pass --frames {first}:{first + len(gt.frames)}")
        return gt
    if not (GROUND_TRUTH_FRAMES.start <= first and stop <= GROUND_TRUTH_FRAMES.stop):
        return None
    whole = read_shelf_ground_truth(root / "gt_frames_300_449.txt", first_frame=GROUND_TRUTH_FRAMES.start)
    keep = (whole.frames >= first) & (whole.frames < stop)
    return ShelfGroundTruth(np.arange(first, stop), whole.points_3d[keep])


def no_ground_truth(root: Path, frames: tuple[int, int], fix: str) -> MissingInputError:
    """The error for frames the default ground truth does not hold."""
    return MissingInputError(f"no ground truth for frames {frames[0]}-{frames[1] - 1} (the default file holds "
                             f"{GROUND_TRUTH_FRAMES.start}-{GROUND_TRUTH_FRAMES.stop - 1})",
                             root / "gt_frames_300_449.txt", fix)


def shelf_detections(root: Path, rig: Rig) -> Detections2D:
    """The 5 cameras' OpenPose detections of frames 300-600 (``root`` is the ``shelf/`` folder)."""
    cands = [read_shelf_candidates(_existing(root / "detections" / f"{c}.txt", SHELF_FIX), IMAGE_SIZE,
                                   first_frame=300) for c in range(5)]
    return candidates_to_detections(cands, rig.names)


def select_shelf_frames(dets: Detections2D, frames: NDArray[np.int64], root: Path) -> Detections2D:
    """``dets`` on exactly ``frames``, or one clear error naming the frames the detections cover."""
    sel = np.isin(dets.frames, frames)
    if sel.sum() != len(frames):
        raise MissingInputError(f"detections cover frames {dets.frames[0]}-{dets.frames[-1]}, not all of "
                                f"{frames[0]}-{frames[-1]}", root / "detections", "choose --frames inside that range")
    return dets.select_frames(sel)


def _calibrate_from_shelf_people(dets: Detections2D, reference: Rig, frames: tuple[int, int], root: Path
                                 ) -> tuple[Rig, str, dict[str, dict[str, float]]]:
    """The Shelf cameras calibrated from the people in detection ``frames`` (half-open).

    Intrinsics from ``reference``; returns the rig, its status's name and each camera's error against ``reference``
    with its σ (``sigma_rotation_deg``, ``sigma_center_m``).
    """
    from ..calibrate.from_people import SelfCalibrationOptions, calibrate_from_people
    from ..calibrate.session import calibration_summary

    # OpenPose's joint scores sit higher than BlazePose's visibilities: only joints above 0.8 make
    # correspondences (measured: 0.5 → 0.8-1.7°, 2.3-8 cm, PCP 98.3; 0.8 → 0.3-1.1°, 2.0-4.4 cm, PCP 98.2)
    a, b = frames
    use = (dets.frames >= a) & (dets.frames < b)
    if not use.any():
        raise MissingInputError(f"no detections in calibration frames {a}-{b - 1}", root / "detections",
                                f"choose frames inside {dets.frames[0]}-{dets.frames[-1]}")
    cal = calibrate_from_people(dets.select_frames(use), reference, SelfCalibrationOptions(min_confidence=0.8))
    sigma = dict(zip(cal.rig.names, zip(cal.sigma_rotation_deg, cal.sigma_center_m, strict=True), strict=True))
    cameras = {name: {**e, "sigma_rotation_deg": round(float(sigma[name][0]), 3),
                      "sigma_center_m": round(float(sigma[name][1]), 4)}
               for name, e in calibration_summary(cal, reference)["cameras"].items()}
    return cal.rig, cal.status.name, cameras


def evaluate_shelf(data_dir: str | Path, gt_file: str | Path | None = None, frames: tuple[int, int] = (300, 450),
                   calibration: str | Path | None = None, options: ReconstructOptions | None = None,
                   fps: float = 25.0, calibration_frames: tuple[int, int] | None = None) -> dict[str, Any]:
    """Run the calibrated pipeline on the Shelf OpenPose detections and score it (PCP protocol of RESEARCH §4).

    Parameters
    ----------
    data_dir : the folder holding ``shelf/`` (``calibration_metres.json``, ``detections/{0..4}.txt``)
    gt_file : ground truth whose first entry is frame ``frames[0]`` (default ``shelf/gt_frames_300_449.txt``)
    frames : half-open range of Shelf frame numbers; the ground truth must hold exactly that many frames
    calibration : another calibration of the same 5 cameras (default ``shelf/calibration_metres.json``), or
        ``"auto"``: extrinsics calibrated from the people (intrinsics from the default file); the reconstruction
        is then brought into the ground truth's frame by one similarity for the whole sequence (from the camera
        centres), ``cameras`` gives each camera's ``rotation_error_deg`` and ``center_error_m`` and how far it
        could be off (``sigma_rotation_deg``, ``sigma_center_m``), and ``calibration_status`` the calibration's
        status name (``OK``, ``UNCERTAIN``, ``INCONSISTENT``, ...)
    calibration_frames : with ``"auto"``, the half-open range of detection frames the cameras are calibrated from
        (default: ``frames``; the detections cover 300-600, the ground truth is only needed for scoring)

    Without ``gt_file``, frames outside the default ground truth's 300-449 are not scored against it (``pcp``,
    ``mpjpe_mm`` and ``identity_switches`` are None) — with ``"auto"`` the agreement with the true rig still is.

    Returns
    -------
    dict with ``pcp`` (``actor1``, ``actor2``, ``actor3``, ``average`` in percent; an actor never present is
    None, the average is over the actors present), ``mpjpe_mm``, ``identity_switches``, ``frames``, ``fps``
    (association + triangulation + tracking + filtering, detection excluded), ``people_per_frame``; with
    ``"auto"`` also ``agreement``: the reconstruction against the same pipeline with the default calibration
    (:func:`~polypose.metrics.reconstruction_agreement`: ``median_joint_mm`` after one similarity,
    ``identity_agreement``, ``identity_switches`` it adds, ``people_per_frame_auto`` and ``_true``).
    """
    import time

    from ..io.calibration import read_calibration
    from ..metrics import mpjpe, nearest_people, pcp
    from ..reconstruct import reconstruct_detections
    from ..skeleton import BODY25, SHELF14, convert_joints

    root = Path(data_dir) / "shelf"
    if not root.is_dir():
        raise MissingInputError("no such folder", root, SHELF_FIX)
    first, stop = frames
    auto = calibration is not None and str(calibration) == "auto"
    found = shelf_ground_truth(root, frames, gt_file)
    scored = found is not None
    if found is None and not auto:
        raise no_ground_truth(root, frames, "pass --gt a ground truth of those frames, or --calibration auto to "
                                            "compare the calibration from the people with the true rig there")
    # without a ground truth (--calibration auto only): nothing to score, the agreement with the true rig still is
    gt = found or ShelfGroundTruth(np.arange(first, stop), np.full((stop - first, N_ACTORS, 14, 3), np.nan))
    rig = read_calibration(calibration) if calibration is not None and not auto else read_shelf_calibration(
        _existing(root / "calibration_metres.json", SHELF_FIX))
    all_dets = shelf_detections(root, rig)
    dets = select_shelf_frames(all_dets, gt.frames, root)
    cameras: dict[str, dict[str, float]] = {}
    sim, status, reference = None, "", rig
    if auto:  # extrinsics from the people (intrinsics from the file), scored after one similarity of the whole rig
        from ..geometry.similarity import align_similarity

        rig, status, cameras = _calibrate_from_shelf_people(all_dets, reference, calibration_frames or frames, root)
        sim = align_similarity(rig.centers_world, reference.centers_world)
    t0 = time.perf_counter()
    recon = reconstruct_detections(dets, rig, fps, options)
    elapsed = time.perf_counter() - t0
    doc: dict[str, Any] = {"pcp": None, "mpjpe_mm": None, "identity_switches": None}
    if scored:
        points = recon.points_3d if sim is None else sim.apply(recon.points_3d)
        pred, _ = convert_joints(points, BODY25, SHELF14)
        score = pcp(pred, gt.points_3d)
        # (T, A, 14, 3): the prediction PCP matched to each actor
        nearest, switches = nearest_people(pred, gt.points_3d, recon.person_ids, actors=(0, 1, 2))
        present = [a for a in range(3) if gt.present[:, a].any()]
        pcp_doc = {f"actor{a + 1}": (round(float(score.per_actor[a]), 2) if a in present else None)
                   for a in range(3)}
        pcp_doc["average"] = round(float(score.mean), 2)
        doc = {"pcp": pcp_doc, "mpjpe_mm": round(mpjpe(nearest, gt.points_3d) * 1000, 1),
               "identity_switches": int(switches)}
    doc |= {"frames": len(gt.frames), "fps": round(len(gt.frames) / elapsed, 1),
            "people_per_frame": round(float(recon.present.sum(1).mean()), 2)}
    if auto:
        from ..metrics import reconstruction_agreement

        agree = reconstruction_agreement(reconstruct_detections(dets, reference, fps, options), recon)
        doc |= {"cameras": cameras, "calibration_status": status, "agreement": {
            "median_joint_mm": round(agree.median_joint_mm, 1),
            "identity_agreement": round(agree.identity_agreement, 4),
            "identity_switches": agree.identity_switches,
            "people_per_frame_auto": round(agree.people_per_frame_b, 2),
            "people_per_frame_true": round(agree.people_per_frame_a, 2)}}
    return doc
