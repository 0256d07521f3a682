import numpy as np
import pytest

from polypose.skeleton import (
    BLAZEPOSE33,
    BODY25,
    COCO17,
    PANOPTIC15,
    PANOPTIC19,
    SHELF14,
    SKELETONS,
    convert_joints,
    get_skeleton,
)


@pytest.mark.parametrize("skel", list(SKELETONS.values()), ids=list(SKELETONS))
def test_flip_is_an_involution_that_swaps_sides(skel):
    perm = skel.flip_permutation
    np.testing.assert_array_equal(perm[perm], np.arange(len(skel)))
    for left, right in skel.left_right_pairs:
        assert skel.joints[left].replace("left_", "") == skel.joints[right].replace("right_", "")
    assert skel.bone_indices.max() < len(skel)


def test_sizes_and_known_orders():
    assert [len(s) for s in (BODY25, COCO17, BLAZEPOSE33, PANOPTIC19, PANOPTIC15, SHELF14)] == [25, 17, 33, 19, 15, 14]
    assert BODY25.index("pelvis") == 8 and PANOPTIC19.index("pelvis") == 2 and SHELF14.index("head_top") == 13
    assert get_skeleton("body25") is BODY25
    with pytest.raises(ValueError, match="unknown skeleton"):
        get_skeleton("smpl")


def test_conversion_copies_by_name_and_derives(rng):
    pts = rng.normal(size=(4, len(COCO17), 3))
    out, conf = convert_joints(pts, COCO17, BODY25)
    i = COCO17.index
    np.testing.assert_allclose(out[:, BODY25.index("left_knee")], pts[:, i("left_knee")])
    np.testing.assert_allclose(out[:, BODY25.index("neck")], 0.5 * (pts[:, i("left_shoulder")] + pts[:, i("right_shoulder")]))
    np.testing.assert_allclose(out[:, BODY25.index("pelvis")], 0.5 * (pts[:, i("left_hip")] + pts[:, i("right_hip")]))
    assert np.isnan(out[:, BODY25.index("left_heel")]).all() and (conf[:, BODY25.index("left_heel")] == 0).all()


def test_shelf_head_formula_voxelpose():
    # upright person: shoulders at z = 1.5, ears at z = 1.65, nose in front at 1.62
    pts = np.full((len(COCO17), 3), np.nan)
    pts[COCO17.index("left_shoulder")] = [-0.2, 0, 1.5]
    pts[COCO17.index("right_shoulder")] = [0.2, 0, 1.5]
    pts[COCO17.index("left_ear")] = [-0.08, 0, 1.65]
    pts[COCO17.index("right_ear")] = [0.08, 0, 1.65]
    pts[COCO17.index("nose")] = [0, 0.1, 1.62]
    out, conf = convert_joints(pts, COCO17, SHELF14)
    hb, ht = out[SHELF14.index("head_bottom")], out[SHELF14.index("head_top")]
    m, n, c = np.array([0, 0, 1.5]), np.array([0, 0.1, 1.62]), np.array([0, 0, 1.65])
    np.testing.assert_allclose(hb, 0.75 * (m + 0.5 * (n - m)) + 0.25 * 0.5 * (m + c))
    assert ht[2] > hb[2] + 0.1  # top of the head is above its bottom
    assert conf[SHELF14.index("head_top")] == 1.0
