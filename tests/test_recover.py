"""Cross-view recovery and stills, on real videos and images: the people the detector missed are found."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from polypose.datasets.panoptic import pizza1_still_session
from polypose.detect import detect_session
from polypose.detect.recover import (
    Projection,
    RecoveryOptions,
    detected_views,
    distance_to_projection,
    match_detections,
    person_recall,
    project_person,
    roi_from_projection,
)
from polypose.errors import NobodyKeptError
from polypose.io.calibration import read_calibration
from polypose.io.video import open_session
from polypose.reconstruct import ReconstructOptions, reconstruct, reconstruct_detections
from polypose.reconstruction import JointStatus
from polypose.skeleton import BLAZEPOSE33


def test_roi_from_a_projection_is_the_roi_the_tracker_would_crop(pose2sim_multi, blazepose_models):
    """The ROI built from joints (as a projection gives them) agrees with the one tracking builds from landmarks."""
    cam = detect_session(open_session([pose2sim_multi])).cameras[0]
    sizes, offsets, angles = [], [], []
    for t in range(1, len(cam.frames)):
        for p in np.nonzero((cam.track_id[t] >= 0) & (cam.track_id[t] == cam.track_id[t - 1]))[0]:
            kp = cam.keypoints[t, p]
            roi = roi_from_projection(Projection(kp, float(np.ptp(kp, axis=0).max())), RecoveryOptions().roi_scale)
            cx, cy, size, angle = cam.roi[t, p]  # the ROI the landmarks of frame t were found in
            sizes.append(roi.size / size)
            offsets.append(np.hypot(roi.cx - cx, roi.cy - cy) / size)
            angles.append(np.degrees((roi.angle - angle + np.pi) % (2 * np.pi) - np.pi))
    assert len(sizes) > 150
    assert 0.85 < np.median(sizes) < 1.15 and np.percentile(offsets, 90) < 0.05
    assert np.percentile(np.abs(angles), 90) < 5.0


def test_left_right_swapped_landmarks_are_near_their_projection(pose2sim_multi, blazepose_models):
    cam = detect_session(open_session([pose2sim_multi])).cameras[0]
    kp, vis = cam.keypoints[0, 0], cam.visibility[0, 0]
    proj = Projection(kp, float(np.ptp(kp, axis=0).max()))
    perm = BLAZEPOSE33.flip_permutation
    assert distance_to_projection(kp[perm], vis[perm], proj, 0.5) == pytest.approx(0.0)
    assert distance_to_projection(kp[perm], vis[perm], proj, 0.5, swaps=False) > 0.05


def test_recovery_finds_the_man_cam03_misses(pose2sim_multi, blazepose_models, tmp_path):
    """Demo_MultiPerson: cam03's detector misses the man in ~30% of frames; the other views know where he is."""
    session = open_session([pose2sim_multi])
    recon = reconstruct(session, workers=2)
    assert len(recon.person_ids) == 2  # no new identity
    recall = recon.provenance["recovery"]["recall"]
    worst_before = min(r["before"] / r["in_view"] for people in recall.values() for r in people.values())
    assert worst_before < 0.8  # the miss is real, the figure below is the recovery's
    for cam, people in recall.items():
        for pid, r in people.items():
            assert r["in_view"] >= 95 and r["after"] >= 0.95 * r["in_view"], (cam, pid, r)
    assert sum(recon.provenance["recovery"]["recovered"].values()) >= 20
    # the recovered views are used: more observations per joint than without recovery
    plain = reconstruct(session, ReconstructOptions(recovery=None), workers=2)
    assert "recovery" not in plain.provenance and len(plain.person_ids) == 2
    tri, tri0 = recon.status == JointStatus.TRIANGULATED, plain.status == JointStatus.TRIANGULATED
    assert recon.n_views[tri].mean() > plain.n_views[tri0].mean()
    # ... and they do not pull the people off: median reprojection within 0.2 px of the reconstruction without
    # them (measured 7.71 → 7.78 px: the added views are the occluded ones)
    assert np.nanmedian(recon.reproj_error_px[tri]) <= np.nanmedian(plain.reproj_error_px[tri0]) + 0.2


