"""Camera extrinsics from the people in the scene (uncalibrated multi-view multi-person paper, §3.1-3.3).

Intrinsics are known (``intrinsics``: a Rig whose poses are ignored); the extrinsics are found in these steps:

1. **who is who across views, without geometry** — each per-camera track (a detector track id is one person
   over time) is described by its mean appearance (part colour histograms, Hellinger embedding) and the tracks of
   all cameras are clustered with the constrained clustering of §3.1 (at most one track per camera and person,
   ≥ 2 cameras per person; K = the most tracks any camera holds at once); without images, tracks are matched to
   a reference camera's by epipolar consistency (:func:`match_tracks_geometric`); either way each camera's people
   are then re-labelled where that makes all camera pairs together more consistent (:func:`relabel_consistently`);
2. **relative poses** — every camera pair gets 2D-2D correspondences from the matched people's confident joints
   over all frames, and an essential matrix with known intrinsics (``polypose.geometry.epipolar``);
3. **one rig** — incremental: a pair defines the frame (its baseline = 1), its correspondences are triangulated,
   and the other cameras are added best-connected first by PnP (RANSAC) on the triangulated joints,
   re-triangulating after each; this is the paper's self-validation in spirit (every new camera is checked against
   all cameras placed so far, not against one pair). It starts from the pair with the most inliers, or from the
   next pairs while some camera cannot be placed;
4. **bundle adjustment** (Eq. 6) of all cameras and joints, then metric scale from a body-size prior (the
   ankle-knee-hip-shoulder-eye chain is 0.897 of the stature: shank 0.246 + thigh 0.245 + hip-shoulder 0.288 +
   shoulder-eye 0.118 in Drillis-Contini proportions; each segment's median over the frames and sides it is seen
   in; stature 1.70 m unless given; no scale, NaN, when a segment is never seen) and a world frame with z up
   (the plane of the ankles is the floor) and the origin at the people's centre;
5. **who is who, checked** — each camera's people are re-labelled to the labelling that a PnP pose on the joints
   the *other* cameras triangulate explains best (:func:`rematch_tracks`), and steps 2-4 are redone when that
   changed the matching (kept if more observations then agree);
6. **each camera, checked by the others** — a camera whose observations a PnP pose on the other cameras' joints
   explains better than its own pose (:func:`other_pose_gain`) makes the status ``INCONSISTENT``: the reprojection
   error alone cannot tell (Shelf frames 300-349: camera 0 126° off at 1.2 px).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from enum import IntEnum

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from threadpoolctl import threadpool_limits

from ..camera import Camera, Rig
from ..conventions import FloatArray
from ..geometry import TriangulationOptions, triangulate_rig
from ..geometry.bundle import BundleAdjustOptions, BundleAdjustResult, bundle_adjust
from ..geometry.epipolar import RelativePose, relative_pose, rotation_angle_deg
from ..io.detections import Detections2D
from ..match.constrained import constrained_kmeans
from ..match.tracking import track_2d
from ..options import check_options
from ..skeleton import Skeleton

CHAIN = (("ankle", "knee"), ("knee", "hip"), ("hip", "shoulder"), ("shoulder", "eye"))  # each side's
CHAIN_FRACTION_OF_STATURE = 0.897
# Field of view across the image's long side assumed when a video's intrinsics are unknown: a middle guess, to be
# refined (the Pose2Sim demo's cameras: 59.5°, from their focal length of 1681 px; from 65° and from 50° the
# refinement reaches the same rig there).
DEFAULT_FOV_DEG = 65.0
# Triangulation of the matched joints while the rig is being found: a joint's worst views (over 15 px) are dropped.
ROBUST = TriangulationOptions(method="robust", max_reproj_error_px=15.0)


class CalibrationStatus(IntEnum):
    """Outcome of :func:`calibrate_from_people`."""

    OK = 0
    NO_MATCHES = 1  # fewer than 2 cameras share a person
    NO_PAIR = 2  # no camera pair gave a relative pose
    PARTIAL = 3  # some cameras could not be placed (their poses are the identity, flagged in ``placed``)
    POOR_FIT = 4  # a camera's median reprojection error exceeds ``max_median_error_px``: do not trust the rig
    INCONSISTENT = 5  # the other cameras' joints put a camera elsewhere (``other_pose_gain``): do not trust the rig


@dataclass(frozen=True)
class SelfCalibrationOptions:
    """Settings of :func:`calibrate_from_people`.

    Attributes
    ----------
    min_confidence : float
        Joints used as correspondences must be this confident in both views.
    min_track_frames : int
        Shorter per-camera tracks are ignored for matching.
    person_height_m : float
        Stature prior for the metric scale.
    max_error_px : float
        Inlier threshold of the essential matrix and PnP.
    match_error_px : float
        Inlier threshold when scoring track assignments without appearance: loose, since a detector's joints
        are ~10 px off (OpenPose on Shelf: 13 px median from the projected ground truth); on Shelf 4 px gave
        PCP 95.2, 8 px 97.3, 12 px 98.3.
    bundle : BundleAdjustOptions
    refine_rounds : int
        After the first bundle adjustment, rounds of: each detection's left and right joints exchanged where the
        exchange reprojects better (a detector flips a person seen from behind), observations farther than
        ``outlier_px`` (or 3x their camera's median) from their reprojection left out, bundle adjustment again.
    outlier_px : float
    max_chain_deg : float
        Self-validation (§3.2): a pair's relative rotation is compared with the chains through each third camera
        (R_cb R_ac); a pair that no chain confirms within this angle is not used to place cameras.
    confidence_weights : bool
        Weight each observation's squared reprojection error by its detection score in the bundle adjustments
        (Eq. 6's visibility v_ij made the detector's confidence). Off by default, as in the paper: measured
        against the 0/1 visibility it moves the cameras by 0.03-0.2° and not one way — Shelf 0.64-1.03° instead
        of 0.66-1.06°, Demo_MultiPerson 0.65-2.45° instead of 0.76-2.56°, but Demo_SinglePerson 0.81-1.86°
        instead of 0.71-1.68°.
    n_people : int or None
        How many people to match across views (K of §3.1); default: the most long tracks any camera holds at once.
    seed_pairs : int
        Step 3 starts from the pair with the most inliers; while some camera cannot be placed, from the next
        pairs, up to this many.
    max_other_pose_gain : float
        A camera whose observations the joints triangulated by the other cameras explain this many times better
        from another pose (PnP on them) than from its own makes the status ``INCONSISTENT``
        (:func:`other_pose_gain`). Measured: on Shelf windows of 50-150 frames (300-449 and 50-frame windows
        300-600) and both Pose2Sim demos, cameras within 3.4° of the reference 0.95-1.13; the two wrong rigs left
        (frames 300-349: camera 0 125.8° off at 1.2 px; 450-499: camera 4 28.8° off at 2.7 px) 1.71 and 2.02.
    relabel : bool
        After matching, each camera's people are re-labelled where that makes all camera pairs together more
        epipolar-consistent (:func:`relabel_consistently`, at ``max_error_px``).
    rematch : bool
        After the calibration, re-match each camera's tracks to the people the other cameras triangulate
        (:func:`rematch_tracks`) and calibrate again if that changed the matching; the result with more
        consistent observations is kept.
    max_median_error_px : float
        A camera whose median reprojection error after the bundle adjustment exceeds this makes the status
        ``POOR_FIT``. Measured: good calibrations 1.1-2.0 px (Shelf), 2.8-6.3 px (the Pose2Sim demos); the second
        half of Demo_SinglePerson alone (50 frames) converges to a wrong rig (110-124° off) at 12-34 px.

    The bundle adjustments' optional body terms are ``bundle.bone_weight_px_per_m`` (a person's bone keeps one
    length over the video) and ``bundle.smooth_weight_px_per_m`` (a joint's acceleration between consecutive
    frames), off by default: measured on Shelf 300-449 and both Pose2Sim demos they move the cameras by at most
    0.21° (Shelf camera 1: 1.05-1.08° for bone weights 0-1000 and smoothness 0-1000, 1.06° without).
    """

    min_confidence: float = 0.5
    min_track_frames: int = 10
    person_height_m: float = 1.70
    max_error_px: float = 4.0
    match_error_px: float = 12.0
    bundle: BundleAdjustOptions = field(default_factory=BundleAdjustOptions)
    refine_rounds: int = 2
    outlier_px: float = 15.0
    max_chain_deg: float = 5.0
    confidence_weights: bool = False
    n_people: int | None = None
    max_median_error_px: float = 10.0
    seed_pairs: int = 4
    max_other_pose_gain: float = 1.2
    relabel: bool = True
    rematch: bool = True

    def __post_init__(self) -> None:
        check_options(self, fractions=("min_confidence",),
                      positive=("person_height_m", "max_error_px", "match_error_px", "outlier_px", "max_chain_deg",
                                "max_median_error_px", "max_other_pose_gain"),
                      at_least={"min_track_frames": 2, "refine_rounds": 0, "seed_pairs": 1, "n_people": 1})


@dataclass(frozen=True, eq=False)
class SelfCalibration:
    """Result of :func:`calibrate_from_people`.

    Attributes
    ----------
    rig : Rig
        The cameras, world z up, metres (scale from the stature prior).
    status : CalibrationStatus
    placed : (C,) bool
    person_of_track : dict
        (camera index, track id) → person cluster.
    pairs : dict
        (a, b) → RelativePose of every camera pair tried.
    bundle : BundleAdjustResult or None
        In the frame of the reconstruction before the metric world (its rig holds the placed cameras only).
    scale_m : float
        Metres per unit of the first pair's baseline; NaN when the stature prior could not be applied (no
        ankle, knee, hip, shoulder or eye seen): the rig is then in units of that baseline.
    observations : (C, N, 2) px
        The joints the bundle adjustment used (NaN = not seen by that camera), one column per point.
    point_keys : (N,) int
        Which (frame, person, joint) each point is: ``np.unravel_index(point_keys, (T, n_people, J))``.
    n_people : int
        Number of person clusters.
    seed_pair : (int, int) or None
        The camera pair that started the incremental placement.
    chain_deg : dict
        (a, b) → the smallest disagreement (degrees) between the pair's rotation and a chain through a third
        camera (NaN: no chain); pairs over ``max_chain_deg`` were set aside.
    seconds : dict
        Wall time of each stage: ``matching`` (who is who across views), ``pairs`` (relative poses and their
        validation), ``placement`` (incremental PnP), ``bundle`` (first bundle adjustment), ``refine`` (the
        left/right and outlier rounds), ``world`` (metric scale and floor), ``check`` (:func:`other_pose_gain`)
        and ``rematch`` (the check of who is who against the cameras found; when it changed the matching, the
        stages of the calibration redone add to the first's).
    other_pose_gain : (C,)
        Per camera, :func:`other_pose_gain` of the final rig (NaN: not placed, or too few shared joints).
    """

    rig: Rig
    status: CalibrationStatus
    placed: NDArray[np.bool_]
    person_of_track: dict[tuple[int, int], int]
    pairs: dict[tuple[int, int], RelativePose]
    bundle: BundleAdjustResult | None
    scale_m: float
    observations: FloatArray = field(default_factory=lambda: np.zeros((0, 0, 2)))
    point_keys: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    n_people: int = 0
    seed_pair: tuple[int, int] | None = None
    chain_deg: dict[tuple[int, int], float] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    other_pose_gain: FloatArray = field(default_factory=lambda: np.zeros(0))


def match_tracks(dets: Detections2D, min_track_frames: int = 10, n_people: int | None = None
                 ) -> dict[tuple[int, int], int]:
    """Cluster the per-camera tracks of a video session into people by appearance, under §3.1's rules.

    Needs ``dets.appearance``; tracks are the detector's per-camera track ids. K = ``n_people`` if given, else the
    most long tracks any camera holds at once.
    """
    if dets.appearance is None:
        raise ValueError("matching without geometry needs appearance descriptors (detect with polypose)")
    keys, feats, views = [], [], []
    for c in range(len(dets.camera_names)):
        ids, counts = np.unique(dets.track_id[c][dets.track_id[c] >= 0], return_counts=True)
        for tid, n in zip(ids, counts, strict=True):
            if n < min_track_frames:
                continue
            sel = dets.track_id[c] == tid
            desc = dets.appearance[c][sel]  # (n, parts, bins)
            with np.errstate(invalid="ignore"):
                mean = np.nanmean(np.where(np.isfinite(desc), desc, np.nan), axis=0)
            feats.append(np.sqrt(np.nan_to_num(mean, nan=0.0)).ravel())  # Hellinger embedding
            keys.append((c, int(tid)))
            views.append(c)
    if not keys:
        return {}
    x, view = np.array(feats), np.array(views)
    seeds = _seeds(dets, keys, x, n_people)
    # once per video and tens of tracks: the exact integer programme costs milliseconds (bench-calibrate: the
    # per-view Hungarian + dissolving is up to 30% worse when people are seen in few views)
    labels, centres = constrained_kmeans(x, view, seeds, exact=True)
    frames_of = {k: set(np.nonzero((dets.track_id[k[0]] == k[1]).any(-1))[0].tolist()) for k in keys}
    # Rule 3 holds per time-freeze: a track that was left out because its camera already gave the person a
    # track may still be that person later (a detector track that broke and restarted). It joins the nearest
    # person whose tracks in its camera never overlap it in time, if it is as close as that person's members.
    for i in np.nonzero(labels < 0)[0]:
        d = np.linalg.norm(centres - x[i], axis=-1)
        for k in np.argsort(d):
            members = np.nonzero(labels == k)[0]
            if not len(members):
                continue
            spread = max((np.linalg.norm(x[m] - centres[k]) for m in members), default=0.0)
            clash = any(view[m] == view[i] and frames_of[keys[m]] & frames_of[keys[i]] for m in members)
            if not clash and d[k] <= 1.5 * spread + 1e-9:
                labels[i] = k
                break
    return {k: int(lab) for k, lab in zip(keys, labels, strict=True) if lab >= 0}


def match_tracks_geometric(dets: Detections2D, intrinsics: Rig, min_track_frames: int = 30,
                           min_confidence: float = 0.5, max_error_px: float = 4.0, max_hypotheses: int = 300,
                           n_people: int | None = None) -> dict[tuple[int, int], int]:
    """Match per-camera tracks to a reference camera's tracks by epipolar consistency (no appearance needed).

    The reference is the camera whose K longest tracks cover the most frames (K = ``n_people`` if given, else the
    typical number of people tracked at once). For every other camera, each of its n longest tracks goes to one
    reference track or to none — tracks that overlap in time never to the same one (Rule 3 per time-freeze) — and
    the hypothesis whose pooled joint correspondences fit one essential matrix with the most inliers wins
    (exhaustive: n is the most tracks with (K + 1)^n ≤ ``max_hypotheses``). The camera's shorter tracks are then
    added one at a time, longest first: for each reference track (not overlapping in time with the tracks already
    given to it), one essential matrix is fitted to the pooled correspondences plus the candidate's, and the
    candidate joins the reference track whose correspondences that matrix accepts best (inliers minus outliers, if
    positive): K fits per track instead of a factor K + 1 on the hypotheses. Shelf's 301 frames hold up to 14 long
    tracks per camera and 5 people: 6^14 hypotheses would never end. (Judging the shorter tracks under the best
    hypothesis' own essential matrix failed: fitted on a few seconds of two people it is not the rig's, and later
    pieces disagree with it.)
    """
    C = len(dets.camera_names)
    long_tracks = []
    for c in range(C):
        ids, n = np.unique(dets.track_id[c][dets.track_id[c] >= 0], return_counts=True)
        long_tracks.append([int(i) for i, m in sorted(zip(ids, n, strict=True), key=lambda v: -v[1])
                            if m >= min_track_frames])
    frames = {(c, tid): (dets.track_id[c] == tid).any(-1) for c in range(C) for tid in long_tracks[c]}
    simultaneous = [int(np.max(np.sum([frames[(c, tid)] for tid in long_tracks[c]], axis=0)))
                    if long_tracks[c] else 0 for c in range(C)]
    K = n_people if n_people is not None else max(int(np.median(simultaneous)), 1)
    ref = int(np.argmax([sum(frames[(c, tid)].sum() for tid in long_tracks[c][:K]) for c in range(C)]))
    refs = long_tracks[ref][:K]
    out = {(ref, tid): k for k, tid in enumerate(refs)}
    for c in range(C):
        if c == ref or not long_tracks[c]:
            continue
        n_head = max(1, int(np.floor(np.log(max_hypotheses) / np.log(len(refs) + 1) + 1e-9)))
        head, tail = long_tracks[c][:n_head], long_tracks[c][n_head:]
        best, best_score = None, -1
        for hyp in itertools.product(range(-1, len(refs)), repeat=len(head)):
            if all(h < 0 for h in hyp) or _overlapping(hyp, head, c, frames):
                continue
            mapping = {**{(ref, tid): k for k, tid in enumerate(refs)},
                       **{(c, tid): h for tid, h in zip(head, hyp, strict=True) if h >= 0}}
            xa, xb = _correspondences(dets, mapping, ref, c, min_confidence)
            score = _epipolar_score(xa, xb, intrinsics[ref], intrinsics[c], max_error_px)
            if score > best_score:
                best, best_score = hyp, score
        if best is None:
            continue
        mine = {tid: h for tid, h in zip(head, best, strict=True) if h >= 0}
        base = {(ref, tid): k for k, tid in enumerate(refs)}
        for tid in tail:  # greedy, longest first: the reference track its correspondences agree with best
            agreement = {}
            pooled = {**base, **{(c, o): h for o, h in mine.items()}}
            xa, xb = _correspondences(dets, pooled, ref, c, min_confidence)
            for k in range(len(refs)):
                if any(h == k and (frames[(c, o)] & frames[(c, tid)]).any() for o, h in mine.items()):
                    continue
                ya, yb = _correspondences(dets, {(ref, refs[k]): 0, (c, tid): 0}, ref, c, min_confidence)
                if not len(ya):
                    continue
                inl = _epipolar_inliers(np.concatenate([xa, ya]), np.concatenate([xb, yb]), intrinsics[ref],
                                        intrinsics[c], max_error_px)
                if inl is not None:  # the candidate's own rows, judged by the essential matrix of all of them
                    agreement[k] = 2 * int(inl[len(xa):].sum()) - len(ya)
            k_best = max(agreement, key=lambda k: agreement[k], default=None)
            if k_best is not None and agreement[k_best] > 0:
                mine[tid] = k_best
        out.update({(c, tid): h for tid, h in mine.items()})
    return out


def relabel_consistently(dets: Detections2D, intrinsics: Rig, person_of_track: dict[tuple[int, int], int],
                         min_confidence: float = 0.5, max_error_px: float = 4.0, max_rounds: int = 20
                         ) -> dict[tuple[int, int], int]:
    """Who is who, judged by every camera pair at once: each camera's people re-labelled by steepest ascent.

    Matching each camera to one reference camera judges it by one pair; two people moving alike can fit that
    pair's essential matrix exchanged (Shelf frames 375-449: camera 4's two actors exchanged). Here the objective
    is the sum over *all* camera pairs of the inliers minus outliers of an essential matrix fitted to the pair's
    correspondences (``max_error_px``: strict, since with a loose threshold a freely fitted matrix accepts wrong
    pairings too — on those frames 12 px preferred a wrong labelling, 4 and 8 px the right one). A move
    exchanges two labels within one camera (or gives one of its people an unused label); the best move over all
    cameras is taken while it raises the objective. Correspondences are gathered once per pair and label pair.
    """
    C = len(dets.camera_names)
    labels = sorted(set(person_of_track.values()))
    if len(labels) < 2 or len({c for c, _ in person_of_track}) < 2:
        return dict(person_of_track)
    K = max(labels) + 1
    blocks = {(a, b): _label_blocks(dets, person_of_track, a, b, min_confidence)
              for a in range(C) for b in range(a + 1, C)}
    sigma = np.tile(np.arange(K), (C, 1))  # sigma[c, original label] = current label

    memo: dict[tuple[int, int, frozenset[tuple[int, int]]], int] = {}

    def pair_score(a: int, b: int, sa: NDArray[np.int64], sb: NDArray[np.int64]) -> int:
        used = frozenset(k for k in blocks[(a, b)] if sa[k[0]] == sb[k[1]])
        if (a, b, used) not in memo:  # a move elsewhere leaves this pair's correspondences as they were
            xa = np.concatenate([blocks[(a, b)][k][0] for k in used] or [np.zeros((0, 2))])
            xb = np.concatenate([blocks[(a, b)][k][1] for k in used] or [np.zeros((0, 2))])
            memo[(a, b, used)] = _epipolar_score(xa, xb, intrinsics[a], intrinsics[b], max_error_px) if used else 0
        return memo[(a, b, used)]

    def camera_score(c: int, s: NDArray[np.int64]) -> int:
        return sum(pair_score(min(c, d), max(c, d), *((s, sigma[d]) if c < d else (sigma[d], s)))
                   for d in range(C) if d != c)

    own = [sorted({k for (cam, _), k in person_of_track.items() if cam == c}) for c in range(C)]
    current = [camera_score(c, sigma[c]) for c in range(C)]
    for _ in range(max_rounds):
        best_gain, best_move = 0, None
        for c in range(C):
            for i, j in itertools.combinations(range(K), 2):
                if i not in own[c] and j not in own[c]:
                    continue
                s = sigma[c].copy()
                s[[i, j]] = s[[j, i]]
                gain = camera_score(c, s) - current[c]
                if gain > best_gain:
                    best_gain, best_move = gain, (c, s)
        if best_move is None:
            break
        c, s = best_move
        sigma[c] = s
        current = [camera_score(c, sigma[c]) for c in range(C)]
    return {key: int(sigma[key[0], k]) for key, k in person_of_track.items()}


def _label_blocks(dets: Detections2D, person_of_track: dict[tuple[int, int], int], a: int, b: int,
                  min_conf: float) -> dict[tuple[int, int], tuple[FloatArray, FloatArray]]:
    """(person in a, person in b) → pixels (M, 2) in a and b of confident joints seen in the same frame."""
    out: dict[tuple[int, int], tuple[list[FloatArray], list[FloatArray]]] = {}
    for ka, kb, xa, xb in _joint_pairs(dets, person_of_track, a, b, min_conf):
        rows = out.setdefault((ka, kb), ([], []))
        rows[0].append(xa)
        rows[1].append(xb)
    return {k: (np.concatenate(xa), np.concatenate(xb)) for k, (xa, xb) in out.items()}


def _overlapping(hyp: tuple[int, ...], tracks: list[int], c: int, frames: dict[tuple[int, int], NDArray[np.bool_]]
                 ) -> bool:
    for i in range(len(tracks)):
        for j in range(i + 1, len(tracks)):
            if hyp[i] >= 0 and hyp[i] == hyp[j] and (frames[(c, tracks[i])] & frames[(c, tracks[j])]).any():
                return True
    return False


def _epipolar_inliers(xa: FloatArray, xb: FloatArray, cam_a: Camera, cam_b: Camera, max_error_px: float
                      ) -> NDArray[np.bool_] | None:
    """Inlier mask of the best essential matrix (fast RANSAC: for comparing track assignments, not a pose)."""
    if len(xa) < 8:
        return None
    na = cam_a.pixels_to_normalized(cam_a.undistort_points(xa))
    nb = cam_b.pixels_to_normalized(cam_b.undistort_points(xb))
    cv2.setRNGSeed(0)
    E, mask = cv2.findEssentialMat(na, nb, np.eye(3), method=cv2.RANSAC, prob=0.999,
                                   threshold=max_error_px / float(cam_b.K[0, 0]), maxIters=300)
    return None if E is None else mask.ravel() > 0


def _epipolar_score(xa: FloatArray, xb: FloatArray, cam_a: Camera, cam_b: Camera, max_error_px: float) -> int:
    """Inliers minus outliers of the best essential matrix: a wrong assignment adds more outliers than inliers."""
    inl = _epipolar_inliers(xa, xb, cam_a, cam_b, max_error_px)
    if inl is None:
        return -len(xa) if len(xa) < 8 else 0
    return 2 * int(inl.sum()) - len(xa)


def _seeds(dets: Detections2D, keys: list[tuple[int, int]], x: FloatArray, n_people: int | None = None
           ) -> FloatArray:
    """K initial centres: the tracks of the frame and camera that see the most (long-tracked) people at once.

    With ``n_people``: the longest of those if there are more; if fewer, the tracks farthest from the centres so
    far are added (farthest-point seeding).
    """
    index = {k: i for i, k in enumerate(keys)}
    best: list[int] = []
    for c in range(len(dets.camera_names)):
        for t in range(dets.track_id.shape[1]):
            here = [index[(c, int(tid))] for tid in dets.track_id[c, t] if (c, int(tid)) in index]
            if len(here) > len(best):
                best = here
    best = best or [0]
    if n_people is None:
        return x[best]
    length = {i: int((dets.track_id[k[0]] == k[1]).sum()) for k, i in index.items()}
    best = sorted(best, key=lambda i: -length[i])[:n_people]
    while len(best) < min(n_people, len(x)):
        d = np.min(np.linalg.norm(x[:, None] - x[best][None], axis=-1), axis=1)
        d[best] = -1.0
        best.append(int(np.argmax(d)))
    return x[best]


def _joint_pairs(dets: Detections2D, person_of_track: dict[tuple[int, int], int], a: int, b: int, min_conf: float
                 ) -> Iterator[tuple[int, int, FloatArray, FloatArray]]:
    """Every pair of matched detections in cameras a and b of one frame, in frame order.

    Yields (person in a, person in b, pixels (M, 2) in a, pixels (M, 2) in b) of the joints confident in both.
    """
    for t in range(dets.confidence.shape[1]):
        for pa in np.nonzero(dets.track_id[a, t] >= 0)[0]:
            ka = person_of_track.get((a, int(dets.track_id[a, t, pa])))
            if ka is None:
                continue
            for pb in np.nonzero(dets.track_id[b, t] >= 0)[0]:
                kb = person_of_track.get((b, int(dets.track_id[b, t, pb])))
                if kb is None:
                    continue
                ok = (dets.confidence[a, t, pa] >= min_conf) & (dets.confidence[b, t, pb] >= min_conf)
                yield ka, kb, dets.keypoints[a, t, pa, ok], dets.keypoints[b, t, pb, ok]


def _correspondences(dets: Detections2D, person_of_track: dict[tuple[int, int], int], a: int, b: int,
                     min_conf: float) -> tuple[FloatArray, FloatArray]:
    """Pixels (M, 2) in a and b of the same person's same joint in the same frame."""
    pairs = [(xa, xb) for ka, kb, xa, xb in _joint_pairs(dets, person_of_track, a, b, min_conf) if ka == kb]
    if not pairs:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])


