"""Mocap readers, forward kinematics, clips in polypose skeletons, scenes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from polypose.errors import FileFormatError, MissingInputError
from polypose.io.mocap import read_bvh, read_mocap
from polypose.sim.motion import FACE_OFFSETS, MOCAP, UNITS_M, clip_from_mocap, forward_kinematics, resample
from polypose.sim.rigs import named_rig
from polypose.sim.scene import SceneOptions, default_clip_paths, load_clips, make_scene
from polypose.skeleton import BODY25, PANOPTIC19, SHELF14

_CHAIN = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Knee
  {
    OFFSET 0 -2 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 -3 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
1 2 3 0 0 0 0 0 0
0 0 0 90 0 0 0 0 30
"""


def test_bvh_forward_kinematics_of_a_chain_is_exact(tmp_path):
    path = tmp_path / "chain.bvh"
    path.write_text(_CHAIN)
    m = read_bvh(path)
    assert m.names == ("Hips", "Knee", "Knee_end") and m.fps == 2.0 and m.unit_m is None
    P, R = forward_kinematics(m)
    np.testing.assert_allclose(P[0], [[1, 2, 3], [1, 0, 3], [1, -3, 3]], atol=1e-12)
    # frame 1: hips turned 90° about z (x ← -y); the knee's own x rotation moves only the end site
    Rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    Rx = Rotation.from_euler("x", 30, degrees=True).as_matrix()
    np.testing.assert_allclose(P[1, 1], Rz @ [0, -2, 0], atol=1e-12)
    np.testing.assert_allclose(P[1, 2], Rz @ [0, -2, 0] + Rz @ Rx @ [0, -3, 0], atol=1e-12)
    np.testing.assert_allclose(R[1, 1], Rz @ Rx, atol=1e-12)


@pytest.mark.parametrize("bad", ["", "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0\n", _CHAIN.replace("1 2 3 0", "1 2")])
def test_bad_bvh_is_one_clear_error(tmp_path, bad):
    path = tmp_path / "bad.bvh"
    path.write_text(bad)
    with pytest.raises(FileFormatError, match="bad.bvh"):
        read_bvh(path)


def test_missing_asf_names_the_fix(tmp_path):
    (tmp_path / "07_01.amc").write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\n")
    with pytest.raises(MissingInputError, match="07.asf"):
        read_mocap(tmp_path / "07_01.amc")


def test_bvh_and_amc_of_01_01_agree(data_dir):
    """The same capture in both formats: legs and pelvis agree exactly; the BVH conversion lost the thorax bone
    (its ``Neck`` OFFSET is 0 where the ASF thorax is 2.065 units long), so its whole upper body sits one thorax
    vector lower — we check that it is exactly that vector, i.e. the readers agree on everything the files share."""
    bvh = read_bvh(data_dir / "mocap/cmu_bvh/01_01.bvh")
    amc = read_mocap(data_dir / "mocap/cmu_asfamc/01_01.amc")
    assert bvh.n_frames == amc.n_frames + 1  # the BVH starts with an added rest pose
    cb, ca = clip_from_mocap(bvh), clip_from_mocap(amc)
    assert UNITS_M["cmu"] == pytest.approx(amc.unit_m)
    pb, pa = cb.points[1:], ca.points  # (T, J, 3) m
    legs = [MOCAP.index(n) for n in MOCAP.joints if any(k in n for k in ("hip", "knee", "ankle", "toe", "pelvis"))]
    assert np.abs(pb[:, legs] - pa[:, legs]).max() < 1e-3
    upper = [MOCAP.index(n) for n in ("neck", "head_bottom", "head_top", "left_shoulder", "left_elbow", "left_wrist",
                                      "right_wrist")]  # the face is placed from the neck, which the lost bone moved
    diff = pb[:, upper] - pa[:, upper]  # (T, 7, 3)
    assert np.abs(diff - diff[:, :1]).max() < 1e-3  # one rigid shift per frame ...
    thorax = np.linalg.norm(diff[:, 0], axis=-1)
    np.testing.assert_allclose(thorax, 2.06501 * UNITS_M["cmu"], atol=1e-3)  # ... of the thorax bone's length


