import numpy as np
from scipy.spatial.transform import Rotation

from polypose import Camera, Rig
from polypose.geometry.similarity import align_similarity
from polypose.metrics import (
    camera_pose_errors,
    clustering_scores,
    hip_aligned_error,
    mpjpe,
    pa_mpjpe,
    pcp,
    placed_camera_errors,
    reprojection_errors,
)
from polypose.skeleton import PANOPTIC15
from polypose.testing import random_points, random_rig


def test_similarity_recovers_a_known_transform(rng):
    X = random_points(rng, 50)
    R = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    Y = 1.7 * X @ R.T + [1.0, 2.0, -0.5]
    sim = align_similarity(X, Y)
    assert abs(sim.scale - 1.7) < 1e-12
    np.testing.assert_allclose(sim.apply(X), Y, atol=1e-12)
    assert np.isnan(align_similarity(X[:2], Y[:2]).scale)  # too few points: a value, not an exception


def test_mpjpe_pa_and_hip_aligned(rng):
    gt = rng.normal(size=(4, 15, 3))
    shifted = gt + [0.1, 0.0, 0.0]
    assert abs(mpjpe(shifted, gt) - 0.1) < 1e-12
    assert hip_aligned_error(shifted, gt, PANOPTIC15) < 1e-12  # a pure translation vanishes after hip alignment
    R = Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix()
    assert pa_mpjpe(2.0 * gt @ R.T, gt) < 1e-9
    gt_nan = gt.copy()
    gt_nan[0, 0] = np.nan
    assert np.isfinite(mpjpe(shifted, gt_nan))


def test_pcp_counts_parts_and_missing_predictions(rng):
    gt = np.full((2, 4, 14, 3), np.nan)
    gt[:, 0] = rng.normal(size=(14, 3))
    pred = gt[:, :1].copy()
    assert pcp(pred, gt).per_actor[0] == 100.0
    far = pred + 10.0
    assert pcp(far, gt).per_actor[0] == 0.0
    half = pred.copy()
    half[1] = np.nan  # no prediction in the second frame: all its parts wrong
    assert pcp(half, gt).per_actor[0] == 50.0
    assert np.isnan(pcp(pred, gt).per_actor[1])  # actor never present


def test_camera_pose_errors_after_similarity(rng):
    rig = random_rig(rng, n_cameras=5)
    R_w = Rotation.from_rotvec([0.1, 0.4, -0.2]).as_matrix()
    s, t = 2.5, np.array([1.0, -3.0, 0.5])
    # the same rig expressed in another world frame X' = s R_w X + t: x_cam (times s) = R R_w^T X' + s t_c - R R_w^T t
    moved = Rig(tuple(Camera(c.name, c.K, c.dist, c.R_cam_from_world @ R_w.T,
                             s * c.t_cam_from_world - c.R_cam_from_world @ R_w.T @ t, c.image_size) for c in rig))
    err = camera_pose_errors(moved, rig)
    assert err.rotation_deg.max() < 1e-6 and err.center_m.max() < 1e-9
    assert abs(err.scale - 1 / s) < 1e-9


def test_reprojection_errors(rng):
    rig = random_rig(rng, n_cameras=3)
    X = random_points(rng, 10)
    obs = rig.project(X) + [3.0, 4.0]
    np.testing.assert_allclose(reprojection_errors(rig, X, obs), 5.0)


def test_clustering_scores(rng):
    # scikit-learn's documented example: adjusted_rand_score([0, 0, 1, 1, 2, 2], [0, 0, 0, 1, 1, 1]) = 0.24242424
    s = clustering_scores([0, 0, 0, 1, 1, 1], [0, 0, 1, 1, 2, 2])
    assert abs(s.ari - 0.24242424) < 1e-8 and abs(s.purity - 4 / 6) < 1e-12 and s.coverage == 1.0 and s.n == 6
    true = rng.integers(0, 4, 400)
    same = clustering_scores(np.array([7, 3, 9, 5])[true], true)  # the same partition under other names
    assert same.purity == 1.0 and same.ari == 1.0
    chance = [clustering_scores(rng.permutation(true), true).ari for _ in range(50)]
    assert abs(np.mean(chance)) < 0.01 and max(chance) < 0.05
    split = clustering_scores(np.arange(400), true)  # every detection alone: pure, but no pair found
    assert split.purity == 1.0 and abs(split.ari) < 1e-12
    pred = true.copy()
    pred[:100] = -1  # ungrouped: coverage only; unknown truth: left out
    t2 = true.copy()
    t2[100:150] = -1
    part = clustering_scores(pred, t2)
    assert part.n == 250 and part.coverage == 250 / 350 and part.ari == 1.0