def _observation_grid(dets: Detections2D, person_of_track: dict[tuple[int, int], int], min_conf: float,
                      confidence: bool = False) -> FloatArray:
    """(C, T, people, J, 2) each matched person's confident joints, NaN elsewhere (``confidence``: their scores)."""
    C, T, _, J = dets.confidence.shape
    n_people = max(person_of_track.values()) + 1 if person_of_track else 0
    obs = np.full((C, T, max(n_people, 1), J, 2), np.nan)
    for c in range(C):
        for t in range(T):
            for p in np.nonzero(dets.track_id[c, t] >= 0)[0]:
                person = person_of_track.get((c, int(dets.track_id[c, t, p])))
                if person is None:
                    continue
                ok = dets.confidence[c, t, p] >= min_conf
                obs[c, t, person, ok] = (dets.confidence[c, t, p, ok, None] if confidence
                                         else dets.keypoints[c, t, p, ok])
    return obs


def _shared(grid: FloatArray) -> tuple[FloatArray, NDArray[np.int64]]:
    """(C, N, 2) the grid's (frame, person, joint) points seen by two or more cameras, and their flat keys."""
    flat = grid.reshape(grid.shape[0], -1, 2)
    shared = np.isfinite(flat).all(-1).sum(0) >= 2
    return flat[:, shared], np.nonzero(shared)[0]


