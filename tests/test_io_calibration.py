import numpy as np
import pytest

from polypose.errors import CalibrationError, FileFormatError, MissingInputError
from polypose.io.calibration import (
    detect_calibration_format,
    read_calibration,
    read_panoptic_calibration,
    read_qualisys_calibration,
    read_toml_calibration,
    read_voxelpose_calibration,
    write_panoptic_calibration,
    write_toml_calibration,
)
from polypose.testing import random_points, random_rig


def test_toml_round_trip(tmp_path, rng):
    rig = random_rig(rng, n_cameras=4, distortion=True)
    rig = type(rig)(tuple(type(c)(c.name, c.K, np.r_[c.dist[:4], 0.0], c.R_cam_from_world, c.t_cam_from_world,
                                  c.image_size) for c in rig))
    path = tmp_path / "calib.toml"
    write_toml_calibration(rig, path)
    back = read_toml_calibration(path)
    assert back.names == rig.names
    X = random_points(rng, 100)
    np.testing.assert_allclose(back.project(X), rig.project(X), atol=1e-8)
    assert detect_calibration_format(path) == "toml"


def test_toml_keeps_a_non_zero_k3(tmp_path, rng):
    """The simulated dome's lenses have a k3: its calibration from the people was once refused by the writer."""
    rig = random_rig(rng, n_cameras=3, distortion=True)
    assert all(c.dist[4] != 0 for c in rig)
    write_toml_calibration(rig, tmp_path / "k3.toml")
    back = read_toml_calibration(tmp_path / "k3.toml")
    X = random_points(rng, 100)
    np.testing.assert_allclose(back.project(X), rig.project(X), atol=1e-8)


def test_panoptic_round_trip_keeps_k3(tmp_path, rng):
    rig = random_rig(rng, n_cameras=3, distortion=True)  # k3 != 0
    path = write_panoptic_calibration(rig, tmp_path / "calibration_x.json")
    assert detect_calibration_format(path) == "panoptic"
    back = read_calibration(path)
    X = random_points(rng, 100)
    np.testing.assert_allclose(back.project(X), rig.project(X), atol=1e-6)
    assert back.names == rig.names


def test_errors_name_the_file(tmp_path):
    with pytest.raises(MissingInputError, match="nope.toml: file not found"):
        read_calibration(tmp_path / "nope.toml")
    empty = tmp_path / "empty.json"
    empty.write_text("")
    with pytest.raises(FileFormatError, match="empty.json: file is empty"):
        read_calibration(empty)
    trunc = tmp_path / "trunc.json"
    trunc.write_text('{"cameras": [{"name": "00_00", "K": [[1')
    with pytest.raises(FileFormatError, match="trunc.json: not valid JSON"):
        read_calibration(trunc)
    wrong = tmp_path / "wrong.json"
    wrong.write_text('{"cameras": [{"name": "00_00", "type": "hd"}]}')
    with pytest.raises(FileFormatError, match="wrong.json: not a valid Panoptic calibration"):
        read_calibration(wrong)
    zero_f = tmp_path / "zero.toml"
    zero_f.write_text('[cam_01]\nname = "a"\nsize = [10.0, 10.0]\nmatrix = [[0.0, 0, 5], [0, 1, 5], [0, 0, 1]]\n'
                      'distortions = [0.0, 0, 0, 0]\nrotation = [0.0, 0, 0]\ntranslation = [0.0, 0, 0]\n')
    with pytest.raises(CalibrationError, match="zero.toml: camera 'a'"):
        read_calibration(zero_f)


def test_shelf_both_files_project_alike_and_near_detections(data_dir):
    from polypose.datasets.shelf import IMAGE_SIZE, load_shelf

    rig, gt, dets = load_shelf(data_dir)
    vp = read_voxelpose_calibration(data_dir / "shelf" / "calibration_voxelpose.json", IMAGE_SIZE)
    X = gt.points_3d[gt.present]  # (N, 14, 3)
    diff = np.abs(rig.project(X) - vp.project(X))
    assert np.nanmax(diff) < 0.01
    from polypose.skeleton import BODY25, SHELF14

    dists = []
    for c in range(5):
        proj = rig[c].project(gt.points_3d)
        for t, a in zip(*np.nonzero(gt.present), strict=True):
            for name in SHELF14.joints:
                if name in BODY25:
                    cand = dets[c].joints[t][BODY25.index(name)]
                    if len(cand):
                        dists.append(np.linalg.norm(cand[:, :2] - proj[t, a, SHELF14.index(name)], axis=1).min())
    print(f"Shelf: median distance GT projection → nearest same-joint detection {np.median(dists):.1f} px")
    assert np.median(dists) < 25


def test_panoptic_ground_truth_lands_in_hd_images(data_dir):
    from polypose.datasets.panoptic import read_panoptic_poses

    rig = read_panoptic_calibration(data_dir / "panoptic" / "calibration_160906.json")
    assert len(rig) == 31
    poses = read_panoptic_poses(data_dir / "panoptic" / "160906_band1" / "hdPose3d_stage1_coco19")
    X = poses.points_3d[np.isfinite(poses.points_3d).all(-1)]
    inside = np.stack([cam.in_image(cam.project(X)) for cam in rig])
    print(f"Panoptic band1: {inside.mean() * 100:.1f}% of joints inside the 31 HD images")
    assert 0.80 <= inside.mean() <= 0.95
    # z is up: heads above ankles for every person
    nose_z, ankle_z = poses.points_3d[..., 1, 2], poses.points_3d[..., 8, 2]
    both = np.isfinite(nose_z) & np.isfinite(ankle_z)
    assert both.sum() > 20 and (nose_z[both] > ankle_z[both] + 0.5).all()


def test_pizza_voxelpose_equals_panoptic_rig(data_dir):
    full = read_panoptic_calibration(data_dir / "panoptic" / "calibration_160906.json",
                                     names=["00_03", "00_06", "00_12", "00_13", "00_23"])
    demo = read_voxelpose_calibration(data_dir / "panoptic" / "160906_pizza1_demo" / "calibration.json", (1920, 1080))
    X = np.random.default_rng(0).uniform(-1, 1, (50, 3)) + [0, 0, 1]
    assert np.nanmax(np.abs(full.project(X) - demo.project(X))) < 0.05


def test_campus_reads(data_dir):
    rig = read_calibration(data_dir / "campus" / "calibration_voxelpose.json", image_size=(360, 288))
    assert len(rig) == 3 and rig[0].image_size == (360, 288)
    assert (rig.centers_world[:, 2] > 1.0).all()  # cameras above the ground, z up


def test_pose2sim_qualisys_demo(pose2sim_demo):
    rig = read_qualisys_calibration(pose2sim_demo / "calibration" / "Calib.qca.txt")
    assert rig.names == ["cam01", "cam02", "cam03", "cam04"]
    assert rig[0].image_size == (1088, 1920)
    # every camera looks towards the middle of the capture area, from above, z up
    for cam in rig:
        to_centre = -cam.center_world / np.linalg.norm(cam.center_world)
        assert cam.optical_axis_world @ to_centre > 0.85
        assert cam.center_world[2] > 1.0 and cam.optical_axis_world[2] < 0
    # a point at the origin, 1 m up, lands inside every image
    assert all(cam.in_image(cam.project([0.0, 0.0, 1.0])) for cam in rig)
