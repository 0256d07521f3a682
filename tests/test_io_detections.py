import json

import numpy as np
import pytest

from polypose.errors import FileFormatError, MissingInputError
from polypose.io.detections import read_openpose_cameras, read_openpose_folder, write_openpose_folder
from polypose.skeleton import BODY25, COCO17


def test_openpose_round_trip(tmp_path, rng):
    kp = rng.uniform(0, 1000, (3, 2, 25, 2))
    conf = rng.uniform(0.1, 1, (3, 2, 25))
    conf[0, 1] = 0  # empty slot
    conf[1, 0, 4] = 0  # one missing joint
    kp[1, 0, 4] = np.nan
    write_openpose_folder(tmp_path / "cam01", [10, 11, 12], kp, conf, person_ids=[[0, 1]] * 3)
    frames, k2, c2, ids, skel = read_openpose_folder(tmp_path / "cam01")
    assert skel is BODY25 and frames.tolist() == [10, 11, 12]
    np.testing.assert_allclose(k2[1:], kp[1:], atol=1e-4, equal_nan=True)
    np.testing.assert_allclose(c2[1:], conf[1:], atol=1e-4)
    assert ids[1].tolist() == [0, 1]
    assert (c2[0, 1:] == 0).all()  # the empty slot is padding


def test_layout_detected_by_count_and_cameras_checked(tmp_path, rng):
    for cam, n in (("a", 3), ("b", 2)):
        write_openpose_folder(tmp_path / cam, range(n), rng.uniform(0, 9, (n, 1, 17, 2)), np.ones((n, 1, 17)))
    _, _, _, _, skel = read_openpose_folder(tmp_path / "a")
    assert skel is COCO17
    with pytest.raises(FileFormatError, match="has 2 frames, the first camera 3"):
        read_openpose_cameras([tmp_path / "a", tmp_path / "b"], ["a", "b"])


def test_bad_openpose_files(tmp_path):
    with pytest.raises(MissingInputError, match="no OpenPose"):
        read_openpose_folder(tmp_path)
    (tmp_path / "f_000.json").write_text("{")
    with pytest.raises(FileFormatError, match="f_000.json: not an OpenPose JSON"):
        read_openpose_folder(tmp_path)
    (tmp_path / "f_000.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [1.0] * 30}]}))
    with pytest.raises(FileFormatError, match="10 keypoints per person"):
        read_openpose_folder(tmp_path)


def test_shelf_candidates_parse_completely(data_dir):
    from polypose.io.detections import read_shelf_candidates

    jc = read_shelf_candidates(data_dir / "shelf" / "detections" / "0.txt", (1032, 776), first_frame=300)
    assert len(jc.joints) == 301 and jc.frames[0] == 300
    xy = np.concatenate([j for frame in jc.joints for j in frame])
    assert (xy[:, 0] >= 0).all() and (xy[:, 0] <= 1031).all() and (xy[:, 2] <= 1.01).all()
    for frame_joints, frame_paf in zip(jc.joints, jc.paf, strict=True):
        assert frame_paf[0].shape == (len(frame_joints[1]), len(frame_joints[8]))