def _refine_observations(grid: FloatArray, rig: Rig, cams: list[int], X: FloatArray, keys: NDArray[np.int64],
                         flip: NDArray[np.intp], outlier_px: float) -> FloatArray:
    """Left/right exchanges and outliers out of ``grid`` (C, T, P, J, 2).

    Judged against the points ``X`` (N, 3) at ``keys`` seen by ``rig`` (the cameras ``cams`` of the grid).
    Returns the cleaned grid.
    """
    T, P, J = grid.shape[1:4]
    pts = np.full((T * P * J, 3), np.nan)
    pts[keys] = X
    pts = pts.reshape(T, P, J, 3)
    out = grid.copy()
    lr = flip != np.arange(J)
    for i, c in enumerate(cams):
        cam = rig[i]
        with np.errstate(invalid="ignore"):
            proj = cam.project(np.nan_to_num(pts)).reshape(T, P, J, 2)
            proj[~np.isfinite(pts).all(-1) | (cam.world_to_cam(np.nan_to_num(pts))[..., 2] <= 0)] = np.nan
            e_keep = np.linalg.norm(proj - out[c], axis=-1)  # (T, P, J)
            e_flip = np.linalg.norm(proj - out[c][:, :, flip], axis=-1)
        both = np.isfinite(e_keep) & np.isfinite(e_flip) & lr
        n = both.sum(-1)
        keep = np.where(both, e_keep, 0.0).sum(-1)
        swap = np.where(both, e_flip, 0.0).sum(-1)
        do = (n >= 4) & (swap < 0.5 * keep)
        out[c][do] = out[c][do][:, flip]
        with np.errstate(invalid="ignore"):
            err = np.linalg.norm(proj - out[c], axis=-1)
            limit = max(outlier_px, 3.0 * float(np.nanmedian(err))) if np.isfinite(err).any() else outlier_px
            bad = err > limit
        out[c][bad] = np.nan
    return out


