"""OpenPose-style grouping of joint candidates into people by their part-affinity scores (the Shelf detections)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..conventions import FloatArray
from ..detections import Detections2D, stack_people
from ..io.detections import JointCandidates
from ..skeleton import BODY25, BODY25_PAF_PAIRS


def group_people(joints: list[FloatArray], paf: list[FloatArray], min_paf: float = 0.2, min_joints: int = 5
                 ) -> tuple[FloatArray, FloatArray]:
    """Group one image's joint candidates into people with the part-affinity scores (OpenPose-style).

    Limbs are taken in BODY25_PAF_PAIRS order; within a limb, candidate connections are accepted greedily
    by decreasing score, each candidate used once; a connection extends the person that already holds one
    of its ends, or starts a new person; when its ends belong to two fragments with no joint in common
    the fragments are merged (limbs are not taken root-first), otherwise it is skipped.

    Returns
    -------
    keypoints (P, 25, 2) px, confidence (P, 25): the candidate scores; people with fewer than
    ``min_joints`` joints are dropped.
    """
    people: list[NDArray[np.int64]] = []  # per person: candidate index per joint, -1 = none
    owner: dict[tuple[int, int], int] = {}
    for (a, b), scores in zip(BODY25_PAF_PAIRS, paf, strict=True):
        if scores.size == 0:
            continue
        ia, ib = np.nonzero(scores > min_paf)
        order = np.argsort(-scores[ia, ib], kind="stable")
        used_a: set[int] = set()
        used_b: set[int] = set()
        for ca, cb in zip(ia[order], ib[order], strict=True):
            if ca in used_a or cb in used_b:
                continue
            pa, pb = owner.get((a, int(ca))), owner.get((b, int(cb)))
            if pa is not None and pb is not None:
                if pa != pb and not ((people[pa] >= 0) & (people[pb] >= 0)).any():
                    _merge(people, owner, pa, pb)  # two fragments of one person joined by this limb
                    used_a.add(int(ca))
                    used_b.add(int(cb))
                continue
            if pa is not None:
                person = pa
            elif pb is not None:
                person = pb
            else:
                people.append(np.full(25, -1, dtype=np.int64))
                person = len(people) - 1
            for joint, cand in ((a, int(ca)), (b, int(cb))):
                if people[person][joint] == -1:
                    people[person][joint] = cand
                    owner[(joint, cand)] = person
            used_a.add(int(ca))
            used_b.add(int(cb))
    kept = [p for p in people if (p >= 0).sum() >= min_joints]  # merged-away fragments are all -1
    kp = np.full((len(kept), 25, 2), np.nan)
    conf = np.zeros((len(kept), 25))
    for p, idx in enumerate(kept):
        for j in np.nonzero(idx >= 0)[0]:
            kp[p, j] = joints[j][idx[j], :2]
            conf[p, j] = joints[j][idx[j], 2]
    return kp, conf


def _merge(people: list[NDArray[np.int64]], owner: dict[tuple[int, int], int], keep: int, gone: int) -> None:
    for joint in np.nonzero(people[gone] >= 0)[0]:
        cand = int(people[gone][joint])
        people[keep][joint] = cand
        owner[(int(joint), cand)] = keep
    people[gone][:] = -1


def candidates_to_detections(cands: Sequence[JointCandidates], camera_names: Sequence[str],
                             min_paf: float = 0.2, min_joints: int = 5) -> Detections2D:
    """Group every camera's joint candidates into people (:func:`group_people`) → Detections2D."""
    frames = cands[0].frames
    per_cam = []
    for jc in cands:
        if not np.array_equal(jc.frames, frames):
            raise ValueError("all cameras need the same frames")
        per_image = []
        for joints, paf in zip(jc.joints, jc.paf, strict=True):
            kp, conf = group_people(joints, paf, min_paf, min_joints)
            per_image.append([(kp[p], conf[p], -1) for p in range(len(kp))])
        per_cam.append(stack_people(per_image, 25))
    P = max(k.shape[1] for k, _, _ in per_cam)
    C, T = len(cands), len(frames)
    kp_all = np.full((C, T, P, 25, 2), np.nan)
    conf_all = np.zeros((C, T, P, 25))
    for c, (k, cf, _) in enumerate(per_cam):
        kp_all[c, :, : k.shape[1]] = k
        conf_all[c, :, : k.shape[1]] = cf
    return Detections2D(BODY25, tuple(camera_names), frames, kp_all, conf_all, np.full((C, T, P), -1, dtype=np.int64))
