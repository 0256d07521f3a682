import numpy as np
import pytest

from polypose import Rig, WeakPerspectiveCamera
from polypose.camera import distort_normalized, undistort_normalized
from polypose.testing import random_points, random_rig


def test_project_then_undistort_round_trip(rng):
    rig = random_rig(rng, n_cameras=6, distortion=True)
    X = random_points(rng, 2000)
    for cam in rig:
        distorted = cam.project(X)
        ideal = cam.project(X, distort=False)
        inside = cam.in_image(distorted)
        err = np.linalg.norm(cam.undistort_points(distorted[inside]) - ideal[inside], axis=-1)
        assert err.max() < 1e-6


def test_strong_panoptic_vga_distortion_round_trip(rng):
    dist = np.array([-0.324009, 0.0732398, -0.000601245, 0.000808154, 0.0311011])  # Panoptic 01_01
    xy = rng.uniform(-0.5, 0.5, (5000, 2))
    back = undistort_normalized(distort_normalized(xy, dist), dist)
    assert np.abs(back - xy).max() * 745.0 < 1e-6  # in pixels at f = 745


def test_rays_point_at_the_projected_points(rng):
    rig = random_rig(rng, n_cameras=3, distortion=True)
    X = random_points(rng, 50)
    for cam in rig:
        px = cam.project(X)
        rays = cam.rays_world(px)
        to_pt = X - cam.center_world
        to_pt /= np.linalg.norm(to_pt, axis=-1, keepdims=True)
        np.testing.assert_allclose(rays, to_pt, atol=1e-9)


def test_batched_projection_shapes(rng):
    rig = random_rig(rng, n_cameras=4)
    X = random_points(rng, 24).reshape(2, 3, 4, 3)
    assert rig.project(X).shape == (4, 2, 3, 4, 2)
    P = rig.projection_matrices
    Xh = np.concatenate([X, np.ones(X.shape[:-1] + (1,))], -1)
    x = np.einsum("cij,...j->c...i", P, Xh)
    np.testing.assert_allclose(x[..., :2] / x[..., 2:], rig.project(X, distort=False), atol=1e-9)


def test_rig_lookup(rng):
    rig = random_rig(rng, n_cameras=3)
    assert rig["cam01"] is rig[1]
    assert rig.subset(["cam02", "cam00"]).names == ["cam02", "cam00"]
    with pytest.raises(KeyError, match="no camera named"):
        rig["nope"]
    with pytest.raises(ValueError, match="unique"):
        Rig((rig[0], rig[0]))


def test_weak_perspective_matches_ipose_formula():
    cam = WeakPerspectiveCamera(t=(0.1, -0.2), s=(0.8, 0.9), image_width=640)
    X = np.array([[0.3, 0.4, 5.0]])
    expected = [((0.3 + 0.1) * 0.8 + 1) * 320, ((0.4 - 0.2) * 0.9 + 1) * 320]
    np.testing.assert_allclose(cam.project(X)[0], expected)
    np.testing.assert_allclose(cam.unproject_xy(cam.project(X)), X[:, :2])