def calibrate_from_people(dets: Detections2D, intrinsics: Rig, options: SelfCalibrationOptions | None = None
                          ) -> SelfCalibration:
    """Extrinsics of ``intrinsics``' cameras (matched to ``dets`` by name) from the people they see.

    Deterministic for a given input: OpenCV's RANSAC and USAC seed themselves per call, and BLAS runs on one
    thread here, because OpenBLAS's multi-threaded kernels sum in another order (Shelf 300-449 gave other bits
    at 2 threads than at 1, and the incremental placement and the re-matching can amplify such differences
    into another rig). The matrices are small: one thread costs nothing measurable (10.6 s vs 10.8 s).
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _calibrate_from_people(dets, intrinsics, options)


def _calibrate_from_people(dets: Detections2D, intrinsics: Rig, options: SelfCalibrationOptions | None
                           ) -> SelfCalibration:
    opts = options or SelfCalibrationOptions()
    rig = intrinsics.subset(list(dets.camera_names))
    C = len(rig)
    seconds: dict[str, float] = {}
    clock = [time.perf_counter()]

    def lap(stage: str) -> None:
        now = time.perf_counter()
        seconds[stage] = seconds.get(stage, 0.0) + now - clock[0]  # (a second calibration adds to its stages)
        clock[0] = now

    if dets.appearance is not None:
        person_of_track = match_tracks(dets, opts.min_track_frames, opts.n_people)
    else:  # no images (e.g. detections from files): tracks from 2D motion, matched by epipolar consistency
        if (dets.track_id < 0).all():
            ids = np.stack([track_2d(dets.keypoints[c], dets.confidence[c]) for c in range(C)])
            dets = Detections2D(dets.skeleton, dets.camera_names, dets.frames, dets.keypoints, dets.confidence, ids)
        person_of_track = match_tracks_geometric(dets, rig, min_confidence=opts.min_confidence,
                                                 max_error_px=opts.match_error_px, n_people=opts.n_people)
    if opts.relabel:
        person_of_track = relabel_consistently(dets, rig, person_of_track, opts.min_confidence, opts.max_error_px)
    lap("matching")
    cal = _calibrate_matched(dets, rig, person_of_track, opts, lap)
    if opts.rematch and cal.bundle is not None:
        # Who is who, checked against the cameras found: a camera whose tracks were matched to the wrong people
        # (Shelf frames 300-374: camera 0's two actors exchanged, the rig 129° off at 1.1 px) is re-matched to
        # the people triangulated by the other cameras, and the calibration redone when that changed anything.
        for _ in range(3):
            again = rematch_tracks(dets, cal.rig, cal.person_of_track, opts.min_confidence, opts.match_error_px,
                                   cal.placed)
            lap("rematch")
            if again == cal.person_of_track:
                break
            second = _calibrate_matched(dets, rig, again, opts, lap)
            if second.bundle is None or _n_observations(second) <= _n_observations(cal):
                break
            cal = second
    return replace(cal, seconds=seconds)


def _n_observations(cal: SelfCalibration) -> int:
    return int(np.isfinite(cal.observations).all(-1).sum())


def _calibrate_matched(dets: Detections2D, rig: Rig, person_of_track: dict[tuple[int, int], int],
                       opts: SelfCalibrationOptions, lap: Callable[[str], None]) -> SelfCalibration:
    """Steps 2-4 (relative poses, one rig, bundle adjustment, metric world) once the tracks are matched."""
    C = len(rig)
    identity = intrinsics_only(rig)
    if len({c for c, _ in person_of_track}) < 2:
        return SelfCalibration(identity, CalibrationStatus.NO_MATCHES, np.zeros(C, bool), person_of_track, {}, None,
                               float("nan"))
    pairs: dict[tuple[int, int], RelativePose] = {}
    for a in range(C):
        for b in range(a + 1, C):
            xa, xb = _correspondences(dets, person_of_track, a, b, opts.min_confidence)
            pairs[(a, b)] = relative_pose(xa, xb, rig[a], rig[b], opts.max_error_px)
    good = {k: v for k, v in pairs.items() if v.ok}
    if not good:
        return SelfCalibration(identity, CalibrationStatus.NO_PAIR, np.zeros(C, bool), person_of_track, pairs, None,
                               float("nan"))
    chain = chain_consistency(good, C)
    validated = {k: v for k, v in good.items() if not chain[k] > opts.max_chain_deg}  # NaN (no chain) is kept
    good = validated or good
    lap("pairs")
    grid = _observation_grid(dets, person_of_track, opts.min_confidence)
    conf_grid = (_observation_grid(dets, person_of_track, opts.min_confidence, confidence=True)[..., 0]
                 if opts.confidence_weights else None)
    obs, keys = _shared(grid)
    placed_rig, placed, seed = _place(rig, good, obs, opts)
    X = _triangulate(placed_rig, obs, placed)
    sub = [c for c in range(C) if placed[c]]
    lap("placement")

    def weights(keys: NDArray[np.int64]) -> FloatArray | None:
        return conf_grid.reshape(C, -1)[sub][:, keys] if conf_grid is not None else None

    def adjust(start: Rig, X: FloatArray, obs: FloatArray, keys: NDArray[np.int64]) -> BundleAdjustResult:
        if not (opts.bundle.bone_weight_px_per_m > 0 or opts.bundle.smooth_weight_px_per_m > 0):
            return bundle_adjust(start, X, obs, opts.bundle, weights=weights(keys))
        bones, groups, smooth = body_terms(keys, grid.shape[1:4], dets.skeleton, dets.frames)
        return bundle_adjust(start, X, obs, opts.bundle, bones=bones, bone_groups=groups,
                             weights=weights(keys), smooth=smooth)

    ba = adjust(placed_rig.subset(sub), X, obs[sub], keys)
    lap("bundle")
    flip = dets.skeleton.flip_permutation
    for _ in range(opts.refine_rounds):
        grid = _refine_observations(grid, ba.rig, sub, ba.points_3d, keys, flip, opts.outlier_px)
        obs, keys = _shared(grid)
        X = triangulate_rig(ba.rig, obs[sub], None, ROBUST).points_3d
        ba = adjust(ba.rig, X, obs[sub], keys)
    lap("refine")
    cams = list(placed_rig)
    for i, c in enumerate(sub):
        cams[c] = ba.rig[i]
    out_rig = Rig(tuple(cams))
    out_rig, scale = _metric_world(out_rig, ba.points_3d, keys, dets, opts.person_height_m)
    lap("world")
    gain = np.full(C, np.nan)
    gain[sub] = other_pose_gain(ba.rig, obs[sub], opts.match_error_px)
    lap("check")
    status = calibration_status(placed, gain, ba.median_error_px, opts)
    return SelfCalibration(out_rig, status, placed, person_of_track, pairs, ba, scale, obs, keys,
                           max(person_of_track.values()) + 1, seed, chain, other_pose_gain=gain)


def calibration_status(placed: NDArray[np.bool_], gain: FloatArray, median_error_px: FloatArray,
                       opts: SelfCalibrationOptions) -> CalibrationStatus:
    """The status of a placed and adjusted rig, worst first.

    ``POOR_FIT`` when a camera's median reprojection error exceeds ``max_median_error_px`` (or nothing was
    fitted), ``INCONSISTENT`` when a camera's :func:`other_pose_gain` exceeds ``max_other_pose_gain``,
    ``PARTIAL`` when some camera was not placed, else ``OK``.
    """
    if not (np.nanmax(median_error_px, initial=0.0) <= opts.max_median_error_px):  # NaN (nothing fitted) too
        return CalibrationStatus.POOR_FIT
    if np.nanmax(gain, initial=0.0) > opts.max_other_pose_gain:
        return CalibrationStatus.INCONSISTENT
    return CalibrationStatus.OK if placed.all() else CalibrationStatus.PARTIAL


def other_pose_gain(rig: Rig, obs: FloatArray, max_error_px: float = 12.0) -> FloatArray:
    """(C,) per camera: how many times more of its observations another pose explains than its own.

    The joints ``obs`` (C, N, 2) are triangulated from the *other* cameras; PnP (RANSAC, then Levenberg-Marquardt;
    ``max_error_px``) finds the camera's pose on them, and the observations within ``max_error_px`` of those joints
    are counted under that pose and under the camera's own. A right camera's own pose (from the bundle adjustment
    of all cameras) explains as many or more; a camera stuck in a wrong minimum of the bundle adjustment fits its
    observations with joints of its own making (Shelf frames 300-349: camera 0, one actor in view, 125° off at
    1.2 px) that the other cameras' joints contradict. NaN where fewer than two other cameras or 12 shared joints.
    """
    out = np.full(len(rig), np.nan)
    for c in range(len(rig)):
        others = [o for o in range(len(rig)) if o != c]
        if len(others) < 2:
            break
        X = triangulate_rig(rig.subset([rig.names[o] for o in others]), obs[others], None, ROBUST).points_3d
        use = np.isfinite(X).all(-1) & np.isfinite(obs[c]).all(-1)
        pose = _pnp(rig[c], X[use], obs[c, use], max_error_px) if use.sum() >= 12 else None
        if pose is None:
            continue
        there = replace(rig[c], R_cam_from_world=pose[0], t_cam_from_world=pose[1])
        own, other = (_agreeing(cam, X[use], obs[c, use], max_error_px) for cam in (rig[c], there))
        out[c] = other / max(own, 1)
    return out


def _agreeing(cam: Camera, X: FloatArray, x: FloatArray, max_error_px: float) -> int:
    """How many of the pixels ``x`` (N, 2) lie within ``max_error_px`` of ``cam``'s projection of ``X`` (N, 3)."""
    with np.errstate(invalid="ignore"):
        err = np.linalg.norm(cam.project(X) - x, axis=-1)
        front = cam.world_to_cam(X)[:, 2] > 0
    return int((front & (err < max_error_px)).sum())


