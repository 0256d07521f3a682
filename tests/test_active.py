"""ACTOR: rewards (Eq. 4), von Mises, camera history, Max-Azim, fusion, training without ground truth."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
from scipy.stats import vonmises

from polypose.active.baselines import MaxAzimSelector, OracleSelector, RandomSelector
from polypose.active.env import ActiveView, RewardOptions, errors_mm, fuse, run_sequence
from polypose.active.episode import SKELETON, Episode, RigGeometry, Truth, episode_from_people
from polypose.active.policy import PolicyNet, PolicySelector, Precision, von_mises_log_prob
from polypose.active.state import camera_history, encode
from polypose.active.train import TrainOptions, reinforce_loss, returns_to_go, train
from polypose.sim.detector import shipped_model
from polypose.sim.rigs import ring

J = len(SKELETON)


def _hand_episode(seen: np.ndarray, n_cameras: int = 8) -> Episode:
    """An episode whose camera c detects the joints ``seen[c]`` (M, J) bool of each person, one time-freeze."""
    M = seen.shape[1]
    rig = ring(n_cameras)
    kp = np.full((n_cameras, 1, M, J, 2), 500.0)
    conf = np.where(seen[:, None], 0.9, 0.0)
    ident = np.broadcast_to(np.arange(M), (n_cameras, 1, M)).copy()
    return Episode(kp, conf, ident, M, RigGeometry.of(rig), 0)


def test_eq4_rewards_on_hand_made_episodes():
    M = 2
    seen = np.zeros((8, M, J), bool)
    seen[[0, 3]] = True  # cameras 0 and 3 see everything: done after them
    seen[1, 0, :5] = True  # camera 1 sees five joints of person 0
    ep = _hand_episode(seen)
    r = RewardOptions()
    view = ActiveView(ep, 0, budget=10)
    assert view.visit(0) == 0.0  # the initial camera
    assert view.visit(1) == pytest.approx(-r.beta / M)
    assert view.visit(1) == pytest.approx(-r.beta / M - r.epsilon)  # revisit
    assert view.visit(3) == 1.0 and view.done and view.finished
    # budget spent without completion: τ_min, the smallest covered fraction over the people
    view = ActiveView(ep, 0, budget=3)
    view.visit(0)
    view.visit(1)
    assert view.visit(2) == pytest.approx(0.0) and view.finished  # person 1: no joint in two views
    seen2 = seen.copy()
    seen2[2, 1, :3] = True
    seen2[2, 0] = True
    view = ActiveView(_hand_episode(seen2), 0, budget=3)
    view.visit(0)
    view.visit(1)
    assert view.visit(2) == pytest.approx(3 / J)  # person 1 has 3 of 15 joints in two views


def test_von_mises_log_prob_matches_scipy():
    x = torch.linspace(-np.pi, np.pi, 9)
    for m, mu in ((1.0, 0.3), (25.0, -2.0), (50.0, 0.1)):
        ours = von_mises_log_prob(x, torch.tensor(mu), m).numpy()
        np.testing.assert_allclose(ours, vonmises.logpdf(x.numpy(), m, loc=mu), rtol=1e-4, atol=1e-4)
    assert Precision.annealed(0.0) == Precision(1.0, 10.0) and Precision.annealed(1.0) == Precision(25.0, 50.0)


def test_camera_history_is_agent_centred():
    seen = np.ones((8, 1, J), bool)
    ep = _hand_episode(seen)
    view = ActiveView(ep, 0, budget=10)
    view.visit(0)
    view.visit(2)  # 90° to the left of camera 0 on the 8-camera ring
    C = camera_history(view)
    assert C.shape == (2, 5, 9) and C[1].sum() == 8 and C[0].sum() == 2
    assert C[0, 2, 4] == 1  # the current camera sits in the centre bin (azimuth 0, same elevation)
    assert C[0, 2, 2] == 1  # camera 0 is 90° to the right of camera 2: bin (−90 + 180) / 40 = 2
    B, _, u = encode(view)
    assert B.shape == (J, 27, 48) and B.max() > 0.5 and u[0] == pytest.approx(0.2) and u[2:].all()


def test_max_azim_order_on_a_ring():
    seen = np.ones((16, 1, J), bool)
    ep = _hand_episode(seen, n_cameras=16)
    view = ActiveView(ep, 0, budget=12)
    view.visit(0)
    sel = MaxAzimSelector(np.random.default_rng(0))
    order = []
    for _ in range(9):
        c = sel.next_camera(view)
        order.append(c)
        view.visit(c)
    assert order[:7] == [4, 8, 12, 2, 6, 10, 14]  # 90, 180, 270°, then the 45°-offset set
    assert len(set(order)) == 9 and 0 not in order  # then random, never a camera twice


def test_fusion_keeps_missed_joints_and_fills_the_rest():
    cur = np.zeros((2, J, 3))
    ok = np.ones((2, J), bool)
    ok[0, 3] = False
    ok[1] = False
    prev = np.full((2, J, 3), 7.0)
    out = fuse(cur, ok, prev, np.zeros(3))
    assert (out[0, 3] == 7).all() and (out[0, 0] == 0).all() and (out[1] == 7).all()
    out = fuse(cur, ok, None, np.array([1.0, 2.0, 3.0]))
    assert (out[0, 3] == 0).all()  # the mean of its triangulated joints
    assert (out[1] == [1, 2, 3]).all()  # nothing triangulated: the rig centre


def test_rollouts_and_baselines_on_a_simulated_ring(rng):
    from polypose.sim.motion import MOCAP  # noqa: F401  (the skeleton conversion is by name)
    from polypose.skeleton import COCO17, convert_joints
    from polypose.testing import random_people

    rig = ring(12, radius_m=4.0)
    people = np.stack([random_people(rng, 3, half_extent_m=1.0, min_separation_m=0.8) for _ in range(4)])
    pts = convert_joints(people, COCO17, SKELETON)[0]  # neck, pelvis derived; nose copied
    ep, truth = episode_from_people(rng, rig, pts, shipped_model())
    for sel in (RandomSelector(np.random.default_rng(0)), MaxAzimSelector(np.random.default_rng(0)),
                OracleSelector(truth), PolicySelector(PolicyNet())):
        res = run_sequence(ep, sel, budget=10)
        assert res.estimates.shape == (4, 3, J, 3) and np.isfinite(res.estimates).all()
        assert all(len(c) == len(set(c)) for c in res.cameras) and res.cameras[1][0] == res.paths[0][-1]
        fixed = run_sequence(ep, sel, fixed_cameras=4)
        assert all(len(c) == 4 for c in fixed.cameras)
    err_oracle = errors_mm(run_sequence(ep, OracleSelector(truth), fixed_cameras=3).estimates, truth)[0]
    err_random = errors_mm(run_sequence(ep, RandomSelector(np.random.default_rng(1)), fixed_cameras=3).estimates,
                           truth)[0]
    assert err_oracle <= err_random


def test_returns_and_loss():
    assert returns_to_go([-0.1, -0.1, 1.0]) == pytest.approx([0.8, 0.9, 1.0])
    lp = [torch.tensor(-1.0, requires_grad=True), torch.tensor(-2.0, requires_grad=True)]
    loss = reinforce_loss(lp, [1.0, 3.0])
    loss.backward()
    assert lp[1].grad < 0 < lp[0].grad  # the better step's probability is pushed up


def test_training_refuses_ground_truth_objects_and_resumes(tmp_path, rng):
    from polypose.skeleton import COCO17, convert_joints
    from polypose.testing import random_people

    rig = ring(8)

    def episode(seed: int) -> tuple[Episode, Truth]:
        r = np.random.default_rng(seed)
        people = np.stack([random_people(r, 2, half_extent_m=1.0, min_separation_m=0.8) for _ in range(3)])
        return episode_from_people(r, rig, convert_joints(people, COCO17, SKELETON)[0], shipped_model())

    with pytest.raises(TypeError, match="annotation-free"):
        train(lambda r, i: episode(i), [], tmp_path / "bad", TrainOptions(updates=1))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="annotation-free"):
        train(lambda r, i: episode(i)[0], [episode(0)[1]], tmp_path / "bad2", TrainOptions(updates=1))  # type: ignore[list-item]
    opts = TrainOptions(updates=2, batch_sequences=2, checkpoint_every=1, validate_every=1)
    val = [episode(99)[0]]
    _, state = train(lambda r, i: episode(i)[0], val, tmp_path / "run", opts)
    assert state.update == 2 and (tmp_path / "run" / "policy.pt").is_file()
    _, resumed = train(lambda r, i: episode(i)[0], val, tmp_path / "run", TrainOptions(
        updates=3, batch_sequences=2, checkpoint_every=1, validate_every=1))
    assert resumed.update == 3 and len(resumed.curve) == 3  # picked up after update 2
    curve = json.loads((tmp_path / "run" / "curve.json").read_text())
    assert [r["update"] for r in curve] == [1, 2, 3]


def test_active_cli_train_then_eval(tmp_path, data_dir):
    from typer.testing import CliRunner

    from polypose.cli import app

    runner = CliRunner()
    r = runner.invoke(app, ["active", "train", "--out", str(tmp_path / "agent"), "--updates", "2"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "agent" / "policy.pt").is_file() and (tmp_path / "agent" / "curve.png").is_file()
    r = runner.invoke(app, ["active", "eval", "--policy", str(tmp_path / "agent" / "policy.pt"), "--scenes", "1",
                            "--seeds", "2", "--methods", "actor,actor_ntf,random,max_azim", "--kinds", "multi",
                            "--out", str(tmp_path / "eval"), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output.strip().splitlines()[-1])
    assert set(doc["methods"]) == {"actor", "actor_ntf", "random", "max_azim"} and doc["scenes"] == 1
    auto = doc["methods"]["random"]["auto"]
    assert auto["error_mm"] > 0 and 2 <= auto["cameras"] <= 10
    assert set(doc["methods"]["max_azim"]["fixed"]) == {str(k) for k in range(2, 11)}
    # more cameras, smaller error (a property of triangulation, whatever the selector)
    fixed = doc["methods"]["random"]["fixed"]
    assert fixed["10"]["error_mm"] < fixed["2"]["error_mm"]
    assert (tmp_path / "eval" / "fig2_error_vs_cameras.png").is_file()
    sim = tmp_path / "sim"
    r = runner.invoke(app, ["sim", "--out", str(sim), "--rig", "panoptic", "--people", "3", "--duration", "2",
                            "--fps", "2", "--no-debug"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["active", "run", str(sim), "--policy", str(tmp_path / "agent" / "policy.pt")])
    assert r.exit_code == 0, r.output
    views = json.loads((sim / "active" / "views.json").read_text())
    from polypose.sim.session import read_sim_session

    names = read_sim_session(sim)[1].names
    assert len(views["cameras"]) == 4 == len(views["completed"])  # one view per time-freeze (2 s at 2 fps)
    for t, cams in enumerate(views["cameras"]):
        assert set(cams) <= set(names) and len(set(cams)) == len(cams)  # the rig's cameras, each once
        assert len(cams) >= 2 or not views["completed"][t]  # a completed view saw everyone twice
    for prev, nxt in zip(views["cameras"], views["cameras"][1:], strict=False):
        assert nxt[0] == prev[-1]  # the agent starts where it stopped


def test_active_demo_cli(tmp_path, data_dir):
    """`polypose active demo`: trains a small agent on the simulated dome, writes its policy, curve and the paper's
    figures, and prints Table 1 for the agent and both baselines."""
    from typer.testing import CliRunner

    from polypose.cli import app

    r = CliRunner().invoke(app, ["active", "demo", "--out", str(tmp_path), "--updates", "2", "--data", str(data_dir)])
    assert r.exit_code == 0, r.output
    for name in ("policy.pt", "curve.png", "curve.json", "fig2_error_vs_cameras.png", "fig3_error_vs_budget.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    rows = {line.split("|")[1].strip(): line for line in r.output.splitlines() if line.startswith("| ")}
    assert {"actor", "random", "max_azim"} <= set(rows)
    for m in ("actor", "random", "max_azim"):  # auto: error ± spread (cameras), then the errors at 2..10 cameras
        cells = [c.strip() for c in rows[m].split("|")[1:-1]]
        assert cells[1] == "multi" and re.fullmatch(r"[\d.]+ ± [\d.]+ \([\d.]+\)", cells[2]), rows[m]
        fixed = [float(c) for c in cells[3:]]
        assert len(fixed) == 9 and fixed[-1] < fixed[0]  # more cameras, smaller error


def test_reinforce_learns_to_look_where_the_people_are(tmp_path):
    """A toy where the better cameras are known: on a ring of 24 cameras (15° apart) the person is seen only from
    the start camera and from an arc 60-120° to one side of it; a view is complete once a second camera sees them.
    The untrained policy steps to its neighbours (4 steps to reach the arc); 180°, where a saturated output points,
    sees nobody. REINFORCE with the annotation-free reward alone must raise the sampled return over training (it
    falls with the loss's sign flipped: checked) and ship a policy (the best on validation) that jumps into the arc.
    """
    from dataclasses import replace

    from polypose.active.train import load_policy, validate

    torch.set_num_threads(1)
    C = 24
    seeing = [0, 4, 5, 6, 7, 8]
    seen = np.zeros((C, 1, J), bool)
    seen[seeing] = True
    toy = replace(_hand_episode(seen, C), first_camera=0)

    def picks(net):
        cams = run_sequence(toy, PolicySelector(net), budget=10).cameras[0]
        return cams, float(np.mean([c in seeing for c in cams[1:]]))

    torch.manual_seed(0)
    untrained = PolicyNet()
    before, (before_cams, before_on) = validate(untrained, [toy], 10)["val_return"], picks(untrained)
    opts = TrainOptions(updates=60, batch_sequences=5, learning_rate=1e-3, validate_every=10, checkpoint_every=60)
    _, state = train(lambda r, i: toy, [toy], tmp_path / "toy", opts)
    best = load_policy(tmp_path / "toy" / "policy.pt")  # what training ships: the best on validation
    after, (after_cams, after_on) = validate(best, [toy], 10)["val_return"], picks(best)
    sampled = [r["return"] for r in state.curve]
    first, last = float(np.mean(sampled[:20])), float(np.mean(sampled[-20:]))
    print(f"\nsampled return, first / last 20 updates: {first:.2f} / {last:.2f}; validation return {before:.2f} -> "
          f"{after:.2f}; cameras {before_cams} -> {after_cams}")
    assert before_on <= 0.25 and before <= 0.5  # the neighbours first (0.4: three steps of -0.2, then +1)
    assert last >= first + 0.3  # the objective REINFORCE climbs: the expected return of the sampled policy
    assert after >= 0.8 and after_on >= 0.5  # the shipped policy's first jump lands in the arc


class _Fixed:
    """Visits the given cameras in order."""

    def __init__(self, cams: list[int]) -> None:
        self.cams = cams

    def next_camera(self, view: ActiveView) -> int:
        return next(c for c in self.cams if c not in view.path)


def test_carried_and_guessed_joints_are_not_marked_triangulated(rng):
    """A joint the fusion carries over from an earlier time-freeze is INTERPOLATED with the confidence of its last
    triangulation; a joint never triangulated (the paper's guess) is MISSING with confidence 0."""
    from polypose.reconstruction import JointStatus as S

    rig = ring(8, radius_m=4.0)
    person = np.c_[rng.uniform(-0.3, 0.3, (J, 2)), rng.uniform(0.2, 1.7, J)]  # (J, 3) m near the centre
    P = RigGeometry.of(rig).projections
    h = np.c_[person, np.ones(J)] @ P.transpose(0, 2, 1)  # (C, J, 3)
    px = h[..., :2] / h[..., 2:]
    kp = np.broadcast_to(px[:, None, None], (8, 2, 2, J, 2)).copy()  # person 1 sits where person 0 is: unused
    conf = np.zeros((8, 2, 2, J))
    conf[[0, 3], 0, 0] = 0.8  # t = 0: person 0 seen by cameras 0 and 3
    conf[[0, 3], 1, 0] = 0.6  # t = 1: the same, but joint 5 only by camera 0
    conf[3, 1, 0, 5] = 0.0
    conf[0, :, 1] = 0.9  # person 1: only ever in one view
    ident = np.broadcast_to(np.arange(2), (8, 2, 2)).copy()
    ep = Episode(kp, conf, ident, 2, RigGeometry.of(rig), 0)
    res = run_sequence(ep, _Fixed([3, 0]), fixed_cameras=2)
    assert res.cameras == [[0, 3], [3, 0]]
    assert (res.status[0, 0] == S.TRIANGULATED).all() and res.confidence[0, 0] == pytest.approx(0.8)
    assert res.status[1, 0, 5] == S.INTERPOLATED and res.confidence[1, 0, 5] == pytest.approx(0.8)
    assert (res.n_views[0, 0] == 2).all() and res.n_views[1, 0, 5] == 0 and (res.n_views[:, 1] == 0).all()
    np.testing.assert_allclose(res.estimates[1, 0, 5], res.estimates[0, 0, 5])  # carried over
    others = np.arange(J) != 5
    assert (res.status[1, 0, others] == S.TRIANGULATED).all() and res.confidence[1, 0, 0] == pytest.approx(0.6)
    assert (res.status[:, 1] == S.MISSING).all() and (res.confidence[:, 1] == 0).all()
    np.testing.assert_allclose(res.estimates[0, 0], person, atol=1e-6)
