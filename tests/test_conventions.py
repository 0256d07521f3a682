import numpy as np
import pytest

from polypose import Camera, look_at
from polypose.conventions import CAMERA_FORWARD, WORLD_UP, check_rotation_matrix, check_shape, missing_mask


def _camera():
    K = np.array([[1000.0, 0, 639.5], [0, 1000.0, 359.5], [0, 0, 1]])
    return Camera("c", K, np.zeros(5), np.eye(3), np.zeros(3), (1280, 720))


def test_point_straight_ahead_lands_at_principal_point():
    cam = _camera()
    np.testing.assert_allclose(cam.project([0.0, 0.0, 3.0]), [639.5, 359.5])


def test_right_is_larger_x_and_down_is_larger_y():
    cam = _camera()
    centre = cam.project([0, 0, 2.0])
    assert cam.project([0.1, 0, 2.0])[0] > centre[0]
    assert cam.project([0, 0.1, 2.0])[1] > centre[1]


def test_pixel_centres_and_image_bounds():
    cam = _camera()
    assert cam.in_image(np.array([[0.0, 0.0], [-0.5, -0.5], [1279.5, 719.5]])).all()
    assert not cam.in_image(np.array([[-0.51, 0.0], [0.0, 719.6]])).any()
    # with cx = (w - 1) / 2 the optical axis hits the centre of the image
    assert cam.project([0, 0, 1.0])[0] == pytest.approx((1280 - 1) / 2)


def test_behind_camera_is_nan():
    assert np.isnan(_camera().project([0, 0, -1.0])).all()


def test_x_cam_equals_R_X_plus_t_and_centre():
    R = look_at(np.array([3.0, 0.0, 1.5]), np.array([0.0, 0.0, 1.0]))
    C = np.array([3.0, 0.0, 1.5])
    cam = Camera("c", _camera().K, None, R, -R @ C, (1280, 720))
    X = np.array([0.2, -0.1, 1.2])
    np.testing.assert_allclose(cam.world_to_cam(X), R @ X + cam.t_cam_from_world)
    np.testing.assert_allclose(cam.center_world, C)
    # the camera looks at the target: it projects to the principal point
    np.testing.assert_allclose(cam.project([0.0, 0.0, 1.0]), cam.K[:2, 2], atol=1e-9)


def test_world_is_z_up_and_look_at_keeps_up_up():
    R = look_at(np.array([3.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(R[2], [-1, 0, 0])  # forward
    np.testing.assert_allclose(R @ WORLD_UP, [0, -1, 0])  # world up is image up (-y)
    np.testing.assert_allclose(CAMERA_FORWARD, [0, 0, 1])


def test_missing_rule():
    pts = np.array([[1.0, 2.0], [np.nan, 1.0], [3.0, 4.0]])
    np.testing.assert_array_equal(missing_mask(pts, [0.9, 0.9, 0.0]), [False, True, True])


def test_check_shape_messages():
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., 3\), got \(4, 2\)"):
        check_shape("X", np.zeros((4, 2)), ("...", 3))
    with pytest.raises(ValueError, match="expected shape"):
        check_shape("a", np.zeros((3, 2)), ("N", "N"))
    with pytest.raises(ValueError, match="det = -1"):
        check_rotation_matrix("R", np.diag([1.0, 1.0, -1.0]))


def test_camera_rejects_bad_intrinsics_and_rotations():
    K = _camera().K
    with pytest.raises(ValueError, match="fx, fy > 0"):
        Camera("c", np.diag([0.0, 1.0, 1.0]), None, np.eye(3), np.zeros(3), (10, 10))
    with pytest.raises(ValueError, match="not a rotation"):
        Camera("c", K, None, 2 * np.eye(3), np.zeros(3), (10, 10))
    cam = _camera()
    with pytest.raises(ValueError):
        cam.K[0, 0] = 5.0  # frozen arrays