def test_face_offsets_match_panoptic(data_dir):
    """FACE_OFFSETS are the Panoptic band1 medians of the face joints in the torso frame."""
    from polypose.datasets.panoptic import read_panoptic_poses

    g = read_panoptic_poses(data_dir / "panoptic/160906_band1/hdPose3d_stage1_coco19")
    P = g.points_3d.reshape(-1, 19, 3)
    P = P[np.isfinite(P).all(axis=(1, 2))]
    ix = PANOPTIC19.index
    up = P[:, ix("neck")] - P[:, ix("pelvis")]
    s = np.linalg.norm(up, axis=1)
    up /= s[:, None]
    left = P[:, ix("left_shoulder")] - P[:, ix("right_shoulder")]
    left -= (left * up).sum(1)[:, None] * up
    left /= np.linalg.norm(left, axis=1)[:, None]
    fwd = np.cross(left, up)
    for name, off in FACE_OFFSETS.items():
        d = P[:, ix(name)] - P[:, ix("neck")]
        o = np.median(np.stack([(d * left).sum(1), (d * up).sum(1), (d * fwd).sum(1)], 1) / s[:, None], axis=0)
        np.testing.assert_allclose(o, off, atol=0.04, err_msg=name)


def test_every_shipped_clip_is_a_person(data_dir):
    for path in default_clip_paths(data_dir):
        clip = read_mocap(path)
        c = clip_from_mocap(clip)
        assert c.fps == pytest.approx(120.0, rel=1e-3)
        head = c.points[:, MOCAP.index("head_top"), 2]
        ankle = c.points[:, MOCAP.index("left_ankle"), 2]
        assert 1.15 < np.median(head - ankle) < 1.75, path.name  # CMU subjects, in metres, z up
        nose_fwd = c.points[:, MOCAP.index("nose")] - c.points[:, MOCAP.index("head_bottom")]
        assert np.linalg.norm(nose_fwd, axis=-1).max() < 0.25
        body = c.to_skeleton(BODY25)
        assert np.isfinite(body[:, [BODY25.index(n) for n in ("nose", "neck", "pelvis", "left_ear")]]).all()
        assert np.isfinite(c.to_skeleton(SHELF14)).all()


def test_resample_is_exact_for_linear_motion():
    t = np.arange(0, 121) / 120.0
    pts = np.stack([t, 2 * t, -t], -1)[:, None, :]  # (121, 1, 3)
    out = resample(pts, 120.0, 25.0)
    assert out.shape == (26, 1, 3)
    np.testing.assert_allclose(out[:, 0, 0], np.arange(26) / 25.0, atol=1e-12)


def test_scenes_are_seeded_and_keep_people_apart(data_dir):
    clips = load_clips(default_clip_paths(data_dir)[:4], 25.0)
    rig = named_rig("dome31")
    opt = SceneOptions(n_people=5, duration_s=3.0, seed=7)
    a, b = make_scene(rig, clips, opt), make_scene(rig, clips, opt)
    np.testing.assert_array_equal(a.points, b.points)
    assert a.points.shape == (75, 5, len(MOCAP), 3)
    pel = a.points[:, :, MOCAP.index("pelvis"), :2]
    d = np.linalg.norm(pel[:, :, None] - pel[:, None], axis=-1) + np.eye(5) * 99
    assert d.min() >= opt.min_separation_m
    assert np.all((a.heights_m > 1.45) & (a.heights_m < 2.05))
    c = make_scene(rig, clips, SceneOptions(n_people=5, duration_s=3.0, seed=8))
    assert not np.allclose(a.points, c.points)
    feet = a.points[:, :, [MOCAP.index("left_ankle"), MOCAP.index("right_ankle")], 2].min(-1)
    assert np.percentile(feet, 5) > -0.05 and np.median(feet) < 0.2  # standing on the floor


def test_interacting_pairs_face_each_other(data_dir):
    clips = load_clips(default_clip_paths(data_dir)[:4], 25.0)
    sc = make_scene(named_rig("dome31"), clips, SceneOptions(n_people=2, duration_s=1.0, interaction=True, seed=2))
    p = sc.points[0]
    pel = p[:, MOCAP.index("pelvis")]
    assert np.linalg.norm(pel[0, :2] - pel[1, :2]) == pytest.approx(1.2, abs=1e-6)
    for me, other in ((0, 1), (1, 0)):
        left = p[me, MOCAP.index("left_hip")] - p[me, MOCAP.index("right_hip")]
        fwd = np.cross(left, [0, 0, 1.0])[:2]
        to = pel[other, :2] - pel[me, :2]
        assert fwd @ to / np.linalg.norm(fwd) / np.linalg.norm(to) > 0.99
