"""ACTOR for users: the shipped agents (verified by sha256), `polypose active run` on recorded detections and on
videos (the detector only on the views the agent visits), `polypose active eval --shelf` on real ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import link_session
from polypose.cli import app
from polypose.reconstruction import JointStatus

runner = CliRunner()


def test_the_shipped_agents_load_and_match_their_manifest():
    from polypose.active.policy import PolicyNet
    from polypose.active.shipped import load_shipped, manifest, policy_for_rig, shipped_status

    entries = manifest()
    assert "dome" in entries  # the dome agent ships
    for st in shipped_status():
        assert st.state == "ok", st
        info = st.info
        assert info["picked_by"].startswith("validation return") and len(info["seeds"]) >= 3
        best = max(info["seeds"], key=lambda s: s["best_val_return"])
        assert best["seed"] == info["picked_seed"]  # picked by validation return, nothing else
        net = load_shipped(st.name)
        assert isinstance(net, PolicyNet) and not net.training
    assert policy_for_rig(31) == "dome"


def test_a_damaged_shipped_agent_is_refused(tmp_path, monkeypatch):
    import torch

    import polypose.active.shipped as shipped
    from polypose.active.policy import PolicyNet
    from polypose.errors import FileFormatError

    monkeypatch.setattr(shipped, "POLICY_DIR", tmp_path)
    monkeypatch.setattr(shipped, "MANIFEST", tmp_path / "manifest.json")
    net = PolicyNet()
    torch.save({"net": net.state_dict(), "options": {"only_blob": False}}, tmp_path / "policy.pt")
    shipped.write_shipped("test", tmp_path / "policy.pt", {"mix": {}, "seeds": []})
    back = shipped.load_shipped("test")
    for (k, a), b in zip(net.state_dict().items(), back.state_dict().values(), strict=True):
        assert torch.allclose(a.half().float(), b), k  # float16 on disk, float32 in memory
    data = bytearray((tmp_path / "test.pt").read_bytes())
    data[-10] ^= 0xFF
    (tmp_path / "test.pt").write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match="sha256"):
        shipped.load_shipped("test")


def test_active_run_on_shelf_detections(data_dir, tmp_path):
    """Recorded detections (Shelf's text files): the people of the first frame followed through the views the agent
    reads; the written joints say whether they were triangulated, carried over or never seen."""
    from polypose.io.reconstruction import read_reconstruction

    shelf = data_dir / "shelf"
    r = runner.invoke(app, ["active", "run", str(shelf), "--calibration", str(shelf / "calibration_metres.json"),
                            "--frames", "0:40", "--out", str(tmp_path), "--no-report"])
    assert r.exit_code == 0, r.output
    views = json.loads((tmp_path / "views.json").read_text())
    assert len(views["cameras"]) == 40 and views["all_views"] == 200 and not views["detector_ran"]
    assert 2 <= views["mean_cameras"] <= 5 and views["provenance"]["agent"].startswith("shipped:")
    # the views read: all 5 of the first frame (where the people are found), then the ones the agent visits
    assert views["detector_views"] == 5 + sum(len(c) for c in views["cameras"][1:]) < views["all_views"]
    rec = read_reconstruction(tmp_path / "reconstruction.json")
    assert len(rec.person_ids) == 2  # actors 1 and 3 are in the first frame
    st = rec.status
    assert set(np.unique(st)) <= {JointStatus.MISSING, JointStatus.TRIANGULATED, JointStatus.INTERPOLATED}
    tri = st == JointStatus.TRIANGULATED
    assert tri.mean() > 0.85  # measured 0.947
    assert (rec.n_views[tri] >= 2).all() and (rec.n_views[~tri] == 0).all()
    assert np.isnan(rec.points_3d[st == JointStatus.MISSING]).all()
    assert np.isfinite(rec.points_3d[st != JointStatus.MISSING]).all()
    # the same two people throughout: each stays with one ground-truth actor
    from polypose.datasets.shelf import read_shelf_ground_truth
    from polypose.skeleton import SHELF14, convert_joints

    gt = read_shelf_ground_truth(shelf / "gt_frames_300_449.txt").points_3d[:40]
    pred = convert_joints(rec.points_3d, rec.skeleton, SHELF14)[0]
    err = np.linalg.norm(pred[:, :, None] - gt[:, None], axis=-1)  # (T, P, A, 14)
    d = np.where(np.isfinite(err).any(-1), np.nanmean(np.where(np.isfinite(err), err, 0), -1) * 14
                 / np.maximum(np.isfinite(err).sum(-1), 1), np.inf)  # (T, P, A) mean joint distance
    for p in range(2):
        seen = np.isfinite(d[:, p]).any(1)
        nearest = np.argmin(d[seen, p], axis=1)
        assert len(set(nearest.tolist())) == 1, nearest
        assert np.median(np.min(d[seen, p], axis=1)) < 0.1  # within 10 cm of its actor


def test_active_run_on_videos_detects_only_the_views_it_visits(pose2sim_multi, blazepose_models, tmp_path):
    session = link_session(pose2sim_multi, tmp_path / "session")
    r = runner.invoke(app, ["active", "run", str(session), "--frames", "0:30"])
    assert r.exit_code == 0, r.output
    out = session / "active"
    views = json.loads((out / "views.json").read_text())
    assert views["detector_ran"] and views["all_views"] == 4 * 30
    per_step = [len(c) for c in views["cameras"]]
    # every view of the first frame finds the people; after it only the visited ones are detected
    assert views["detector_views"] == 4 + sum(per_step[1:])
    assert views["detector_views"] < views["all_views"] and views["saving"] > 1.5  # measured 1.94
    from polypose.io.reconstruction import read_reconstruction

    rec = read_reconstruction(out / "reconstruction.json")
    assert len(rec.person_ids) == 2 and rec.skeleton.name == "BLAZEPOSE33"
    present = (rec.status == JointStatus.TRIANGULATED).any(-1)  # (T, P)
    assert present.mean() > 0.9
    assert (out / "report.html").stat().st_size > 10_000
    assert "fewer detector calls" in r.output


def test_active_eval_on_shelf_json_layout(data_dir):
    r = runner.invoke(app, ["active", "eval", "--shelf", "--frames", "300:330", "--seeds", "2", "--methods",
                            "actor,random,max_azim", "--data", str(data_dir), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output.strip().splitlines()[-1])
    assert set(doc["methods"]) == {"actor", "random", "max_azim"} and doc["frames"] == [300, 330]
    for m, res in doc["methods"].items():
        assert set(res["fixed"]) == {"2", "3", "4"}, m
        for k, v in res["fixed"].items():
            assert v["cameras"] == float(k) and 0 < v["error_mm"] < 500 and 0 <= v["pcp"] <= 100
        assert 2 <= res["auto"]["cameras"] <= 5
    # more cameras, smaller error (a property of triangulation and fusion, whatever the selector)
    rnd = doc["methods"]["random"]["fixed"]
    assert rnd["4"]["error_mm"] < rnd["2"]["error_mm"]
    assert doc["agent"].startswith("shipped:")
    r = runner.invoke(app, ["active", "eval", "--shelf", "--frames", "450:500", "--data", str(data_dir)])
    assert r.exit_code != 0 and "no ground truth for frames 450-499" in str(r.exception)


def test_active_run_on_a_still_image_session(data_dir, blazepose_models, tmp_path):
    """The Panoptic pizza1 still as a user's image session (images/<camera>/, a calibration): the stills detector
    finds the four people standing close around the table; one time step, every view detected (that is where the
    people are found), nothing to save."""
    from polypose.datasets.panoptic import pizza1_still_session
    from polypose.io.reconstruction import read_reconstruction

    session = pizza1_still_session(data_dir / "panoptic", tmp_path / "pizza")
    r = runner.invoke(app, ["active", "run", str(session)])
    assert r.exit_code == 0, r.output
    rec = read_reconstruction(session / "active" / "reconstruction.json")
    assert len(rec.person_ids) == 4 and len(rec.frames) == 1
    views = json.loads((session / "active" / "views.json").read_text())
    assert views["detector_views"] == views["all_views"] == 5 and 2 <= len(views["cameras"][0]) <= 5
    assert (session / "active" / "report.html").stat().st_size > 10_000
