"""Rigs, occlusion, the detector model, the simulated session and its reconstruction."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
from typer.testing import CliRunner

from polypose.camera import Camera, Rig, look_at
from polypose.cli import app
from polypose.sim.detector import DetectorModel, shipped_model, simulate_detections
from polypose.sim.occlusion import CapsuleModel, Visibility, joint_visibility
from polypose.sim.rigs import axes_meeting_point, drone_path, named_rig, ring
from polypose.skeleton import COCO17, SHELF14
from polypose.testing import _COCO17_STANDING, random_people


def _camera(name: str, centre, target=(0.0, 0.0, 1.0), size=(1000, 1000)) -> Camera:
    R = look_at(np.asarray(centre, float), np.asarray(target, float))
    K = np.array([[800.0, 0, size[0] / 2 - 0.5], [0, 800.0, size[1] / 2 - 0.5], [0, 0, 1]])
    return Camera(name, K, np.zeros(5), R, -R @ np.asarray(centre, float), size)


def _standing(x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    """(17, 3) a COCO17 person (facing +y before the yaw) at (x, y)."""
    p = _COCO17_STANDING.copy()
    c, s = np.cos(yaw), np.sin(yaw)
    p = p @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
    return p + [x, y, 0.0]


def test_a_person_directly_behind_another_is_hidden_from_that_camera_only():
    rig = Rig((_camera("front", (0, -5, 1)), _camera("side", (5, 0, 1))))
    people = np.stack([_standing(0, 0), _standing(0, 1.5)])  # the second stands behind the first, seen from "front"
    vis, px = joint_visibility(rig, people, COCO17)
    torso = [COCO17.index(n) for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")]
    assert (vis[0, 1, torso] == Visibility.OCCLUDED).all()
    assert (vis[0, 0, torso] == Visibility.VISIBLE).all()
    assert not (vis[1] == Visibility.OCCLUDED).any()  # from the side they stand apart
    assert np.isfinite(px).all()


def test_self_occlusion_far_side_and_outside_and_behind():
    person = _standing(0, 0)[None]  # faces +y; its left is -x
    rig = Rig((_camera("left", (-5, 0, 1)), _camera("away", (0, 10, 1), target=(0, 20, 1)),
               _camera("narrow", (0, -5, 1), target=(5, -4, 1))))
    vis, _ = joint_visibility(rig, person, COCO17)
    assert vis[0, 0, COCO17.index("right_hip")] == Visibility.SELF_OCCLUDED  # behind its own trunk
    assert vis[0, 0, COCO17.index("left_hip")] == Visibility.VISIBLE
    assert (vis[1] == Visibility.BEHIND).all()
    assert (vis[2] == Visibility.OUTSIDE).all()


def _naive_visibility(rig, people, skeleton, heights):
    """Reference: dense sampling of the camera-to-joint segment against every capsule (slow, obvious)."""
    model = CapsuleModel.for_skeleton(skeleton)
    C, (P, J) = len(rig), people.shape[:2]
    out = np.zeros((C, P, J), np.int8)
    s = np.linspace(0.0, 1.0, 4001)[:, None]
    for c, cam in enumerate(rig):
        px = cam.project(people)
        z = cam.world_to_cam(people)[..., 2]
        for p in range(P):
            for j in range(J):
                if not np.isfinite(people[p, j]).all():
                    out[c, p, j] = 5
                    continue
                if z[p, j] < 0.1:
                    out[c, p, j] = 1
                    continue
                if not cam.in_image(px[p, j][None])[0]:
                    out[c, p, j] = 2
                    continue
                ray = cam.center_world + s * (people[p, j] - cam.center_world)  # (S, 3)
                code = 0
                for q in range(P):
                    for (a, b), frac in zip(model.pairs, model.radius_per_height, strict=True):
                        A, B, r = people[q, a], people[q, b], frac * heights[q]
                        if not (np.isfinite(A).all() and np.isfinite(B).all()):
                            continue
                        t = np.clip(((ray - A) @ (B - A)) / ((B - A) @ (B - A)), 0, 1)
                        d = np.linalg.norm(ray - (A + t[:, None] * (B - A)), axis=-1)
                        own = q == p and np.linalg.norm(people[p, j] - (A + np.clip(
                            (people[p, j] - A) @ (B - A) / ((B - A) @ (B - A)), 0, 1) * (B - A))) <= r
                        if not own and d.min() < r:
                            code = 3 if q != p else max(code, 4)
                    if code == 3:
                        break
                out[c, p, j] = code
    return out


def test_visibility_kernel_agrees_with_a_naive_reference(rng):
    rig = ring(6, radius_m=4.0)
    agree, total = 0, 0
    for _ in range(3):
        people = random_people(rng, 4, half_extent_m=1.0, min_separation_m=0.5)
        people[rng.random(people.shape[:2]) < 0.15] = np.nan  # missing joints must not hide anything
        heights = np.full(4, 1.7)
        fast, _ = joint_visibility(rig, people, COCO17, heights)
        slow = _naive_visibility(rig, people, COCO17, heights)
        agree += int((fast == slow).sum())
        total += fast.size
        assert {int(v) for v in np.unique(fast)} >= {0}
    assert agree / total > 0.995  # the naive one samples the ray; a grazing ray may fall between its samples


def test_visibility_batches_over_frames(rng):
    rig = ring(4)
    people = np.stack([random_people(rng, 3) for _ in range(5)])  # (5, 3, 17, 3)
    batched, px = joint_visibility(rig, people, COCO17)
    assert batched.shape == (4, 5, 3, 17) and px.shape == (4, 5, 3, 17, 2)
    for t in range(5):
        single, _ = joint_visibility(rig, people[t], COCO17)
        np.testing.assert_array_equal(batched[:, t], single)


def test_drone_viewpoints_look_at_the_centre():
    rig = drone_path(12, radius_m=6.0, height_m=4.0, centre_m=(1.0, 2.0, 1.0))
    for cam in rig:
        np.testing.assert_allclose(cam.project(np.array([1.0, 2.0, 1.0])), np.array(cam.image_size) / 2 - 0.5,
                                   atol=1e-6)
        assert np.linalg.norm(cam.center_world[:2] - [1.0, 2.0]) == pytest.approx(6.0)
    np.testing.assert_allclose(axes_meeting_point(rig), [1.0, 2.0, 1.0], atol=1e-6)
    with pytest.raises(ValueError, match="unknown rig"):
        named_rig("cube9")


def test_real_rigs(data_dir):
    assert len(named_rig("panoptic").rig) == 31
    assert len(named_rig("panoptic-vga").rig) == 479
    assert len(named_rig("shelf").rig) == 5 and len(named_rig("campus").rig) == 3


def test_model_json_round_trip_and_bad_file(tmp_path):
    model = shipped_model()
    path = model.to_json(tmp_path / "m.json")
    assert asdict(DetectorModel.from_json(path)) == asdict(model)
    (tmp_path / "bad.json").write_text("{\"name\": 1}")
    with pytest.raises(Exception, match="bad.json"):
        DetectorModel.from_json(tmp_path / "bad.json")


def test_shipped_model_is_what_the_fit_gives(data_dir):
    from polypose.sim.fit import fit_openpose_shelf

    fitted, _ = fit_openpose_shelf(data_dir)
    assert _close(asdict(fitted), asdict(shipped_model()))


def _close(a, b, rel=1e-3) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], rel) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_close(x, y, rel) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return a == pytest.approx(b, rel=rel, abs=1e-6)
    return a == b


def test_simulated_detections_err_like_the_real_ones(data_dir):
    """Simulate OpenPose on Shelf's people with the fitted model, fit again: the same distributions come back."""
    from polypose.sim.fit import FitData, fit_to, shelf_fit_data

    data = shelf_fit_data(data_dir)
    real, real_samples = fit_to(data, "real", "Shelf")
    everyone = np.concatenate([data.people, data.others], axis=1)
    sim = simulate_detections(np.random.default_rng(0), data.rig, everyone, SHELF14, real)
    d = sim.detections
    again, sim_samples = fit_to(FitData(data.rig, data.people, data.others, d.keypoints, d.confidence, SHELF14,
                                        data.floor_z_m), "again", "simulated")
    for kind, err in real.joint_errors.items():
        r = np.linalg.norm(real_samples.errors[kind], axis=-1)
        s = np.linalg.norm(sim_samples.errors[kind], axis=-1)
        for q in (50, 90):
            assert np.percentile(s, q) == pytest.approx(np.percentile(r, q), rel=0.1), (kind, q)
        # the share of gross errors (a 99th percentile rests on ~17 samples: too noisy). Measured over 5 seeds the
        # simulation's share runs 0-1.8 points above the real one (elbows: 3.7 % real, 4.3-5.5 % simulated)
        tail = 3 * np.median(r)
        assert np.mean(s > tail) == pytest.approx(np.mean(r > tail), abs=0.02), kind
        assert again.joint_errors[kind].median == pytest.approx(err.median, rel=0.1), kind
    for state in ("visible", "self_occluded"):
        assert again.miss_rate[state] == pytest.approx(real.miss_rate[state], abs=0.03), state
    assert again.miss_rate["occluded"] == pytest.approx(real.miss_rate["occluded"], abs=0.08)  # ~900 samples
    assert again.false_positives_per_image == pytest.approx(real.false_positives_per_image, rel=0.25)
    # bins of 34-710 people: two estimates of p = 0.9 from 34 people differ by up to ~0.15 (2 standard errors)
    np.testing.assert_allclose(again.person_detection_rate, real.person_detection_rate, atol=0.15)
    assert again.confidence_quantiles["visible"][5] == pytest.approx(real.confidence_quantiles["visible"][5], abs=0.02)