def test_recovery_recall_counts_one_detection_once(pose2sim_multi, blazepose_models):
    """Where two people overlap in a view, one detection near both projections counts for one of them only."""
    session = open_session([pose2sim_multi])
    dets = detect_session(session)
    recon = reconstruct_detections(dets, read_calibration(session.calibration), session.sources[0].fps)
    cam, opts = dets.cameras[2], RecoveryOptions()  # cam03: the woman stands behind the man from frame ~80
    camera = recon.rig[cam.name]
    shared = 0
    for t in np.nonzero(cam.n_people == 1)[0]:
        projs = [project_person(camera, recon.points_3d[t, p], recon.status[t, p], cam.image_size, opts)
                 for p in range(len(recon.person_ids))]
        slot = int(np.nonzero(cam.track_id[t] >= 0)[0][0])
        near = [q is not None and distance_to_projection(cam.keypoints[t, slot], cam.visibility[t, slot], q,
                                                         opts.min_visibility) < opts.seen_gate for q in projs]
        shared += all(near)
        assert sum(s >= 0 for s in match_detections(cam, int(t), projs, opts)) <= 1
    assert shared >= 5  # frames where the one detection lies within the gate of both people
    recall = person_recall(dets, recon)
    assert min(seen / n for seen, n in recall["cam03"].values()) < 0.8
    assert sum(seen for seen, _ in recall["cam03"].values()) <= int(cam.n_people.sum())


def _pizza_session(data_dir, root):
    """The pizza1 still as a user's image session: images/<camera>/<frame>.jpg and a calibration for them."""
    return pizza1_still_session(data_dir / "panoptic", root)


def test_a_still_is_reconstructed_frame_by_frame(data_dir, blazepose_models, tmp_path):
    """pizza1 (5 dome views, one frame): as stills, everybody in it; as a video, one clear line why nobody."""
    root = _pizza_session(data_dir, tmp_path / "pizza")
    session = open_session([root])
    assert session.stills  # one image per camera
    recon = reconstruct(session)  # (the stills' detector: 2 tile levels, up to 10 people)
    assert recon.provenance["stills"] is True
    n = len(recon.person_ids)
    # five people stand around the table (red shirt, grey shirt, plaid, pink check, and one mostly hidden behind
    # the others): all of them, no one twice (a ghost of recovered fragments was a sixth before it was removed)
    assert n == 5
    tri = recon.status[0] == JointStatus.TRIANGULATED
    assert (tri.sum(-1) >= 20).all()  # whole people, not fragments (measured 33 / 33 / 26 / 24 / 23 joints)
    assert np.nanmedian(recon.reproj_error_px[0][tri]) <= 8.0  # px in 960x512 images
    hips = recon.points_3d[0][:, [BLAZEPOSE33.index("left_hip"), BLAZEPOSE33.index("right_hip")]].mean(1)
    gaps = np.linalg.norm(hips[:, None] - hips[None], axis=-1)[np.triu_indices(n, 1)]
    assert gaps.min() > 0.25  # no person twice
    with pytest.raises(NobodyKeptError, match="--stills"):
        reconstruct(session, stills=False)  # tracked as a video, a 1-frame track is too short to keep


def test_stills_cli_says_what_it_did(data_dir, blazepose_models, tmp_path):
    root = _pizza_session(data_dir, tmp_path / "pizza")
    cli = [str(Path(sys.executable).parent / "polypose"), "reconstruct", str(root), "--no-report"]
    run = subprocess.run(cli, capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr
    assert "stills: each frame reconstructed on its own" in run.stderr and "2 tile levels, up to 10" in run.stderr
    assert "5 people over 1 frames" in run.stdout
    assert (root / "reconstruction" / "reconstruction.json").is_file()
    bad = subprocess.run(cli + ["--no-stills"], capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "--stills" in bad.stderr and "Traceback" not in bad.stderr


def test_a_person_the_detector_sees_in_one_view_only_is_not_kept_after_recovery(pose2sim_multi, blazepose_models):
    """Recovery adds views to people, never makes one: people fewer than 2 of the detector's views see go."""
    from polypose.reconstruct import _without_recovery_ghosts

    session = open_session([pose2sim_multi])
    dets = detect_session(session)
    recon = reconstruct_detections(dets, read_calibration(session.calibration), session.sources[0].fps)
    assert (detected_views(dets, recon) >= 2).all(axis=0).all()  # both people, every frame, ≥ 2 views
    assert len(_without_recovery_ghosts(recon, dets, None).person_ids) == 2
    # the detector's own detections of the man removed from all views but cam04: he is recovery's alone
    opts, cams = RecoveryOptions(), []
    for cam in dets.cameras:
        tid = cam.track_id.copy()
        if cam.name != "cam04":
            for t in range(len(cam.frames)):
                projs = [project_person(recon.rig[cam.name], recon.points_3d[t, p], recon.status[t, p],
                                        cam.image_size, opts) for p in range(2)]
                while (slot := match_detections(replace(cam, track_id=tid), t, projs, opts)[0]) >= 0:
                    tid[t, slot] = -1  # (twice where a tile found him twice)
        cams.append(replace(cam, track_id=tid))
    only_cam04 = type(dets)(tuple(cams))
    kept = _without_recovery_ghosts(recon, only_cam04, None)
    assert kept.person_ids.tolist() == [recon.person_ids[1]]
