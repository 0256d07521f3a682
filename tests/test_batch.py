"""polypose batch on a real Ray cluster on loopback (a head node and a second node started with `ray start`).

The cluster's outputs must equal a plain in-process run of the same steps; a broken session fails alone; a rerun
skips what is done.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import link_session


def _env() -> dict[str, str]:
    return {**{k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}, "RAY_USAGE_STATS_ENABLED": "0"}


def _sim_session(root: Path, seed: int, data_dir: Path) -> Path:
    from polypose.sim import SceneOptions, named_rig, simulate
    from polypose.sim.scene import default_clip_paths, load_clips
    from polypose.sim.session import write_sim_session

    clips = load_clips(default_clip_paths(data_dir)[:3], 10.0)  # the simulated people move as ../shared/data's mocap
    sim = simulate(named_rig("ring4"), clips, SceneOptions(n_people=2, duration_s=2.0, fps=10.0, seed=seed))
    return write_sim_session(sim, root, debug_images=False)


@pytest.fixture(scope="module")
def sessions(tmp_path_factory, pose2sim_demo, blazepose_models, data_dir):
    """Three simulated sessions, one recorded (the Pose2Sim demo's 4 videos, first 6 frames), one broken."""
    root = tmp_path_factory.mktemp("batch")
    out = [_sim_session(root / f"sim{s}", s, data_dir) for s in range(3)]
    out.append(link_session(pose2sim_demo, root / "demo"))
    broken = _sim_session(root / "broken", 9, data_dir)
    (broken / "calibration.toml").write_text("[cam_01]\nname = 'x'\nsize = [1, 2\n")  # truncated TOML
    out.append(broken)
    return out


def _copy(sessions: list[Path], dest: Path) -> list[Path]:
    out = []
    for s in sessions:
        d = dest / s.name
        shutil.copytree(s, d, symlinks=True)
        out.append(d)
    return out


def _batch(args: list[str]) -> dict:
    r = subprocess.run([sys.executable, "-m", "polypose.cli", "batch", *args, "--json", "--frames", "0:6"],
                       capture_output=True, text=True, timeout=900, env=_env())
    assert r.returncode in (0, 1), r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_batch_on_a_loopback_cluster_equals_a_local_run(ray_cluster, sessions, tmp_path):
    on_ray = _copy(sessions, tmp_path / "ray")
    local = _copy(sessions, tmp_path / "local")
    steps = ["--steps", "detect,reconstruct,export"]
    res_ray = _batch([*map(str, on_ray), *steps, "--ray-address", ray_cluster])
    res_local = _batch([*map(str, local), *steps, "--local"])
    by_name = {Path(r["session"]).name: r for r in res_ray["sessions"]}
    assert [r["status"] for r in res_local["sessions"]] == [r["status"] for r in res_ray["sessions"]]
    assert by_name["broken"]["status"] == "failed" and "calibration.toml" in by_name["broken"]["error"]
    for name in ("sim0", "sim1", "sim2", "demo"):
        assert by_name[name]["status"] == "done", by_name[name]
        assert by_name[name]["people"] >= 1
    from polypose.io.reconstruction import read_reconstruction

    for a, b in zip(on_ray[:4], local[:4], strict=True):  # identical outputs
        ra = read_reconstruction(a / "reconstruction" / "reconstruction.json")
        rb = read_reconstruction(b / "reconstruction" / "reconstruction.json")
        np.testing.assert_array_equal(ra.points_3d, rb.points_3d)
        np.testing.assert_array_equal(ra.person_ids, rb.person_ids)
        for f in sorted((a / "exports").glob("*.trc")):
            assert f.read_text() == (b / "exports" / f.name).read_text()
    assert len(list((on_ray[3] / "batch").glob("detect-cam*.json"))) == 4  # a task per camera
    again = _batch([*map(str, on_ray), *steps, "--ray-address", ray_cluster])  # a rerun skips what is done
    for r in again["sessions"]:
        if Path(r["session"]).name != "broken":
            assert r["status"] == "skipped" and not r["steps_run"], r


def test_a_dead_ray_address_is_one_clear_error(tmp_path):
    """Nothing listening at --ray-address: one error line naming it, at once (ray.init would wait without end)."""
    import socket
    import subprocess
    import sys
    import time

    with socket.socket() as s:  # a port nobody listens on (closed again before the batch runs)
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    session = tmp_path / "s"
    session.mkdir()
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "polypose.cli", "batch", str(session), "--ray-address",
                          f"127.0.0.1:{port}"], capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 2 and f"no Ray cluster answers at 127.0.0.1:{port}" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr and time.perf_counter() - t0 < 60