def test_sim_session_reconstructs_like_real_shelf(tmp_path, data_dir):
    """A simulated Shelf session through the calibrated pipeline: PCP within a few points of the real Shelf 98.5."""
    runner = CliRunner()
    scores = []
    for seed in range(4):
        out = tmp_path / f"s{seed}"
        r = runner.invoke(app, ["sim", "--out", str(out), "--rig", "shelf", "--people", "3", "--duration", "4",
                                "--seed", str(seed)])
        assert r.exit_code == 0, r.output
        assert (out / "calibration.toml").is_file() and len(list((out / "detections").iterdir())) == 5
        assert (out / "debug" / "all_cameras_frame000050.png").is_file()
        r = runner.invoke(app, ["eval", "sim", str(out), "--json"])
        assert r.exit_code == 0, r.output
        scores.append(json.loads(r.output.strip().splitlines()[-1])["pcp"]["average"])
    r = runner.invoke(app, ["reconstruct", str(out)])  # the rest of polypose reads the session too
    assert r.exit_code == 0, r.output
    from polypose.io.reconstruction import read_reconstruction

    recon = read_reconstruction(out / "reconstruction" / "reconstruction.json")
    assert len(recon.frames) == 100 and recon.present.sum(1).mean() >= 2.5
    assert 93.5 <= np.mean(scores) <= 100.0, scores  # bench_sim: 93.4 over 5 seeds of 6 s (90-96)