def rematch_tracks(dets: Detections2D, rig: Rig, person_of_track: dict[tuple[int, int], int],
                   min_confidence: float = 0.5, max_error_px: float = 12.0,
                   placed: NDArray[np.bool_] | None = None, max_exhaustive: int = 24
                   ) -> dict[tuple[int, int], int]:
    """Each camera's matched people re-labelled to the labelling that a camera pose explains best.

    For camera c, the people's joints are triangulated from the *other* cameras of ``rig``; then ways of giving
    c's person groups (its tracks, grouped by their current person) to the people are scored by PnP (RANSAC,
    ``max_error_px``) of c's detections against the people's joints, and the labelling with the most inliers is
    kept: every way when there are at most ``max_exhaustive``, else steepest ascent from the current labelling
    over exchanges of two groups' people (or a group given a person c does not hold). Shelf's 301 frames hold 5
    people: 120 labellings for each camera made the check 14.8 s (0.8 s by the ascent, the same result). c's own
    pose is not used (a camera matched wrongly was placed wrongly too). Cameras with fewer than two other
    ``placed`` cameras keep their matches.
    """
    C = len(dets.camera_names)
    grid = _observation_grid(dets, person_of_track, min_confidence)  # (C, T, K, J, 2)
    K = grid.shape[2]
    ok = np.ones(C, bool) if placed is None else np.asarray(placed, bool)
    out = dict(person_of_track)
    for c in range(C):
        others = [o for o in range(C) if o != c and ok[o]]
        groups = sorted({k for (cam, _), k in person_of_track.items() if cam == c})
        if len(others) < 2 or not groups:
            continue
        X = triangulate_rig(rig.subset([rig.names[o] for o in others]), grid[others], None,
                            ROBUST).points_3d  # (T, K, J, 3)
        x = grid[c]  # (T, K, J, 2): c's detections under the current labels

        current = tuple(groups)
        best, gain = _best_labelling(rig[c], X, x, groups, K, max_error_px, max_exhaustive)
        if best != current and gain > 0:
            relabel = dict(zip(groups, best, strict=True))
            for key, k in person_of_track.items():
                if key[0] == c:
                    out[key] = relabel[k]
    return out