def _recon(points, ids, rig=None):
    from polypose.reconstruction import Reconstruction
    from polypose.skeleton import COCO17

    T, P, J = points.shape[:3]
    return Reconstruction(COCO17, np.arange(10, 10 + T), 30.0, np.asarray(ids), points, np.ones((T, P, J)),
                          np.ones((T, P, J), np.int8), np.zeros((T, P, J)), np.ones((T, P, J), np.int32), rig)


def test_reconstruction_agreement_undoes_a_similarity_and_finds_the_identities(rng):
    from polypose.metrics import reconstruction_agreement
    from polypose.testing import random_people

    T = 40
    people = random_people(rng, 3)  # (3, 17, 3), walking apart along x
    walk = people[None] + np.linspace(0, 1, T)[:, None, None, None] * np.array([1.0, 0.3, 0.0])
    a = _recon(walk, [0, 1, 2])
    R = Rotation.from_euler("xyz", [10, -30, 80], degrees=True).as_matrix()
    other = 1.3 * walk[:, [2, 0, 1]] @ R.T + np.array([5.0, -2.0, 1.0])  # another world, slots in another order
    noisy = other + rng.normal(0, 0.01, other.shape)  # 10 mm per axis: a median of ~1.5 * 10 / 1.3 mm in a's units
    agree = reconstruction_agreement(a, _recon(noisy, [7, 8, 9]))
    assert agree.matched == {0: 8, 1: 9, 2: 7}
    assert agree.identity_agreement == 1.0 and agree.people_a == agree.people_b == 3 and agree.identity_switches == 0
    assert abs(agree.scale - 1 / 1.3) < 0.01 and 8.0 < agree.median_joint_mm < 16.0, agree
    # b's slots 0 and 1 swap halfway: two of a's three people lie nearest the other b person in half the frames
    swapped = noisy.copy()
    swapped[T // 2:, [0, 1]] = noisy[T // 2:, [1, 0]]
    split = reconstruction_agreement(a, _recon(swapped, [7, 8, 9]))
    assert abs(split.identity_agreement - 2 / 3) < 0.05, split
    brief = noisy.copy()  # ... and for 4 frames only: each of the two switches there and back
    brief[T // 2:T // 2 + 4, [0, 1]] = noisy[T // 2:T // 2 + 4, [1, 0]]
    swap = reconstruction_agreement(a, _recon(brief, [7, 8, 9]))
    assert swap.identity_switches == 4 and abs(swap.identity_agreement - (1 - 8 / 120)) < 1e-9, swap
    gone = noisy.copy()  # b misses a person in the first quarter of the frames
    gone[: T // 4, 0] = np.nan
    missed = reconstruction_agreement(a, _recon(gone, [7, 8, 9]))
    assert missed.people_per_frame_b == 3 - 0.25
    assert missed.identity_switches == 0  # a person b misses, the others 1+ m away: no switch


def test_camera_errors_leave_the_cameras_not_placed_out_of_the_alignment(rng):
    """The simulated dome: two cameras left at the identity pose pulled the other 29 3.1-3.4° off in the report."""
    from dataclasses import replace

    rig = random_rig(rng, n_cameras=6)
    placed = np.array([True, True, False, True, True, True])
    estimate = Rig(tuple(c if p else replace(c, R_cam_from_world=np.eye(3), t_cam_from_world=np.zeros(3))
                         for c, p in zip(rig, placed, strict=True)))
    err = placed_camera_errors(estimate, rig, placed)
    assert np.isnan(err.rotation_deg[2]) and np.isnan(err.center_m[2])
    assert np.nanmax(err.rotation_deg) < 1e-6 and np.nanmax(err.center_m) < 1e-6
    assert camera_pose_errors(estimate, rig).rotation_deg[placed].max() > 1.0  # with it in the alignment
