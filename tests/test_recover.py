"""Cross-view recovery and stills, on real videos and images: the people the detector missed are found."""

from __future__ import annotations

import json
import shutil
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
    # four people stand around the table (red shirt, grey shirt, plaid, pink check; a fifth, outside the dome, is
    # seen through its door by one view): all of them, no one twice (recovery alone had made a double of one,
    # 0.10-0.15 m from them, before doubles were removed)
    assert n == 4
    tri = recon.status[0] == JointStatus.TRIANGULATED
    assert (tri.sum(-1) >= 20).all()  # whole people, not fragments (measured 33 / 33 / 29 / 24 joints)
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
    assert "1 still, people in each: 4;" in run.stdout
    assert (root / "reconstruction" / "reconstruction.json").is_file()
    bad = subprocess.run(cli + ["--no-stills"], capture_output=True, text=True, check=False)
    assert bad.returncode == 2 and "--stills" in bad.stderr and "Traceback" not in bad.stderr
    # polypose detect treats the still the same way (and its cache is the one reconstruct reads)
    det = subprocess.run([cli[0], "detect", str(root), "--json"], capture_output=True, text=True, check=True)
    found = json.loads(det.stdout)["cameras"]
    assert all(c["people_per_frame"][0] >= 3 for c in found.values()), found  # 3-4 of the 4 in every view


def test_a_person_the_detector_sees_in_one_view_only_is_not_kept_after_recovery(pose2sim_multi, blazepose_models):
    """Recovery adds views to people, never makes one: people fewer than 2 of the detector's views see go."""
    from polypose.reconstruct import _without_recovery_ghosts

    session = open_session([pose2sim_multi])
    dets = detect_session(session)
    recon = reconstruct_detections(dets, read_calibration(session.calibration), session.sources[0].fps)
    assert (detected_views(dets, recon) >= 2).all(axis=0).all()  # both people, every frame, ≥ 2 views
    assert len(_without_recovery_ghosts(recon, dets, None, 0.3).person_ids) == 2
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
    kept = _without_recovery_ghosts(recon, only_cam04, None, 0.3)
    assert kept.person_ids.tolist() == [recon.person_ids[1]]


def test_image_folders_of_different_lengths_are_one_clear_error(data_dir, tmp_path):
    root = _pizza_session(data_dir, tmp_path / "pizza")
    shutil.copy(root / "images" / "view_0" / "00000168.jpg", root / "images" / "view_0" / "00000500.jpg")
    cli = [str(Path(sys.executable).parent / "polypose"), "reconstruct", str(root), "--no-report"]
    run = subprocess.run(cli, capture_output=True, text=True, check=False)
    assert run.returncode == 2 and "different numbers of images" in run.stderr and "Traceback" not in run.stderr


def test_images_numbered_differently_across_cameras_are_named():
    from polypose.io.video import ImageFolderSource, Session

    class Folder(ImageFolderSource):  # the pairing rule needs only the names
        def __init__(self, name: str, files: list[str]) -> None:
            self.path, self.files = Path(name), [Path(f) for f in files]
            self.n_frames = len(files)

    same = Session(Path("."), (Folder("a", ["a_168.jpg", "a_900.jpg"]), Folder("b", ["b_168.jpg", "b_900.jpg"])), None)
    assert same.numbering_mismatches() == [] and same.stills  # 168 → 900: stills
    off = Session(Path("."), (Folder("a", ["168.jpg", "900.jpg"]), Folder("b", ["168.jpg", "901.jpg"])), None)
    assert off.numbering_mismatches() == ["b: image 2 is 901.jpg where a's is 900.jpg — images are paired by their "
                                          "order in each folder"]
    video = Session(Path("."), (Folder("a", ["000001.png", "000002.png"]),), None)
    assert not video.stills


def test_a_double_of_a_person_is_removed_after_recovery(pose2sim_multi, blazepose_models):
    """Recovered landmarks and a view's own detection of one person, associated as two: one of them goes."""
    from polypose.reconstruct import _without_recovery_ghosts
    from polypose.reconstruction import Reconstruction

    session = open_session([pose2sim_multi])
    dets = detect_session(session)
    r = reconstruct_detections(dets, read_calibration(session.calibration), session.sources[0].fps)
    double = r.points_3d[:, :1] + np.array([0.05, 0.0, 0.0])  # the man again, 5 cm aside
    doubled = Reconstruction(r.skeleton, r.frames, r.fps, np.array([0, 1, 7]),
                             np.concatenate([r.points_3d, double], 1), np.concatenate([r.confidence, r.confidence[:, :1]], 1),
                             np.concatenate([r.status, r.status[:, :1]], 1),
                             np.concatenate([r.reproj_error_px, r.reproj_error_px[:, :1]], 1),
                             np.concatenate([r.n_views, r.n_views[:, :1]], 1), r.rig, dict(r.provenance))
    kept = _without_recovery_ghosts(doubled, dets, None, 0.3)
    assert kept.person_ids.tolist() in ([0, 1], [1, 7])  # one of the two, whichever the views favour
    assert len(_without_recovery_ghosts(r, dets, None, 0.3).person_ids) == 2  # the two real people stay