def _best_labelling(cam: Camera, X: FloatArray, x: FloatArray, groups: list[int], K: int, max_error_px: float,
                    max_exhaustive: int) -> tuple[tuple[int, ...], int]:
    """The labelling of :func:`rematch_tracks` for one camera, and its inliers beyond the current labelling's."""
    score: dict[tuple[int, ...], int] = {}

    def scored(h: tuple[int, ...]) -> int:
        if h not in score:
            score[h] = _labelling_inliers(cam, X, x, groups, h, max_error_px)
        return score[h]

    current = tuple(groups)
    if math.perm(K, len(groups)) <= max_exhaustive:
        best = max(itertools.permutations(range(K), len(groups)), key=lambda h: (scored(h), h == current))
    else:
        best = current
        while True:
            step = max(_exchanges(best, K), key=scored)
            if scored(step) <= scored(best):
                break
            best = step
    return best, scored(best) - scored(current)


def _exchanges(labels: tuple[int, ...], K: int) -> list[tuple[int, ...]]:
    """The labellings one exchange away: two positions' people swapped, or one position given an unused person."""
    out = []
    for i, j in itertools.combinations(range(len(labels)), 2):
        h = list(labels)
        h[i], h[j] = h[j], h[i]
        out.append(tuple(h))
    for i in range(len(labels)):
        out += [labels[:i] + (k,) + labels[i + 1:] for k in range(K) if k not in labels]
    return out


