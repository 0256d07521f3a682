"""Real-data checks on Shelf: noise-free recovery, and the real OpenPose detections triangulated."""

import numpy as np
import pytest

from polypose import TriangulationOptions, triangulate_rig
from polypose.metrics import mpjpe, pcp
from polypose.skeleton import BODY25, SHELF14, convert_joints


@pytest.fixture(scope="module")
def shelf(data_dir):
    from polypose.datasets.shelf import load_shelf

    return load_shelf(data_dir)


def test_noise_free_projections_recover_ground_truth(shelf):
    rig, gt, _ = shelf
    res = triangulate_rig(rig, rig.project(gt.points_3d))
    err = np.linalg.norm(res.points_3d - gt.points_3d, axis=-1)[gt.present]
    assert np.nanmax(err) < 1e-3
    assert res.ok[gt.present].all()


def test_real_detections_of_unambiguous_people(shelf):
    from polypose.datasets.shelf import select_actor_detections
    from polypose.match.paf import candidates_to_detections

    rig, gt, cands = shelf
    dets = candidates_to_detections(cands, rig.names)
    assert dets.keypoints.shape[:2] == (5, 301)
    kp, conf = select_actor_detections(dets, rig, gt)
    res = triangulate_rig(rig, kp, conf, TriangulationOptions(method="robust", max_reproj_error_px=15.0))
    median_px = float(np.nanmedian(res.reproj_error_px))
    pts, _ = convert_joints(res.points_3d, BODY25, SHELF14)
    score = pcp(pts, gt.points_3d)
    err = mpjpe(pts, gt.points_3d)
    print(f"Shelf 300-449, real OpenPose detections, GT-picked people: median reprojection {median_px:.2f} px, "
          f"MPJPE {err * 1000:.1f} mm, PCP actor1 {score.per_actor[0]:.1f} actor3 {score.per_actor[2]:.1f}")
    assert median_px < 8.0
    assert err < 0.08
    assert score.per_actor[0] > 90 and score.per_actor[2] > 90


def test_grouping_keeps_legs_with_their_person(shelf):
    from polypose.match.paf import group_people

    _, _, cands = shelf
    kp, _ = group_people(cands[0].joints[0], cands[0].paf[0])
    full = np.isfinite(kp).all(-1)[:, [8, 9, 10, 11, 12, 13, 14]].all(-1)  # pelvis + both legs in one person
    assert full.sum() >= 2
