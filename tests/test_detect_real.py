"""The embedded detector on real footage: the Pose2Sim demo videos (4 calibrated cameras) and a Panoptic still.

Detection rates are checked per camera, and the people found are checked against the real calibrations:
matched across views and triangulated, they must reproject close to where they were detected.
"""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from conftest import link_session
from polypose.detect import BlazePoseOptions, detect_camera, detect_session
from polypose.detect.blazepose import detect_image, mask_to_image
from polypose.io.calibration import read_calibration
from polypose.io.video import FrameRange, open_session, open_source
from polypose.skeleton import BLAZEPOSE33
from polypose.testing import match_people_exhaustive


def _cross_view(rig, dets):
    """Pooled reprojection errors (px) of everyone matched across views, and people matched per frame."""
    errs, matched = [], []
    for t in range(len(dets.frames)):
        found = match_people_exhaustive(rig, dets.keypoints[:, t], dets.confidence[:, t])
        matched.append(len(found))
        errs += [m.reproj_error_px[np.isfinite(m.reproj_error_px)] for m in found]
    return np.concatenate(errs), np.array(matched)


@pytest.fixture(scope="module")
def multi_person(pose2sim_multi, blazepose_models):
    session = open_session([pose2sim_multi])
    return session, detect_session(session, options=BlazePoseOptions(), workers=2, use_cache=False)


def test_multi_person_demo_finds_both_people(multi_person):
    _, result = multi_person
    rates = {cam.name: float((cam.n_people >= 2).mean()) for cam in result.cameras}
    for name in ("cam01", "cam02", "cam04"):  # cam03 sees the man from behind, often hidden by the woman
        assert rates[name] >= 0.95, rates
    assert all(len(cam.frames) == 100 for cam in result.cameras)


def test_multi_person_demo_is_consistent_with_the_calibration(multi_person):
    session, result = multi_person
    rig = read_calibration(session.calibration)
    errors, matched = _cross_view(rig.subset(result.camera_names), result.to_detections2d())
    assert np.median(errors) <= 15.0  # px at 1088x1920; RESEARCH.md saw 12.5-13
    assert (matched == 2).mean() >= 0.95


def test_single_person_demo_every_frame_every_camera(pose2sim_demo, blazepose_models):
    session = open_session([pose2sim_demo])
    result = detect_session(session, options=BlazePoseOptions(detect_interval=5), workers=2, use_cache=False)
    for cam in result.cameras:
        assert (cam.n_people >= 1).all(), (cam.name, np.bincount(cam.n_people))
    errors, matched = _cross_view(read_calibration(session.calibration), result.to_detections2d())
    assert np.median(errors) <= 15.0 and (matched >= 1).all()
    tracks = [np.unique(cam.track_id[cam.track_id >= 0]) for cam in result.cameras]
    assert min(len(t) for t in tracks) == 1  # a camera where the one person kept one id throughout


def test_panoptic_still_five_views_triangulate_consistently(data_dir, blazepose_models):
    folder = data_dir / "panoptic" / "160906_pizza1_demo"
    rig = read_calibration(folder / "calibration.json", image_size=(1920, 1080))
    s, bar = 512 / 1080, 52.5  # the JPEGs are the 1920x1080 views letterboxed to 960x512 (data README)
    kps, confs = [], []
    for v in range(5):
        rgb = cv2.cvtColor(cv2.imread(str(folder / "images" / f"view_{v}.jpg")), cv2.COLOR_BGR2RGB)
        found = detect_image(rgb, BlazePoseOptions(max_people=10, tiles=2), models=blazepose_models)
        kp = np.array([p.keypoints for p in found.people]).reshape(-1, 33, 2)
        kps.append(np.stack([kp[..., 0] / s - bar, kp[..., 1] / s], -1))
        confs.append(np.array([p.visibility for p in found.people]).reshape(-1, 33))
    assert min(len(k) for k in kps) >= 3  # several people in every view (5-6 stand in the scene)
    P = max(len(k) for k in kps)
    K, C = np.full((5, P, 33, 2), np.nan), np.zeros((5, P, 33))
    for v in range(5):
        K[v, :len(kps[v])], C[v, :len(kps[v])] = kps[v], confs[v]
    matches = match_people_exhaustive(rig, K, C)
    in_four = [m for m in matches if (m.people >= 0).sum() >= 4]
    assert len(in_four) >= 3
    pooled = np.concatenate([m.reproj_error_px[np.isfinite(m.reproj_error_px)] for m in in_four])
    assert np.median(pooled) <= 35.0  # px at 1920x1080, i.e. ~16 px in the 960x512 images detected on


