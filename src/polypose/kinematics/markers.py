"""A person of a Reconstruction as OpenSim markers: the marker set's names, y up, with a weight per frame.

The marker sets (Pose2Sim's ``Markers_<skeleton>.xml``) name the keypoints ``LShoulder``, ``RBigToe``, ``CHip``,
…; polypose names them ``left_shoulder``, ``right_big_toe`` / ``right_foot_index`` (BlazePose), ``pelvis``. A
marker the skeleton lacks but the set has is made from two joints where that is what it means (``Neck``: the
shoulders' midpoint for COCO17, ``CHip``: the hips' midpoint), else left out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from ..io.export import ZUP_TO_YUP
from ..reconstruction import JointStatus, Reconstruction
from ..skeleton import Skeleton

FloatArray = NDArray[np.float64]

# polypose joint → marker name, for every skeleton that has a marker set
_NAMES = {
    "nose": "Nose", "neck": "Neck", "pelvis": "CHip",
    "left_eye": "LEye", "right_eye": "REye",
    "left_big_toe": "LBigToe", "right_big_toe": "RBigToe", "left_small_toe": "LSmallToe",
    "right_small_toe": "RSmallToe", "left_foot_index": "LBigToe", "right_foot_index": "RBigToe",
    **{f"{side}_{part}": f"{side[0].upper()}{part.capitalize()}" for side in ("left", "right")
       for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle", "heel", "thumb", "pinky", "index")},
}
# markers made from two joints when the skeleton has no joint of that name
_MIDPOINTS = {"Neck": ("left_shoulder", "right_shoulder"), "CHip": ("left_hip", "right_hip")}
INTERPOLATED_WEIGHT = 0.25  # an interpolated joint counts this much of a measured one (its IK task weight x this)


@dataclass(frozen=True)
class MarkerTrack:
    """One person's markers over the frames where they were seen.

    ``points`` (T, M, 3) metres, y up (OpenSim's), NaN where missing; ``weight`` (T, M): 1 measured,
    ``INTERPOLATED_WEIGHT`` interpolated or estimated, 0 missing; ``frames`` (T,) frame numbers, ``times`` (T,) s
    from the first of them (as the TRC written from :func:`as_reconstruction` has them).
    """

    names: tuple[str, ...]
    points: FloatArray
    weight: FloatArray
    frames: NDArray[np.int64]
    times: FloatArray


def marker_track(recon: Reconstruction, slot: int, marker_names: list[str]) -> MarkerTrack:
    """Person slot ``slot`` of ``recon`` as the markers of ``marker_names`` it can give, over the frames it is seen."""
    joints = {j: i for i, j in enumerate(recon.skeleton.joints)}
    by_marker: dict[str, list[int]] = {}
    for j, i in joints.items():
        m = _NAMES.get(j)
        if m is not None and m in marker_names and m not in by_marker:
            by_marker[m] = [i]
    for m, (a, b) in _MIDPOINTS.items():
        if m in marker_names and m not in by_marker and a in joints and b in joints:
            by_marker[m] = [joints[a], joints[b]]
    names = tuple(m for m in marker_names if m in by_marker)
    P = recon.points_3d[:, slot]  # (T, J, 3) z up
    S = recon.status[:, slot]
    pts = np.stack([P[:, by_marker[m]].mean(axis=1) for m in names], axis=1) @ ZUP_TO_YUP.T
    measured = S == JointStatus.TRIANGULATED
    seen_joint = S != JointStatus.MISSING
    w = np.stack([np.where(measured[:, by_marker[m]].all(axis=1), 1.0,
                           np.where(seen_joint[:, by_marker[m]].all(axis=1), INTERPOLATED_WEIGHT, 0.0))
                  for m in names], axis=1)
    w[~np.isfinite(pts).all(axis=2)] = 0.0
    pts[w == 0] = np.nan
    seen = (w > 0).any(axis=1)
    frames = recon.frames[seen]
    times = (frames - frames[0]) / recon.fps if len(frames) else np.zeros(0)
    return MarkerTrack(names, pts[seen], w[seen], frames, times)


def as_reconstruction(recon: Reconstruction, slot: int, track: MarkerTrack) -> Reconstruction:
    """The markers as a one-person Reconstruction (z up, marker names as joints): what the TRC writer takes."""
    T, M = track.points.shape[:2]
    z_up = track.points @ ZUP_TO_YUP  # the inverse rotation
    status = np.where(track.weight >= 1.0, JointStatus.TRIANGULATED,
                      np.where(track.weight > 0, JointStatus.INTERPOLATED, JointStatus.MISSING)).astype(np.int8)
    return replace(recon, skeleton=Skeleton("OPENSIM_MARKERS", track.names, ()), frames=track.frames,
                   person_ids=recon.person_ids[slot:slot + 1], points_3d=z_up[:, None],
                   confidence=track.weight[:, None].copy(), status=status[:, None],
                   reproj_error_px=np.full((T, 1, M), np.nan), n_views=np.zeros((T, 1, M), np.int32))
