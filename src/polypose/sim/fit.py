"""Fit a ``DetectorModel`` to a real detector's errors against projected 3D ground truth.

``fit_detector_model`` takes true 3D people, the real detections of the same frames (in the same joint set)
and the rig; per camera and frame it matches detections to people (Hungarian on the median joint distance in
person heights, gate ``max_match``), then measures everything the model needs (see ``polypose.sim.detector``):
position errors per joint type (after undoing left/right swaps), misses by visibility (``joint_visibility`` of
the ground truth), person detection by seen fraction, swap rates, score quantiles and false positives.

``fit_openpose_shelf`` does it for the OpenPose BODY25 detections of Shelf against its ground truth (frames
300-449, actors 1 and 3); ``scripts/fit_detector_model.py`` writes the shipped ``data/openpose_shelf.json``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from ..camera import Rig
from ..conventions import FloatArray
from ..detections import Detections2D
from ..skeleton import Skeleton
from .detector import _ARM, _LEG, ERROR_LEVELS, STATES, DetectorModel, JointError, _image_height, joint_type
from .occlusion import Visibility, joint_visibility, stature

_QUANTILES = np.linspace(0.0, 1.0, 11)
_STATE_CODES = (Visibility.VISIBLE, Visibility.OCCLUDED, Visibility.SELF_OCCLUDED)


@dataclass(frozen=True, eq=False)
class ErrorSamples:
    """What the fit measured, kept for comparisons (simulated against real).

    Attributes
    ----------
    errors : dict joint type → (N, 2) errors in person heights (swaps undone)
    missed : dict state → (N,) bool, joints of matched people in that state away from the border
    confidence : dict state → (N,) scores of the detected joints
    """

    errors: dict[str, FloatArray]
    missed: dict[str, NDArray[np.bool_]]
    confidence: dict[str, FloatArray]


def match_to_truth(kp: FloatArray, true_px: FloatArray, scale: FloatArray, max_match: float = 0.2
                   ) -> NDArray[np.int64]:
    """Per image, which detection is which true person.

    Parameters
    ----------
    kp : (C, T, D, J, 2) px detections; true_px : (C, T, P, J, 2) px true projections; scale : (C, T, P) px
    max_match : float
        Largest median joint distance, in person heights, of a match.

    Returns
    -------
    (C, T, P) index of the detection matched to each true person, -1 for none.
    """
    C, T, P = true_px.shape[:3]
    out = np.full((C, T, P), -1, np.int64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # people or detections with no joint at all
        d = np.nanmedian(np.linalg.norm(kp[:, :, :, None] - true_px[:, :, None], axis=-1), axis=-1)  # (C, T, D, P)
    d = d / scale[:, :, None, :]
    for c in range(C):
        for t in range(T):
            cost = np.where(np.isfinite(d[c, t]), d[c, t], 1e6)
            rows, cols = linear_sum_assignment(cost)
            ok = cost[rows, cols] <= max_match
            out[c, t, cols[ok]] = rows[ok]
    return out


def _side_swapped(det: FloatArray, truth: FloatArray, skeleton: Skeleton, parts: tuple[str, ...]) -> bool | None:
    """Whether the limb's left and right joints are exchanged (None: too few pairs seen to tell)."""
    perm = skeleton.flip_permutation
    idx = [j for j, n in enumerate(skeleton.joints) if joint_type(n) in parts and n.startswith("left_")]
    both = [j for j in idx if np.isfinite(det[[j, perm[j]]]).all() and np.isfinite(truth[[j, perm[j]]]).all()]
    if len(both) < 2:
        return None
    js = np.array(both)
    straight = np.linalg.norm(det[js] - truth[js], axis=-1) + np.linalg.norm(det[perm[js]] - truth[perm[js]], axis=-1)
    crossed = np.linalg.norm(det[js] - truth[perm[js]], axis=-1) + np.linalg.norm(det[perm[js]] - truth[js], axis=-1)
    return bool((crossed < straight).sum() * 2 > len(both))