def test_shipped_blazepose_model_is_what_the_fit_gives(pose2sim_multi, blazepose_models):
    """BlazePose on the Pose2Sim demo against its own reconstruction: residual errors, confidences by visibility."""
    from polypose.sim.fit import fit_blazepose_pose2sim

    fitted, _ = fit_blazepose_pose2sim()
    assert _close(asdict(fitted), asdict(shipped_model("blazepose_pose2sim")), rel=1e-2)
    q = fitted.confidence_quantiles  # BlazePose reports every joint; the visibility score carries occlusion
    assert q["self_occluded"][5] < q["occluded"][5] < q["visible"][5]


def test_the_visibility_kernels_projection_is_the_cameras(rng):
    """sim.occlusion projects with its own numba copy of the pinhole + distortion model: it must give the pixels
    Camera.project gives (distortion included), wherever the joint is in front of the camera."""
    from polypose.testing import random_rig

    rig = random_rig(rng, n_cameras=4, distortion=True)
    assert all(cam.has_distortion for cam in rig)
    people = random_people(rng, 3, half_extent_m=1.0, min_separation_m=0.5)
    _, px = joint_visibility(rig, people, COCO17)
    for c, cam in enumerate(rig):
        front = cam.world_to_cam(people)[..., 2] > 0
        np.testing.assert_allclose(px[c][front], cam.project(people)[front], rtol=0, atol=1e-6)
