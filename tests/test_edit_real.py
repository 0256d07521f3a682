"""The editing engine on the Pose2Sim single-person demo: initialisation, snapping, the scripted user."""

from __future__ import annotations

import numpy as np
import pytest

from polypose.body.fit import body_points_confidence
from polypose.edit.init import monocular_pinhole_track, monocular_track, person_slots
from polypose.edit.log import EditLog
from polypose.edit.pose import HANDLES
from polypose.edit.scripted_user import ScriptedUserOptions, load_pose2sim_case, run_scripted_user
from polypose.edit.session import EditSession, VideoMedia
from polypose.skeleton import BLAZEPOSE33


@pytest.fixture(scope="module")
def case(pose2sim_demo, blazepose_models):
    return load_pose2sim_case("cam01")


def _detector_px(case):
    det = case.detections
    slot = person_slots(det)
    T = len(slot)
    s = np.maximum(slot, 0)
    return body_points_confidence(det.keypoints[np.arange(T), s].astype(float), BLAZEPOSE33,
                                  det.visibility[np.arange(T), s].astype(float))


@pytest.mark.parametrize("projection", ["weak", "pinhole"])
def test_initialisation_puts_the_body_on_the_detections(case, projection):
    track = (monocular_track(case.detections, fps=case.fps) if projection == "weak"
             else monocular_pinhole_track(case.detections, case.camera, fps=case.fps))
    assert 1.4 < track.shape.height_m < 2.1
    px, conf = _detector_px(case)
    P = track.positions()
    proj = np.stack([track.view(t).project(P[t]) for t in range(track.n_frames)])
    err = np.linalg.norm(proj - px, axis=-1)[conf > 0.5]
    assert np.median(err) < 20.0  # measured: 15.7 px weak, 14.6 px pinhole (BlazePose's 3D is not its 2D)
    if projection == "pinhole":  # the root lands at the person's distance (the reference says 3.2 m)
        assert abs(np.median(track.root[:, 2]) - np.nanmedian(case.reference_cam[:, 0, 2])) < 0.5


def test_masks_and_snapping_on_real_frames(case, tmp_path):
    track = monocular_track(case.detections, fps=case.fps, smooth_hz=None)  # the per-frame fit the figures are of
    session = EditSession(EditLog(tmp_path / "e.sqlite", track), VideoMedia(case.source, case.detections))
    mask = session.media.mask(50)
    assert mask is not None and mask.shape == (1920, 1080)
    px = session.handles_px(50)
    inside = mask[np.clip(px[:, 1].astype(int), 0, 1919), np.clip(px[:, 0].astype(int), 0, 1079)] >= 128
    assert inside.mean() > 0.7  # the projected joints fall on the person's mask (measured 11 of 15)
    applied = 0
    for j in HANDLES:
        out, res = session.snap(50, j)
        applied += int(res.applied)
        assert (out is not None) == res.applied
    assert applied >= 8  # measured 9 of 15 (applied one after the other on frame 50)
    assert session.undo()


def test_scripted_user_drags_reduce_keyframe_error_and_the_log_replays(case, tmp_path):
    track = monocular_track(case.detections, fps=case.fps)
    path = tmp_path / "edit.sqlite"
    session = EditSession(EditLog(path, track), VideoMedia(case.source, case.detections))
    opts = ScriptedUserOptions(keyframe_every=25, user="2d")
    report = run_scripted_user(session, case.reference_px, case.reference_cam, options=opts)
    j = report.as_json()
    assert j["edits_per_100_frames"] <= 10
    assert report.keyframe_error_2d_after_px < 0.8 * report.keyframe_error_2d_before_px
    again = EditLog(path).current()
    np.testing.assert_allclose(again.local, session.track.local, atol=1e-12)
    np.testing.assert_allclose(again.weak, session.track.weak, atol=1e-12)


@pytest.mark.parametrize("user, views, at_most", [
    ("2d+order", None, 0.85),  # measured 106.5 -> 82.8 mm (0.78)
    ("2d+order", ("cam01", "cam03"), 0.5),  # measured 106.5 -> 39.9 mm (0.37)
])
def test_edits_make_the_3d_pose_better(case, tmp_path, user, views, at_most):
    """The issue's outcome on the real demo: ten keyframes per 100 frames make the 3D pose (against the 4-camera
    reference, never shown to these users) better over every frame, and the frames propagation touched too."""
    from polypose.edit.scripted_user import pose2sim_scripted_user

    r = pose2sim_scripted_user(tmp_path, case=case, options=ScriptedUserOptions(user=user), views=views).as_json()
    print(r)
    assert r["edits_per_100_frames"] <= 10
    assert r["mpjpe_after_mm"] < at_most * r["mpjpe_before_mm"]
    assert r["mpjpe_propagated_frames_after_mm"] <= r["mpjpe_propagated_frames_before_mm"]
    assert r["propagated_frames"] + r["refused_frames"] >= 80  # the windows between the keyframes


def test_eval_edit_cli(case, tmp_path):
    """`polypose eval edit`: the scripted user through the command line — the JSON report, its edit log (that
    replays to as many versions), a better 3D pose with two views; a wrong --user or --views is one clear error."""
    import json
    import subprocess
    import sys

    run = [sys.executable, "-m", "polypose.cli", "eval", "edit"]
    out = subprocess.run([*run, "--views", "cam01,cam03", "--keyframe-every", "50", "--work", str(tmp_path), "--json"],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["views"] == ["cam01", "cam03"] and r["frames"] == 100 and r["edits_per_100_frames"] <= 2
    assert r["mpjpe_after_mm"] < r["mpjpe_before_mm"]
    log = EditLog(tmp_path / r["edit_log"])
    assert log.version == r["versions"] > 1 and len(log.records()) > 1
    log.close()
    for bad, says in ((["--user", "3d"], "--user '3d' is not a scripted user"),
                      (["--views", "cam03,cam01"], "must name two or more cameras, cam01 first")):
        out = subprocess.run([*run, *bad, "--work", str(tmp_path / "bad")], capture_output=True, text=True,
                             timeout=300)
        assert out.returncode == 2 and says in out.stderr, out.stderr
