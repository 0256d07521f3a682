"""Relative pose and bundle adjustment: exact without noise, accurate with noise and outliers, degenerate input."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from polypose.camera import Rig
from polypose.geometry.bundle import BundleAdjustOptions, bundle_adjust
from polypose.geometry.epipolar import RelativePoseStatus, relative_pose, rotation_angle_deg
from polypose.metrics import camera_pose_errors
from polypose.testing import random_points, random_rig


def _truth(rig, a, b):
    R = rig[b].R_cam_from_world @ rig[a].R_cam_from_world.T
    t = rig[b].t_cam_from_world - R @ rig[a].t_cam_from_world
    return R, t / np.linalg.norm(t)


def test_relative_pose_exact_without_noise(rng):
    rig = random_rig(rng, n_cameras=2, distortion=True)
    X = random_points(rng, 200)
    x = rig.project(X)
    res = relative_pose(x[0], x[1], rig[0], rig[1])
    R, t = _truth(rig, 0, 1)
    assert res.ok and rotation_angle_deg(res.R_b_from_a, R) < 1e-4 and np.allclose(res.t_b_from_a, t, atol=1e-5)


def test_relative_pose_with_noise_and_outliers(rng):
    rig = random_rig(rng, n_cameras=2)
    X = random_points(rng, 1000)
    x = rig.project(X) + rng.normal(0, 1.5, (2, 1000, 2))
    bad = rng.random(1000) < 0.2
    x[1, bad] += rng.normal(0, 80, (bad.sum(), 2))
    res = relative_pose(x[0], x[1], rig[0], rig[1])
    R, t = _truth(rig, 0, 1)
    assert res.ok and rotation_angle_deg(res.R_b_from_a, R) < 0.5
    assert np.degrees(np.arccos(np.clip(res.t_b_from_a @ t, -1, 1))) < 1.0
    assert res.inliers[bad].mean() < 0.1 and res.inliers[~bad].mean() > 0.8


def test_relative_pose_reports_too_few_points(rng):
    rig = random_rig(rng, n_cameras=2)
    x = rig.project(random_points(rng, 5))
    assert relative_pose(x[0], x[1], rig[0], rig[1]).status == RelativePoseStatus.TOO_FEW_POINTS


def _perturbed(rig, rng, deg=3.0, metres=0.1):
    cams = [rig[0]]
    for c in list(rig)[1:]:
        dR = Rotation.from_rotvec(rng.normal(0, 1, 3) / np.sqrt(3) * np.radians(deg)).as_matrix()
        C = c.center_world + rng.normal(0, metres / np.sqrt(3), 3)
        R = dR @ c.R_cam_from_world
        cams.append(replace(c, R_cam_from_world=R, t_cam_from_world=-R @ C))
    return Rig(tuple(cams))


def test_bundle_adjustment_recovers_perturbed_cameras(data_dir, rng):
    from polypose.datasets.shelf import load_shelf

    rig, gt, _ = load_shelf(data_dir)
    X = gt.points_3d[np.isfinite(gt.points_3d).all(-1)][:2000]
    obs = rig.project(X) + rng.normal(0, 2.0, (5, len(X), 2))
    obs[rng.random(obs.shape[:2]) < 0.2] = np.nan
    bad = rng.random(obs.shape[:2]) < 0.05
    obs[bad] += rng.normal(0, 60, (bad.sum(), 2))
    start = _perturbed(rig, rng)
    res = bundle_adjust(start, X + rng.normal(0, 0.05, X.shape), obs, BundleAdjustOptions())
    before, after = camera_pose_errors(start, rig), camera_pose_errors(res.rig, rig)
    assert before.rotation_deg.max() > 1.0
    assert after.rotation_deg.max() < 0.1 and after.center_m.max() < 0.005
    assert res.final_cost < res.initial_cost and res.success


def test_bundle_adjustment_exact_without_noise(rng):
    rig = random_rig(rng, n_cameras=3)
    X = random_points(rng, 300)
    res = bundle_adjust(_perturbed(rig, rng, 1.0, 0.03), X + rng.normal(0, 0.01, X.shape), rig.project(X),
                        BundleAdjustOptions(loss="linear"))
    err = camera_pose_errors(res.rig, rig)
    assert err.rotation_deg.max() < 1e-3 and err.center_m.max() < 1e-4 and res.median_error_px.max() < 1e-3


def test_bundle_adjustment_refines_every_focal_length(rng):
    """Focal lengths 8-15% off in every camera, the first (pose held) included: all are found again."""
    rig = random_rig(rng, n_cameras=4)
    X = random_points(rng, 600)
    obs = rig.project(X) + rng.normal(0, 0.5, (4, len(X), 2))
    scales = 1 + rng.choice([-1, 1], 4) * rng.uniform(0.08, 0.15, 4)
    start = Rig(tuple(replace(c, K=_scaled_K(c.K, s)) for c, s in zip(_perturbed(rig, rng, 1.0, 0.03), scales,
                                                                      strict=True)))
    res = bundle_adjust(start, X + rng.normal(0, 0.01, X.shape), obs, BundleAdjustOptions(refine_focal=True))
    ratio = np.array([c.K[0, 0] / t.K[0, 0] for c, t in zip(res.rig, rig, strict=True)])
    before = np.array([c.K[0, 0] / t.K[0, 0] for c, t in zip(start, rig, strict=True)])
    assert np.abs(before - 1).min() > 0.07
    assert np.abs(ratio - 1).max() < 0.01, ratio  # the first camera's focal too
    err = camera_pose_errors(res.rig, rig)
    assert err.rotation_deg.max() < 0.1 and res.median_error_px.max() < 1.0


def test_bundle_adjustment_weights_observations(rng):
    """A weight per observation: spoiled observations weighted ~0 give the result without them."""
    rig = random_rig(rng, n_cameras=3)
    X = random_points(rng, 300)
    obs = rig.project(X) + rng.normal(0, 0.5, (3, len(X), 2))
    start = _perturbed(rig, rng, 1.0, 0.03)
    X0 = X + rng.normal(0, 0.01, X.shape)
    opts = BundleAdjustOptions(loss="linear")
    bad = rng.random(obs.shape[:2]) < 0.1
    without = obs.copy()
    without[bad] = np.nan
    clean = bundle_adjust(start, X0, without, opts)
    spoiled = obs.copy()
    spoiled[bad] += 40.0
    w = np.where(bad, 1e-8, 1.0)
    weighted = bundle_adjust(start, X0, spoiled, opts, weights=w)
    plain = bundle_adjust(start, X0, spoiled, opts)
    assert camera_pose_errors(weighted.rig, clean.rig).rotation_deg.max() < 1e-3
    assert camera_pose_errors(plain.rig, clean.rig).rotation_deg.max() > 10 * 1e-3


def _scaled_K(K, s):
    out = K.copy()
    out[0, 0] *= s
    out[1, 1] *= s
    return out


def test_bone_length_term_makes_a_bone_rigid(rng):
    rig = random_rig(rng, n_cameras=3)
    T = 60
    a = random_points(rng, T, half_extent_m=0.5)
    direction = rng.normal(0, 1, (T, 3))
    b = a + 0.4 * direction / np.linalg.norm(direction, axis=-1, keepdims=True)  # a 40 cm bone, moving
    X = np.concatenate([a, b])
    obs = rig.project(X) + rng.normal(0, 3.0, (3, 2 * T, 2))
    bones = np.stack([np.arange(T), np.arange(T) + T], -1)
    plain = bundle_adjust(rig, X, obs, BundleAdjustOptions(loss="linear"))
    rigid = bundle_adjust(rig, X, obs, BundleAdjustOptions(loss="linear", bone_weight_px_per_m=2000.0), bones,
                          np.zeros(T, int))

    def spread(res):
        return np.linalg.norm(res.points_3d[:T] - res.points_3d[T:], axis=-1).std()

    assert spread(rigid) < 0.3 * spread(plain)


def test_smoothness_term_smooths_a_trajectory(rng):
    rig = random_rig(rng, n_cameras=3)
    T = 80
    s = np.linspace(0, 1, T)[:, None]
    truth = np.concatenate([np.sin(2 * s), np.cos(3 * s), 0.5 * s], -1) * 0.8  # a smooth 3D path
    obs = rig.project(truth) + rng.normal(0, 3.0, (3, T, 2))
    triples = np.stack([np.arange(T - 2), np.arange(1, T - 1), np.arange(2, T)], -1)
    plain = bundle_adjust(rig, truth, obs, BundleAdjustOptions(loss="linear"))
    smooth = bundle_adjust(rig, truth, obs, BundleAdjustOptions(loss="linear", smooth_weight_px_per_m=2000.0),
                           smooth=triples)

    def roughness(X):
        return np.linalg.norm(X[:-2] - 2 * X[1:-1] + X[2:], axis=-1).mean()

    assert smooth.success and smooth.n_evaluations < 200
    assert roughness(smooth.points_3d) < 0.3 * roughness(plain.points_3d)

    def spread(r):
        c = r.centers_world
        return np.sqrt(np.mean(np.sum((c - c.mean(0)) ** 2, -1)))

    # the scale is held (shrinking the scene would shrink every acceleration at no reprojection cost)
    assert abs(spread(smooth.rig) / spread(rig) - 1) < 1e-3


def test_bundle_jacobian_is_the_derivative_of_its_residuals(rng):
    """The analytic Jacobian against central differences of the residuals: lens distortion, skew, focal scales
    (free and held cameras), bone and smoothness terms and the rig-spread gauge, with per-row weights."""
    from polypose.camera import Camera, look_at
    from polypose.geometry.bundle import _Problem

    cams = []
    for i in range(4):
        centre = np.array([3 * np.cos(i), 3 * np.sin(i), 1.5])
        R = look_at(centre, np.zeros(3))
        K = np.array([[800.0, 0.5, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
        dist = np.array([-0.2, 0.05, 0.001, -0.002, 0.01]) if i % 2 else np.zeros(5)
        cams.append(Camera(f"c{i}", K, dist, R, -R @ centre, (640, 480)))
    rig = Rig(tuple(cams))
    X = rng.normal(size=(30, 3)) * 0.5
    obs = rig.project(X) + rng.normal(size=(4, 30, 2))
    obs[0, :5] = np.nan
    bones, groups, smooth = np.array([[0, 1], [2, 3], [4, 5]]), np.array([0, 0, 1]), np.array([[6, 7, 8], [9, 10, 11]])
    for refine in (False, True):
        for fix in (True, False):
            opts = BundleAdjustOptions(refine_focal=refine, fix_first_camera=fix, bone_weight_px_per_m=300.0,
                                       smooth_weight_px_per_m=100.0)
            pb = _Problem(rig, X + 0.01, obs, opts, bones, groups, smooth)
            pb.lengths[:] = [0.5, 0.7]
            x = pb.pack() + rng.normal(size=len(pb.pack())) * 1e-2
            w = rng.uniform(0.5, 1.5, size=len(pb.residuals(x)))
            J = pb.jacobian(x, w).toarray()
            numeric = np.zeros_like(J)
            for k in range(len(x)):
                step = np.zeros(len(x))
                step[k] = 1e-6
                numeric[:, k] = (pb.residuals(x + step) - pb.residuals(x - step)) * w / 2e-6
            assert pb.gauge and J.shape == numeric.shape
            assert np.abs(J - numeric).max() < 1e-6 * np.abs(numeric).max(), (refine, fix)
