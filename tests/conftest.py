from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from polypose.datasets import find_data_dir

NO_SKIPS = "POLYPOSE_NO_SKIPS"
"""Set (to 1) by .ci/run: every input a test needs is there in CI, so any skip is something broken — a failure."""


DATA_FIXTURES = {"data_dir"}
"""Fixtures that read ../shared/data: a test using one (directly or through another fixture) is marked ``data``."""
NETWORK_FIXTURES = {"pose2sim_demo", "pose2sim_multi", "blazepose_models", "opensim_setup"}
"""Fixtures that fetch from the package registry on first use (the pose2sim wheel's demo and OpenSim setup, the
mediapipe wheel's models): a
test using one is marked ``network``, so that ``pytest -m "not network"`` runs offline on an empty cache."""


def pytest_collection_modifyitems(config, items):
    """Mark each test by what it uses (``data``, ``network``), from its fixtures: the markers cannot drift."""
    for item in items:
        used = set(getattr(item, "fixturenames", ()))
        if used & DATA_FIXTURES:
            item.add_marker(pytest.mark.data)
        if used & NETWORK_FIXTURES:
            item.add_marker(pytest.mark.network)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if os.environ.get(NO_SKIPS) and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"skipped where nothing may be ({NO_SKIPS} is set): {reason}"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    found = find_data_dir(required=False)
    if found is None:
        pytest.skip("../shared/data is absent (set POLYPOSE_DATA to run the real-data checks)")
    return found


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


def _fetched(what: str, fetch):
    """``fetch()`` (a download from PyPI on first use), or a skip when the registry cannot be reached here.

    Only ``MissingInputError`` (not available) skips; a wrong sha256 or a reader error fails the tests using it
    (and with POLYPOSE_NO_SKIPS, as in CI, the skip fails too).
    """
    from polypose.errors import MissingInputError

    try:
        return fetch()
    except MissingInputError as exc:
        pytest.skip(f"{what} unavailable: {exc}")


def _demo(name: str) -> Path:
    from polypose.datasets.pose2sim_demo import demo_dir

    return _fetched("Pose2Sim demo", lambda: demo_dir(name))


@pytest.fixture(scope="session")
def pose2sim_demo() -> Path:
    return _demo("Demo_SinglePerson")


@pytest.fixture(scope="session")
def pose2sim_multi() -> Path:
    return _demo("Demo_MultiPerson")


def link_session(demo: Path, root: Path, cameras=("cam01", "cam02", "cam03", "cam04"), calibration=True) -> Path:
    """A session at ``root`` whose videos are symlinks to the demo's (and a copy of its calibration)."""
    (root / "videos").mkdir(parents=True, exist_ok=True)
    for cam in cameras:
        os.symlink(demo / "videos" / f"{cam}.mp4", root / "videos" / f"{cam}.mp4")
    if calibration:
        shutil.copy(demo / "calibration.toml", root / "calibration.toml")
    return root


@pytest.fixture(scope="session")
def opensim_setup() -> Path:
    """Pose2Sim's OpenSim model and setup files, extracted from the pose2sim wheel on PyPI on first use."""
    from polypose.kinematics.setup import setup_dir

    return _fetched("pose2sim wheel", setup_dir)


@pytest.fixture(scope="session")
def blazepose_models():
    """The two BlazePose models, fetched from the mediapipe wheel on PyPI on first use."""
    from polypose.detect.blazepose import BlazePoseModels

    return _fetched("BlazePose models", BlazePoseModels)


@pytest.fixture(scope="session")
def demo_out(pose2sim_multi, blazepose_models, tmp_path_factory) -> Path:
    """`make demo`'s output folder: the two-person demo's reconstruction (its session: the demo's videos)."""
    from polypose.io.reconstruction import write_reconstruction
    from polypose.io.video import open_session
    from polypose.reconstruct import reconstruct

    out = tmp_path_factory.mktemp("demo_out")
    recon = reconstruct(open_session([pose2sim_multi]))
    assert len(recon.person_ids) == 2
    write_reconstruction(recon, out / "reconstruction.json")
    return out


def _ray_env() -> dict[str, str]:
    return {**{k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}, "RAY_USAGE_STATS_ENABLED": "0"}


@pytest.fixture(scope="session")
def ray_cluster(tmp_path_factory):
    """A real Ray cluster on this machine: a head node and a second node (1 CPU each) started with `ray start`
    on free ports, stopped at the end. Yields its address."""
    import socket
    import subprocess
    import sys

    ray = Path(sys.executable).with_name("ray")
    if not ray.exists():
        pytest.skip("ray is not installed in this environment")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    common = ["--num-cpus", "1", "--disable-usage-stats"]
    head = [str(ray), "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
            "--include-dashboard", "false", "--temp-dir", str(tmp_path_factory.mktemp("ray")), *common]
    # a HOME of its own: Ray 2.60 turns token authentication on for a head that finds ~/.ray/auth_token (a local
    # ray.init() leaves one), and then refuses the second node; clients still connect from the real HOME
    env = {**_ray_env(), "HOME": str(tmp_path_factory.mktemp("ray_home"))}
    try:
        for cmd in (head, [str(ray), "start", "--address", f"127.0.0.1:{port}", "--node-ip-address", "127.0.0.1",
                           *common]):
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
            if r.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd[1:3])} failed: {r.stderr[-1500:]}")
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([str(ray), "stop", "--force"], capture_output=True, timeout=120, env=env)


@pytest.fixture
def browser():
    """Debian's chromium through Playwright (Playwright's own browser download fails here)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=shutil.which("chromium") or "/usr/bin/chromium", args=["--no-sandbox"])
        yield b
        b.close()