def fit_detector_model(rig: Rig, people: FloatArray, detections: FloatArray, confidence: FloatArray,
                       skeleton: Skeleton, name: str, source: str, floor_z_m: float = 0.0,
                       border_margin: float = 0.05, max_match: float = 0.2, others: FloatArray | None = None
                       ) -> tuple[DetectorModel, ErrorSamples]:
    """Fit the detector model.

    Parameters
    ----------
    rig : Rig (C cameras)
    people : (T, P, J, 3) m
        Ground truth, NaN where absent.
    detections : (C, T, D, J, 2) px and confidence (C, T, D, J)
        The real detector's people in the same joint set (converted by name).
    skeleton : Skeleton
        The joint set of both.
    floor_z_m : float
        For the statures of the capsule model.
    border_margin : float
        Person heights from the border within which misses count as border misses.
    others : (T, Q, J, 3) m, optional
        People the ground truth leaves out (e.g. a reconstruction's extra people): their detections are neither
        measured nor counted as false positives.
    """
    P = people.shape[1]
    everyone = people if others is None else np.concatenate([people, others], axis=1)
    vis, px = joint_visibility(rig, everyone, skeleton, stature(everyone, floor_z_m))
    scale = _image_height(px)  # (C, T, P): the person-height unit the simulation uses too
    match_all = match_to_truth(detections, px, scale, max_match)
    # occlusion by the left-out people counts; their own joints are not measured
    vis, px, scale, match = vis[:, :, :P], px[:, :, :P], scale[:, :, :P], match_all[:, :, :P]
    C, T = vis.shape[:2]
    sizes = np.array([c.image_size for c in rig], float)
    tally = _Tally()
    for c, t, p in np.ndindex(C, T, P):
        codes = vis[c, t, p]
        inside = np.isin(codes, _STATE_CODES)
        if not inside.any():
            continue
        tally.seen_frac.append(float((codes == Visibility.VISIBLE).sum() / max((codes != Visibility.MISSING).sum(), 1)))
        tally.person_found.append(bool(match[c, t, p] >= 0))
        if match[c, t, p] >= 0:
            m = match[c, t, p]
            border = np.minimum(px[c, t, p], sizes[c] - 1 - px[c, t, p]).min(-1) / scale[c, t, p]
            tally.add_matched(detections[c, t, m].copy(), confidence[c, t, m].copy(), px[c, t, p],
                              float(scale[c, t, p]), codes, inside, border, skeleton, border_margin)
    fp_count, fp_fraction, fp_conf = _false_positive_stats(detections, confidence, match_all)
    samples = ErrorSamples({k: np.array(v) for k, v in tally.errors.items()},
                           {k: np.array(v, bool) for k, v in tally.missed.items()},
                           {k: np.array(v) for k, v in tally.conf_by.items()})
    bins, rates, per_bin = _person_detection_rates(np.array(tally.seen_frac), np.array(tally.person_found))
    swaps = tally.swaps
    model = DetectorModel(
        name=name, source=source,
        joint_errors={k: _fit_error(v) for k, v in samples.errors.items()},
        miss_rate={k: float(v.mean()) if v.size else 0.0 for k, v in samples.missed.items()},
        border_margin=border_margin,
        border_miss_rate=float(np.mean(tally.border_missed)) if tally.border_missed else 0.0,
        person_detection_rate=[round(r, 4) for r in rates], person_bins=bins.tolist(),
        arm_swap_rate=float(np.mean(swaps["arm"])) if swaps["arm"] else 0.0,
        leg_swap_rate=float(np.mean(swaps["leg"])) if swaps["leg"] else 0.0,
        confidence_quantiles={k: np.quantile(v, _QUANTILES).round(4).tolist() if v.size else [0.5] * 11
                              for k, v in samples.confidence.items()},
        false_positives_per_image=fp_count, false_positive_joint_fraction=fp_fraction,
        false_positive_confidence_quantiles=fp_conf,
        counts={"images": C * T, "people_in_view": len(tally.person_found),
                "people_matched": int(np.sum(tally.person_found)),
                **{f"joints_{k}": int(v.size) for k, v in samples.missed.items()},
                "joints_near_border": len(tally.border_missed),
                **{f"people_seen_bin{b}": int(per_bin[b]) for b in range(4)},
                "false_positives": round(fp_count * C * T)},
    )
    return model, samples


