"""Fuzzing the numeric core (issue 11, part 2): association and bundle adjustment never raise on finite
inputs of valid shapes, and on degenerate ones they say so (NaN, -1 labels, ``success`` False) instead of
returning garbage. Triangulation's own fuzz test is in test_triangulation.py.

``POLYPOSE_FUZZ_EXAMPLES`` sets the number of examples (``make fuzz`` runs a long campaign)."""

from __future__ import annotations

import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from polypose.geometry.bundle import BundleAdjustOptions, bundle_adjust
from polypose.match import associate_frame
from polypose.skeleton import COCO17
from polypose.testing import observe_people, random_people, random_rig

EXAMPLES = int(os.environ.get("POLYPOSE_FUZZ_EXAMPLES", "40"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# How a scene's detections are spoiled: each an edit a real detector or a broken file could produce.
SPOILERS = ("none", "all_same_point", "huge_coordinates", "zero_confidence", "one_view_only", "duplicated_people",
            "collinear_joints", "random_noise", "everything_missing", "behind_the_cameras")


def _spoil(kind: str, kp: np.ndarray, conf: np.ndarray, r: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    kp, conf = kp.copy(), conf.copy()
    if kind == "all_same_point":
        kp[np.isfinite(kp)] = 500.0
    elif kind == "huge_coordinates":
        kp *= 1e7
    elif kind == "zero_confidence":
        conf[:] = 0.0
    elif kind == "one_view_only":
        kp[1:] = np.nan
        conf[1:] = 0.0
    elif kind == "duplicated_people":
        kp = np.concatenate([kp, kp], 1)
        conf = np.concatenate([conf, conf], 1)
    elif kind == "collinear_joints":
        kp[..., 1] = 300.0
    elif kind == "random_noise":
        kp = r.uniform(-5000, 5000, kp.shape)
        conf = r.random(conf.shape)
    elif kind == "everything_missing":
        kp[:] = np.nan
        conf[:] = 0.0
    elif kind == "behind_the_cameras":
        kp = 2 * np.array([960.0, 540.0]) - kp  # the mirror image: rays that meet behind the rig
    return kp, conf


def _check_association(a, C: int, P: int, J: int) -> None:
    K = a.points_3d.shape[0]
    assert a.labels.shape == (C, P) and a.points_3d.shape == (K, J, 3)
    assert ((a.labels >= -1) & (a.labels < K)).all()
    for c in range(C):  # one detection per person and view
        taken = a.labels[c][a.labels[c] >= 0]
        assert len(taken) == len(set(taken.tolist()))
    X = a.points_3d
    assert not np.isinf(X).any()
    tri = np.isfinite(X).all(-1)
    assert (np.isnan(X[~tri])).all()  # a joint is whole or NaN
    assert (a.n_views[tri] >= 2).all()  # (a failed joint keeps the count of views it had, for diagnosis)
    assert np.isfinite(a.reproj_error_px[tri]).all()
    assert ((a.confidence >= 0) & (a.confidence <= 1 + 1e-9)).all()


@FUZZ
@given(n_cams=st.integers(2, 6), n_people=st.integers(0, 4), spoiler=st.sampled_from(SPOILERS),
       seed=st.integers(0, 2**31 - 1), with_priors=st.booleans())
def test_association_never_raises(n_cams, n_people, spoiler, seed, with_priors):
    r = np.random.default_rng(seed)
    rig = random_rig(r, n_cameras=n_cams)
    people = random_people(r, n_people) if n_people else np.zeros((0, 17, 3))
    if n_people:
        kp, conf, _, _ = observe_people(r, rig, people, noise_px=float(r.uniform(0, 10)),
                                        miss_rate=float(r.uniform(0, 0.6)), false_positives=int(r.integers(0, 3)),
                                        swap_rate=0.2)
    else:
        kp, conf = np.full((n_cams, 1, 17, 2), np.nan), np.zeros((n_cams, 1, 17))
    kp, conf = _spoil(spoiler, kp, conf, r)
    priors = people + r.normal(0, 0.3, people.shape) if with_priors and n_people else None
    a = associate_frame(rig, kp, conf, COCO17, priors=priors)
    _check_association(a, n_cams, kp.shape[1], 17)
    if spoiler in ("zero_confidence", "everything_missing", "one_view_only"):
        assert not np.isfinite(a.points_3d).any()  # no view pair: nobody can be triangulated


def _ba_problem(r: np.random.Generator, n_cams: int, n_pts: int, noise_px: float):
    rig = random_rig(r, n_cameras=n_cams)
    X = r.uniform(-1, 1, (n_pts, 3)) + [0, 0, 1]
    obs = np.stack([cam.project(X) for cam in rig]) + r.normal(0, noise_px, (n_cams, n_pts, 2))
    obs[r.random(obs.shape[:2]) < 0.2] = np.nan
    return rig, X, obs


BA_SPOILERS = ("none", "all_points_equal", "points_at_a_camera", "points_behind", "no_observations",
               "one_point", "huge_noise", "huge_coordinates", "far_initial_points")


@FUZZ
@given(n_cams=st.integers(2, 5), n_pts=st.integers(1, 40), spoiler=st.sampled_from(BA_SPOILERS),
       seed=st.integers(0, 2**31 - 1), refine_focal=st.booleans(), bones=st.booleans())  # bones: + smoothness
def test_bundle_adjustment_never_raises(n_cams, n_pts, spoiler, seed, refine_focal, bones):
    r = np.random.default_rng(seed)
    rig, X, obs = _ba_problem(r, n_cams, n_pts, noise_px=1.0)
    X0 = X + r.normal(0, 0.02, X.shape)
    if spoiler == "all_points_equal":
        X0[:] = X0[0]
    elif spoiler == "points_at_a_camera":
        X0[:] = rig[0].center_world
    elif spoiler == "points_behind":
        X0 = 2 * rig[1].center_world - X0
    elif spoiler == "no_observations":
        obs[:] = np.nan
    elif spoiler == "one_point":
        X0, obs = X0[:1], obs[:, :1]
    elif spoiler == "huge_noise":
        obs += r.normal(0, 1e4, obs.shape)
    elif spoiler == "huge_coordinates":
        obs *= 1e8
    elif spoiler == "far_initial_points":
        X0 *= 1e6
    N = len(X0)
    b = np.stack([np.arange(N - 1), np.arange(1, N)], -1) if bones and N > 1 else None
    s3 = np.stack([np.arange(N - 2), np.arange(1, N - 1), np.arange(2, N)], -1) if bones and N > 2 else None
    opts = BundleAdjustOptions(refine_focal=refine_focal, bone_weight_px_per_m=100.0 if bones else 0.0,
                               smooth_weight_px_per_m=300.0 if bones else 0.0, max_nfev=30)
    res = bundle_adjust(rig, X0, obs, opts, bones=b, smooth=s3)
    assert res.points_3d.shape == X0.shape
    ok = np.isfinite(res.points_3d).all(-1)
    assert np.isnan(res.points_3d[~ok]).all()
    for cam in res.rig:
        assert np.isfinite(cam.K).all() and np.isfinite(cam.t_cam_from_world).all()
        np.testing.assert_allclose(cam.R_cam_from_world @ cam.R_cam_from_world.T, np.eye(3), atol=1e-9)
    assert np.isfinite(res.final_cost) and res.message  # a reason, not silence
    if not bones:  # (body terms trade reprojection error for constant lengths, smoothness: the cost can then rise)
        assert res.final_cost <= res.initial_cost * (1 + 1e-9) + 1e-9
    if spoiler == "no_observations":
        assert not res.success and not ok.any()
    if spoiler == "none" and N >= 6 and not bones:
        assert np.nanmedian(res.median_error_px) < 5.0
