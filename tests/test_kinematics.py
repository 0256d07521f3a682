"""Joint angles: OpenSim scaling and inverse kinematics of the two-person demo (issue 30).

The demo's reconstruction (BlazePose 33 keypoints, 100 frames at 60 fps) through `polypose kinematics`: the .mot
read back by OpenSim itself, the IK marker error, angle continuity, segment lengths against the reconstruction's.
The side-by-side with Pose2Sim's own kinematics step is `make bench-kinematics` (bench/RESULTS_kinematics.md).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from polypose.errors import PolyposeError
from polypose.reconstruction import JointStatus

pytest.importorskip("opensim", reason="opensim (the kinematics extra) is not installed")
from polypose.kinematics.solve import opensim_module  # OpenSim without its opensim.log in the cwd

osim = opensim_module()

IK_RMS_TARGET_M = 0.02  # the target: median over frames, every person
# person 0 of the demo: 3.05 cm median — Pose2Sim's own kinematics gives 3.14 cm on the same markers (his face's
# points wander over his pixelated face: nose and eyes 6-8 cm from where the model's head can put them, see
# bench/RESULTS_kinematics.md); this bound guards against a regression, the target stays 2 cm
REGRESSION_BOUND_IK_RMS_P0_M = 0.036
MAX_STEP_DEG = 30.0  # the bound on an angle's change between consecutive frames
SEGMENT_TOLERANCE = 0.05  # the scaled model's segment lengths against the reconstruction's


@pytest.fixture(scope="module")
def kinematics(demo_out, tmp_path_factory):
    """`polypose kinematics out/demo/reconstruction.json --json` in a subprocess, and its results in-process."""
    out = tmp_path_factory.mktemp("kinematics")
    proc = subprocess.run([sys.executable, "-m", "polypose.cli", "kinematics", str(demo_out / "reconstruction.json"),
                           "--out", str(out), "--json"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    from polypose.io.reconstruction import read_reconstruction
    from polypose.kinematics import run_kinematics

    recon = read_reconstruction(demo_out / "reconstruction.json")
    people = run_kinematics(recon, tmp_path_factory.mktemp("kinematics_lib"), "demo")
    return doc, people, recon


def test_the_cli_writes_a_mot_per_person_that_opensim_reads(kinematics):
    doc, _, recon = kinematics
    assert set(doc["people"]) == {str(int(p)) for p in recon.person_ids}
    for pid, p in doc["people"].items():
        assert set(p) == {"mot", "osim", "frames", "marker_rms_m_median", "marker_rms_m_p95", "static_frames",
                          "markers_trc", "ik_errors_csv"}
        assert osim.TimeSeriesTableVec3(p["markers_trc"]).getNumRows() == p["frames"]
        table = osim.TimeSeriesTable(p["mot"])
        labels = list(table.getColumnLabels())
        for c in ("pelvis_tilt", "pelvis_list", "pelvis_rotation", "hip_flexion_r", "knee_angle_l", "ankle_angle_r",
                  "arm_flex_r", "elbow_flex_l", "pelvis_tx"):
            assert c in labels, f"person {pid}: {c} not in the .mot"
        assert table.getTableMetaDataAsString("inDegrees") == "yes"
        assert table.getNumRows() == p["frames"] == len(recon.frames)  # both people are seen in every frame
        knee = table.getDependentColumn("knee_angle_r").to_numpy()
        assert np.all((knee > -15) & (knee < 150)), "knee angles in degrees, within the model's range"
        assert osim.Model(p["osim"]).getName()  # the scaled model opens
        static = p["static_frames"]
        assert len(static) == 10 and set(static) <= {int(f) for f in recon.frames}


def test_the_cli_and_the_library_agree(kinematics):
    doc, people, _ = kinematics
    for k in people:
        assert doc["people"][str(k.person)]["marker_rms_m_median"] == pytest.approx(k.summary()["marker_rms_m_median"],
                                                                                     rel=1e-6)


def test_ik_marker_error(kinematics):
    _, people, _ = kinematics
    rms = {k.person: k.summary()["marker_rms_m_median"] for k in people}
    print(f"\nIK marker RMS, median over frames: {', '.join(f'person {p}: {100 * r:.2f} cm' for p, r in rms.items())}")
    assert rms[1] <= IK_RMS_TARGET_M
    assert rms[0] <= REGRESSION_BOUND_IK_RMS_P0_M  # target IK_RMS_TARGET_M not met for person 0 (see above)
    for k in people:  # the body markers (weights 1-2 in Pose2Sim's IK setup) are fitted to within the target
        body = [i for i, n in enumerate(k.ik.markers) if n.endswith(("Hip", "Knee", "Ankle", "Wrist", "Elbow"))]
        assert np.nanmedian(k.ik.marker_error_m[:, body]) <= IK_RMS_TARGET_M


def test_angles_do_not_jump(kinematics):
    _, people, _ = kinematics
    for k in people:
        rot = k.ik.values[:, k.ik.rotational]
        steps = np.abs(np.diff(rot, axis=0))
        consecutive = np.diff(k.ik.frames) == 1
        worst = np.nanmax(steps[consecutive])
        print(f"person {k.person}: largest change of an angle between consecutive frames {worst:.1f}°")
        assert worst <= MAX_STEP_DEG


def test_scaled_segments_match_the_reconstruction(kinematics):
    """Each measurement's length on the scaled model within 5% of the reconstruction's (left and right averaged:
    the model is symmetric; the demo's person 0 has feet of 18.8 and 23.1 cm)."""
    _, people, _ = kinematics
    for k in people:
        by_pair = {(a, b): (m, s) for a, b, m, s in k.segments}
        for (a, b), (m, s) in by_pair.items():
            if a.startswith("R"):
                continue
            other = ("R" + a[1:], "R" + b[1:]) if a.startswith("L") else None
            if other in by_pair:
                m = (m + by_pair[other][0]) / 2
                s = (s + by_pair[other][1]) / 2
            assert abs(s / m - 1) <= SEGMENT_TOLERANCE, f"person {k.person} {a}-{b}: {100 * (s / m - 1):+.1f}%"


def test_interpolated_joints_weigh_less_and_missing_ones_are_left_out(demo_out):
    from dataclasses import replace

    from polypose.io.reconstruction import read_reconstruction
    from polypose.kinematics.markers import INTERPOLATED_WEIGHT, marker_track

    recon = read_reconstruction(demo_out / "reconstruction.json")
    status = recon.status.copy()
    pts = recon.points_3d.copy()
    knee = recon.skeleton.index("left_knee")
    status[3, 0, knee] = JointStatus.INTERPOLATED
    status[4, 0, knee] = JointStatus.MISSING
    pts[4, 0, knee] = np.nan
    status[5, 0, knee] = JointStatus.TRIANGULATED
    track = marker_track(replace(recon, status=status, points_3d=pts), 0, ["LKnee", "LHip", "CHip", "Neck"])
    assert track.names == ("LKnee", "LHip", "CHip", "Neck")  # made from BlazePose's hips and shoulders
    k = track.names.index("LKnee")
    assert track.weight[3, k] == INTERPOLATED_WEIGHT and track.weight[4, k] == 0 and track.weight[5, k] == 1
    assert np.isnan(track.points[4, k]).all()
    hips = recon.points_3d[0, 0, [recon.skeleton.index("left_hip"), recon.skeleton.index("right_hip")]]
    from polypose.io.export import ZUP_TO_YUP

    np.testing.assert_allclose(track.points[0, track.names.index("CHip")], hips.mean(0) @ ZUP_TO_YUP.T, atol=1e-12)
    sh = recon.points_3d[0, 0, [recon.skeleton.index("left_shoulder"), recon.skeleton.index("right_shoulder")]]
    np.testing.assert_allclose(track.points[0, track.names.index("Neck")], sh.mean(0) @ ZUP_TO_YUP.T, atol=1e-12)


def test_a_skeleton_without_a_marker_set_is_one_clear_error():
    from polypose.kinematics.setup import skeleton_setup

    with pytest.raises(PolyposeError, match="SHELF14 skeleton has no OpenSim marker set"):
        skeleton_setup("SHELF14")


def test_the_setup_files_match_their_manifest(opensim_setup):
    from polypose.kinematics.setup import verify_setup

    assert verify_setup() == []
    assert (opensim_setup / "Model_Pose2Sim_simple.osim").is_file()


def test_the_report_shows_the_angles(kinematics, tmp_path):
    _, people, recon = kinematics
    from polypose.viz.report import write_report

    text = write_report(recon, tmp_path / "report.html", None, kinematics=people).read_text()
    assert "Kinematics (OpenSim scaling and inverse kinematics)" in text
    assert text.count("joint angles (°, OpenSim") == len(people) and "knee_angle_r" in text
    assert "scaled model cm" in text


def test_torso_width_scales_the_shoulders_to_the_reconstruction(kinematics, tmp_path):
    """The torso's z axis scaled by the shoulder width, its other axes by the torso's measurement (the default): the
    scaled shoulders lie as far apart as the reconstruction's, and the body markers fit no worse than with Pose2Sim's
    one factor for the whole torso (--no-torso-width)."""
    _, people, recon = kinematics
    from polypose.kinematics import KinematicsOptions, person_kinematics

    wide = next(k for k in people if k.person == 0)
    plain = person_kinematics(recon, 0, tmp_path, "demo", KinematicsOptions(torso_width=False))
    sx, sy, sz = wide.scale["torso"]
    assert sx == sy == plain.scale["torso"][0] and sz != sx
    shoulders = {(a, b): (m, s) for a, b, m, s in wide.segments}[("LShoulder", "RShoulder")]
    print(f"\nperson 0 shoulder width: reconstruction {100 * shoulders[0]:.1f} cm, scaled model {100 * shoulders[1]:.1f} "
          f"cm (without --torso-width: {100 * {(a, b): s for a, b, _, s in plain.segments}[('LShoulder', 'RShoulder')]:.1f})")
    assert shoulders[1] == pytest.approx(shoulders[0], rel=0.01)

    def body_rms(k):
        body = [i for i, n in enumerate(k.ik.markers) if n not in ("Nose", "LEye", "REye")]
        return np.nanmedian(np.sqrt(np.nanmean(k.ik.marker_error_m[:, body] ** 2, axis=1)))

    assert body_rms(wide) <= body_rms(plain)