@dataclass
class _Tally:
    """What :func:`fit_detector_model` counts over the (camera, frame, true person) triples."""

    errors: dict[str, list[FloatArray]] = field(default_factory=dict)  # joint type → (x, y) errors / person height
    missed: dict[str, list[bool]] = field(default_factory=lambda: {s: [] for s in STATES})
    conf_by: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STATES})
    border_missed: list[bool] = field(default_factory=list)
    seen_frac: list[float] = field(default_factory=list)  # per person in view: the fraction of joints visible
    person_found: list[bool] = field(default_factory=list)
    swaps: dict[str, list[bool]] = field(default_factory=lambda: {"arm": [], "leg": []})

    def add_matched(self, det: FloatArray, dconf: FloatArray, truth_px: FloatArray, scale: float,
                    codes: NDArray[np.int8], inside: NDArray[np.bool_], border: FloatArray, skeleton: Skeleton,
                    border_margin: float) -> None:
        """One true person and the detection matched to it (arms and legs swapped back where the detector did).

        ``codes``: the joints' visibility; ``inside``: the joints in the image, in a measured state.
        """
        for key, parts in (("arm", _ARM), ("leg", _LEG)):
            sw = _side_swapped(det, truth_px, skeleton, parts)
            if sw is not None:
                self.swaps[key].append(sw)
            if sw:
                idx = np.array([j for j, n in enumerate(skeleton.joints) if joint_type(n) in parts])
                det[idx], dconf[idx] = det[skeleton.flip_permutation[idx]], dconf[skeleton.flip_permutation[idx]]
        found = np.isfinite(det).all(-1) & (dconf > 0)
        for j in np.nonzero(inside)[0]:
            state = STATES[_STATE_CODES.index(Visibility(codes[j]))]
            if border[j] < border_margin:
                self.border_missed.append(not found[j])
                continue
            self.missed[state].append(not found[j])
            if found[j]:
                self.conf_by[state].append(float(dconf[j]))
                self.errors.setdefault(joint_type(skeleton.joints[j]), []).append((det[j] - truth_px[j]) / scale)


def _person_detection_rates(seen_frac: FloatArray, found: NDArray[np.bool_]
                            ) -> tuple[FloatArray, list[float], list[int]]:
    """The rate a person is detected at, in four bins of the fraction of their joints visible.

    Returns the bins' centres, their rates and the people in each; a bin with fewer than 20 people borrows its
    nearest filled neighbour's rate (1.0 when none is filled).
    """
    bins = np.array([0.125, 0.375, 0.625, 0.875])
    which = np.minimum((seen_frac * 4).astype(int), 3)
    per_bin = [found[which == b] for b in range(4)]
    filled = [b for b in range(4) if per_bin[b].size >= 20]
    rates = [float(per_bin[min(filled, key=lambda f: abs(f - b))].mean()) if filled else 1.0 for b in range(4)]
    return bins, rates, [int(v.size) for v in per_bin]


def _fit_error(e: FloatArray) -> JointError:
    """Quantiles of the (N, 2) errors' lengths at ``ERROR_LEVELS``."""
    return JointError(np.quantile(np.linalg.norm(e, axis=-1), ERROR_LEVELS).round(5).tolist())


def _false_positive_stats(kp: FloatArray, conf: FloatArray, match: NDArray[np.int64]
                          ) -> tuple[float, float, list[float]]:
    C, T, D = conf.shape[:3]
    used = np.zeros((C, T, D), bool)
    for c, t, p in zip(*np.nonzero(match >= 0), strict=True):
        used[c, t, match[c, t, p]] = True
    real = (conf > 0).any(-1)
    fp = real & ~used
    n_fp = int(fp.sum())
    if n_fp == 0:
        return 0.0, 0.0, [0.0] * 11
    frac = float((conf[fp] > 0).mean())
    scores = conf[fp][conf[fp] > 0]
    return round(n_fp / (C * T), 5), round(frac, 4), np.quantile(scores, _QUANTILES).round(4).tolist()


@dataclass(frozen=True, eq=False)
class FitData:
    """Everything a fit reads: rig, true people, the people the ground truth leaves out, real detections.

    Attributes
    ----------
    rig : Rig
    people : (T, P, J, 3) m; others : (T, Q, J, 3) m
    keypoints : (C, T, D, J, 2) px; confidence : (C, T, D, J)
    skeleton : Skeleton
    floor_z_m : float
    """

    rig: Rig
    people: FloatArray
    others: FloatArray
    keypoints: FloatArray
    confidence: FloatArray
    skeleton: Skeleton
    floor_z_m: float


def shelf_fit_data(data_dir: str | Path) -> FitData:
    """Shelf frames 300-449: OpenPose BODY25 detections (converted to SHELF14 by name) and the ground truth."""
    from ..datasets.shelf import IMAGE_SIZE, read_shelf_ground_truth
    from ..io.calibration import read_shelf_calibration
    from ..io.detections import read_shelf_candidates
    from ..match.paf import candidates_to_detections
    from ..skeleton import BODY25, SHELF14, convert_joints
    from .rigs import shelf

    root = Path(data_dir) / "shelf"
    rig = read_shelf_calibration(root / "calibration_metres.json")
    gt = read_shelf_ground_truth(root / "gt_frames_300_449.txt")
    cands = [read_shelf_candidates(root / "detections" / f"{c}.txt", IMAGE_SIZE, first_frame=300) for c in range(5)]
    dets = candidates_to_detections(cands, rig.names)
    sel = np.isin(dets.frames, gt.frames)
    kp, conf = convert_joints(dets.keypoints[:, sel], BODY25, SHELF14, dets.confidence[:, sel])
    people = np.where(gt.present[..., None, None], gt.points_3d, np.nan)
    others = _unannotated_people(dets, rig, sel, people)
    return FitData(rig, people, others, kp, conf, SHELF14, shelf(root / "calibration_metres.json").floor_z_m)