def _labelling_inliers(cam: Camera, X: FloatArray, x: FloatArray, groups: list[int], labels: tuple[int, ...],
                       max_error_px: float) -> int:
    """PnP inliers of ``cam``'s detections ``x`` (T, K, J, 2), group ``groups[i]`` taken as person ``labels[i]``."""
    pts3, pts2 = [], []
    for g, k in zip(groups, labels, strict=True):
        use = np.isfinite(x[:, g]).all(-1) & np.isfinite(X[:, k]).all(-1)
        pts3.append(X[:, k][use])
        pts2.append(x[:, g][use])
    P3, P2 = np.concatenate(pts3), np.concatenate(pts2)
    if len(P3) < 12:
        return 0
    found = _pnp_ransac(cam, P3, P2, max_error_px, iterations=500)
    return len(found[2]) if found is not None else 0


def body_terms(keys: NDArray[np.int64], shape: tuple[int, int, int], skeleton: Skeleton, frames: ArrayLike
               ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The bundle adjustment's body terms over the points ``keys`` (flat indices) of a (T, people, J) grid.

    Returns the bones (M, 2) as indices into ``keys``, each one's group (the same bone of the same person: one length),
    and the smoothness triples (S, 3): one joint of one person in three consecutive frames (frame numbers one
    apart, so a gap in the video breaks a triple).
    """
    T, P, J = shape
    index = np.full(T * P * J, -1, np.int64)
    index[keys] = np.arange(len(keys))
    grid = index.reshape(T, P, J)
    bone_idx = skeleton.bone_indices
    pairs = np.stack([grid[:, :, bone_idx[:, 0]], grid[:, :, bone_idx[:, 1]]], -1)  # (T, P, nb, 2)
    groups = np.broadcast_to(np.arange(P)[:, None] * len(bone_idx) + np.arange(len(bone_idx)), pairs.shape[:3])
    ok = (pairs >= 0).all(-1)
    step = np.diff(np.asarray(frames)) == 1
    consecutive = step[:-1] & step[1:]  # (T-2,) frames t, t+1, t+2 follow one another
    triples = np.stack([grid[:-2], grid[1:-1], grid[2:]], -1)[consecutive]  # (S', P, J, 3)
    triples = triples.reshape(-1, 3)
    return pairs[ok], groups[ok], triples[(triples >= 0).all(-1)]


def chain_consistency(pairs: dict[tuple[int, int], RelativePose], n_cameras: int) -> dict[tuple[int, int], float]:
    """The paper's self-validation of relative poses: each pair's rotation against the chains through third cameras.

    For each pair (a, b): the smallest angle between R_ba and R_bc R_ca over every third camera c with both pairs
    estimated (NaN: none). A wrong pair disagrees with every chain; a right one agrees with at least one chain
    whose pairs are right too.
    """
    def rot(i: int, j: int) -> FloatArray | None:  # R_j_from_i
        if (i, j) in pairs:
            return pairs[(i, j)].R_b_from_a
        if (j, i) in pairs:
            return pairs[(j, i)].R_b_from_a.T
        return None

    out = {}
    for (a, b), rp in pairs.items():
        errs = []
        for c in range(n_cameras):
            r_ac, r_cb = (rot(a, c), rot(c, b)) if c not in (a, b) else (None, None)
            if r_ac is not None and r_cb is not None:
                errs.append(rotation_angle_deg(rp.R_b_from_a, r_cb @ r_ac))
        out[(a, b)] = min(errs) if errs else float("nan")
    return out


def default_intrinsics(names: list[str] | tuple[str, ...], sizes: list[tuple[int, int]], focal_px: float | None = None,
                       fov_deg: float = DEFAULT_FOV_DEG) -> Rig:
    """Cameras of unknown intrinsics: principal point at the image centre, no distortion, square pixels.

    The focal length is ``focal_px`` if given, else the one that spans ``fov_deg`` across the long side of each
    image: f = (long side / 2) / tan(fov / 2). Calibrate such a rig with ``BundleAdjustOptions(refine_focal=True)``.
    """
    if focal_px is not None and not focal_px > 0:
        raise ValueError(f"focal length must be > 0 px, got {focal_px}")
    if not 1.0 < fov_deg < 179.0:
        raise ValueError(f"field of view must be between 1 and 179 degrees, got {fov_deg}")
    cams = []
    for name, (w, h) in zip(names, sizes, strict=True):
        f = focal_px if focal_px is not None else 0.5 * max(w, h) / np.tan(np.radians(fov_deg) / 2)
        K = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
        cams.append(Camera(name, K, np.zeros(5), np.eye(3), np.zeros(3), (int(w), int(h))))
    return Rig(tuple(cams))


def intrinsics_only(rig: Rig) -> Rig:
    """The same cameras with their poses reset to the identity: what a calibration from people starts from."""
    return Rig(tuple(replace(c, R_cam_from_world=np.eye(3), t_cam_from_world=np.zeros(3)) for c in rig))


def _triangulate(rig: Rig, obs: FloatArray, placed: NDArray[np.bool_]) -> FloatArray:
    o = np.where(placed[:, None, None], obs, np.nan)
    return triangulate_rig(rig, o, None, ROBUST).points_3d


def _place(rig: Rig, good: dict[tuple[int, int], RelativePose], obs: FloatArray, opts: SelfCalibrationOptions
           ) -> tuple[Rig, NDArray[np.bool_], tuple[int, int]]:
    """Step 3 from the pair with the most inliers; from the next pairs while some camera cannot be placed.

    On Shelf frames 400-449 the pair with the most inliers was 20° off, cameras 1 and 4 could not be placed on
    its points, and the rig that came out of it was 20-49° off; the second pair places all five (0.9-2.2° after the
    bundle adjustment). The first seed that places every camera is kept, else the one that places the most.
    """
    best: tuple[Rig, NDArray[np.bool_], tuple[int, int]] | None = None
    for pair in sorted(good, key=lambda k: -int(good[k].inliers.sum()))[:max(opts.seed_pairs, 1)]:
        found = _incremental(rig, pair, good[pair], obs, opts)
        if best is None or found[1].sum() > best[1].sum():
            best = found
        if best[1].all():
            break
    assert best is not None  # ``good`` is not empty
    return best


def _incremental(rig: Rig, seed: tuple[int, int], best: RelativePose, obs: FloatArray, opts: SelfCalibrationOptions
                 ) -> tuple[Rig, NDArray[np.bool_], tuple[int, int]]:
    """Place the ``seed`` pair by its relative pose, then every other camera by PnP on the points triangulated so far.

    Returns the rig, which cameras were placed, and the seed pair.
    """
    C = len(rig)
    a, b = seed
    cams = list(intrinsics_only(rig))
    cams[b] = replace(cams[b], R_cam_from_world=best.R_b_from_a, t_cam_from_world=best.t_b_from_a)
    placed = np.zeros(C, bool)
    placed[[a, b]] = True
    while not placed.all():
        X = _triangulate(Rig(tuple(cams)), obs, placed)
        known = np.isfinite(X).all(-1)
        counts = [(np.isfinite(obs[c]).all(-1) & known).sum() if not placed[c] else -1 for c in range(C)]
        c = int(np.argmax(counts))
        if counts[c] < 12:
            break
        sel = np.isfinite(obs[c]).all(-1) & known
        pose = _pnp(rig[c], X[sel], obs[c, sel], opts.max_error_px)
        if pose is None:
            placed[c] = False
            break
        cams[c] = replace(cams[c], R_cam_from_world=pose[0], t_cam_from_world=pose[1])
        placed[c] = True
    return Rig(tuple(cams)), placed, (a, b)


def _pnp_ransac(cam: Camera, X: FloatArray, x: FloatArray, max_error_px: float, iterations: int
                ) -> tuple[FloatArray, FloatArray, NDArray[np.intp]] | None:
    """OpenCV's PnP RANSAC (SQPnP): rotation vector, translation and the inlier indices, or None.

    SQPnP raises on point sets it finds degenerate (an assertion on the points' variance; met on Shelf frames
    400-449, 189 triangulated joints); EPnP then takes over.
    """
    for flag in (cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_EPNP):
        try:
            ok, rvec, tvec, inliers = cv2.solvePnPRansac(X.astype(np.float64), x.astype(np.float64), cam.K,
                                                         cam.dist, reprojectionError=max_error_px,
                                                         iterationsCount=iterations, flags=flag)
            break
        except cv2.error:
            continue
    else:
        return None
    if not ok or inliers is None:
        return None
    return np.asarray(rvec, float), np.asarray(tvec, float), np.asarray(inliers, np.intp).ravel()


def _pnp(cam: Camera, X: FloatArray, x: FloatArray, max_error_px: float) -> tuple[FloatArray, FloatArray] | None:
    found = _pnp_ransac(cam, X, x, max_error_px, iterations=2000)
    if found is None or len(found[2]) < 12:
        return None
    r0, t0, idx = found
    rvec, tvec = cv2.solvePnPRefineLM(X[idx], x[idx], cam.K, cam.dist, r0, t0)
    return np.asarray(cv2.Rodrigues(rvec)[0], float), np.asarray(tvec, float).ravel()


def _metric_world(rig: Rig, X: FloatArray, keys: NDArray[np.int64], dets: Detections2D, height_m: float
                  ) -> tuple[Rig, float]:
    """Scale from the stature prior; z up from the ankles' plane; origin at the people's centre on the floor.

    The scale is NaN (and the rig keeps the reconstruction's units, the first pair's baseline) when some segment of
    the ankle-to-eye chain is never seen.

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
    chain = sum(float(np.median(seg)) for seg in seen) if all(len(seg) for seg in seen) else float("nan")
    scale = height_m * CHAIN_FRACTION_OF_STATURE / chain if np.isfinite(chain) and chain > 0 else float("nan")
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