def test_masks_and_world_landmarks(pose2sim_multi, blazepose_models, tmp_path):
    src = open_source(pose2sim_multi / "videos" / "cam01.mp4")
    cam = detect_camera(src, FrameRange(0, 3), masks=True)
    assert cam.masks is not None and cam.masks.shape == (3, 2, 256, 256)
    hips = [BLAZEPOSE33.index("left_hip"), BLAZEPOSE33.index("right_hip")]
    from polypose.detect.blazepose import PersonLandmarks, Roi

    for p in range(2):
        r = cam.roi[0, p]
        person = PersonLandmarks(cam.keypoints[0, p], np.zeros(33), cam.visibility[0, p], 1.0,
                                 Roi(*map(float, r)), Roi(*map(float, r)), cam.world_m[0, p], cam.masks[0, p])
        full = mask_to_image(person, src.image_size)
        assert full.shape == (1920, 1088)
        x, y = np.round(cam.keypoints[0, p, hips].mean(0)).astype(int)
        assert full[y, x] > 128  # the hip centre lies on the person's own mask
        assert 0.05 < (full > 128).mean() < 0.5
    world = cam.world_m[0]
    assert np.abs(world[:, hips].mean(1)).max() < 0.05  # hip-centred
    nose, ankle = BLAZEPOSE33.index("nose"), BLAZEPOSE33.index("left_ankle")
    height = np.linalg.norm(world[:, nose] - world[:, ankle], axis=-1)
    assert ((height > 1.2) & (height < 2.0)).all(), height


def test_cache_resumes_after_an_interruption(pose2sim_multi, blazepose_models, tmp_path):
    src = open_source(pose2sim_multi / "videos" / "cam02.mp4")
    seen = []

    def crash_after_ten(name, done, total):
        seen.append(done)
        if done == 10:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        detect_camera(src, FrameRange(0, 16), cache_dir=tmp_path, progress=crash_after_ten, chunk_frames=4)
    folder = next((tmp_path / "cam02").iterdir())
    assert sorted(p.name for p in folder.iterdir()) == [  # finished chunks (with their tracking state), no partial
        "frames_000000_000003.npz", "frames_000004_000007.npz", "meta.json", "tracker_after_000003.json",
        "tracker_after_000007.json"]
    calls = []
    cam = detect_camera(src, FrameRange(0, 16), cache_dir=tmp_path, progress=lambda *a: calls.append(a[1]),
                        chunk_frames=4)
    assert calls[0] == 9 and calls[-1] == 16  # resumed at frame 8: the 8 cached frames were not redone
    assert cam.frames.tolist() == list(range(16)) and (cam.n_people == 2).all()
    again = detect_camera(src, FrameRange(0, 16), cache_dir=tmp_path)
    assert again.timings_s["landmarks"] == 0.0 and np.array_equal(again.keypoints, cam.keypoints, equal_nan=True)


def test_cli_detect_on_a_session_of_loose_videos(pose2sim_multi, blazepose_models, tmp_path):
    link_session(pose2sim_multi, tmp_path, cameras=("cam01", "cam02"), calibration=False)
    args = [sys.executable, "-m", "polypose.cli", "detect", str(tmp_path / "videos" / "cam01.mp4"),
            str(tmp_path / "videos" / "cam02.mp4"), "--frames", "0:6", "--detect-interval", "3",
            "--overlay", str(tmp_path / "overlay"), "--openpose", str(tmp_path / "openpose"), "--json"]
    out = subprocess.run(args, capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert set(summary["cameras"]) == {"cam01", "cam02"}
    for cam in summary["cameras"].values():
        assert cam["frames"] == 6 and cam["people_per_frame"] == [2] * 6 and 0.5 < cam["mean_confidence"] <= 1
    assert (tmp_path / "detections" / "cam01").is_dir()  # the session root is the folder above videos/
    assert (tmp_path / "overlay" / "cam02.mp4").stat().st_size > 10_000
    assert len(list((tmp_path / "overlay").glob("cam01_frame*.png"))) == 1
    assert len(list((tmp_path / "openpose" / "cam01").glob("*_keypoints.json"))) == 6
    table = subprocess.run(args[:-1], capture_output=True, text=True, check=False)  # cached now, human table
    assert table.returncode == 0 and "people found per camera" in table.stdout


def test_cli_bad_video_is_one_clear_line(tmp_path):
    bad = tmp_path / "cam01.mp4"
    bad.write_bytes(b"\x00" * 100)
    out = subprocess.run([sys.executable, "-m", "polypose.cli", "detect", str(bad)], capture_output=True,
                         text=True, check=False)
    assert out.returncode == 2 and "cam01.mp4" in out.stderr and "Traceback" not in out.stderr
