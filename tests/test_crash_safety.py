"""Crash safety of long jobs (issue 11): training, detection and reconstruction killed with SIGKILL resume from
their checkpoints (training checkpoints, detection chunks) and end where an uninterrupted run ends."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

RUNNER = '''
import sys
from pathlib import Path
import numpy as np
import numpy as np
import torch
from polypose.active.episode import episode_from_people
from polypose.active.state import SKELETON
from polypose.active.train import TrainOptions, train
from polypose.sim import shipped_model
from polypose.sim.rigs import ring
from polypose.skeleton import COCO17, convert_joints
from polypose.testing import random_people

torch.set_num_threads(1)
rig = ring(8)

def episode(seed):
    r = np.random.default_rng(seed)
    people = np.stack([random_people(r, 2, half_extent_m=1.0, min_separation_m=0.8) for _ in range(3)])
    return episode_from_people(r, rig, convert_joints(people, COCO17, SKELETON)[0], shipped_model())[0]

train(lambda r, i: episode(i), [episode(99)], Path(sys.argv[1]),
      TrainOptions(updates=int(sys.argv[2]), batch_sequences=2, checkpoint_every=1, validate_every=4, seed=3))
'''


def _run(script: Path, out: Path, updates: int) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, str(script), str(out), str(updates)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)


def _checkpoint_update(out: Path) -> int:
    try:
        return int(torch.load(out / "checkpoint.pt", weights_only=False)["state"]["update"])
    except Exception:  # not written yet
        return 0


def test_training_killed_resumes_and_equals_an_uninterrupted_run(tmp_path):
    script = tmp_path / "runner.py"
    script.write_text(RUNNER)
    updates = 10
    straight = _run(script, tmp_path / "straight", updates)
    assert straight.wait(600) == 0, straight.stderr.read().decode()[-2000:] if straight.stderr else ""
    victim = _run(script, tmp_path / "killed", updates)
    deadline = time.time() + 600
    while _checkpoint_update(tmp_path / "killed") < 3 and victim.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert victim.poll() is None, "the run finished before it could be killed"
    victim.send_signal(signal.SIGKILL)
    victim.wait(60)
    at_kill = _checkpoint_update(tmp_path / "killed")
    assert 3 <= at_kill < updates
    again = _run(script, tmp_path / "killed", updates)
    assert again.wait(600) == 0, again.stderr.read().decode()[-2000:] if again.stderr else ""
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)
    for k in a["net"]:
        assert torch.equal(a["net"][k], b["net"][k]), k
    strip = [{k: v for k, v in row.items() if k != "elapsed_s"} for row in a["state"]["curve"]]
    assert strip == [{k: v for k, v in row.items() if k != "elapsed_s"} for row in b["state"]["curve"]]
    curve = json.loads((tmp_path / "killed" / "curve.json").read_text())
    assert [r["update"] for r in curve] == list(range(1, updates + 1))  # no update redone or lost


def _kill_once(victim: subprocess.Popen[bytes], ready, what: str) -> None:
    """SIGKILL ``victim`` as soon as ``ready()`` holds (it must still be running then)."""
    deadline = time.time() + 600
    while not ready() and victim.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert victim.poll() is None, f"{what} finished before it could be killed"
    victim.send_signal(signal.SIGKILL)
    victim.wait(60)


def _detect(session: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "polypose.cli", "detect", str(session), "--cameras", "cam01",
                             "--frames", "0:100"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def test_detection_killed_resumes_without_redoing_a_chunk(tmp_path, pose2sim_demo, blazepose_models):
    from conftest import link_session

    a = link_session(pose2sim_demo, tmp_path / "straight", cameras=("cam01",))
    b = link_session(pose2sim_demo, tmp_path / "killed", cameras=("cam01",))
    assert _detect(a).wait(600) == 0
    chunks = lambda: sorted((b / "detections").glob("cam01/*/frames_*.npz"))  # noqa: E731
    _kill_once(_detect(b), chunks, "detection")
    first = chunks()
    assert len(first) == 1  # the first 50 frames were finished and stored; the rest was lost with the process
    stamp = first[0].stat().st_mtime_ns
    assert _detect(b).wait(600) == 0
    assert first[0].stat().st_mtime_ns == stamp  # the finished chunk was not redone
    za = [np.load(p) for p in sorted((a / "detections").glob("cam01/*/frames_*.npz"))]
    zb = [np.load(p) for p in chunks()]
    assert len(za) == len(zb) == 2
    for x, y in zip(za, zb, strict=True):  # the resumed run's frames equal the uninterrupted run's
        np.testing.assert_array_equal(x["frames"], y["frames"])
        np.testing.assert_allclose(x["keypoints"], y["keypoints"], atol=1e-3, equal_nan=True)


def _reconstruct(session: Path) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "polypose.cli", "reconstruct", str(session), "--frames", "0:60",
                             "--no-report"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def test_reconstruction_killed_leaves_no_partial_file_and_resumes(tmp_path, pose2sim_demo, blazepose_models):
    """`polypose reconstruct` killed during detection: no reconstruction file, the finished chunks are kept, and
    the rerun's reconstruction equals an uninterrupted run's."""
    from conftest import link_session
    from polypose.io.reconstruction import read_reconstruction

    cams = ("cam01", "cam02")
    a = link_session(pose2sim_demo, tmp_path / "straight", cameras=cams)
    b = link_session(pose2sim_demo, tmp_path / "killed", cameras=cams)
    assert _reconstruct(a).wait(600) == 0
    chunks = lambda: sorted((b / "detections").glob("cam*/*/frames_*.npz"))  # noqa: E731
    _kill_once(_reconstruct(b), chunks, "reconstruction")
    assert not (b / "reconstruction").exists() or not list((b / "reconstruction").iterdir())
    kept = {p: p.stat().st_mtime_ns for p in chunks()}
    assert _reconstruct(b).wait(600) == 0
    assert all(p.stat().st_mtime_ns == t for p, t in kept.items())  # finished chunks not redone
    ra = read_reconstruction(a / "reconstruction" / "reconstruction.json")
    rb = read_reconstruction(b / "reconstruction" / "reconstruction.json")
    assert ra.points_3d.shape == rb.points_3d.shape and np.isfinite(ra.points_3d).any()
    np.testing.assert_allclose(ra.points_3d, rb.points_3d, atol=1e-6, equal_nan=True)
    np.testing.assert_array_equal(ra.person_ids, rb.person_ids)