def fit_to(data: FitData, name: str, source: str) -> tuple[DetectorModel, ErrorSamples]:
    """``fit_detector_model`` on a ``FitData``."""
    return fit_detector_model(data.rig, data.people, data.keypoints, data.confidence, data.skeleton, name, source,
                              floor_z_m=data.floor_z_m, others=data.others)


def fit_openpose_shelf(data_dir: str | Path) -> tuple[DetectorModel, ErrorSamples]:
    """Fit to Shelf's OpenPose BODY25 detections (frames 300-449) against its ground truth, in SHELF14 joints."""
    return fit_to(shelf_fit_data(data_dir), "openpose_shelf",
                  "OpenPose BODY25 on Shelf frames 300-449 (4D Association's detections) against the Shelf ground "
                  "truth, SHELF14 joints; people the ground truth leaves out found by polypose's calibrated pipeline")


def pose2sim_fit_data(demo: str = "Demo_MultiPerson", workers: int = 2) -> FitData:
    """The Pose2Sim demo's BlazePose detections against the reprojection of polypose's reconstruction.

    Detections come from the cache (BLAZEPOSE33 joints); the reconstruction uses the demo's Qualisys calibration.

    The "truth" here is triangulated from these very detections, so the fitted errors are residuals: a lower bound
    on the detector's real errors (4 cameras constrain each joint 2-fold over the minimum).
    """
    from ..datasets.pose2sim_demo import demo_dir
    from ..detect import detect_session
    from ..io.calibration import read_calibration
    from ..io.video import open_session
    from ..reconstruct import reconstruct_detections

    session = open_session([demo_dir(demo)])
    assert session.calibration is not None
    rig = read_calibration(session.calibration)
    dets = detect_session(session, workers=workers).to_detections2d()
    recon = reconstruct_detections(dets, rig, session.sources[0].fps)
    people = np.where(np.isin(recon.status, (1,))[..., None], recon.points_3d, np.nan)  # triangulated joints only
    sel = np.isin(dets.frames, recon.frames)
    return FitData(rig, people, np.zeros((len(recon.frames), 0) + people.shape[2:]), dets.keypoints[:, sel],
                   dets.confidence[:, sel], dets.skeleton, 0.0)


def fit_blazepose_pose2sim(workers: int = 2) -> tuple[DetectorModel, ErrorSamples]:
    """Fit to polypose's embedded BlazePose on the Pose2Sim two-person demo (see ``pose2sim_fit_data``)."""
    return fit_to(pose2sim_fit_data(workers=workers), "blazepose_pose2sim",
                  "polypose's BlazePose (full, LiteRT) on the Pose2Sim Demo_MultiPerson videos against the "
                  "reprojection "
                  "of its own calibrated reconstruction (Qualisys calibration), BLAZEPOSE33 joints: residuals, a lower "
                  "bound on the real errors")


def _unannotated_people(dets: Detections2D, rig: Rig, sel: NDArray[np.bool_], people: FloatArray) -> FloatArray:
    """(T, Q, 14, 3) m: the people the calibrated pipeline reconstructs that no ground-truth person explains.

    Shelf's ground truth of frames 300-449 annotates actors 1 and 3 (3 in 78 of the 150 frames) while more people
    are in view; without this their detections would count as false positives.
    """
    from ..match.tracking import TrackingOptions
    from ..reconstruct import ReconstructOptions, reconstruct_detections
    from ..skeleton import BODY25, SHELF14, convert_joints

    # the tracking the shipped model was fitted with (refit it with scripts/fit_detector_model.py to change this)
    options = ReconstructOptions(tracking=TrackingOptions(per_joint_gates=False), link_fragments=False)
    recon = reconstruct_detections(dets, rig, fps=25.0, options=options)
    pts, _ = convert_joints(recon.points_3d[np.isin(recon.frames, dets.frames[sel])], BODY25, SHELF14)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        d = np.nanmean(np.linalg.norm(pts[:, :, None] - people[:, None], axis=-1), axis=-1)  # (T, Q, P)
    explained = np.nan_to_num(d, nan=np.inf).min(-1) < 0.3
    return np.where(explained[..., None, None], np.nan, pts)
